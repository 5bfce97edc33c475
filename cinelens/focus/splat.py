"""The accumulation of P&C 1981 eq. (20): every sample's pixel-integrated PSF, summed per pixel.

The paper's algorithm (§3.2, last paragraph) takes one sample at a time: it picks the two nearest depth
tables, interpolates them linearly into a temporary table, displaces its centre to the sample's pixel and
adds the four values (three numerators and the denominator of eq. (20)) of every pixel it overlaps. That
literal form is the slow twin ``tests.reference.focus.reference_splat`` (float64 numpy, used by tests and
as the benchmark's baseline only).

:func:`splat` is the fast path. Eq. (20) is linear in the tables, so splatting the interpolated table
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

import functools
import math

import torch
import torch.nn.functional as F

from cinelens.errors import OptionError, check_choice

#: Interpolation weights closer than this to 0 or 1 are snapped to 0 or 1 (in both implementations), so a
#: sample lying on a table's depth does not reach the next table with a 1e-9 sliver of weight.
T_SNAP = 1e-6

#: Number of base channels of the accumulation: three numerators, the denominator, the coverage.
N_BASE = 5

METHODS = ("auto", "direct", "fft")

#: Samples handled at a time by :func:`splat`'s per-sample passes (bounds their temporaries).
CHUNK_SAMPLES = 1 << 20

#: Table entries below this fraction of their table's peak are set to zero (and the table rescaled to its
#: sum), in both implementations: diffraction tails reach ~100 px at 1e-12 of the peak and would otherwise
#: make every table the size of the largest.
PSF_FLOOR = 1e-4

#: Seconds, roughly, that a tile costs beyond its FFTs (Python, slicing, the table's spectra at its size).
TILE_OVERHEAD_S = 1e-3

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

    def axis(v):
        g = (v.double() * grid).add_(0.5).floor_().long()  # floor(grid v + 1/2), in float64
        cell = torch.div(g, grid, rounding_mode="floor")
        return cell, g.sub_(cell * grid)

    j, ix = axis(x_px)
    i, iy = axis(y_px)
    return i, j, iy, ix


def interpolation(bank, depth_mm: torch.Tensor):
    """The two nearest tables and their weights ``(k0, k1, 1 - t, t)``; ``t`` snapped (:data:`T_SNAP`)."""
    k0, t = bank.lookup(depth_mm.double())
    k0 = k0.long()
    t = t.double()
    t = t.masked_fill(t < T_SNAP, 0.0).masked_fill_(t > 1.0 - T_SNAP, 1.0)
    k1 = torch.clamp(k0 + 1, max=len(bank.tables) - 1)
    return k0, k1, 1.0 - t, t


def base_values(
    rgb: torch.Tensor,
    depth_mm: torch.Tensor,
    weight: torch.Tensor,
    *,
    attenuation: bool,
    z_ref_mm: float,
    dtype: torch.dtype = torch.float64,
) -> torch.Tensor:
    """Per-sample base channels ``[w a r, w a g, w a b, w a, w]``, (5, N) in ``dtype``.

    ``a = (z_ref / z)^2`` is the paper's 1/z^2 factor (eq. (20)) scaled by the constant ``z_ref^2`` so it
    stays near 1 in float32 (the scale cancels in the normalised eq. (20)); ``a = 1`` without attenuation.
    ``a`` is computed in float64 whatever ``dtype`` (the reference uses float64, the fast path float32).
    """
    w = weight.to(dtype)
    wa = (
        w * (z_ref_mm / depth_mm.to(torch.float64)).square_().to(dtype) if attenuation else w
    )  # P&C 1981, eq. (20): 1/z^2
    vals = torch.empty(N_BASE, w.shape[0], dtype=dtype, device=w.device)
    torch.mul(rgb.to(dtype).T, wa, out=vals[:3])
    vals[3] = wa
    vals[4] = w
    return vals


def check_raster(bank, height: int, width: int) -> tuple[int, int]:
    """``(G, C)`` of ``bank`` (sub-pixel offsets per axis, PSF channels); an empty raster is an error."""
    if int(height) < 1 or int(width) < 1:
        raise OptionError("raster", f"{width}x{height}", "a raster of at least 1x1 px")
    grid = len(bank.offsets)
    C = int(bank.tables[0].shape[0])
    return grid, C


@functools.lru_cache(maxsize=4096)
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
    """Seconds, roughly, for an FFT tile (cost model: ~1e-9 s per channel per n log2 n on one CPU thread)."""
    a = _next_fast(h) * _next_fast(w)
    return 1.0e-9 * (N_BASE * P + P + N_BASE * C + C) * a * math.log2(max(a, 2))


def _direct_cost(h: int, w: int, s: int, P: int, C: int) -> float:
    """Seconds, roughly, for a direct tile: conv2d at ~2.3e-10 s per MAC, with a floor for small kernels."""
    return 2.3e-10 * float(h * w * max(s * s, 90)) * N_BASE * P * C


def _tile_grid(h: int, w: int, r: int, tile_px: int, P: int, C: int) -> tuple[int, int]:
    """Rows and columns of tiles for an ``h`` x ``w`` px output region, each at most ``tile_px**2`` px.

    Tiles bound the memory of one FFT, not its shape: a tall strip (a receding face's depth band) stays
    one tile instead of being cut into ``tile_px`` squares, each of which would be transformed with its
    own ``2 r`` px border. Among tilings into equal tiles within the area, the one with the least FFT cost.
    """
    limit = max(1, int(tile_px) ** 2)
    lowest = -(-h // limit)  # fewest tile rows with tiles of at most ``limit`` rows
    guess = -(-h // int(tile_px))
    best = None
    for ny in sorted({max(lowest, min(h, c)) for c in (1, 2, 3, 4, guess - 1, guess, guess + 1, 2 * guess)}):
        th = -(-h // ny)
        nx = -(-w // (limit // th))
        tw = -(-w // nx)
        cost = ny * nx * (_fft_cost(th + 2 * r, tw + 2 * r, P, C) + TILE_OVERHEAD_S)
        if best is None or cost < best[0]:
            best = (cost, ny, nx)
    return best[1], best[2]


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
    chunk: int = CHUNK_SAMPLES,
) -> torch.Tensor:
    """Eq. (20)'s accumulation, batched: one impulse image per depth table, convolved with the table.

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
    method : {"auto", "direct", "fft"}
        How each table is convolved: ``conv2d``, FFT, or whichever the cost model finds cheaper per tile.
    tile_px : int
        Output tiles are at most ``tile_px**2`` px (any shape, :func:`_tile_grid`); bounds the memory of one
        convolution.
    fft_dtype : torch.dtype
        Real dtype of the FFTs (float64 keeps per-pixel relative errors below 1e-4 even where a pixel gets
        a small fraction of a bright neighbour's PSF).
    floor : float
        Table entries below this fraction of the peak are dropped (:func:`prepare_tables`).
    chunk : int
        Samples handled at a time in the per-sample passes (bounds their temporaries).

    Returns
    -------
    torch.Tensor, (5, C, height, width) float32, on the device of ``x_px``

    Memory: 23 bytes per sample (15 for its lattice position, table and interpolation weight, 8 for the sort),
    the temporaries of ``chunk`` samples, one impulse image of 5 x P float32 values per pixel of the largest
    table's region, and one tile's FFTs.
    """
    check_choice("method", method, METHODS)
    grid, C = check_raster(bank, height, width)
    P = grid * grid
    H, W = int(height), int(width)
    dev = torch.as_tensor(x_px).device
    x = torch.as_tensor(x_px, device=dev)
    y = torch.as_tensor(y_px, device=dev)
    z = torch.as_tensor(depth_mm, device=dev)
    rgb = torch.as_tensor(rgb, device=dev)
    w = torch.as_tensor(weight, device=dev)
    acc = torch.zeros(N_BASE, C, H, W, dtype=torch.float32, device=dev)
    n = int(z.shape[0])
    if n == 0:
        return acc
    tables = prepare_tables(bank, floor)
    K = len(tables)
    chunk = max(1, int(chunk))
    # Pass 1, chunk by chunk: each sample's lattice position, nearer table k0 and interpolation weight t.
    key_dtype = torch.int16 if K < 2**15 else torch.int32
    i_all = torch.empty(n, dtype=torch.int32, device=dev)
    j_all = torch.empty(n, dtype=torch.int32, device=dev)
    ph_all = torch.empty(n, dtype=torch.uint8, device=dev)
    t_all = torch.empty(n, dtype=torch.float32, device=dev)
    key = torch.empty(n, dtype=key_dtype, device=dev)
    for a in range(0, n, chunk):
        b = min(a + chunk, n)
        i, j, iy, ix = lattice(x[a:b], y[a:b], grid)
        k0, _, _, t = interpolation(bank, z[a:b])
        i_all[a:b], j_all[a:b], t_all[a:b], key[a:b] = i, j, t, k0
        ph_all[a:b] = iy.mul_(grid).add_(ix)
    # P&C 1981, §3.2: linear interpolation between the two nearest tables, moved out of the sum by
    # linearity: (1 - t) of a sample goes to table k0, t to table k0 + 1. With the samples sorted by k0 (one
    # stable sort of small integer keys), table k's contributions are two runs: k0 == k and k0 == k - 1.
    order = torch.sort(key, stable=True).indices
    counts = torch.bincount(key, minlength=K).tolist()
    # Runs whose weights are all 0 for a table (t == 1 everywhere, or t == 0) give it nothing.
    lower = torch.bincount(key, weights=(t_all < 1).to(torch.float32), minlength=K).tolist()
    upper = torch.bincount(key, weights=(t_all > 0).to(torch.float32), minlength=K).tolist()
    del key
    starts = [0]
    for c in counts:
        starts.append(starts[-1] + c)
    work = None  # the impulse image, reused from table to table
    for k in range(K):
        runs = [(starts[k], starts[k + 1], False)] if lower[k] > 0 else []
        if k and upper[k - 1] > 0:
            runs.append((starts[k - 1], starts[k], True))
        if not runs:
            continue
        S = int(tables[k].shape[-1])
        r = S // 2
        idx = torch.cat([order[a:b] for a, b, _ in runs]) if len(runs) > 1 else order[runs[0][0] : runs[0][1]]
        ti, tj = i_all.index_select(0, idx), j_all.index_select(0, idx)
        imin, imax = (int(v) for v in torch.aminmax(ti))
        jmin, jmax = (int(v) for v in torch.aminmax(tj))
        R0, R1 = max(imin, -r), min(imax, H - 1 + r)  # the region that can reach the frame
        C0, C1 = max(jmin, -r), min(jmax, W - 1 + r)
        if R0 > R1 or C0 > C1:
            continue
        h, wd = R1 - R0 + 1, C1 - C0 + 1
        need = N_BASE * P * h * wd
        if work is None or work.numel() < need:
            work = None
            work = torch.empty(need, dtype=torch.float32, device=dev)
        imp = work[:need].view(N_BASE, P * h * wd).zero_()
        pos = 0
        for a, b, up in runs:
            for c0 in range(a, b, chunk):
                c1 = min(c0 + chunk, b)
                sl = slice(pos + c0 - a, pos + c1 - a)
                cidx, i, j = idx[sl], ti[sl], tj[sl]
                inside = (i >= R0) & (i <= R1) & (j >= C0) & (j <= C1)
                if not bool(inside.all()):
                    sel = torch.nonzero(inside).squeeze(1)
                    cidx, i, j = cidx.index_select(0, sel), i.index_select(0, sel), j.index_select(0, sel)
                t = t_all.index_select(0, cidx)
                wt = w.index_select(0, cidx).to(torch.float32) * (t if up else 1.0 - t)
                vals = base_values(
                    rgb.index_select(0, cidx),
                    z.index_select(0, cidx),
                    wt,
                    attenuation=attenuation,
                    z_ref_mm=z_ref_mm,
                    dtype=torch.float32,
                )
                lin = ph_all.index_select(0, cidx).long().mul_(h).add_(i - R0).mul_(wd).add_(j - C0)
                imp.index_add_(1, lin, vals)
            pos += b - a
        del idx, ti, tj
        _convolve_table(
            acc,
            tables[k].to(device=dev).reshape(C, P, S, S),
            imp.view(N_BASE, P, h, wd),
            R0,
            C0,
            method=method,
            tile_px=tile_px,
            fft_dtype=fft_dtype,
        )
    return acc


def _convolve_table(acc, kern, imp, R0: int, C0: int, *, method, tile_px, fft_dtype):
    """Convolve one table's impulse image with the table and add it into ``acc`` (in place), tile by tile.

    Parameters
    ----------
    acc : (5, C, H, W) float32
    kern : (C, P, S, S) the table.
    imp : (5, P, h, w) float32, the impulses of pixel rows ``R0 .. R0 + h - 1`` and columns
        ``C0 .. C0 + w - 1`` (which may lie up to ``S // 2`` outside the frame).
    """
    C, P, S, _ = kern.shape
    H, W = acc.shape[-2:]
    _, _, h, wd = imp.shape
    r = S // 2
    R1, C1 = R0 + h - 1, C0 + wd - 1
    oy0, oy1 = max(R0 - r, 0), min(R1 + r + 1, H)
    ox0, ox1 = max(C0 - r, 0), min(C1 + r + 1, W)
    if oy0 >= oy1 or ox0 >= ox1:  # nothing of it reaches the frame
        return
    if S == 1:  # an in-focus table: each sample adds to its own pixel only
        acc[:, :, R0 : R1 + 1, C0 : C1 + 1] += torch.einsum("bphw,cp->bchw", imp, kern[:, :, 0, 0].float())
        return
    kflip = None
    spectra: dict = {}  # the table's FFTs per FFT size
    ny, nx = _tile_grid(oy1 - oy0, ox1 - ox0, r, tile_px, P, C)
    step_y, step_x = -(-(oy1 - oy0) // ny), -(-(ox1 - ox0) // nx)
    for ty0 in range(oy0, oy1, step_y):
        ty1 = min(ty0 + step_y, oy1)
        for tx0 in range(ox0, ox1, step_x):
            tx1 = min(tx0 + step_x, ox1)
            # The impulses that reach the tile: rows e0..e1, columns f0..f1 of the region.
            e0, e1 = max(ty0 - r, R0), min(ty1 - 1 + r, R1)
            f0, f1 = max(tx0 - r, C0), min(tx1 - 1 + r, C1)
            th, tw = ty1 - ty0, tx1 - tx0
            # Linear convolution: output index o is image row e0 - r + o; the FFT size is large enough that
            # nothing wraps onto the wanted rows o = ty0 - e0 + r ...
            oh, ow = ty0 - e0 + r, tx0 - f0 + r
            Lh = max(e1 - e0 + 1 + 2 * r - oh, oh + th)
            Lw = max(f1 - f0 + 1 + 2 * r - ow, ow + tw)
            use = method
            if use == "auto":
                use = "fft" if _fft_cost(Lh, Lw, P, C) < _direct_cost(th, tw, S, P, C) else "direct"
            part = imp[:, :, e0 - R0 : e1 - R0 + 1, f0 - C0 : f1 - C0 + 1]
            if use == "fft":
                out = _fft_tile(part, kern, (oh, ow), (th, tw), (Lh, Lw), fft_dtype, spectra)
            else:
                if kflip is None:
                    kflip = kern.flip(-1, -2).float()
                # conv2d correlates (kernel flipped); its input is the tile grown by r, zeros outside.
                pad = (f0 - (tx0 - r), (tx1 + r - 1) - f1, e0 - (ty0 - r), (ty1 + r - 1) - e1)
                out = F.conv2d(F.pad(part, pad), kflip)  # (5, C, th, tw)
            acc[:, :, ty0:ty1, tx0:tx1] += out
            del out


def _fft_tile(imp, kern, offset, size, length, fft_dtype, spectra=None):
    """Linear convolution of an impulse tile with a table by FFT, exact zeros where nothing reaches.

    Parameters
    ----------
    imp : (5, P, hi, wi) impulses (any float dtype; channel 4 is the coverage weight, > 0 at every
        sample).
    kern : (C, P, S, S) the table.
    offset, size : the output rows/columns wanted, as (row, column) offsets into the linear convolution
        (index ``o`` is input index ``o - r``) and their count.
    length : (Lh, Lw) >= the input extent; the FFT size is the next fast size, so that no wrapped term
        lands on the wanted outputs.
    spectra : dict, optional
        Per FFT size, the table's spectra and a zero-padded input buffer, reused by the table's other
        tiles of that size.

    Which pixels the samples reach, in each PSF channel, is a convolution of the 0/1 occupancy (coverage
    > 0) with the channel's 0/1 support: integers, >= 1 where reached, so a threshold of 1/2 is exact
    despite rounding (per channel: a chromatic table's red support is wider than its blue one, and eq. (20)
    divides channel by channel). The occupancy is a sixth input channel, transformed with the five base
    channels; its product with the support spectra is a sixth output channel, inverted with them.

    Returns
    -------
    (5, C, th, tw) float64
    """
    _, P, hi, wi = imp.shape
    C = kern.shape[0]
    nh, nw = _next_fast(length[0]), _next_fast(length[1])
    (oh, ow), (th, tw) = offset, size
    spectra = {} if spectra is None else spectra
    if (nh, nw) not in spectra:
        both = torch.cat([kern, (kern > 0).to(kern.dtype)]).to(fft_dtype)  # (2C, P, S, S): table, support
        # The input buffer is zero outside the extent written into it (tracked as ``filled``).
        buf = torch.zeros(N_BASE + 1, nh, nw, dtype=fft_dtype, device=imp.device)
        spectra[(nh, nw)] = [torch.fft.rfft2(both, s=(nh, nw)), buf, (0, 0)]
    entry = spectra[(nh, nw)]
    spec_ks, buf, filled = entry
    if filled[0] > hi:
        buf[:, hi : filled[0]].zero_()
    if filled[1] > wi:
        buf[:, :, wi : filled[1]].zero_()
    entry[2] = (hi, wi)
    total = None  # (6, C, nh, nw//2+1): the five base channels' spectra and the reach's
    for p in range(P):
        buf[:N_BASE, :hi, :wi].copy_(imp[:, p])
        buf[N_BASE, :hi, :wi].copy_(imp[N_BASE - 1, p] > 0)
        spec = torch.fft.rfft2(buf)  # (6, nh, nw//2+1)
        if total is None:
            total = torch.empty((N_BASE + 1, C) + spec.shape[-2:], dtype=spec.dtype, device=spec.device)
            torch.mul(spec[:N_BASE, None], spec_ks[None, :C, p], out=total[:N_BASE])
            torch.mul(spec[N_BASE, None], spec_ks[C:, p], out=total[N_BASE])
        else:
            total[:N_BASE].addcmul_(spec[:N_BASE, None], spec_ks[None, :C, p])
            total[N_BASE].addcmul_(spec[N_BASE, None], spec_ks[C:, p])
        del spec
    full = torch.fft.irfft2(total, s=(nh, nw))  # (6, C, nh, nw)
    del total
    out = full[:N_BASE, :, oh : oh + th, ow : ow + tw]
    unreached = full[N_BASE, :, oh : oh + th, ow : ow + tw] < 0.5  # (C, th, tw)
    return out.masked_fill_(unreached[None], 0.0)
