"""Hand-made PSF banks with the shape of cinelens.focus.PsfBank, for the focus-processor tests.

A bank of uniform disks (the geometric CoC), integrated over pixel squares by supersampling, at given
radii; ``lookup`` interpolates linearly in depth as the real bank does. Independent of
``build_psf_bank``, so the accumulation tests pin the splat alone.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch


def disk_table(radius_px: float, grid: int = 2, channels: int = 1, supersample: int = 8) -> torch.Tensor:
    """(C, G, G, S, S) float32: a disk of ``radius_px`` integrated over pixels, per sub-pixel offset."""
    if radius_px < 0.5:  # well inside a pixel: the whole energy in the sample's pixel (a simplification)
        return torch.ones(channels, grid, grid, 1, 1)
    r = int(np.ceil(radius_px + 1.0))
    S = 2 * r + 1
    u = (np.arange(S * supersample) + 0.5) / supersample - r  # pixel-relative sample positions
    out = np.zeros((grid, grid, S, S))
    for iy in range(grid):
        for ix in range(grid):
            cy, cx = (iy + 0.5) / grid, (ix + 0.5) / grid  # cell centres
            X, Y = np.meshgrid(u - cx, u - cy)
            inside = (X**2 + Y**2 <= radius_px**2).astype(np.float64)
            tab = inside.reshape(S, supersample, S, supersample).sum(axis=(1, 3))
            out[iy, ix] = tab / tab.sum()
    t = torch.tensor(out, dtype=torch.float32)[None].repeat(channels, 1, 1, 1, 1)
    if channels == 3:  # a chromatic bank: slightly different per channel
        t[0] = torch.tensor(out, dtype=torch.float32) * 0.5 + t[0].roll(1, -1) * 0.5
        t[0] /= t[0].sum(dim=(-1, -2), keepdim=True)
    return t


@dataclass(frozen=True)
class FakeBank:
    depths_mm: torch.Tensor
    coc_radius_px: torch.Tensor
    offsets: torch.Tensor
    tables: list
    model: str = "disk"
    film: str = "fixed-fov"
    params: dict = field(default_factory=dict)

    def lookup(self, depth_mm):
        d = self.depths_mm.to(depth_mm.device, torch.float64)
        z = depth_mm.double().clamp(float(d[0]), float(d[-1]))
        if len(d) == 1:
            return torch.zeros_like(z, dtype=torch.long), torch.zeros_like(z)
        k0 = (torch.searchsorted(d, z, right=True) - 1).clamp(0, len(d) - 2)
        t = (z - d[k0]) / (d[k0 + 1] - d[k0])
        return k0, t.clamp(0, 1)

    @staticmethod
    def attenuation(depth_mm):
        return 1.0 / depth_mm**2


def disk_bank(depths_mm, radii_px, grid: int = 2, channels: int = 1) -> FakeBank:
    tables = [disk_table(r, grid, channels) for r in radii_px]
    return FakeBank(
        torch.tensor(depths_mm, dtype=torch.float64),
        torch.tensor(radii_px, dtype=torch.float64),
        (torch.arange(grid, dtype=torch.float64) + 0.5) / grid,
        tables,
    )


def lens_bank(depths_mm, focus_mm=300.0, focal_mm=55.0, f_number=5.6, pitch_mm=0.25, grid=2) -> FakeBank:
    """Disk tables at the fixed-fov CoC of a thin lens (radius = (F/n) F |1/U - 1/z| / 2 / pitch)."""
    d = np.asarray(depths_mm, dtype=np.float64)
    radii = (focal_mm / f_number) * focal_mm * np.abs(1 / focus_mm - 1 / d) / 2 / pitch_mm
    return disk_bank(d.tolist(), radii.tolist(), grid)


def fake_builder(lens, filmback, dmin, dmax, opts, device, n_tables: int = 24) -> FakeBank:
    """A ``bank_builder`` for FocusProcessor: disk tables at the thin-lens CoC of ``opts.film``."""
    from cinelens.optics import coc_diameter

    d = np.linspace(dmin, dmax, n_tables) if dmax > dmin * (1 + 1e-6) else np.array([dmin])
    if lens.is_pinhole:
        radii = np.zeros_like(d)
    else:
        radii = (
            coc_diameter(d, lens.focus_distance_mm, lens.focal_length_mm, lens.f_number, film=opts.film)
            / 2
            / filmback.pixel_pitch_mm
        )
    bank = disk_bank(d.tolist(), np.asarray(radii).tolist(), int(opts.offsets))
    return FakeBank(bank.depths_mm, bank.coc_radius_px, bank.offsets, bank.tables, "disk", opts.film)


def grid_samples(width, height, per_px=2, margin_px=0, rgb_fn=None, depth_fn=None):
    """A SampleBuffer with ``per_px`` x ``per_px`` samples per pixel over the frame plus a margin."""
    from cinelens.samples.buffer import SampleBuffer

    step = 1.0 / per_px
    xs = torch.arange(-margin_px, width + margin_px, step, dtype=torch.float64) + step / 2
    ys = torch.arange(-margin_px, height + margin_px, step, dtype=torch.float64) + step / 2
    Y, X = torch.meshgrid(ys, xs, indexing="ij")
    X, Y = X.flatten(), Y.flatten()
    rgb = rgb_fn(X, Y) if rgb_fn else torch.ones(len(X), 3)
    depth = depth_fn(X, Y) if depth_fn else torch.full((len(X),), 1000.0)
    return SampleBuffer(
        film_xy=torch.stack([X, Y], 1).float(),
        rgb=rgb.float(),
        depth=depth.float(),
        surface_id=torch.zeros(len(X), dtype=torch.int32),
        width_px=width,
        height_px=height,
        weight=torch.full((len(X),), step * step),
    )
