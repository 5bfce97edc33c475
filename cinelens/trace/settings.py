"""How the tracer samples and shades: :class:`TraceSettings`, checked when made."""

from __future__ import annotations

import math
from dataclasses import dataclass

from cinelens.errors import OptionError
from cinelens.optics.thin_lens import DEFAULT_FILM, FILMS

#: Default of :attr:`TraceSettings.layers`: the first hit and one hidden surface behind it, where a lens
#: can uncover it. The measurements pick 2 (docs/trace.md "Hidden layers", docs/validation.md "Deep
#: input": one hidden layer is the whole gain, more add nothing on the bundled shots); 1 turns them off.
DEFAULT_LAYERS: int = 2
#: Largest :attr:`TraceSettings.layers`.
MAX_LAYERS: int = 16


@dataclass
class TraceSettings:
    """How the tracer samples and shades.

    Attributes
    ----------
    aa_levels : int
        Maximum adaptive subdivision depth (0: pixel corners only). Default 2 (quarter-pixel).
    aa_threshold : float
        Split a pixel whose corners differ from its mean by more than this many 8-bit display
        levels (P&C 1981, §4: 25).
    overscan_px : float
        Margin traced around the frame, px (rounded up to whole pixels); the renderer sets it to
        the largest CoC radius.
    max_depth : int
        Reflection / refraction bounces (0: primary rays and shadows only).
    shadows : bool
        Trace shadow rays.
    light_samples : int
        Shadow samples per area light (a stratified grid; rounded to a square).
    ambient : float
        Whitted's ambient term, a fraction of the diffuse colour.
    light_falloff : str
        ``"none"`` (Whitted 1980, the paper's point lights: irradiance = light colour) or
        ``"inverse_square"`` (irradiance = colour * (1000 mm / d)^2: the colour is the irradiance at 1 m).
    ray_epsilon_mm : float
        Offset of secondary ray origins from the surface, mm.
    patch_resolution : int
        Parametric grid per NURBS patch (R x R points) for its triangulation.
    miss_depth_mm : float or None
        Depth given to rays that hit nothing (None: the camera's far clipping distance, capped at 1e7 mm).
    chunk_rays : int
        Rays traced per batch (bounds memory).
    device : str or None
        Torch device (None: cuda if available else cpu).
    threads : int or None
        Torch CPU threads while tracing (restored afterwards); None leaves torch's setting. The
        default is 1: the tracer's element-wise passes gain little from intra-op threads, and on a
        busy machine they lose badly.
    layers : int
        Surfaces kept along each primary ray: 1 the first hit only (the paper's samples); N > 1 also
        up to N - 1 hidden surfaces behind it (``SampleBuffer.layer`` 1, 2, ...), each where a lens
        could uncover it (see ``layer_coc_px``).
    layer_coc_px : float
        Keep a hidden hit only where the largest CoC radius (px) of it and the nearer surfaces of its
        ray is at least this: below it neither the nearer surface's fringe nor the hidden surface's own
        blur reaches past the nearer surface's silhouette by a visible amount.
    film : str
        Where the film sits for that CoC (:data:`cinelens.optics.thin_lens.FILMS`).
    """

    aa_levels: int = 2
    aa_threshold: float = 25.0
    overscan_px: float = 0.0
    max_depth: int = 1
    shadows: bool = True
    light_samples: int = 16
    ambient: float = 0.1
    light_falloff: str = "none"
    ray_epsilon_mm: float = 1e-2
    patch_resolution: int = 48
    miss_depth_mm: float | None = None
    chunk_rays: int = 1 << 19
    device: str | None = None
    threads: int | None = 1
    layers: int = DEFAULT_LAYERS
    layer_coc_px: float = 0.5
    film: str = DEFAULT_FILM

    def __post_init__(self) -> None:
        if not (isinstance(self.aa_levels, int) and 0 <= self.aa_levels <= 8):
            raise OptionError("aa_levels", self.aa_levels, "an integer 0..8")
        if not self.aa_threshold >= 0:
            raise OptionError("aa_threshold", self.aa_threshold, "a number of 8-bit levels >= 0")
        if not (math.isfinite(self.overscan_px) and self.overscan_px >= 0):
            raise OptionError("overscan_px", self.overscan_px, "a margin >= 0 px")
        if not (isinstance(self.max_depth, int) and 0 <= self.max_depth <= 16):
            raise OptionError("max_depth", self.max_depth, "an integer 0..16")
        if self.light_falloff not in ("none", "inverse_square"):
            raise OptionError("light_falloff", self.light_falloff, "'none' or 'inverse_square'")
        if self.threads is not None and int(self.threads) < 1:
            raise OptionError("threads", self.threads, "an integer >= 1 (or None)")
        if not (
            isinstance(self.layers, int)
            and not isinstance(self.layers, bool)
            and 1 <= self.layers <= MAX_LAYERS
        ):
            raise OptionError("layers", self.layers, f"an integer 1..{MAX_LAYERS}")
        if not (math.isfinite(self.layer_coc_px) and self.layer_coc_px >= 0):
            raise OptionError("layer_coc_px", self.layer_coc_px, "a radius >= 0 px")
        if self.film not in FILMS:
            raise OptionError("film", self.film, " or ".join(repr(f) for f in FILMS))
        if self.light_samples < 1:
            raise OptionError("light_samples", self.light_samples, "an integer >= 1")
