"""Thin-lens optics: the lens law, depth of field and the circle of confusion.

Potmesil, M., & Chakravarty, I. (1981). A Lens and Aperture Camera Model for Synthetic Image
Generation. *Computer Graphics*, 15(3), 297-305, §2.2-2.3, equations (1)-(8).
Standard photographic forms from Ray, S. F. (2002). *Applied Photographic Optics* (3rd ed.),
§10 ("Depth of field"), and the American Cinematographer Manual depth-of-field tables.

Every function accepts floats, numpy arrays or torch tensors (broadcasting) and returns the
same kind. Lengths are millimetres; ``f_number`` is the aperture number n (the f-stop).

Notes on the paper's text
-------------------------
* Eq. (3) is printed ``U+ - U/(1 - ...)``; the dash is a misprinted ``=``.
* Eq. (7)/(8): §2.3 swaps the roles of U and P between the text and the figure ("Let V_u and
  V_r be the image of points U and P. V_r forms a point on the image plane whereas V_u
  projects into a circle", while the film sits at the focused image distance). Taken with the
  focused plane at U and the object at P, similar triangles give the standard result
  ``C = (F/n) |V_P - V_U| / V_P = (F/n) * F |P - U| / (P (U - F))``, which is what
  :func:`coc_diameter` implements. Eq. (8) as printed divides by the *focused* image distance
  instead; that only agrees to first order.
* The limit for P -> infinity is printed ``V_p/(nF) - F/n``; from the formula above it is
  ``F^2 / (n (U - F))`` (:func:`coc_diameter_at_infinity`).
"""

from __future__ import annotations

import math
from typing import Literal

from cinelens.errors import LensError, check_choice
from cinelens.optics._array import any_true, safe_divide, where

#: The two depth-of-field acceptability criteria.
CRITERIA = ("coc", "paper")
#: The criterion ``cinelens dof`` uses unless told otherwise (see docs/optics.md).
DEFAULT_CRITERION = "coc"
#: Where the film sits. ``"fixed-fov"``: at the focal length F, as USD cameras and ray tracers (pbrt,
#: Mitsuba, Cycles) place it, so the field of view does not change with focus. ``"paper"``: at the
#: focused image distance V_U of eq. (1), as eq. (8) is written, so the frame breathes with focus.
Film = Literal["fixed-fov", "paper"]
#: The film conventions, in the order options list them.
FILMS: tuple[Film, ...] = ("fixed-fov", "paper")
#: The film convention used unless one is chosen (see docs/optics.md and docs/focus.md).
DEFAULT_FILM: Film = "fixed-fov"
#: The paper's eye-resolution criterion: a patch of U/1000 at distance U (1 milliradian).
PAPER_RESOLUTION = 1000.0


def require_positive(name: str, value) -> None:
    """:class:`LensError` naming ``name`` unless every ``value`` (float, array or tensor) is > 0."""
    if any_true(~(value > 0)) if not isinstance(value, float | int) else not value > 0:
        raise LensError(f"{name}: invalid value {value}: expected a number > 0")


def require_beyond_focal(name: str, distance, focal_length) -> None:
    """:class:`LensError` naming ``name`` unless every ``distance`` exceeds the focal length (mm)."""
    bad = ~(distance > focal_length) if not isinstance(distance, float | int) else not distance > focal_length
    if any_true(bad):
        raise LensError(
            f"{name}: invalid value {distance} mm: expected more than the focal length {focal_length} mm"
        )


def check_lens(focal_length: float, f_number: float, focus: float) -> None:
    """Check one lens setting: F > 0 and finite, n >= 0 (0 is a pinhole) and finite, U > F unless a pinhole.

    Raises
    ------
    LensError
        Naming the first impossible value and what was expected.
    """
    F, n, U = focal_length, f_number, focus
    if not (math.isfinite(F) and F > 0):
        raise LensError(f"focal length: invalid value {F} mm: expected a number > 0")
    if not (math.isfinite(n) and n >= 0):
        raise LensError(f"f-stop: invalid value {n}: expected a number > 0 (or 0 for a pinhole)")
    if n > 0 and not (U > F):
        raise LensError(f"focus distance: invalid value {U} mm: expected more than the focal length {F} mm")


