"""One table's impulse image convolved with the table and added into the accumulation, tile by tile.

Each tile is convolved directly (``conv2d``) or by FFT, whichever the device's cost model says is
cheaper (:class:`~cinelens.focus.execution.ExecutionPolicy`); a table's impulse region is first cut
along empty bands into clusters where the pieces cost less (:func:`clusters`). Linear convolution is
additive, so tiles and clusters change the cost, never the result.
"""

from __future__ import annotations

import functools
import math

import torch
import torch.nn.functional as F

from cinelens.focus.execution import ExecutionPolicy
from cinelens.focus.footprints import BOX_CELLS, phase_point

#: Number of base channels of the accumulation: three numerators, the denominator, the coverage.
N_BASE = 5


#: Table spectra kept per table at once (one per FFT size; its tiles and clusters share them).
MAX_SPECTRA = 4


@functools.lru_cache(maxsize=4096)
def next_fast_size(n: int) -> int:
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


def fft_tile_cost(policy: ExecutionPolicy, h: int, w: int, P: int, C: int) -> float:
    """Seconds, roughly, for an FFT tile of ``h x w`` px input (:func:`fft_tile`): the transforms of its
    ``P`` phases' six channels and of the table's ``C`` channels and supports, and the inverse."""
    a = next_fast_size(h) * next_fast_size(w)
    return policy.fft_cost(a, N_BASE * P + P + N_BASE * C + C)


def direct_tile_cost(policy: ExecutionPolicy, h: int, w: int, s: int, P: int, C: int) -> float:
    """Seconds, roughly, for a direct tile (:func:`direct`) of ``h x w`` output px with an ``s x s``
    table."""
    return policy.direct_cost(h * w, s * s, N_BASE, P, C)


def direct(x: torch.Tensor, kflip: torch.Tensor, policy: ExecutionPolicy) -> torch.Tensor:
    """The correlation of ``x`` (B, P, h + S - 1, w + S - 1) with ``kflip`` (C, P, S, S), summed over the
    P phases: (B, C, h, w) (``F.conv2d(x, kflip)``).

    As the policy says: laid out channels-last, where CPU convolutions vectorise over channels; a mono
    table (C = 1) as one depthwise convolution per (base channel, phase) and a sum over the phases, ~3x
    faster than the dense convolution on a CPU at these channel counts."""
    B, P, hp, wp = x.shape
    C, _, S, _ = kflip.shape
    layout = torch.channels_last if policy.channels_last else torch.contiguous_format
    if policy.depthwise_mono and C == 1 and S >= 5:
        xi = x.reshape(1, B * P, hp, wp).contiguous(memory_format=layout)
        y = F.conv2d(xi, kflip[0][:, None].repeat(B, 1, 1, 1), groups=B * P)  # (1, B P, h, w)
        return y.view(B, P, hp - S + 1, wp - S + 1).sum(1, keepdim=True)
    return F.conv2d(x.contiguous(memory_format=layout), kflip).contiguous()


def tile_grid(
    policy: ExecutionPolicy, h: int, w: int, r: int, tile_px: int, P: int, C: int
) -> tuple[int, int]:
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
        cost = ny * nx * (fft_tile_cost(policy, th + 2 * r, tw + 2 * r, P, C) + policy.tile_overhead_s)
        if best is None or cost < best[0]:
            best = (cost, ny, nx)
    return best[1], best[2]


def clusters(
    policy: ExecutionPolicy, occupied, h: int, w: int, S: int, P: int, C: int
) -> list[tuple[int, int, int, int]]:
    """Rectangles ``(row0, row1, col0, col1)`` (half-open, px of a table's ``h x w`` impulse region)
    that hold every impulse, to be convolved one by one: the region cut along empty bands of rows or
    columns wherever the pieces' convolutions cost less than the whole's (cost model: each rectangle
    grown by the table's reach ``S // 2`` on every side). A table's samples are usually one band of
    depth, plus a few strays elsewhere (a fill's in-between depths, a silhouette's edge pixels) that would
    otherwise stretch its region across the frame. ``occupied`` (h, w) bool: where impulses are (None:
    the whole region, one rectangle). Linear convolution is additive, so the result is the same."""
    if occupied is None:
        return [(0, h, 0, w)]
    b = policy.cluster_block_px
    r = S // 2
    blocks = F.max_pool2d(occupied[None, None].to(torch.float32), b, ceil_mode=True)[0, 0] > 0
    occ = blocks.cpu().numpy()

    def cost(r0, r1, c0, c1):  # a rectangle of blocks, convolved the cheaper way
        hh, ww = min(r1 * b, h) - r0 * b, min(c1 * b, w) - c0 * b
        fft = fft_tile_cost(policy, hh + 2 * r, ww + 2 * r, P, C)
        return min(fft, direct_tile_cost(policy, hh, ww, S, P, C)) + policy.tile_overhead_s

    whole = _shrink(occ, 0, occ.shape[0], 0, occ.shape[1])
    if whole is None:
        return []
    return [(r0 * b, min(r1 * b, h), c0 * b, min(c1 * b, w)) for r0, r1, c0, c1 in _split(occ, whole, cost)]


