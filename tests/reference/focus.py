"""The focus processor's slow twins: PSF tables, the accumulation of eq. (20), motion paths.

Each computes what a fast path of :mod:`cinelens.focus` computes, the plain way: :func:`reference_table`
integrates a model's density over pixel squares by brute-force quadrature (eq. (21)),
:func:`reference_splat` is the paper's per-sample algorithm (§3.2, last paragraph: for each sample, pick
the two nearest depth tables, interpolate them linearly into a temporary table, displace its centre to the
sample's pixel and add the four values of eq. (20) of every pixel it overlaps; here for each lattice cell
its footprint overlaps, with the cell's share of the footprint's area), and
:func:`reference_paths` expands motion paths one sample at a time in Python floats.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from cinelens.focus.motion import path_params
from cinelens.focus.psf_models import PsfModel, PsfSpec
from cinelens.focus.splat import N_BASE, base_values, check_raster
from cinelens.focus.tables import PSF_FLOOR, interpolation, prepare_tables


def reference_table(
    model: PsfModel,
    spec: PsfSpec,
    ox: float,
    oy: float,
    half: int,
    *,
    nodes: int = 48,
    r_max_px: float = math.inf,
    normalise: bool = True,
) -> np.ndarray:
    """Eq. (21) by brute force: ``nodes x nodes`` Gauss-Legendre points in every pixel, one pixel
    at a time, the PSF cut at ``r_max_px``. Slow and plainly right; for tests.
    Returns (2 half + 1, 2 half + 1) float64."""
    x, w = np.polynomial.legendre.leggauss(nodes)
    x = 0.5 * (x + 1.0)
    w = 0.5 * w
    size = 2 * half + 1
    cells = np.arange(size, dtype=np.float64) - half
    # every node of every pixel at once: (row a, column b, node i, node j)
    px = (cells[None, :, None, None] - ox) + x[None, None, None, :]
    py = (cells[:, None, None, None] - oy) + x[None, None, :, None]
    px, py = np.broadcast_arrays(px, py)
    f = model.density(spec, px, py) * (np.hypot(px, py) <= r_max_px)
    out = np.einsum("abij,i,j->ab", f, w, w)
    if normalise:
        out /= out.sum()
    return out


def reference_cells(x: float, y: float, footprint, grid: int) -> list[tuple[int, int, int, int, float]]:
    """The lattice cells a footprint overlaps, one sample in plain Python: ``(i, j, iy, ix, share)``.

    ``footprint`` holds the sides of the four quadrant squares (x-, y-), (x+, y-), (x-, y+), (x+, y+);
    cells have side ``1/grid`` px; shares are overlap areas over the footprint's area (a footprint of zero
    area is a point: all of it in its cell).
    """
    G = grid
    boxes = []
    for (sx, sy), side in zip(((-1, -1), (1, -1), (-1, 1), (1, 1)), footprint, strict=True):
        side = float(side)
        if side > 0:
            x0, x1 = (x - side, x) if sx < 0 else (x, x + side)
            y0, y1 = (y - side, y) if sy < 0 else (y, y + side)
            boxes.append((x0, x1, y0, y1))
    if not boxes:
        gx, gy = math.floor(x * G), math.floor(y * G)
        return [(gy // G, gx // G, gy % G, gx % G, 1.0)]
    shares: dict[tuple[int, int], float] = {}
    total = 0.0
    for x0, x1, y0, y1 in boxes:
        for gy in range(math.floor(y0 * G), math.ceil(y1 * G)):
            oy = min(y1 * G, gy + 1) - max(y0 * G, gy)
            for gx in range(math.floor(x0 * G), math.ceil(x1 * G)):
                ox = min(x1 * G, gx + 1) - max(x0 * G, gx)
                if ox > 0 and oy > 0:
                    shares[(gy, gx)] = shares.get((gy, gx), 0.0) + ox * oy
                    total += ox * oy
    return [(gy // G, gx // G, gy % G, gx % G, v / total) for (gy, gx), v in shares.items()]


def reference_splat(
    x_px,
    y_px,
    rgb,
    depth_mm,
    weight,
    bank,
    height: int,
    width: int,
    *,
    alpha=None,
    footprint=None,
    last: str = "coverage",
    attenuation: bool = False,
    z_ref_mm: float = 1.0,
    floor: float = PSF_FLOOR,
) -> np.ndarray:
    """Eq. (20)'s accumulation, one sample at a time, float64: the twin of :func:`cinelens.focus.splat.splat`.

    Parameters
    ----------
    x_px, y_px : (N,) raster position, px.
    rgb : (N, 3) scene-linear intensity, premultiplied by ``alpha``.
    depth_mm : (N,) depth, mm.
    weight : (N,) film area each sample stands for, px^2.
    bank : PsfBank
    height, width : output raster, px.
    alpha, footprint : as :class:`cinelens.focus.points.Points`'s.
    last : {"coverage", "denominator"}
        What the fifth channel holds (:class:`cinelens.focus.splat.FifthChannel`).
    attenuation : bool
        Multiply each weight by the 1/z^2 of eq. (20).
    z_ref_mm : float
        Constant scale of the attenuation (see :func:`base_values`).
    floor : float
        Table entries below this fraction of the peak are dropped (:func:`prepare_tables`).

    Returns
    -------
    numpy.ndarray, (5, C, height, width) float64
    """
    grid, C = check_raster(bank, height, width)
    x = torch.as_tensor(x_px).double().cpu()
    y = torch.as_tensor(y_px).double().cpu()
    z = torch.as_tensor(depth_mm).double().cpu()
    w = torch.as_tensor(weight).cpu()
    vals = base_values(
        torch.as_tensor(rgb).cpu(),
        z,
        w,
        None if alpha is None else torch.as_tensor(alpha).cpu(),
        attenuation=attenuation,
        z_ref_mm=z_ref_mm,
        fifth=last,
    ).T.numpy()  # (N, 5)
    if footprint is None:
        fp = np.repeat(np.sqrt(np.maximum(w.double().numpy(), 0.0))[:, None] / 2, 4, axis=1)
    else:
        fp = torch.as_tensor(footprint).double().cpu().numpy()
    k0s, k1s, w0s, w1s = (v.cpu().numpy() for v in interpolation(bank, z))
    tables = [t.detach().double().cpu().numpy() for t in prepare_tables(bank, floor)]
    acc = np.zeros((N_BASE, C, height, width))
    for n in range(len(z)):
        for i, j, iy, ix, share in reference_cells(float(x[n]), float(y[n]), fp[n], grid):
            ta, tb = tables[k0s[n]][:, iy, ix], tables[k1s[n]][:, iy, ix]
            s = max(ta.shape[-1], tb.shape[-1])
            temp = np.zeros((C, s, s))  # the paper's "temporary table of coefficients"
            for tab, wt in ((ta, w0s[n]), (tb, w1s[n])):
                o = (s - tab.shape[-1]) // 2
                temp[:, o : o + tab.shape[-1], o : o + tab.shape[-1]] += (
                    wt * tab
                )  # linear interpolation in depth
            r = s // 2
            y0, y1 = max(i - r, 0), min(i + r + 1, height)
            x0, x1 = max(j - r, 0), min(j + r + 1, width)
            if y0 >= y1 or x0 >= x1:
                continue
            patch = temp[:, y0 - (i - r) : y1 - (i - r), x0 - (j - r) : x1 - (j - r)]
            acc[:, :, y0:y1, x0:x1] += share * vals[n][:, None, None, None] * patch[None]
    return acc


def reference_paths(
    x_px,
    y_px,
    rgb,
    depth_mm,
    weight,
    motion_px,
    depth_open,
    depth_close,
    *,
    shutter_buffer=(0.0, 0.0),
    shutter_camera=(0.0, 0.0),
    step_px: float = 0.5,
    radius_px_fn=None,
    max_steps: int = 4096,
):
    """:func:`cinelens.focus.motion.expand_paths`, one sample at a time in plain Python floats."""
    s_open, s_close, b_open, b_dur, centred = path_params(shutter_buffer, shutter_camera)
    pts = []
    for n in range(int(depth_mm.shape[0])):
        mx, my = float(motion_px[n, 0]), float(motion_px[n, 1])
        z0, z1 = float(depth_open[n]), float(depth_close[n])
        moving = mx != 0 or my != 0 or z0 != z1
        if s_close <= s_open or not moving:
            pts.append((float(x_px[n]), float(y_px[n]), n, float(depth_mm[n]), float(weight[n])))
            continue
        frac = (s_close - s_open) / b_dur
        length = math.hypot(mx, my) * frac
        if radius_px_fn is not None:
            dr = (
                abs(
                    float(radius_px_fn(torch.tensor([z1], dtype=torch.float64))[0])
                    - float(radius_px_fn(torch.tensor([z0], dtype=torch.float64))[0])
                )
                * frac
            )
            length = max(length, dr)
        m = min(max(math.ceil(length / step_px - 1e-9), 1), max_steps)
        for k in range(m):
            s = s_open + (k + 0.5) / m * (s_close - s_open)
            u = (s - b_open) / b_dur
            up = u - 0.5 if centred else s / b_dur
            pts.append(
                (
                    float(x_px[n]) + mx * up,
                    float(y_px[n]) + my * up,
                    n,
                    z0 + (z1 - z0) * u,
                    float(weight[n]) / m,
                )
            )
    x = torch.tensor([p[0] for p in pts], dtype=torch.float64)
    y = torch.tensor([p[1] for p in pts], dtype=torch.float64)
    src = torch.tensor([p[2] for p in pts], dtype=torch.long)
    z = torch.tensor([p[3] for p in pts], dtype=torch.float64)
    w = torch.tensor([p[4] for p in pts], dtype=torch.float64)
    return x, y, rgb[src], z, w, src
