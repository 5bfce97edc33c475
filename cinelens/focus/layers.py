"""The layered composite's layers: runs of depth tables that hold samples, joined where a surface goes on.

:func:`layer_ranges` finds the layers, front to back; :func:`layer_rows` the points of one (rows of the
frame's points, in table order); :func:`behind_nearer_layers` which hidden samples a layer keeps, and
:func:`seen_behind` where hidden samples show that a layer is absent behind the nearer ones.
"""

from __future__ import annotations

import math

import torch

from cinelens.focus.execution import policy_for
from cinelens.focus.pinhole import pinhole
from cinelens.focus.points import Points

#: Neighbouring pixels of the same surface whose depths differ by at most this fraction are one layer
#: (a surface seen at a grazing angle skips depth tables from one pixel to the next).
SAME_SURFACE_DEPTH = 0.05


def layer_ranges(pts: Points, k0: torch.Tensor, radii: torch.Tensor, height: int, width: int, pad: int = 0):
    """The layers, front to back, as inclusive ranges ``(lo, hi)`` of nearer-table indices ``k0``.

    Tables that hold samples form runs (a sample touches tables k0 and k0 + 1 only, so a run boundary
    with an empty table between shares no table); two runs are one layer where a surface continues from
    one to the other: 4-neighbouring pixels (of the frame and ``pad`` px around it) whose front (nearest)
    samples are the same surface with depths within :data:`SAME_SURFACE_DEPTH` join every table between
    theirs. (Joining by similar blur alone would let two different surfaces pull in the tables of a third
    between them.)
    """
    K = len(radii)
    dev = k0.device
    present = torch.zeros(K + 1, dtype=torch.bool, device=dev)
    present[k0] = True
    link = torch.zeros(K + 1, dtype=torch.int64, device=dev)  # link[k]: tables k and k + 1 in one layer
    link[:-1] = (present[:-1] & present[1:]).long()  # runs of consecutive tables
    front = _front_samples(pts, k0, height + 2 * pad, width + 2 * pad, pad)
    if front is not None:
        link = link | _surface_bridges(*front, K).long()
    return _runs(present.tolist(), link.tolist(), K)


def _front_samples(pts: Points, k0: torch.Tensor, height: int, width: int, pad: int):
    """Per pixel of the ``height x width`` grid (``pad`` px around the frame), its front (nearest) samples'
    depth (float32, inf where none), surface id and nearer table (-1 where none), each (height, width);
    None where no sample lies on the grid."""
    dev = k0.device
    step = policy_for(dev).chunk_samples

    def pixels(a: int):  # a chunk's points on the grid: (which, their pixels, their float32 depths)
        j = torch.floor(pts.x[a : a + step]).to(torch.int32).add_(pad)
        i = torch.floor(pts.y[a : a + step]).to(torch.int32).add_(pad)
        ok = torch.nonzero((i >= 0) & (i < height) & (j >= 0) & (j < width)).squeeze(1)
        lin = i[ok].long().mul_(width).add_(j[ok])
        return ok + a, lin, pts.depth[a : a + step][ok].to(torch.float32)

    zmin = torch.full((height * width,), math.inf, dtype=torch.float32, device=dev)
    for a in range(0, len(pts), step):  # (the points' own float32 depths: the minimum is exact)
        _, lin, z = pixels(a)
        zmin.scatter_reduce_(0, lin, z, reduce="amin")
    if not bool(torch.isfinite(zmin).any()):
        return None
    sid = torch.full((height * width,), -(2**31), dtype=torch.int32, device=dev)
    kf = torch.full((height * width,), -1, dtype=torch.int32, device=dev)
    for a in range(0, len(pts), step):
        ok, lin, z = pixels(a)
        front = torch.nonzero(z == zmin[lin]).squeeze(1)
        at, lin = ok[front], lin[front]
        sid.scatter_reduce_(0, lin, pts.surface_id[at].to(torch.int32), reduce="amax")
        kf.scatter_reduce_(0, lin, k0[at].to(torch.int32), reduce="amax")
    return tuple(v.view(height, width) for v in (zmin, sid, kf))