def _shrink(occ, r0: int, r1: int, c0: int, c1: int):
    """The smallest rectangle of blocks inside ``(r0, r1, c0, c1)`` holding its occupied blocks, or None."""
    sub = occ[r0:r1, c0:c1]
    rows, cols = sub.any(1).nonzero()[0], sub.any(0).nonzero()[0]
    if not len(rows):
        return None
    return r0 + int(rows[0]), r0 + int(rows[-1]) + 1, c0 + int(cols[0]), c0 + int(cols[-1]) + 1


def _split(occ, box, cost, depth: int = 0) -> list:
    """``box`` cut in two at the middle of one of its empty bands of rows or columns, where that costs
    less than 0.9 of the whole (the cheapest such cut), each part cut again (at most 12 deep)."""
    r0, r1, c0, c1 = box
    whole = cost(*box)
    best = None
    if depth < 12:
        sub = occ[r0:r1, c0:c1]
        for axis, lo in ((0, r0), (1, c0)):
            empty = ~sub.any(1 - axis)
            k = 0
            while k < len(empty):  # cut in the middle of every empty run inside the box
                if not empty[k]:
                    k += 1
                    continue
                e = k
                while e < len(empty) and empty[e]:
                    e += 1
                cut = lo + (k + e) // 2
                parts = (
                    [_shrink(occ, r0, cut, c0, c1), _shrink(occ, cut, r1, c0, c1)]
                    if axis == 0
                    else [_shrink(occ, r0, r1, c0, cut), _shrink(occ, r0, r1, cut, c1)]
                )
                parts = [q for q in parts if q is not None]
                c = sum(cost(*q) for q in parts)
                if len(parts) == 2 and c < 0.9 * whole and (best is None or c < best[0]):
                    best = (c, parts)
                k = e
    if best is None:
        return [box]
    return [q for part in best[1] for q in _split(occ, part, cost, depth + 1)]