def film_distance(focus, focal_length, film: Film):
    """Distance of the film behind the lens, mm.

    F for ``"fixed-fov"``; the focused image distance V_U = F U / (U - F) for ``"paper"`` (eq. (1)).
    """
    check_choice("film", film, FILMS)
    if film == "fixed-fov":
        return focal_length + 0.0 * focus
    return focal_length * focus / (focus - focal_length)  # P&C 1981, eq. (1)


def coc_radius_on_film(depth, focus, aperture_diameter, film_distance_mm):
    """Geometric CoC radius on a film ``film_distance_mm`` behind the lens, mm (eq. (8) / 2).

    Similar triangles through a lens of diameter d focused at U: a point at depth P images to a
    disc of radius ``(d / 2) · D · |1/U - 1/P|`` on a film at distance D. With D = V_U this is the
    paper's eq. (8) (see the module notes), with D = F the fixed-field-of-view film.
    """
    return (aperture_diameter / 2.0) * film_distance_mm * abs(1.0 / focus - 1.0 / depth)  # eq. (8) / 2


def image_distance(object_distance, focal_length):
    """Image distance V of an object at distance U, from the lens law.

    ``1/U + 1/V = 1/F``  — P&C 1981, eq. (1); so ``V = F U / (U - F)``, U > F.

    Parameters
    ----------
    object_distance : float or array, mm
        U, measured along the optical axis; must exceed the focal length.
    focal_length : float or array, mm

    Returns
    -------
    float or array, mm
    """
    require_positive("focal length", focal_length)
    require_beyond_focal("object distance", object_distance, focal_length)
    return focal_length * object_distance / (object_distance - focal_length)  # P&C 1981, eq. (1)


def object_distance(image_distance_mm, focal_length):
    """Object distance U imaged at distance V (the lens law, eq. (1), solved for U)."""
    require_positive("focal length", focal_length)
    require_beyond_focal("image distance", image_distance_mm, focal_length)
    return focal_length * image_distance_mm / (image_distance_mm - focal_length)  # P&C 1981, eq. (1)


def hyperfocal_distance(focal_length, f_number, *, criterion: str = DEFAULT_CRITERION, coc=0.030):
    """Hyperfocal distance H: focused there, the far limit of depth of field is at infinity.

    Parameters
    ----------
    focal_length : float or array, mm
    f_number : float or array
        Aperture number n.
    criterion : {"coc", "paper"}
        ``"paper"``: the eye resolves U/1000 at distance U, so ``H = 1000 F / n`` (P&C 1981,
        §2.2, observation 1 after eq. (4); the value used for Table 1). ``"coc"``: a fixed
        acceptable circle of confusion ``c`` on the film, ``H = F^2 / (n c) + F`` (Ray 2002,
        §10.3, the exact thin-lens form).
    coc : float or array, mm
        Acceptable CoC diameter on the film (``"coc"`` only).

    Returns
    -------
    float or array, mm
    """
    require_positive("focal length", focal_length)
    require_positive("f-stop", f_number)
    if criterion == "paper":
        return PAPER_RESOLUTION * focal_length / f_number  # P&C 1981, §2.2 (H = 1000 F/n)
    if criterion == "coc":
        require_positive("circle of confusion", coc)
        return focal_length**2 / (f_number * coc) + focal_length  # Ray 2002, eq. (10.9)
    raise LensError(f"criterion: invalid value {criterion!r}: expected one of {', '.join(CRITERIA)}")


def acceptable_coc(focal_length, *, criterion: str = DEFAULT_CRITERION, coc=0.030):
    """The CoC diameter on the film that a criterion accepts, mm.

    For ``"paper"`` the eye's U/1000 patch images to about F/1000 on the film (§2.3: "diameters
    are less than or equal to F/1000"); for ``"coc"`` it is ``coc`` itself.
    """
    if criterion == "paper":
        return focal_length / PAPER_RESOLUTION
    return coc + 0.0 * focal_length


