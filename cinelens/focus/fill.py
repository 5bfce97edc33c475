"""Filling a layer's colour and depth out to where it has no samples: push-pull on a pyramid.

:func:`push_pull` is ``num / den`` filled where ``den`` is 0 from coarser and coarser averages;
:func:`window_fill` computes it on a window of the working grid exactly as on the whole grid (the whole
grid's blocks); :func:`layer_fill` is a layer's straight colour and depth from its pin-hole image.
:func:`ratio` and :func:`dilate` are the small image operations the composite shares.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F


def ratio(num, den):
    """``num / den`` where ``den > 0``, exactly 0 elsewhere (eq. (20) where no sample reaches); ``den``
    broadcasts against ``num``."""
    empty = den <= 0
    out = num / den.masked_fill(empty, 1.0)
    return out.masked_fill_(empty, 0.0)


def dilate(mask: torch.Tensor, r: int) -> torch.Tensor:
    """Dilation of a (H, W) bool mask by a (2r+1) square, separably, by running sums (constant time per
    pixel whatever ``r``)."""
    if r <= 0:
        return mask.clone()
    f = mask.to(torch.float32)
    for dim in (0, 1):
        n = f.shape[dim]
        c = torch.cumsum(f, dim=dim)
        zero = torch.zeros_like(c.narrow(dim, 0, 1))
        c = torch.cat([zero, c], dim=dim)  # c[k] = sum of f[:k]
        hi = torch.arange(n, device=f.device).add_(r + 1).clamp_(max=n)
        lo = torch.arange(n, device=f.device).sub_(r).clamp_(min=0)
        f = c.index_select(dim, hi) - c.index_select(dim, lo)
    return f > 0.5


def layer_fill(own: torch.Tensor, reach_px: int | None = None) -> torch.Tensor:
    """The layer's straight colour and depth (4, H', W') from its pin-hole image ``own``, pushed and
    pulled out to where it has no samples, as far as ``reach_px`` (:func:`push_pull`)."""
    return push_pull(torch.cat([own[0:3], own[4:5]]), own[3], reach_px)


def push_pull(num: torch.Tensor, den: torch.Tensor, reach_px: int | None = None) -> torch.Tensor:
    """``num / den`` (C, H, W), filled where ``den`` is 0 from coarser and coarser averages (push-pull).

    ``den`` is (C, H, W), one denominator per channel (a chromatic bank's differ), or (H, W). With
    ``reach_px`` the pyramid stops at blocks of at least ``2 reach_px`` px (farther than that from every
    sample the fill is 0); without it, it runs to one pixel. The image is padded (with nothing), centred,
    to a multiple of the coarsest block, so the fill of a mirror-symmetric image of even size is
    mirror-symmetric.
    """
    den = den if den.dim() == 3 else den[None]  # (one plane for every channel, broadcast)
    H, W = num.shape[-2:]
    levels_n = _levels(max(H, W), reach_px)
    PH, PW = _pyramid_size(H, levels_n), _pyramid_size(W, levels_n)
    top, left = (PH - H) // 2, (PW - W) // 2
    pad = (left, PW - W - left, top, PH - H - top)
    return _pyramid(F.pad(num, pad), F.pad(den, pad), levels_n)[:, top : top + H, left : left + W]


def _levels(n: int, reach_px: int | None) -> int:
    """:func:`push_pull`'s pyramid levels for an image ``n`` px on its longer side."""
    if reach_px is None:
        return max(1, (n - 1).bit_length())
    return max(1, int(math.ceil(math.log2(2 * max(int(reach_px), 1) + 2))))


def _pyramid_size(n: int, levels_n: int) -> int:
    """:func:`push_pull`'s padded size of a side of ``n`` px: a multiple of the coarsest block, one block
    more where that keeps an even side's centring symmetric."""
    block = 1 << levels_n
    m = -(-n // block) * block
    return m + block if (m - n) % 2 and n % 2 == 0 else m


def halve(x: torch.Tensor) -> torch.Tensor:
    """The means of ``x``'s 2 x 2 blocks, (C, H // 2, W // 2) of (C, H, W): ``F.avg_pool2d(x, 2)`` (to the
    rounding of the four values' sum), as two strided adds (~6 times faster on a CPU, where pooling does
    not vectorise over a plane's columns)."""
    C, H, W = x.shape
    if H % 2 or W % 2:
        return F.avg_pool2d(x[None], 2)[0]
    rows = x.reshape(C, H // 2, 2 * W)
    pairs = torch.add(rows[:, :, :W], rows[:, :, W:]).view(C, H // 2, W // 2, 2)
    return torch.add(pairs[..., 0], pairs[..., 1]).mul_(0.25)


def _pyramid(num: torch.Tensor, den: torch.Tensor, levels_n: int, part=None) -> torch.Tensor:
    """:func:`push_pull` on an image whose sides are multiples of ``2^levels_n``: (C, H, W), or only its
    rows ``y0..y1 - 1`` and columns ``x0..x1 - 1`` with ``part = (y0, y1, x0, x1)``, the pull computed on
    just the cells of each level that those pixels depend on (the same values)."""
    levels = [(num, den)]
    for _ in range(levels_n):
        n, d = levels[-1]
        if min(n.shape[-2:]) < 2:
            break
        levels.append((halve(n), halve(d)))
    # The part of each level that is needed, finest first: a cell i of a level is interpolated from
    # cells (i - 1) // 2 and (i - 1) // 2 + 1 of the next coarser one (clamped at its edges).
    H, W = num.shape[-2:]
    regions = [part if part is not None else (0, H, 0, W)]
    for n, _ in levels[1:]:
        y0, y1, x0, x1 = regions[-1]
        h, w = n.shape[-2:]
        regions.append(
            (
                max((y0 - 1) // 2, 0),
                min((y1 - 2) // 2 + 2, h),
                max((x0 - 1) // 2, 0),
                min((x1 - 2) // 2 + 2, w),
            )
        )
    # Pull: coarse averages interpolated back up as (numerator, denominator) pairs, so cells without
    # data weigh nothing instead of diluting their neighbours.
    y0, y1, x0, x1 = regions[-1]
    fn, fd = (t[:, y0:y1, x0:x1] for t in levels[-1])
    for (n, d), (y0, y1, x0, x1), (c0, c1, e0, e1) in zip(
        reversed(levels[:-1]), reversed(regions[:-1]), reversed(regions[1:]), strict=True
    ):
        size = (2 * (c1 - c0), 2 * (e1 - e0))  # the coarse part, upsampled: rows 2 c0.., columns 2 e0..
        sl = (slice(None), slice(y0 - 2 * c0, y1 - 2 * c0), slice(x0 - 2 * e0, x1 - 2 * e0))
        un = F.interpolate(fn[None], size=size, mode="bilinear", align_corners=False)[0][sl]
        ud = F.interpolate(fd[None], size=size, mode="bilinear", align_corners=False)[0][sl]
        n, d = n[:, y0:y1, x0:x1], d[:, y0:y1, x0:x1]
        have = (d > 0).to(n.dtype)  # (where, in place: a coarse value only where the level has none)
        fn = un.mul_(1.0 - have).addcmul_(n, have)
        fd = ud.mul_(1.0 - have).addcmul_(d, have)
        del un, ud, have
    return ratio(fn, fd)


def window_fill(own: torch.Tensor, reach_px: int, rows: int, cols: int, y0: int, x0: int) -> torch.Tensor:
    """:func:`layer_fill` of a layer whose pin-hole image ``own`` (5, h, w) is the window at row ``y0``,
    column ``x0`` of a ``rows x cols`` working grid, exactly as on the whole grid but computed over a part
    of it: the whole grid's pyramid blocks, over the window and one coarsest block beyond the blocks
    that hold the layer's samples. (No level's values reach a block farther than that from the samples,
    so the part's clamped edges see what the whole grid has there: nothing. A window's own pyramid would
    put its blocks elsewhere, and the guess, a little differently.) Returns (4, h, w)."""
    h, w = own.shape[-2:]
    levels_n = _levels(max(rows, cols), reach_px)
    block = 1 << levels_n
    top = (_pyramid_size(rows, levels_n) - rows) // 2
    left = (_pyramid_size(cols, levels_n) - cols) // 2
    held = own[3] > 0
    r_any, c_any = torch.nonzero(held.any(1)).flatten(), torch.nonzero(held.any(0)).flatten()
    if r_any.numel() == 0:
        return torch.zeros(4, h, w, dtype=own.dtype, device=own.device)
    # In the padded grid's coordinates: the samples' rows and columns, and the part's.
    d0, d1 = top + y0 + int(r_any[0]), top + y0 + int(r_any[-1]) + 1
    e0, e1 = left + x0 + int(c_any[0]), left + x0 + int(c_any[-1]) + 1
    Y0 = (min(d0 - block, top + y0) // block) * block
    Y1 = -(-max(d1 + block, top + y0 + h) // block) * block
    X0 = (min(e0 - block, left + x0) // block) * block
    X1 = -(-max(e1 + block, left + x0 + w) // block) * block
    Y0, X0 = max(Y0, 0), max(X0, 0)
    Y1, X1 = min(Y1, _pyramid_size(rows, levels_n)), min(X1, _pyramid_size(cols, levels_n))
    num = torch.zeros(4, Y1 - Y0, X1 - X0, dtype=own.dtype, device=own.device)
    den = torch.zeros(1, Y1 - Y0, X1 - X0, dtype=own.dtype, device=own.device)
    oy, ox = top + y0 - Y0, left + x0 - X0
    num[0:3, oy : oy + h, ox : ox + w] = own[0:3]
    num[3, oy : oy + h, ox : ox + w] = own[4]
    den[0, oy : oy + h, ox : ox + w] = own[3]
    return _pyramid(num, den, levels_n, part=(oy, oy + h, ox, ox + w))
