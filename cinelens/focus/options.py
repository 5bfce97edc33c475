"""The focus processor's options: compositing modes and :class:`FocusOptions`."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from cinelens.errors import OptionError, check_choice
from cinelens.focus.splat import METHODS
from cinelens.focus.tables import PSF_FLOOR
from cinelens.optics.thin_lens import DEFAULT_FILM, FILMS, Film

#: How the paper film's breathing is made (:attr:`FocusOptions.breathing_by`).
BREATHING_BY = ("auto", "image", "samples")

#: Compositing modes: eq. (20) over all samples, or depth slabs composited front to back.
MODES = ("paper", "layered")
#: The default compositing mode of shots and ``cinelens focus`` (see docs/validation.md for the scores).
DEFAULT_MODE = "layered"
#: The default sub-pixel offsets per axis of the tables (the splat's and the pin-hole image's lattice).
DEFAULT_OFFSETS = 2


@dataclass(frozen=True)
class FocusOptions:
    """How the focus processor renders.

    Attributes
    ----------
    mode : {"layered", "paper"}
        ``"paper"``: eq. (20)'s normalised sum over all samples. ``"layered"``: samples grouped into depth
        slabs (runs of depth tables separated by depths no sample has); each slab resolved with eq. (20),
        the slabs composited front to back with their coverage.
    film : {"fixed-fov", "paper"}
        ``"fixed-fov"``: film at the focal length, CoC ``(F/n) F |1/U - 1/z|`` (USD, pbrt, Mitsuba,
        Cycles). ``"paper"``: film at the focused image distance, eq. (8), ``U/(U-F)`` times larger.
    depth_attenuation : bool
        Multiply each weight by the 1/z^2 of eq. (20).
    normalise : bool
        Divide by eq. (20)'s denominator. Off: the plain sum of ``weight x PSF x intensity`` (scaled by
        ``(U/z)^2`` when attenuating), i.e. an energy-conserving splat, premultiplied by coverage.
    subpixel : int
        Evaluate eq. (20) on ``subpixel x subpixel`` squares per pixel and average them (the paper: 2).
    psf : str
        PSF model of the tables ("lommel", "disk", "gaussian", ...).
    offsets : int
        Sub-pixel offsets per axis of the tables (2: the paper's corner, centre and edge midpoints).
    motion_blur : bool
        Stretch moving samples along their paths over the shutter.
    motion_step_px : float
        Largest spacing of the points along a path, px of the output raster.
    breathing : bool
        With ``film="paper"``, magnify the image by ``V_U / F`` about the optical axis (what a film at the
        image distance records). Off: keep the samples where the tracer put them (the paper's figures).
    breathing_by : {"auto", "image", "samples"}
        How the breathing is made (:mod:`cinelens.focus.breathing`): ``"image"`` focuses the frame on
        pixels ``V_U / F`` times larger and magnifies the image (about the fixed film's cost; detail finer
        than those pixels is averaged); ``"samples"`` magnifies every sample's position and footprint onto
        the output raster (the reference, about three times the cost). ``"auto"`` (default): ``"image"``
        in the layered mode where the samples are no finer than a pixel (a renderer's flat image), else
        ``"samples"``. The
        reference also makes the deep output's layers and a frame whose optical axis is off the raster.
    method : {"auto", "direct", "fft"}
        Convolution method of the accumulation.
    tile_px : int
        Tiles of the convolutions are at most ``tile_px**2`` output px, of any shape (memory bound).
    psf_floor : float
        Table entries below this fraction of their peak are dropped and the table rescaled to keep its sum
        (the paper keeps only the CoC itself: "the table entries outside of the circle of confusion are
        filled with zeros"; the Lommel tails beyond reach ~100 px at 1e-12 of the peak).
    psf_options : dict
        Passed on to :func:`~cinelens.focus.psf_bank.build_psf_bank` (``wavelength_nm``, ``chromatic``,
        ``spacing``, ``max_step_px``, ``relative_step``, ``uniform_step_mm``).
    cache_dir : str or None
        Where :func:`~cinelens.focus.psf_bank.build_psf_bank` caches tables.
    aperture_sectors : int or "auto"
        ``mode="layered"``: make the composite once per equal sector of the lens and average them
        (:mod:`cinelens.focus.aperture_sectors`), so that occlusion follows where a ray crosses the lens;
        1 composites the whole lens at once; ``n`` sectors are splatted together (8: about 2-3x the cost
        of one). ``"auto"`` (default):
        8 sectors only where a blurred layer lies over another blurred one
        (:mod:`cinelens.focus.sector_region`), the whole lens at once elsewhere (and with a deep output).
    hole_fill : bool
        ``mode="layered"``: behind a nearer slab, where a farther slab's own samples come within the nearer
        slabs' CoC radius, treat the farther slab as continuing (opaque, its colour filled from its nearest
        samples), so a blurred foreground's fringe shows what is behind it instead of its own colour.
    keep_memory : bool
        On CPU, keep freed memory in the process heap for the next frame instead of handing it back to the
        kernel and page-faulting it in again (:mod:`cinelens._heap`; the process keeps its peak heap, which
        ``cinelens._heap.release_memory()`` returns). Off: kept only while a frame is processed.
    coarse : bool
        Convolve the tables of large CoCs (radius over 35 px times ``k``, ``k`` up to 3) on grids ``k``
        times coarser than the frame (:func:`cinelens.focus.convolution.coarse_convolve_table`): a lone
        highlight's encircled energy within 0.9 % of the exact table's, its rim at most 1.5 px wider.
        Off: every table at the frame's resolution.
    threads : int or None
        torch CPU threads while processing (restored afterwards, :func:`cinelens.threads.torch_threads`);
        None leaves torch's setting. The default is 1: on a busy machine torch's intra-op threads wait on
        each other (docs/focus.md, "Threads, memory"), and farms run one frame per worker anyway.
    """

    mode: str = DEFAULT_MODE
    film: Film = DEFAULT_FILM
    depth_attenuation: bool = False
    normalise: bool = True
    subpixel: int = 1
    psf: str = "lommel"
    offsets: int = DEFAULT_OFFSETS
    motion_blur: bool = True
    motion_step_px: float = 1.0
    breathing: bool = True
    breathing_by: str = "auto"
    method: str = "auto"
    tile_px: int = 1024
    psf_floor: float = PSF_FLOOR
    psf_options: dict = field(default_factory=dict)
    cache_dir: str | None = None
    threads: int | None = 1
    aperture_sectors: int | str = "auto"
    hole_fill: bool = True
    keep_memory: bool = True
    coarse: bool = True

    @property
    def sector_count(self) -> int:
        """The aperture sectors asked for everywhere: ``aperture_sectors``, or 1 with ``"auto"``."""
        return 1 if self.aperture_sectors == "auto" else int(self.aperture_sectors)

    def __post_init__(self) -> None:
        check_choice("mode", self.mode, MODES)
        check_choice("film", self.film, FILMS)
        if int(self.subpixel) != self.subpixel or not 1 <= int(self.subpixel) <= 8:
            raise OptionError("subpixel", self.subpixel, "an integer 1..8")
        if int(self.offsets) != self.offsets or not 1 <= int(self.offsets) <= 16:
            raise OptionError("offsets", self.offsets, "an integer 1..16")
        if not (math.isfinite(self.motion_step_px) and self.motion_step_px > 0):
            raise OptionError("motion_step_px", self.motion_step_px, "a step > 0 px")
        check_choice("method", self.method, METHODS)
        check_choice("breathing_by", self.breathing_by, BREATHING_BY)
        if self.threads is not None and int(self.threads) < 1:
            raise OptionError("threads", self.threads, "a thread count >= 1")
        if not 0 <= self.psf_floor < 1:
            raise OptionError("psf_floor", self.psf_floor, "a fraction in [0, 1)")
        from cinelens.focus.aperture_sectors import check_sectors

        if self.aperture_sectors != "auto":
            try:
                check_sectors(self.aperture_sectors)
            except OptionError as err:
                raise OptionError(
                    "aperture sectors", self.aperture_sectors, f"{err.expected} or 'auto'"
                ) from None
        if self.sector_count > 1 and self.mode != "layered":
            raise OptionError(
                "aperture sectors", self.aperture_sectors, "1 in paper mode (it has no occlusion)"
            )
        if int(self.tile_px) < 16:
            raise OptionError("tile_px", self.tile_px, "a tile of at least 16 px")
