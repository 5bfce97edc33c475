"""What a render is asked for (:class:`RenderOptions`) and what a frame gives back (:class:`FrameResult`)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class RenderOptions:
    """Everything that decides a render's pixels and where they go.

    Attributes
    ----------
    output_dir : str
        Folder of the frame files.
    resolution : tuple[int, int] or None
        Override of the shot's resolution (width, height), px.
    scale : float or None
        Scale of the shot's resolution (``--scale 0.5``); ignored when ``resolution`` is given.
    device : str
        Torch device for the tracer and the focus processor.
    camera : str or None
        Render camera prim path (overrides the shot's choice).
    samples_out : bool
        Also write each frame's samples as a deep EXR (``<shot>.<frame>.samples.exr``).
    aa_levels : int
        The tracer's adaptive subdivision depth.
    layers : int or None
        Surfaces the tracer keeps per primary ray (``TraceSettings.layers``; None: its default).
    film, compositing, psf : str or None
        Override the shot's ``cinelens:film``, ``cinelens:compositing`` and ``cinelens:psf:model``.
    aperture_sectors : int, "auto" or None
        The layered composite once per sector of the lens (``FocusOptions.aperture_sectors``; None: its
        default, ``"auto"``).
    """

    output_dir: str
    resolution: tuple[int, int] | None = None
    scale: float | None = None
    device: str = "cpu"
    camera: str | None = None
    samples_out: bool = False
    aa_levels: int = 2
    layers: int | None = None
    film: str | None = None
    compositing: str | None = None
    psf: str | None = None
    aperture_sectors: int | str | None = None

    def pixel_key(self) -> dict:
        """The options that change pixels (not where files go, nor the device)."""
        d = dataclasses.asdict(self)
        for k in ("output_dir", "device", "samples_out"):
            d.pop(k)
        if d["layers"] is None:  # the tracer's default: keys of renders made before the option stay valid
            d.pop("layers")
        if d["aperture_sectors"] is None:  # the default, automatic since sectors follow the blur: a render
            d["aperture_sectors"] = "auto"  # made before that (one sector) is not resumed as this one
        return d


@dataclass
class FrameResult:
    """What rendering one frame produced (small and picklable: it travels back from workers)."""

    frame: float
    status: str  # "rendered" | "skipped" | "failed"
    #: The frame's files (a failed frame names its EXR: the file it did not write).
    paths: dict[str, str] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)
    samples: int = 0
    error: str | None = None
    summary: dict[str, Any] = field(default_factory=dict)
    #: A failure that is a bug in cinelens (not the input, the disk or the folder).
    internal: bool = False

    @property
    def ok(self) -> bool:
        return self.status != "failed"