def _surface_bridges(zmin: torch.Tensor, sid: torch.Tensor, kf: torch.Tensor, K: int) -> torch.Tensor:
    """Which tables ``k`` (K + 1,) bool a surface joins to ``k + 1``: those inside the range of the front
    tables ``kf`` of two 4-neighbouring pixels whose front samples are the same surface (``sid``) at
    depths (``zmin``) within :data:`SAME_SURFACE_DEPTH`."""
    diff = torch.zeros(K + 2, dtype=torch.int64, device=kf.device)
    for sl_a, sl_b in (
        ((slice(None), slice(0, -1)), (slice(None), slice(1, None))),
        ((slice(0, -1), slice(None)), (slice(1, None), slice(None))),
    ):
        ka, kb = kf[sl_a], kf[sl_b]
        both = (ka >= 0) & (kb >= 0) & (ka != kb)
        za, zb = zmin[sl_a], zmin[sl_b]
        same_surface = (sid[sl_a] == sid[sl_b]) & (
            (za - zb).abs() <= SAME_SURFACE_DEPTH * torch.maximum(za, zb)
        )
        joined = both & same_surface
        lo = torch.minimum(ka, kb)[joined].long()
        hi = torch.maximum(ka, kb)[joined].long()
        diff.index_add_(0, lo, torch.ones_like(lo))
        diff.index_add_(0, hi, -torch.ones_like(hi))
    return torch.cumsum(diff, 0)[: K + 1] > 0  # tables k .. k + 1 inside some joined pair's range


def _runs(present: list, link: list, K: int) -> list[tuple[int, int]]:
    """The layers: runs of linked tables (``link[k]``: tables k and k + 1 in one layer), each from its
    first to its last table that holds samples (``present``)."""
    out, start = [], None
    for k in range(K):
        if start is None:
            if present[k]:
                start = k
            else:
                continue
        if not link[k]:
            # the layer ends at the last table of the run that holds samples
            end = k
            while not present[end]:
                end -= 1
            out.append((start, end))
            start = None
    if start is not None:
        end = K - 1
        while not present[end]:
            end -= 1
        out.append((start, end))
    return out


def behind_nearer_layers(pts: Points, k0: torch.Tensor, ranges, height: int, width: int, pad: int):
    """Which points to keep (N,) bool: every first hit, and the hidden samples whose pixel's first hits lie
    in a nearer layer. A hidden sample behind a first hit of its own layer is dropped: inside a layer
    eq. (20) has no occlusion (its samples are summed), so the surface behind would show through the
    one in front of it (a cube over the floor behind it, both in the floor's layer, half transparent);
    the layer's own blur is eq. (20)'s, as in the paper."""
    starts = torch.tensor([lo for lo, _ in ranges], dtype=k0.dtype, device=k0.device)
    lay = torch.bucketize(k0, starts, right=True) - 1  # each point's layer (ranges ascend in k0)
    W = width + 2 * pad
    j = torch.floor(pts.x).long() + pad
    i = torch.floor(pts.y).long() + pad
    inside = (i >= 0) & (i < height + 2 * pad) & (j >= 0) & (j < W)
    pix = torch.where(inside, i * W + j, torch.zeros_like(i))
    n_pix = (height + 2 * pad) * W
    first = ~pts.hidden & inside
    front = torch.full((n_pix,), len(ranges), dtype=lay.dtype, device=lay.device)
    front.scatter_reduce_(0, pix[first], lay[first], reduce="amin")
    return ~pts.hidden | ~inside | (front.index_select(0, pix) < lay)


def layer_rows(k0: torch.Tensor, order: torch.Tensor, lo: int, hi: int) -> torch.Tensor:
    """The indices of the points whose nearer table is in ``lo..hi``, in the order ``order`` (a permutation
    of the points that sorts their tables; ``k0`` the tables in that order)."""
    a0 = int(torch.searchsorted(k0, lo))
    a1 = int(torch.searchsorted(k0, hi, right=True))
    return order[a0:a1]


def seen_behind(pts: Points, k0: torch.Tensor, order, ranges, height: int, width: int, pad: int):
    """Per layer (of ``ranges``, front to back), the pin-hole coverage (H', W') of the hidden samples
    behind it (None where there are none): where the tracer (or a deep image) looked past the nearer
    surfaces deeper than the layer and found a farther surface, so the layer is known to be absent there,
    not to be guessed. (Its own hidden samples are in its own coverage.) None when the points hold no
    hidden samples (first hits only: the continuation guesses everywhere). ``k0``, ``order``: as
    :func:`layer_rows`."""
    if not bool(pts.hidden.any()):
        return None
    out = [None] * len(ranges)
    acc = None
    for n in range(len(ranges) - 1, -1, -1):  # back to front: what lies behind each layer
        out[n] = None if acc is None else acc.clamp(max=1.0)
        if n == 0:  # (nothing lies in front of the front layer)
            break
        lo, hi = ranges[n]
        part = pts.select(layer_rows(k0, order, lo, hi))
        part = part.select(part.hidden)
        if len(part):
            cov = pinhole(part, height, width, pad=pad)[3]
            acc = cov if acc is None else acc + cov
    return out