def convolve_table(
    acc, kern, imp, R0: int, C0: int, *, method: str, tile_px: int, policy: ExecutionPolicy, spectra=None
):
    """Convolve one table's impulse image with the table and add it into ``acc`` (in place), tile by tile.

    Parameters
    ----------
    acc : (5, C, H, W) float32
    kern : (C, P, S, S) the table.
    imp : (5, P, h, w) float32, the impulses of pixel rows ``R0 .. R0 + h - 1`` and columns
        ``C0 .. C0 + w - 1`` (which may lie up to ``S // 2`` outside the frame).
    spectra : dict, optional
        The table's FFTs per FFT size (:func:`fft_tile`), shared by the calls for one table (its clusters).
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
        part = imp[:, :, oy0 - R0 : oy1 - R0, ox0 - C0 : ox1 - C0]
        acc[:, :, oy0:oy1, ox0:ox1] += torch.einsum("bphw,cp->bchw", part, kern[:, :, 0, 0].float())
        return
    kflip = None
    spectra = {} if spectra is None else spectra  # the table's FFTs per FFT size
    ny, nx = tile_grid(policy, oy1 - oy0, ox1 - ox0, r, tile_px, P, C)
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
                use = (
                    "fft"
                    if fft_tile_cost(policy, Lh, Lw, P, C) < direct_tile_cost(policy, th, tw, S, P, C)
                    else "direct"
                )
            part = imp[:, :, e0 - R0 : e1 - R0 + 1, f0 - C0 : f1 - C0 + 1]
            if use == "fft":
                out = fft_tile(part, kern, (oh, ow), (th, tw), (Lh, Lw), policy, spectra)
            else:
                if kflip is None:
                    kflip = kern.flip(-1, -2).float()
                # conv2d correlates (kernel flipped); its input is the tile grown by r, zeros outside.
                pad = (f0 - (tx0 - r), (tx1 + r - 1) - f1, e0 - (ty0 - r), (ty1 + r - 1) - e1)
                out = direct(F.pad(part, pad), kflip, policy)  # (5, C, th, tw)
            acc[:, :, ty0:ty1, tx0:tx1] += out
            del out


def fft_tile(imp, kern, offset, size, length, policy: ExecutionPolicy, spectra=None):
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
    policy : ExecutionPolicy
        Its ``fft_dtype`` is the transforms' precision.
    spectra : dict, optional
        Per FFT size, the table's spectra, reused by the table's other tiles of that size.

    Which pixels the samples reach, in each PSF channel, is a convolution of the 0/1 occupancy (coverage
    > 0) with the channel's 0/1 support: integers, >= 1 where reached, so a threshold of 1/2 is exact
    despite rounding (per channel: a chromatic table's red support is wider than its blue one, and eq. (20)
    divides channel by channel). The occupancy is a sixth input channel, transformed with the five base
    channels; its product with the support spectra is a sixth output channel, inverted with them. Where
    some impulses carry no light (the layered composite's transparent film samples: coverage, no colour
    and no opacity), a seventh, the occupancy of the impulses that do, gives the colour and opacity
    channels exact zeros where only those reach: otherwise the transforms' rounding (~1e-7 of the tile's
    values in float32) would be all those channels hold there, and eq. (20) within a layer divides
    colour by opacity.

    Returns
    -------
    (5, C, th, tw) in ``policy.fft_dtype``
    """
    _, P, hi, wi = imp.shape
    C = kern.shape[0]
    fft_dtype = policy.fft_dtype
    nh, nw = next_fast_size(length[0]), next_fast_size(length[1])
    (oh, ow), (th, tw) = offset, size
    spectra = {} if spectra is None else spectra
    if (nh, nw) not in spectra:
        if len(spectra) >= MAX_SPECTRA:  # (bounded: each is 2 C P planes of the FFT's size)
            spectra.clear()
        both = torch.cat([kern, (kern > 0).to(kern.dtype)]).to(fft_dtype)  # (2C, P, S, S): table, support
        spectra[(nh, nw)] = torch.fft.rfft2(both, s=(nh, nw))
    spec_ks = spectra[(nh, nw)]
    dark = bool(((imp[N_BASE - 1] > 0) & (imp[: N_BASE - 1] == 0).all(0)).any())  # impulses without light
    n_all = N_BASE + (2 if dark else 1)
    # The channels together, or, for a large FFT, one at a time (the same transforms; a 4K frame's
    # largest tiles hold ~0.1 GB per six-channel spectrum, and a tile needs several at once): large counted
    # in the table's channels too (each base channel's spectrum is C planes: 8 with the stacked sectors).
    groups = [[c] for c in range(n_all)] if nh * nw * C > policy.fft_split_px else [list(range(n_all))]
    out = torch.empty(N_BASE, C, th, tw, dtype=fft_dtype, device=imp.device)
    unreached = [None, None]  # (C, th, tw) each: where no impulse reaches, where none with light does
    for group in groups:
        nb = sum(1 for c in group if c < N_BASE)  # the group's base channels (a range), then occupancies
        c0, occ = group[0], [c - N_BASE for c in group if c >= N_BASE]
        buf = torch.empty(len(group), hi, wi, dtype=fft_dtype, device=imp.device)
        total = None  # (channels, C, nh, nw//2+1): the base channels' spectra, then the occupancies'
        for p in range(P):
            if nb:
                buf[:nb].copy_(imp[c0 : c0 + nb, p])
            for j, o in enumerate(occ):
                buf[nb + j].copy_(imp[N_BASE - 1, p] > 0 if o == 0 else (imp[: N_BASE - 1, p] != 0).any(0))
            spec = torch.fft.rfft2(buf, s=(nh, nw))  # (channels, nh, nw//2+1): zero-padded to nh x nw
            if total is None:
                total = torch.empty((len(group), C) + spec.shape[-2:], dtype=spec.dtype, device=spec.device)
                if nb:
                    torch.mul(spec[:nb, None], spec_ks[None, :C, p], out=total[:nb])
                for j in range(len(occ)):
                    torch.mul(spec[nb + j, None], spec_ks[C:, p], out=total[nb + j])
            else:
                if nb:
                    total[:nb].addcmul_(spec[:nb, None], spec_ks[None, :C, p])
                for j in range(len(occ)):
                    total[nb + j].addcmul_(spec[nb + j, None], spec_ks[C:, p])
            del spec
        del buf
        # The inverse likewise: along columns, then along rows for the wanted rows only.
        rows = torch.fft.ifft(total, dim=-2)[..., oh : oh + th, :]
        del total
        full = torch.fft.irfft(rows, n=nw, dim=-1)[..., ow : ow + tw]  # (channels, C, th, tw)
        del rows
        if nb:
            out[c0 : c0 + nb] = full[:nb]
        for j, o in enumerate(occ):
            unreached[o] = full[nb + j] < 0.5
        del full
    if dark:
        out[: N_BASE - 1].masked_fill_(unreached[1][None], 0.0)
    return out.masked_fill_(unreached[0][None], 0.0)


