"""The paper's adaptive antialiasing: pixel-corner samples, 2x2 subdivision of busy pixels (P&C 1981, §3.1).

The scene is sampled at the pixel **corners** ((W+1) x (H+1) of them, more with overscan). A
pixel's value is the mean of its four corners — the integral of the bilinear function through
them. A square whose corners differ from its mean by more than ``threshold`` (the paper: 25
levels of 8 bits, measured here on sRGB display-encoded values) is split into 2x2 squares,
which needs five new samples (the centre and the four edge midpoints; midpoints shared with a
neighbour are traced once), and the test repeats on the four children up to ``levels`` times.

All positions live on an integer lattice of spacing ``2**-levels`` px, so every sample has an
exact integer key and each level is one batched pass: find the squares to split, make their new
keys, drop keys already traced, trace the rest together.

Sample weights: under the bilinear reconstruction each leaf square gives a quarter of its area
to each of its corners, so ``weight`` (px^2) sums to the traced area and a sample's weight is the
film area it stands for.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import torch

from cinelens.image.srgb import encode_srgb
from cinelens.trace.lattice_index import LatticeIndex


@dataclass
class AdaptiveResult:
    """Keys and values of every traced sample, plus the leaf squares of the subdivision.

    Attributes
    ----------
    keys : torch.Tensor, (N,) int64, sorted
        ``Y * (Xmax + 1) + X`` on the integer lattice.
    values : dict[str, torch.Tensor]
        Per-sample tensors returned by the trace function, in key order.
    leaf_x, leaf_y, leaf_size : torch.Tensor, (L,) int64
        Top-left lattice corner and edge length of every leaf square.
    scale : int
        Lattice points per pixel (``2**levels``).
    margin : int
        Overscan margin, whole pixels.
    counts : list[int]
        Samples traced per level (level 0 = the corners).
    """

    keys: torch.Tensor
    values: dict[str, torch.Tensor]
    leaf_x: torch.Tensor
    leaf_y: torch.Tensor
    leaf_size: torch.Tensor
    scale: int
    margin: int
    stride: int
    counts: list[int]
    _index: LatticeIndex | None = field(default=None, init=False, repr=False)  # made on first lookup

    def lookup(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """Index into ``keys`` of the lattice points (x, y); -1 where not traced."""
        if self._index is None:
            self._index = _index_of(self.keys)
        return self._index.lookup(y * self.stride + x)

    def film_xy(self) -> torch.Tensor:
        """Film positions of the samples, px (float32), (N, 2)."""
        x = torch.remainder(self.keys, self.stride)
        y = torch.div(self.keys, self.stride, rounding_mode="floor")
        return torch.stack([x, y], -1).to(torch.float64).div(self.scale).sub(self.margin).to(torch.float32)

    def weights(self) -> torch.Tensor:
        """Film area (px^2) each sample stands for: a quarter of every leaf square it is a corner of."""
        w = torch.zeros(self.keys.numel(), dtype=torch.float64, device=self.keys.device)
        area = (self.leaf_size.to(torch.float64) / self.scale) ** 2 / 4
        for dx in (0, 1):
            for dy in (0, 1):
                idx = self.lookup(self.leaf_x + dx * self.leaf_size, self.leaf_y + dy * self.leaf_size)
                w.index_add_(0, idx, area)
        return w.to(torch.float32)

    def footprints(self) -> torch.Tensor:
        """Each sample's film area as four quadrant squares, px, (N, 4) (``SampleBuffer.footprint``).

        A sample stands for the quarter of every leaf square it is a corner of: the square of half the
        leaf's side between it and the leaf's centre. Quadrants are ordered (x-, y-), (x+, y-), (x-, y+),
        (x+, y+) (+y down); a quadrant with no leaf (the traced area's border, the coarse side of a
        subdivided edge) is 0. The squares of all samples tile the traced area, and their areas sum to
        :meth:`weights`.
        """
        q = torch.zeros(self.keys.numel(), 4, dtype=torch.float32, device=self.keys.device)
        half = (self.leaf_size.to(torch.float64) / (2 * self.scale)).to(torch.float32)
        for dx in (0, 1):
            for dy in (0, 1):
                idx = self.lookup(self.leaf_x + dx * self.leaf_size, self.leaf_y + dy * self.leaf_size)
                # The leaf lies to the right of its left corners (x+) and below its top corners (y+).
                quadrant = (1 - dx) + 2 * (1 - dy)
                q[idx, quadrant] = half
        return q


def _index_of(keys: torch.Tensor) -> LatticeIndex:
    """The :class:`LatticeIndex` of sorted lattice keys (the lattice up to the last of them)."""
    return LatticeIndex(keys, int(keys[-1]) + 1 if keys.numel() else 0)


def _corner_values(
    index: LatticeIndex, stride: int, disp: torch.Tensor, x: torch.Tensor, y: torch.Tensor, s: torch.Tensor
) -> torch.Tensor:
    """Display values of the 4 corners of squares (every corner a traced point), (L, 4, 3)."""
    out = []
    for dx, dy in ((0, 0), (1, 0), (0, 1), (1, 1)):
        out.append(disp[index.lookup((y + dy * s) * stride + (x + dx * s))])
    return torch.stack(out, 1)


def adaptive_sample(
    width_px: int,
    height_px: int,
    margin_px: int,
    levels: int,
    threshold: float,
    trace: Callable[[torch.Tensor, torch.Tensor], dict[str, torch.Tensor]],
    device: torch.device | str = "cpu",
) -> AdaptiveResult:
    """Run the corner sampler.

    Parameters
    ----------
    width_px, height_px : int
        The frame's raster.
    margin_px : int
        Overscan: whole pixels traced around the frame on each side.
    levels : int
        Maximum subdivision depth (0: corners only).
    threshold : float
        Split a square when a corner differs from the square's mean by more than this many 8-bit
        display levels in any channel (P&C 1981, §4: 25).
    trace : callable
        ``trace(x_px, y_px) -> dict`` of per-sample tensors, one of which is ``"rgb"`` (N, 3) linear.

    Returns
    -------
    AdaptiveResult
    """
    device = torch.device(device)
    S = 1 << int(levels)
    W = int(width_px) + 2 * int(margin_px)
    H = int(height_px) + 2 * int(margin_px)
    stride = W * S + 1
    thr = float(threshold) / 255.0

    def to_px(keys):
        x = torch.remainder(keys, stride).to(torch.float64) / S - margin_px
        y = torch.div(keys, stride, rounding_mode="floor").to(torch.float64) / S - margin_px
        return x.to(torch.float32), y.to(torch.float32)

    gx = torch.arange(W + 1, device=device, dtype=torch.int64) * S
    gy = torch.arange(H + 1, device=device, dtype=torch.int64) * S
    keys = (gy[:, None] * stride + gx[None, :]).flatten()
    values = trace(*to_px(keys))
    counts = [int(keys.numel())]

    sq_y, sq_x = torch.meshgrid(gy[:-1], gx[:-1], indexing="ij")
    sq_x, sq_y = sq_x.flatten(), sq_y.flatten()
    sq_s = torch.full_like(sq_x, S)
    leaves_x, leaves_y, leaves_s = [], [], []
    for _level in range(int(levels)):
        if sq_x.numel() == 0:
            break
        disp = encode_srgb(values["rgb"].to(torch.float32))
        index = _index_of(keys)
        cv = _corner_values(index, stride, disp, sq_x, sq_y, sq_s)
        mean = cv.mean(1, keepdim=True)
        split = ((cv - mean).abs() > thr).flatten(1).any(1)
        leaves_x.append(sq_x[~split])
        leaves_y.append(sq_y[~split])
        leaves_s.append(sq_s[~split])
        px, py, ps = sq_x[split], sq_y[split], sq_s[split]
        h = ps // 2
        new_x = torch.cat([px + h, px, px + h, px + ps, px + h])
        new_y = torch.cat([py, py + h, py + h, py + h, py + ps])
        nk = torch.unique(new_y * stride + new_x)
        nk = nk[index.lookup(nk) < 0]
        counts.append(int(nk.numel()))
        if nk.numel():
            nv = trace(*to_px(nk))
            keys = torch.cat([keys, nk])
            order = torch.argsort(keys)
            keys = keys[order]
            values = {k: torch.cat([values[k], nv[k]])[order] for k in values}
        sq_x = torch.cat([px, px + h, px, px + h])
        sq_y = torch.cat([py, py, py + h, py + h])
        sq_s = torch.cat([h, h, h, h])
    leaves_x.append(sq_x)
    leaves_y.append(sq_y)
    leaves_s.append(sq_s)
    return AdaptiveResult(
        keys,
        values,
        torch.cat(leaves_x),
        torch.cat(leaves_y),
        torch.cat(leaves_s),
        S,
        int(margin_px),
        stride,
        counts,
    )


def pixel_image(res: AdaptiveResult, rgb: torch.Tensor, width_px: int, height_px: int) -> torch.Tensor:
    """The pin-hole image: each pixel the area-weighted mean of its leaf squares' corner means.

    Returns (H, W, 3) float32 for the frame proper (overscan cut away).
    """
    S, m = res.scale, res.margin
    Wt = width_px + 2 * m
    Ht = height_px + 2 * m
    acc = torch.zeros(Ht * Wt, rgb.shape[1], dtype=torch.float64, device=rgb.device)
    mean = 0
    for dx in (0, 1):
        for dy in (0, 1):
            idx = res.lookup(res.leaf_x + dx * res.leaf_size, res.leaf_y + dy * res.leaf_size)
            mean = mean + rgb[idx].to(torch.float64)
    area = (res.leaf_size.to(torch.float64) / S) ** 2
    pix = torch.div(res.leaf_y, S, rounding_mode="floor") * Wt + torch.div(
        res.leaf_x, S, rounding_mode="floor"
    )
    acc.index_add_(0, pix, mean / 4 * area[:, None])
    img = acc.reshape(Ht, Wt, -1)[m : m + height_px, m : m + width_px]
    return img.to(torch.float32)
