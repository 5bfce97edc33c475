"""The lens: focal length, f-number, focus distance and aperture shape (immutable values).

A :class:`Lens` checks itself once, when it is made (:func:`cinelens.optics.thin_lens.check_lens`);
the quantities it derives — the film distance, the frame's magnification, the circle of confusion
(unsigned and signed), the diffraction mapping and the Airy radius — trust it. They are the one
definition of each that the PSF bank, the overscan estimate, the focus processor's breathing, the
flat-image input and the filters use.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from cinelens.camera.filmback import Filmback
from cinelens.optics import diffraction
from cinelens.optics.aperture import ApertureShape
from cinelens.optics.spectrum import DEFAULT_WAVELENGTH_NM
from cinelens.optics.thin_lens import Film, check_lens, coc_radius_on_film, film_distance

__all__ = ["ApertureShape", "Lens"]


@dataclass(frozen=True)
class Lens:
    """A thin lens focused at a distance.

    Attributes
    ----------
    focal_length_mm : float
        Focal length F, mm (> 0).
    f_number : float
        Aperture number n (the f-stop). 0 means a pinhole: no depth of field (as in USD).
    focus_distance_mm : float
        Object-side distance U of the plane in focus, mm. Must exceed F unless a pinhole.
    aperture : ApertureShape
        Iris shape (circular by default).
    """

    focal_length_mm: float
    f_number: float
    focus_distance_mm: float
    aperture: ApertureShape = field(default_factory=ApertureShape)

    def __post_init__(self) -> None:
        check_lens(self.focal_length_mm, self.f_number, self.focus_distance_mm)

    @property
    def is_pinhole(self) -> bool:
        return self.f_number == 0

    @property
    def aperture_diameter_mm(self) -> float:
        """Effective lens (entrance pupil) diameter d = F/n, mm; 0 for a pinhole."""
        return 0.0 if self.is_pinhole else self.focal_length_mm / self.f_number

    def film_distance_mm(self, film: Film) -> float:
        """Distance of the film behind the lens, mm: F for ``"fixed-fov"``, V_U for ``"paper"``.

        A pinhole has no focused image distance: its film is at F on either convention.
        """
        if self.is_pinhole:
            return self.focal_length_mm
        return float(film_distance(self.focus_distance_mm, self.focal_length_mm, film))

    def film_magnification(self, film: Film) -> float:
        """How much larger the image is than on a film at F: ``V_U / F`` for ``"paper"``, else 1.

        With the film at the focused image distance the frame breathes with focus (eq. (1)).
        """
        return self.film_distance_mm(film) / self.focal_length_mm

    def coc_radius_mm(self, depth_mm, film: Film):
        """Geometric circle-of-confusion radius on the film of points at ``depth_mm``, mm (eq. (8) / 2).

        Parameters
        ----------
        depth_mm : float, numpy array or torch tensor
            Object distances P along the optical axis, mm (> F).
        film : {"fixed-fov", "paper"}
            Where the film sits (:data:`cinelens.optics.thin_lens.Film`).

        Returns
        -------
        Same kind as ``depth_mm``: 0 for a pinhole.
        """
        if self.is_pinhole:
            return 0.0 * depth_mm
        return coc_radius_on_film(
            depth_mm, self.focus_distance_mm, self.aperture_diameter_mm, self.film_distance_mm(film)
        )

    def coc_radius_px(self, depth_mm, filmback: Filmback, film: Film):
        """:meth:`coc_radius_mm` in pixels of ``filmback`` (its mean pixel pitch)."""
        return filmback.mm_to_px(self.coc_radius_mm(depth_mm, film))

    def largest_coc_radius_px(
        self, nearest_mm: float, farthest_mm: float, filmback: Filmback, film: Film
    ) -> float:
        """The largest CoC radius, px, over depths ``nearest_mm`` .. ``farthest_mm`` on the frame as it is
        recorded (times the paper film's breathing, :meth:`film_magnification`): the radius grows away from
        the focus on either side (eq. (8)), so it is the larger of the two ends'; 0 for a pinhole."""
        if self.is_pinhole:
            return 0.0
        ends = (float(self.coc_radius_px(z, filmback, film)) for z in (nearest_mm, farthest_mm))
        return max(ends) * self.film_magnification(film)

    def coc_scale_px(self, filmback: Filmback, film: Film) -> float:
        """K = (d / 2) D / p, px·mm: the signed CoC radius is ``K (1/U - 1/z)`` px (eq. (8) / 2).

        d the aperture diameter, D the film distance (:meth:`film_distance_mm`), p the mean pixel
        pitch of ``filmback``; 0 for a pinhole.
        """
        return self.aperture_diameter_mm / 2.0 * self.film_distance_mm(film) / filmback.pixel_pitch_mm

    def signed_coc_radius_px(self, depth_mm, filmback: Filmback, film: Film):
        """Signed CoC radius ``K (1/U - 1/z)``, px: eq. (8) / 2 without the absolute value.

        Negative in front of the focus distance U, positive behind it, increasing with depth;
        K is :meth:`coc_scale_px`. Its magnitude is :meth:`coc_radius_px` up to the rounding of a
        different order of the same operations.

        Parameters
        ----------
        depth_mm : float, numpy array or torch tensor
            Object distances z along the optical axis, mm (> F).
        filmback, film : the raster (its mean pixel pitch) and the film convention.

        Returns
        -------
        Same kind and shape as ``depth_mm``, px.
        """
        return self.coc_scale_px(filmback, film) * (1.0 / self.focus_distance_mm - 1.0 / depth_mm)

    def defocus(self, depth_mm, film: Film, wavelength_nm=DEFAULT_WAVELENGTH_NM) -> dict:
        """This lens's :func:`cinelens.optics.diffraction.defocus` at ``depth_mm`` (eqs. (15)-(18)).

        Lommel's u, v per mm of film radius, the CoC and Airy radii, mm; float64 arrays broadcast
        over ``depth_mm`` and ``wavelength_nm`` (nm). Not for a pinhole (n = 0: :class:`LensError`).
        """
        return diffraction.defocus(
            depth_mm,
            self.focus_distance_mm,
            self.focal_length_mm,
            self.f_number,
            wavelength_nm=wavelength_nm,
            film=film,
        )

    def airy_radius_px(self, filmback: Filmback, film: Film, wavelength_nm=DEFAULT_WAVELENGTH_NM) -> float:
        """Radius of the Airy pattern's first dark ring on the film, px (eqs. (16), (18), (19)).

        ``AIRY_FIRST_ZERO / v_per_mm`` (:func:`cinelens.optics.diffraction.airy_radius_on_film`) in
        pixels of ``filmback`` (its mean pitch), for one wavelength (nm); the same at every depth. 0 for
        a pinhole (its tables are single pixels).
        """
        if self.is_pinhole:
            return 0.0
        airy_mm = diffraction.airy_radius_on_film(
            self.focal_length_mm, self.f_number, self.film_distance_mm(film), wavelength_nm
        )
        return float(filmback.mm_to_px(float(airy_mm)))