#: A table whose CoC radius is at least ``k`` times this (px) is convolved on a grid ``k`` times coarser
#: (:func:`coarse_convolve_table`), ``k`` at most :data:`MAX_COARSE_FACTOR`. Splatting impulses bilinearly
#: onto the coarse grid and interpolating the result back bilinearly softens a disc's rim. Measured on a
#: lone highlight against the exact table (bench accuracy's isolated highlight; t = 0.25, 0.5, 0.75): its
#: encircled energy moves by at most 0.87 % of the total (r = 70 px, k = 2), 0.80 % (100 px, k = 3),
#: 0.44 % (200 px, k = 3), and its rim (10-90 %) widens by 0.5-1.5 px: within the 1 % and max(2 px,
#: r / 40) of docs/psf.md's "Depth spacing". Coarser is not: k = 4 at 135 px moves 0.95 %, k = 6 at
#: 200 px 1.2 % and widens the rim 5.5 px.
COARSE_PX_PER_FACTOR = 35.0
#: The coarsest grid, times the frame's pixel (see :data:`COARSE_PX_PER_FACTOR`).
MAX_COARSE_FACTOR = 3


def coarse_factor(coc_radius_px: float, px_per_factor: float = COARSE_PX_PER_FACTOR) -> int:
    """How many times coarser than the frame a table of this CoC radius (px) is convolved (1: not):
    ``k`` where the radius is ``k`` times ``px_per_factor``, at most :data:`MAX_COARSE_FACTOR`."""
    return min(MAX_COARSE_FACTOR, max(1, int(coc_radius_px // px_per_factor)))


def _tent(offset: float, factor: int, length: int, pad: int, device) -> torch.Tensor:
    """The weights (length,) float32 with which fine pixel ``K j + d - pad`` (its point ``offset`` px past
    the pixel's top-left) goes to coarse node ``j`` at ``K (j - 1/2)`` px: linear between neighbouring
    nodes (``K = factor``)."""
    d = torch.arange(length, dtype=torch.float64, device=device)
    return (1.0 - (d - pad + offset + factor / 2.0).abs() / factor).clamp_(min=0.0).to(torch.float32)


def _to_coarse(x: torch.Tensor, oy: float, ox: float, factor: int, size) -> torch.Tensor:
    """Impulses ``x`` (B, h, w) at points ``(oy, ox)`` px into their pixels, shared linearly between the
    nodes of a grid ``factor`` times coarser (node ``(a, b)`` at ``K (a - 1/2), K (b - 1/2)`` px from the
    first pixel's corner): (B, hc, wc) for ``size = (hc, wc)``. Along each axis a strided correlation
    with :func:`_tent`, as ``4 K`` weighted adds of the axis folded into blocks of ``K``."""
    K = int(factor)
    L, pad = 4 * K, 2 * K
    out = x
    for dim, m, off in ((1, size[0], oy), (2, size[1], ox)):
        n = out.shape[dim]
        t = _tent(off, K, L, pad, x.device).tolist()
        blocks = m + 3  # node j reads blocks j .. j + 3 of the padded axis
        spec = [0, 0] * (out.dim() - 1 - dim) + [pad, K * blocks - n - pad]
        folded = F.pad(out, spec).unflatten(dim, (blocks, K))  # (..., blocks, K, ...)
        acc = None
        for d, wgt in enumerate(t):
            if wgt == 0.0:
                continue
            s, q = divmod(d, K)
            part = folded.narrow(dim, s, m).select(dim + 1, q)
            acc = part * wgt if acc is None else acc.add_(part, alpha=wgt)
        out = acc
    return out


def coarse_table(phased: torch.Tensor, grid: int, factor: int) -> torch.Tensor:
    """A phased table (C, phase_count, S, S) as the table of a grid ``factor`` times coarser (C, 1, s, s):
    the PSF of a point at a coarse node integrated over the coarse cells. An odd factor's nodes sit at
    pixel centres (the mean of the cell phases: a point at the pixel's centre), an even factor's at pixel
    corners (the 2-cell box phase on the pixel's top-left corner); the table's blocks of ``factor x
    factor`` pixels are summed about that point."""
    K = int(factor)
    P = grid * grid
    box2 = P * (1 + BOX_CELLS.index(2))  # the 2-cell box phase on corner (0, 0)
    ref = phased[:, :P].mean(dim=1) if K % 2 else phased[:, box2]  # (C, S, S)
    S = ref.shape[-1]
    start = S // 2 - K // 2  # the first pixel of the centre block
    m = -(-(start + (0 if K % 2 else 1)) // K)  # blocks before the centre one
    left = K * m - start
    right = K * (2 * m + 1) - S - left
    padded = F.pad(ref.double(), (left, right, left, right))
    blocks = F.avg_pool2d(padded[None], K, stride=K)[0] * (K * K)  # (C, 2 m + 1, 2 m + 1)
    return blocks.to(phased.dtype)[:, None].contiguous()


def coarse_convolve_table(acc, phased, imp, used, R0: int, C0: int, factor: int, grid: int, **kw) -> None:
    """:func:`convolve_table` on a grid ``factor`` times coarser, for a table whose blur is large
    (:data:`COARSE_PX_PER_FACTOR`): the impulses splatted bilinearly onto the coarse grid at their
    phases' positions, convolved there with :func:`coarse_table`, and the result interpolated bilinearly
    back to the frame's pixel centres (``factor^2`` fewer pixels to transform, and one phase instead of
    ``P``). ``phased`` (C, phase_count, S, S) the whole phased table, ``imp`` (5, U, h, w) the impulses of
    the phases ``used`` (U,) from row ``R0``, column ``C0``; ``kw``: :func:`convolve_table`'s."""
    K = int(factor)
    H, W = acc.shape[-2:]
    _, U, h, wd = imp.shape
    r = phased.shape[-1] // 2 + 2 * K  # (the coarse grid's two linear steps reach K px each further)
    oy0, oy1 = max(R0 - r, 0), min(R0 + h + r, H)
    ox0, ox1 = max(C0 - r, 0), min(C0 + wd + r, W)
    if oy0 >= oy1 or ox0 >= ox1:
        return
    dev = imp.device
    hc, wc = -(-h // K) + 2, -(-wd // K) + 2
    coarse = torch.zeros(imp.shape[0], 1, hc, wc, dtype=imp.dtype, device=dev)
    for u, p in enumerate(used.tolist()):  # each phase at its point within the pixel
        coarse[:, 0] += _to_coarse(imp[:, u], *phase_point(p, grid), K, (hc, wc))
    kern = coarse_table(phased, grid, K)
    # The coarse nodes around the output pixels' centres: node j + 1 of the splat sits at fine row R0 +
    # K (j + 1/2), so output row y's centre lies between nodes floor((y + 1/2 - R0) / K + 1/2) and the next.
    n0 = int(math.floor((oy0 + 0.5 - R0) / K + 0.5)) - 1
    n1 = int(math.floor((oy1 - 0.5 - R0) / K + 0.5)) + 2
    m0 = int(math.floor((ox0 + 0.5 - C0) / K + 0.5)) - 1
    m1 = int(math.floor((ox1 - 0.5 - C0) / K + 0.5)) + 2
    part = torch.zeros(acc.shape[0], acc.shape[1], n1 - n0, m1 - m0, dtype=acc.dtype, device=dev)
    convolve_table(part, kern, coarse, -n0, -m0, **kw)
    # Bilinear interpolation back (align_corners=False: fine index q of the upsampled nodes n0.. is at
    # K (q + 1/2) / K - 1/2 nodes, i.e. frame row R0 + K (n0 - 1) + q).
    # One base channel at a time (bounds the upsampled temporaries: a stacked sector bank's are its eight
    # sectors' planes).
    y0, x0 = R0 + K * (n0 - 1), C0 + K * (m0 - 1)
    for b in range(part.shape[0]):
        fine = F.interpolate(part[b][:, None], scale_factor=K, mode="bilinear", align_corners=False)[:, 0]
        acc[b, :, oy0:oy1, ox0:ox1] += fine[:, oy0 - y0 : oy1 - y0, ox0 - x0 : ox1 - x0].div_(K * K)
        del fine
