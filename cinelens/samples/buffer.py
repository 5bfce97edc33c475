"""The point samples the hidden-surface processor hands to the focus processor (P&C 1981, §3.1).

One table (:data:`CHANNELS`) names every per-sample field, its dtype, shape and unit; files
(deep EXR) and tools use those names.

Motion convention: a sample is at ``film_xy`` at the frame's time code and moves on a straight
film-space path; at shutter time ``s`` (frames, relative to the frame, ``open <= s <= close``)
it is at ``film_xy + motion * s / (close - open)``. So ``motion`` is the displacement from
shutter open to shutter close, whatever the shutter's phase.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import torch

from cinelens.errors import SampleError

#: Per-sample fields: name -> (dtype, trailing shape, unit, meaning).
CHANNELS: dict[str, tuple[torch.dtype, tuple[int, ...], str, str]] = {
    "film_xy": (torch.float32, (2,), "px", "raster position at the frame time, origin top-left, +y down"),
    "rgb": (torch.float32, (3,), "linear", "scene-linear RGB (Rec.709 primaries), premultiplied by alpha"),
    "depth": (torch.float32, (), "mm", "axial distance in front of the lens at the frame time"),
    "surface_id": (torch.int32, (), "", "stable surface id (-1: the ray hit nothing)"),
    "motion": (torch.float32, (2,), "px", "film displacement from shutter open to shutter close"),
    "depth_open": (torch.float32, (), "mm", "depth at shutter open"),
    "depth_close": (torch.float32, (), "mm", "depth at shutter close"),
    "weight": (torch.float32, (), "px^2", "film area the sample stands for (adaptive sampling)"),
    "alpha": (
        torch.float32,
        (),
        "",
        "opacity in [0, 1]: 1 a surface, 0 a ray that hit nothing (transparent)",
    ),
    "footprint": (
        torch.float32,
        (4,),
        "px",
        "sides of the four squares the film area is made of, one per quadrant about film_xy: "
        "(x-, y-), (x+, y-), (x-, y+), (x+, y+)",
    ),
    "layer": (
        torch.int32,
        (),
        "",
        "0 the first surface along the sample's primary ray, k >= 1 the k-th surface hidden behind it",
    ),
}


@dataclass
class SampleBuffer:
    """Point samples of one frame, N first in every tensor.

    Attributes
    ----------
    film_xy : torch.Tensor, (N, 2) float32, px
    rgb : torch.Tensor, (N, 3) float32, scene-linear
    depth : torch.Tensor, (N,) float32, mm
    surface_id : torch.Tensor, (N,) int32
    motion : torch.Tensor, (N, 2) float32, px (zeros when static)
    depth_open, depth_close : torch.Tensor, (N,) float32, mm (``depth`` when static)
    weight : torch.Tensor, (N,) float32, px^2 (ones by default)
        The film area the sample stands for: its light, spread uniformly over ``footprint``, carries this
        much area in total.
    alpha : torch.Tensor, (N,) float32 in [0, 1] (ones by default)
        Opacity; ``rgb`` is premultiplied by it (as in OpenEXR deep images).
    footprint : torch.Tensor, (N, 4) float32, px (``sqrt(weight) / 2`` by default: a centred box)
        The sample's film area as four squares, one per quadrant about ``film_xy`` (+y down), in the order
        (x-, y-), (x+, y-), (x-, y+), (x+, y+); a side may be 0. The tracer's corner samples stand for a
        quarter of every leaf square they are a corner of; a flat image's pixel-centre sample for its pixel
        (0.5 on every side).
    layer : torch.Tensor, (N,) int32 (zeros by default)
        Which surface along the sample's primary ray it is: 0 the first hit (what a pin-hole sees), k >= 1
        the k-th surface behind it (a hidden sample: same film position, weight and footprint as the
        first hit of its ray; the tracer's ``layers`` setting).
    width_px, height_px : int
        The frame's raster; samples may lie outside it (overscan).
    overscan_px : float
        Margin traced around the frame, px.
    shutter : tuple[float, float]
        Shutter open / close, frames relative to the frame.
    id_to_path : dict[int, str]
        Surface id -> USD prim path.
    metadata : dict
        Camera, lens and frame values (JSON-serialisable).
    """

    film_xy: torch.Tensor
    rgb: torch.Tensor
    depth: torch.Tensor
    surface_id: torch.Tensor
    width_px: int
    height_px: int
    motion: torch.Tensor | None = None
    depth_open: torch.Tensor | None = None
    depth_close: torch.Tensor | None = None
    weight: torch.Tensor | None = None
    alpha: torch.Tensor | None = None
    footprint: torch.Tensor | None = None
    layer: torch.Tensor | None = None
    overscan_px: float = 0.0
    shutter: tuple[float, float] = (0.0, 0.0)
    id_to_path: dict[int, str] = field(default_factory=dict)
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = int(self.depth.shape[0])
        dev = self.depth.device
        if self.motion is None:
            self.motion = torch.zeros(n, 2, dtype=torch.float32, device=dev)
        if self.weight is None:
            self.weight = torch.ones(n, dtype=torch.float32, device=dev)
        if self.alpha is None:
            self.alpha = torch.ones(n, dtype=torch.float32, device=dev)
        if self.footprint is None:
            w = torch.as_tensor(self.weight, dtype=torch.float32, device=dev)
            self.footprint = w.clamp_min(0).sqrt().mul_(0.5)[:, None].expand(n, 4).contiguous()
        if self.layer is None:
            self.layer = torch.zeros(n, dtype=torch.int32, device=dev)
        static = [name for name in ("depth_open", "depth_close") if getattr(self, name) is None]
        for name, (dtype, trailing, _, _) in CHANNELS.items():
            t = getattr(self, name)
            if t is None:  # (a static sample's shutter depths: set below)
                continue
            if not isinstance(t, torch.Tensor):
                t = torch.as_tensor(t)
            if t.dtype != dtype:
                t = t.to(dtype)
            if tuple(t.shape) != (n, *trailing):
                raise SampleError(
                    f"samples: field {name!r} has shape {tuple(t.shape)}, expected {(n, *trailing)}"
                )
            setattr(self, name, t)
        for name in static:  # the depth itself, shared, not copied (no code writes into a field in place)
            setattr(self, name, self.depth)

    def __len__(self) -> int:
        return int(self.depth.shape[0])

    @property
    def device(self) -> torch.device:
        return self.depth.device

    def to(self, device: str | torch.device) -> SampleBuffer:
        """A copy with every tensor on ``device``."""
        return replace(self, **{name: getattr(self, name).to(device) for name in CHANNELS})

    def select(self, mask: torch.Tensor) -> SampleBuffer:
        """The samples where ``mask`` (N,) is true (or at the given indices)."""
        return replace(self, **{name: getattr(self, name)[mask] for name in CHANNELS})

    def validate(self, source: str = "samples") -> None:
        """Raise :class:`SampleError` if any sample holds NaN/inf values or a non-positive depth.

        The message says how many samples are bad and where the first one is.
        """
        for name in (
            "film_xy",
            "rgb",
            "depth",
            "motion",
            "depth_open",
            "depth_close",
            "weight",
            "alpha",
            "footprint",
        ):
            t = getattr(self, name)
            if t.is_floating_point() and bool(torch.isfinite(t.sum())):
                continue  # a finite sum: no NaN, no inf (an overflowing one falls through to the exact test)
            bad = ~torch.isfinite(t)
            if t.dim() > 1:
                bad = bad.any(dim=-1)
            if bool(bad.any()):
                self._raise(source, name, "NaN or infinite values", bad)
        for name in ("depth", "depth_open", "depth_close"):
            t = getattr(self, name)
            if len(t) and float(t.min()) > 0:
                continue
            bad = t <= 0
            if bool(bad.any()):
                self._raise(source, name, "non-positive depths", bad)
        if len(self.weight) and float(self.weight.min()) < 0:
            self._raise(source, "weight", "negative weights", self.weight < 0)
        if len(self.alpha) and not (float(self.alpha.min()) >= 0 and float(self.alpha.max()) <= 1):
            self._raise(source, "alpha", "opacities outside [0, 1]", (self.alpha < 0) | (self.alpha > 1))
        if len(self.footprint) and float(self.footprint.min()) < 0:
            self._raise(source, "footprint", "negative footprint sides", (self.footprint < 0).any(dim=-1))

    def _raise(self, source: str, name: str, what: str, bad: torch.Tensor) -> None:
        idx = torch.nonzero(bad).flatten()
        i = int(idx[0])
        x, y = (float(v) for v in self.film_xy[i])
        raise SampleError(
            f"{source}: {int(idx.numel())} of {len(self)} samples have {what} in {name!r} "
            f"(first: sample {i} at x={x:.1f}, y={y:.1f} px)"
        )