def depth_of_field(focus, focal_length, f_number, *, criterion: str = DEFAULT_CRITERION, coc=0.030):
    """Near and far limits of depth of field around the focused distance.

    Parameters
    ----------
    focus : float or array, mm
        Focused object distance U (> F).
    focal_length, f_number, criterion, coc
        As in :func:`hyperfocal_distance`.

    Returns
    -------
    near, far, hyperfocal : float or array, mm
        ``far`` is ``inf`` where U >= H (the far limit is at or beyond infinity).

    Notes
    -----
    ``"paper"``: eqs. (5)-(6), ``U+ = U H / (H - U)`` (H > U), ``U- = U H / (H + U)``,
    equivalent to eqs. (3)-(4). ``"coc"``: the exact thin-lens limits (Ray 2002, eqs. (10.10)-
    (10.11)), ``near = U (H - F) / (H + U - 2F)``, ``far = U (H - F) / (H - U)``.
    """
    require_positive("focal length", focal_length)
    require_positive("f-stop", f_number)
    require_beyond_focal("focus distance", focus, focal_length)
    H = hyperfocal_distance(focal_length, f_number, criterion=criterion, coc=coc)
    if criterion == "paper":
        near = focus * H / (H + focus)  # P&C 1981, eq. (6)
        far_num = focus * H  # P&C 1981, eq. (5)
    else:
        near = focus * (H - focal_length) / (H + focus - 2 * focal_length)  # Ray 2002, eq. (10.10)
        far_num = focus * (H - focal_length)  # Ray 2002, eq. (10.11)
    den = H - focus
    far = where(den > 0, safe_divide(far_num, where(den > 0, den, 1.0)), math.inf)
    return near, far, H


def coc_diameter(depth, focus, focal_length, f_number, *, film: Film):
    """Diameter of the circle of confusion on the film for an object at ``depth``.

    Parameters
    ----------
    depth : float or array, mm
        Object distance P along the optical axis (> F).
    focus : float or array, mm
        Focused distance U (> F).
    focal_length : float or array, mm
        F.
    f_number : float or array
        n; the lens diameter is F/n. 0 gives a pinhole (zero CoC).
    film : {"fixed-fov", "paper"}
        ``"paper"``: the film at the focused image distance V_U, P&C 1981 eq. (8) —
        ``C = (F/n) F |P - U| / (P (U - F))`` (see the module notes on the printed form).
        ``"fixed-fov"``: the film at the focal length (USD cameras, pbrt, Mitsuba, Cycles) —
        ``C = (F/n) F |1/U - 1/P|``, smaller by ``(U - F)/U``. No default: the two differ by
        ``U/(U - F)``, so every caller says which it means.

    Returns
    -------
    float or array, mm
    """
    check_choice("film", film, FILMS)
    require_positive("focal length", focal_length)
    require_beyond_focal("depth", depth, focal_length)
    require_beyond_focal("focus distance", focus, focal_length)
    aperture = safe_divide(focal_length, f_number)  # lens diameter d = F/n
    aperture = (
        where(f_number > 0, aperture, 0.0)
        if not isinstance(f_number, float | int)
        else (aperture if f_number > 0 else 0.0)
    )
    return 2.0 * coc_radius_on_film(depth, focus, aperture, film_distance(focus, focal_length, film))


def coc_diameter_at_infinity(focus, focal_length, f_number, *, film: Film):
    """Limit of :func:`coc_diameter` as the depth P -> infinity, mm.

    ``"paper"``: ``F^2 / (n (U - F))`` (P&C 1981, §2.3, corrected; see module notes).
    ``"fixed-fov"``: ``F^2 / (n U)``.
    """
    check_choice("film", film, FILMS)
    require_positive("focal length", focal_length)
    require_positive("f-stop", f_number)
    require_beyond_focal("focus distance", focus, focal_length)
    if film == "paper":
        return focal_length**2 / (f_number * (focus - focal_length))
    return focal_length**2 / (f_number * focus)
