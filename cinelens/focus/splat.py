"""The accumulation of P&C 1981 eq. (20): every sample's pixel-integrated PSF, summed per pixel.

Two implementations of the same computation:

* :func:`_reference` — the paper's algorithm literally (§3.2, last paragraph): for each sample, pick the
  two nearest depth tables, interpolate them linearly into a temporary table, displace its centre to the
  sample's pixel and add the four values (three numerators and the denominator of eq. (20)) of every pixel
  it overlaps. float64 numpy, one Python iteration per sample: slow and plainly correct, used by tests and
  as the benchmark's baseline only.
* :func:`splat` — the fast path. Eq. (20) is linear in the tables, so splatting the interpolated table
  ``(1 - t) T_k + t T_k+1`` is the same as putting weight ``(1 - t)`` into an impulse image of table ``k``
  and ``t`` into one of table ``k + 1`` (one impulse image per sub-pixel offset), convolving each impulse
  image with its table and summing. Each table's convolution is done directly (``conv2d``, small kernels)
  or by FFT (large kernels), whichever the cost model says is cheaper, over tiles of the region the
  table's samples reach, so memory stays bounded.

Both return the same accumulation ``acc`` of shape ``(5, C, H, W)``: base channels
``[w a r, w a g, w a b, w a, w]`` (``w`` the sample weight, ``a`` the 1/z^2 attenuation or 1, ``r, g, b``
the intensity) each convolved with PSF channel ``c`` of ``C`` (1 for a mono bank, 3 for a chromatic one).
Eq. (20) is then ``acc[c, c] / acc[3, c]`` (``acc[c, 0] / acc[3, 0]`` for a mono bank) and ``acc[4]`` is
the coverage: the film area the samples cover at each pixel, 1 where the samples tile the film.

Sub-pixel offsets: a sample at raster ``(x, y)`` is put on the nearest point of the lattice of spacing
``1/G`` px (``G = len(bank.offsets)``, the paper's four tables for ``G = 2``): ``gx = floor(G x + 1/2)``,
pixel column ``j = gx // G`` and offset index ``ix = gx - G j``; likewise in y.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F

from cinelens.errors import OptionError

#: Interpolation weights closer than this to 0 or 1 are snapped to 0 or 1 (in both implementations), so a
#: sample lying on a table's depth does not reach the next table with a 1e-9 sliver of weight.
T_SNAP = 1e-6

#: Number of base channels of the accumulation: three numerators, the denominator, the coverage.
N_BASE = 5

METHODS = ("auto", "direct", "fft")

#: Table entries below this fraction of their table's peak are set to zero (and the table rescaled to its
#: sum), in both implementations: diffraction tails reach ~100 px at 1e-12 of the peak and would otherwise
#: make every table the size of the largest.
PSF_FLOOR = 1e-4

_PREPARED: dict = {}


def prepare_tables(bank, floor: float = PSF_FLOOR) -> list[torch.Tensor]:
    """The bank's tables with entries below ``floor x peak`` zeroed, rescaled and cropped to their support.

    Each (channel, offset) slice keeps its sum (1 for the contract's tables); the result is cropped to the
    smallest centred odd square holding every non-zero entry. Cached per bank (the last few).
    """
    key = (id(bank), float(floor))
    hit = _PREPARED.get(key)
    if hit is not None and hit[0] is bank:
        return hit[1]
    out = []
    for t in bank.tables:
        t64 = t.double()
        peak = t64.amax(dim=(-1, -2), keepdim=True)
        kept = torch.where(t64 >= floor * peak, t64, torch.zeros_like(t64))
        total, left = t64.sum(dim=(-1, -2), keepdim=True), kept.sum(dim=(-1, -2), keepdim=True)
        kept = kept * torch.where(left > 0, total / torch.where(left > 0, left, 1), 0)
        S = t.shape[-1]
        nz = torch.nonzero(kept.abs().sum(dim=(0, 1, 2)) > 0)
        r = int((nz - S // 2).abs().max()) if len(nz) else 0
        c = S // 2
        out.append(kept[..., c - r : c + r + 1, c - r : c + r + 1].to(torch.float32).contiguous())
    if len(_PREPARED) > 8:
        _PREPARED.clear()
    _PREPARED[key] = (bank, out)
    return out


def lattice(x_px: torch.Tensor, y_px: torch.Tensor, grid: int):
    """Snap raster positions to the sub-pixel lattice of spacing ``1/grid`` px.

    Returns
    -------
    i, j : torch.LongTensor, (N,)
        Pixel row and column.
    iy, ix : torch.LongTensor, (N,)
        Offset indices in ``0 .. grid-1`` (the sample sits at ``(j + ix/grid, i + iy/grid)``).
    """
    gx = torch.floor(x_px.double() * grid + 0.5).long()
    gy = torch.floor(y_px.double() * grid + 0.5).long()
    j = torch.div(gx, grid, rounding_mode="floor")
    i = torch.div(gy, grid, rounding_mode="floor")
    return i, j, gy - grid * i, gx - grid * j


def interpolation(bank, depth_mm: torch.Tensor):
    """The two nearest tables and their weights ``(k0, k1, 1 - t, t)``; ``t`` snapped (:data:`T_SNAP`)."""
    k0, t = bank.lookup(depth_mm.double())
    k0 = k0.long()
    t = t.double()
    t = torch.where(t < T_SNAP, torch.zeros_like(t), t)
    t = torch.where(t > 1.0 - T_SNAP, torch.ones_like(t), t)
    k1 = torch.clamp(k0 + 1, max=len(bank.tables) - 1)
    return k0, k1, 1.0 - t, t


def base_values(
    rgb: torch.Tensor, depth_mm: torch.Tensor, weight: torch.Tensor, *, attenuation: bool, z_ref_mm: float
) -> torch.Tensor:
    """Per-sample base channels ``[w a r, w a g, w a b, w a, w]``, (N, 5) float64.

    ``a = (z_ref / z)^2`` is the paper's 1/z^2 factor (eq. (20)) scaled by the constant ``z_ref^2`` so it
    stays near 1 in float32 (the scale cancels in the normalised eq. (20)); ``a = 1`` without attenuation.
    """
    w = weight.double()
    a = (
        (z_ref_mm / depth_mm.double()) ** 2 if attenuation else torch.ones_like(w)
    )  # P&C 1981, eq. (20): 1/z^2
    wa = w * a
    return torch.cat([wa[:, None] * rgb.double(), wa[:, None], w[:, None]], dim=1)


def _check(bank, height: int, width: int) -> tuple[int, int]:
    if int(height) < 1 or int(width) < 1:
        raise OptionError("raster", f"{width}x{height}", "a raster of at least 1x1 px")
    grid = len(bank.offsets)
    C = int(bank.tables[0].shape[0])
    return grid, C


def _reference(
    x_px,
    y_px,
    rgb,
    depth_mm,
    weight,
    bank,
    height: int,
    width: int,
    *,
    attenuation: bool = True,
    z_ref_mm: float = 1.0,
    floor: float = PSF_FLOOR,
) -> np.ndarray:
    """Eq. (20)'s accumulation, one sample at a time (float64; for tests and baselines only).

    Parameters
    ----------
    x_px, y_px : (N,) raster position, px.
    rgb : (N, 3) scene-linear intensity.
    depth_mm : (N,) depth, mm.
    weight : (N,) film area each sample stands for, px^2.
    bank : PsfBank
    height, width : output raster, px.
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
    grid, C = _check(bank, height, width)
    x = torch.as_tensor(x_px).double().cpu()
    y = torch.as_tensor(y_px).double().cpu()
    z = torch.as_tensor(depth_mm).double().cpu()
    vals = base_values(
        torch.as_tensor(rgb).cpu(),
        z,
        torch.as_tensor(weight).cpu(),
        attenuation=attenuation,
        z_ref_mm=z_ref_mm,
    ).numpy()
    i_all, j_all, iy_all, ix_all = (v.numpy() for v in lattice(x, y, grid))
    k0s, k1s, w0s, w1s = (v.cpu().numpy() for v in interpolation(bank, z))
    tables = [t.detach().double().cpu().numpy() for t in prepare_tables(bank, floor)]
    acc = np.zeros((N_BASE, C, height, width))
    for n in range(len(z)):
        i, j, iy, ix = int(i_all[n]), int(j_all[n]), int(iy_all[n]), int(ix_all[n])
        ta, tb = tables[k0s[n]][:, iy, ix], tables[k1s[n]][:, iy, ix]
        s = max(ta.shape[-1], tb.shape[-1])
        temp = np.zeros((C, s, s))  # the paper's "temporary table of coefficients"
        for tab, wt in ((ta, w0s[n]), (tb, w1s[n])):
            o = (s - tab.shape[-1]) // 2
            temp[:, o : o + tab.shape[-1], o : o + tab.shape[-1]] += wt * tab  # linear interpolation in depth
        r = s // 2
        y0, y1 = max(i - r, 0), min(i + r + 1, height)
        x0, x1 = max(j - r, 0), min(j + r + 1, width)
        if y0 >= y1 or x0 >= x1:
            continue
        patch = temp[:, y0 - (i - r) : y1 - (i - r), x0 - (j - r) : x1 - (j - r)]
        acc[:, :, y0:y1, x0:x1] += vals[n][:, None, None, None] * patch[None]
    return acc


def _next_fast(n: int) -> int:
    """Smallest 2^a 3^b 5^c >= n (fast FFT sizes)."""
    best = 1 << max(0, (n - 1).bit_length())
    p5 = 1
    while p5 < best:
        p35 = p5
        while p35 < best:
            v = p35
            while v < n:
                v *= 2
            best = min(best, v)
            p35 *= 3
        p5 *= 5
    return best


def _fft_cost(h: int, w: int, P: int, C: int) -> float:
    """Seconds, roughly, for an FFT tile (measured on one CPU thread: ~1e-9 s per channel per n log2 n)."""
    a = _next_fast(h) * _next_fast(w)
    return 1.0e-9 * (N_BASE * P + P + N_BASE * C + C) * a * math.log2(max(a, 2))


def _direct_cost(h: int, w: int, s: int, P: int, C: int) -> float:
    """Seconds, roughly, for a direct tile: conv2d at ~2.3e-10 s per MAC, with a floor for small kernels."""
    return 2.3e-10 * float(h * w * max(s * s, 90)) * N_BASE * P * C


def splat(
    x_px,
    y_px,
    rgb,
    depth_mm,
    weight,
    bank,
    height: int,
    width: int,
    *,
    attenuation: bool = True,
    z_ref_mm: float = 1.0,
    method: str = "auto",
    tile_px: int = 1024,
    fft_dtype: torch.dtype = torch.float64,
    floor: float = PSF_FLOOR,
) -> torch.Tensor:
    """Eq. (20)'s accumulation, batched: one impulse image per depth table, convolved with the table.

    Same parameters and result as :func:`_reference` (on the device of ``x_px``), plus:

    Parameters
    ----------
    method : {"auto", "direct", "fft"}
        How each table is convolved: ``conv2d``, FFT, or whichever the cost model finds cheaper per tile.
    tile_px : int
        Output tiles are at most ``tile_px`` x ``tile_px`` px; bounds the memory of one convolution.
    fft_dtype : torch.dtype
        Real dtype of the FFTs (float64 keeps per-pixel relative errors below 1e-4 even where a pixel gets
        a small fraction of a bright neighbour's PSF).
    floor : float
        As in :func:`_reference`.

    Returns
    -------
    torch.Tensor, (5, C, height, width) float32
    """
    if method not in METHODS:
        raise OptionError("method", method, "one of " + ", ".join(METHODS))
    grid, C = _check(bank, height, width)
    P = grid * grid
    dev = torch.as_tensor(x_px).device
    x = torch.as_tensor(x_px, device=dev)
    y = torch.as_tensor(y_px, device=dev)
    z = torch.as_tensor(depth_mm, device=dev)
    vals = base_values(
        torch.as_tensor(rgb, device=dev),
        z,
        torch.as_tensor(weight, device=dev),
        attenuation=attenuation,
        z_ref_mm=z_ref_mm,
    )
    i, j, iy, ix = lattice(x, y, grid)
    k0, k1, w0, w1 = interpolation(bank, z)
    acc = torch.zeros(N_BASE, C, height, width, dtype=torch.float32, device=dev)
    if len(z) == 0:
        return acc
    tables = prepare_tables(bank, floor)
    # Two contributions per sample: (1 - t) to table k0 and t to table k1 (P&C 1981, §3.2: linear
    # interpolation between the two nearest tables, moved out of the sum by linearity). With the samples
    # sorted by k0, table k's contributions are two contiguous runs: k0 == k (weight 1 - t) and
    # k0 == k - 1 (weight t).
    order = torch.argsort(k0, stable=True)
    k0, k1, w0, w1 = k0[order], k1[order], w0[order], w1[order]
    i, j, phase, vals = i[order], j[order], (iy * grid + ix)[order], vals[order]
    ks, counts = torch.unique_consecutive(k0, return_counts=True)
    starts = torch.cumsum(counts, 0) - counts
    run = {
        int(k): (int(a), int(a + c))
        for k, a, c in zip(ks.tolist(), starts.tolist(), counts.tolist(), strict=True)
    }
    for k in sorted(set(run) | {kk + 1 for kk in run if kk + 1 < len(tables)}):
        parts = []
        if k in run:
            a, b = run[k]
            parts.append((slice(a, b), w0[a:b]))
        if k - 1 in run:
            a, b = run[k - 1]
            up = k1[a:b] == k  # k1 == k0 at the clamped last table: no second contribution
            parts.append((slice(a, b), torch.where(up, w1[a:b], torch.zeros_like(w1[a:b]))))
        if len(parts) == 1:
            sl, wt = parts[0]
            ti, tj, tp, tv = i[sl], j[sl], phase[sl], vals[sl] * wt[:, None]
        else:
            ti, tj, tp = (torch.cat([v[sl] for sl, _ in parts]) for v in (i, j, phase))
            tv = torch.cat([vals[sl] * wt[:, None] for sl, wt in parts])
        _splat_table(
            acc,
            tables[k].to(device=dev),
            ti,
            tj,
            tp,
            tv,
            P,
            method=method,
            tile_px=tile_px,
            fft_dtype=fft_dtype,
        )
    return acc


def _splat_table(acc, table, i, j, phase, vals, P, *, method, tile_px, fft_dtype):
    """Add the contributions of one depth table's samples into ``acc`` (in place)."""
    C, G, _, S, _ = table.shape
    H, W = acc.shape[-2:]
    r = S // 2
    kern = table.reshape(C, P, S, S)
    keep = (vals[:, N_BASE - 1] != 0) & (i >= -r) & (i < H + r) & (j >= -r) & (j < W + r)  # reaches the frame
    if not bool(keep.all()):
        i, j, phase, vals = i[keep], j[keep], phase[keep], vals[keep]
    if len(i) == 0:
        return
    if S == 1:  # an in-focus table: each sample lands in its own pixel
        inside = (i >= 0) & (i < H) & (j >= 0) & (j < W)
        i, j, phase, vals = i[inside], j[inside], phase[inside], vals[inside]
        contrib = vals[:, :, None] * kern[:, phase, 0, 0].T.double()[:, None, :]  # (n, 5, C)
        flat = acc.view(N_BASE, C, H * W)
        lin = i * W + j
        tmp = torch.zeros(N_BASE, C, H * W, dtype=torch.float64, device=acc.device)
        tmp.index_add_(2, lin, contrib.permute(1, 2, 0).contiguous())
        flat += tmp.to(acc.dtype)
        return
    oy0, oy1 = max(int(i.min()) - r, 0), min(int(i.max()) + r + 1, H)
    ox0, ox1 = max(int(j.min()) - r, 0), min(int(j.max()) + r + 1, W)
    if oy0 >= oy1 or ox0 >= ox1:
        return
    kflip = kern.flip(-1, -2).float()
    spectra: dict = {}  # the table's FFTs per tile size
    # Give each sample to every tile it reaches (rows i - r .. i + r, columns likewise; usually one tile),
    # sorted by tile: the work per table stays linear in its samples whatever the number of tiles.
    nty = (oy1 - oy0 + tile_px - 1) // tile_px
    ntx = (ox1 - ox0 + tile_px - 1) // tile_px
    if nty * ntx > 1:
        a_lo = torch.div(i - r - oy0, tile_px, rounding_mode="floor").clamp(0, nty - 1)
        a_hi = torch.div(i + r - oy0, tile_px, rounding_mode="floor").clamp(0, nty - 1)
        b_lo = torch.div(j - r - ox0, tile_px, rounding_mode="floor").clamp(0, ntx - 1)
        b_hi = torch.div(j + r - ox0, tile_px, rounding_mode="floor").clamp(0, ntx - 1)
        na, nb = a_hi - a_lo + 1, b_hi - b_lo + 1
        copies = na * nb
        src = torch.repeat_interleave(torch.arange(len(i), device=i.device), copies)
        k = torch.arange(len(src), device=i.device) - (torch.cumsum(copies, 0) - copies)[src]
        tid = (a_lo[src] + torch.div(k, nb[src], rounding_mode="floor")) * ntx + b_lo[src] + k % nb[src]
        order = torch.argsort(tid, stable=True)
        src = src[order]
        i, j, phase, vals = i[src], j[src], phase[src], vals[src]
        counts = torch.bincount(tid, minlength=nty * ntx).tolist()
        starts = [0]
        for c in counts:
            starts.append(starts[-1] + c)
    for a, ty0 in enumerate(range(oy0, oy1, tile_px)):
        ty1 = min(ty0 + tile_px, oy1)
        for b, tx0 in enumerate(range(ox0, ox1, tile_px)):
            tx1 = min(tx0 + tile_px, ox1)
            # Input region: the tile grown by the kernel radius; samples there reach the tile.
            iy0, ix0 = ty0 - r, tx0 - r
            hi, wi = ty1 - ty0 + 2 * r, tx1 - tx0 + 2 * r
            if nty * ntx > 1:
                sl = slice(starts[a * ntx + b], starts[a * ntx + b + 1])
                ci, cj, cp, cv = i[sl], j[sl], phase[sl], vals[sl]
            else:
                ci, cj, cp, cv = i, j, phase, vals
            m = (ci >= iy0) & (ci < iy0 + hi) & (cj >= ix0) & (cj < ix0 + wi)
            if not bool(m.any()):
                continue
            li, lj, lp, lv = ci[m] - iy0, cj[m] - ix0, cp[m], cv[m]
            imp = torch.zeros(N_BASE, P, hi * wi, dtype=torch.float64, device=acc.device)
            imp.index_put_(
                (torch.arange(N_BASE, device=acc.device)[:, None], lp[None, :], (li * wi + lj)[None, :]),
                lv.T.contiguous(),
                accumulate=True,
            )
            imp = imp.view(N_BASE, P, hi, wi)
            use = method
            if use == "auto":
                use = (
                    "fft"
                    if _fft_cost(hi, wi, P, C) < _direct_cost(ty1 - ty0, tx1 - tx0, S, P, C)
                    else "direct"
                )
            if use == "fft":
                occ = torch.zeros(P, hi * wi, dtype=torch.float64, device=acc.device)
                occ[lp, li * wi + lj] = 1.0
                out = _fft_tile(imp, occ.view(P, hi, wi), kern, r, ty1 - ty0, tx1 - tx0, fft_dtype, spectra)
            else:
                out = F.conv2d(
                    imp.float(), kflip
                )  # (5, C, th, tw); conv2d correlates, so the kernel is flipped
            acc[:, :, ty0:ty1, tx0:tx1] += out.to(acc.dtype)


def _fft_tile(imp, occ, kern, r, th, tw, fft_dtype, spectra=None):
    """Circular FFT convolution of an impulse tile with a table, with exact zeros where nothing reaches.

    The valid outputs of a tile grown by the kernel radius never wrap around, so an FFT of the tile's own
    size is enough. Which pixels the samples reach is a convolution of 0/1 occupancy with the 0/1 support
    of the table: integers, >= 1 where reached, so a threshold of 1/2 is exact despite FFT rounding.
    """
    _, P, hi, wi = imp.shape
    nh, nw = _next_fast(hi), _next_fast(wi)
    spectra = {} if spectra is None else spectra
    if (nh, nw) not in spectra:
        spectra[(nh, nw)] = (
            torch.fft.rfft2(kern.to(fft_dtype), s=(nh, nw)),  # (C, P, nh, nw//2+1)
            torch.fft.rfft2((kern > 0).any(dim=0).to(fft_dtype), s=(nh, nw)),  # (P, ...)
        )
    spec_k, spec_s = spectra[(nh, nw)]
    total = None
    reach = None
    for p in range(P):
        spec_i = torch.fft.rfft2(imp[:, p].to(fft_dtype), s=(nh, nw))  # (5, ...)
        term = spec_i[:, None] * spec_k[None, :, p]
        total = term if total is None else total + term
        t_occ = torch.fft.rfft2(occ[p].to(fft_dtype), s=(nh, nw)) * spec_s[p]
        reach = t_occ if reach is None else reach + t_occ
    full = torch.fft.irfft2(total, s=(nh, nw))  # (5, C, nh, nw)
    out = full[:, :, 2 * r : 2 * r + th, 2 * r : 2 * r + tw]
    reached = torch.fft.irfft2(reach, s=(nh, nw))[2 * r : 2 * r + th, 2 * r : 2 * r + tw] > 0.5
    return torch.where(reached, out, torch.zeros((), dtype=out.dtype, device=out.device))
