"""What ``cinelens focus`` is asked (:class:`FocusJob`) and what a file gives back (:class:`FrameOutcome`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from cinelens.focus.options import DEFAULT_MODE
from cinelens.focus.processor import FocusProcessor
from cinelens.render.focus_banks import cached_bank_builder


@dataclass(frozen=True)
class FocusJob:
    """Everything ``cinelens focus`` was asked, parsed; the same for every frame (picklable).

    Lens values given here (mm, f-number) override the camera's and the file's; ``None`` is "not
    given". ``camera`` is a USD file and ``camera_prim`` its camera (None: the shot's render
    camera). ``gate`` is the ``--gate`` text (parsed per frame against the image size).
    """

    focal_length_mm: float | None = None
    f_number: float | None = None
    focus_distance_mm: float | None = None
    gate: str | None = None
    rgb_channels: tuple[str, str, str] | None = None
    depth_channel: str | None = None
    depth_units: str | None = None
    motion_channels: tuple[str, str] | None = None
    motion_scale: float = 1.0
    camera: str | None = None
    camera_prim: str | None = None
    mode: str = DEFAULT_MODE
    film: str = "fixed-fov"
    psf: str = "lommel"
    depth_attenuation: bool = False
    normalise: bool = True
    subpixel: int = 1
    aperture_sectors: int | str = "auto"
    cache_dir: str | None = None
    device: str = "cpu"
    preview: bool = True
    exposure: float = 0.0
    #: The lens flags as typed, ``(("--f-stop", "6e-5"), ...)``: named as they were in a budget error.
    given: tuple[tuple[str, str], ...] = ()

    def pixel_key(self) -> dict:
        """Every field that changes the output's pixels (``--resume``'s key)."""
        d = {
            k: v for k, v in self.__dict__.items() if k not in ("cache_dir", "device", "preview", "exposure")
        }
        d["preview"] = (self.preview, self.exposure)
        return d

    def processor(self) -> FocusProcessor:
        """The focus processor of these options, its PSF banks kept in process across frames."""
        return FocusProcessor(
            mode=self.mode,
            film=self.film,
            psf=self.psf,
            depth_attenuation=self.depth_attenuation,
            normalise=self.normalise,
            subpixel=self.subpixel,
            aperture_sectors=self.aperture_sectors,
            cache_dir=self.cache_dir,
            bank_builder=cached_bank_builder,
        )


@dataclass
class FrameOutcome:
    """One frame's result: ``status`` "done", "skipped" or "failed" (with a one-line ``error``).

    ``seconds`` per stage (read, focus, write), ``summary`` the lens used and the PSF tables.
    """

    frame: float
    status: str
    paths: dict[str, str] = field(default_factory=dict)
    error: str = ""
    internal: bool = False
    seconds: dict[str, float] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)
    line: str = ""
