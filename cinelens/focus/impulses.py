"""A table's impulse image: the impulses of its samples scattered onto its region, one plane per phase
that holds any, with box phases folded into the cell phases they cover where that is cheaper (the same
light: a box table is the sum of the cell tables its box covers, :func:`~.footprints.box_folds`)."""

from __future__ import annotations

import functools

import torch

from cinelens.focus.convolution import N_BASE, next_fast_size
from cinelens.focus.execution import ExecutionPolicy
from cinelens.focus.footprints import add_shifted, box_folds, phase_count
from cinelens.focus.gather import take_columns


class Scratch:
    """A float32 buffer reused from table to table, grown as needed."""

    def __init__(self):
        self.buf = None

    def get(self, n: int, device) -> torch.Tensor:
        if self.buf is None or self.buf.numel() < n:
            self.buf = None
            self.buf = torch.empty(n, dtype=torch.float32, device=device)
        return self.buf


#: Box impulses folded into cell phases at a time (each becomes four: bounds the fold's temporaries).
FOLD_CHUNK = 1 << 19


def phase_bound(runs, grid: int) -> torch.Tensor:
    """At most how many impulses each table phase receives from ``runs`` (the splat's runs of a table),
    ``(phase_count(grid),)`` int64, known before any impulse is made: a boxed sample is one impulse at
    its phase; an off-lattice box (marked bilinear) at most one at each of the four phases about its
    first corner (:func:`~.footprints.bilinear_impulses`); a footprint split over cells (phase -1) reaches
    cell phases only (:func:`~.footprints.footprint_cells`), counted once at every one of them. A phase
    bounded by 0 holds no impulse."""
    G = int(grid)
    P, P_all = G * G, phase_count(G)
    dev = runs[0][0].points.device
    bound = torch.zeros(P_all, dtype=torch.int64, device=dev)
    for q, idx, *_ in runs:
        ph = q.ph_all.index_select(0, idx).long()
        general = ph < 0
        n_general = int(general.sum()) if q.irregular is not None else 0
        if n_general:
            bound[:P] += n_general
        if q.bil_all is not None:
            bil = q.bil_all.index_select(0, idx) & ~general
            first = torch.bincount(ph[bil], minlength=P_all)
            bound += _corner_spread(first, G)
            ph = ph[~bil & ~general]
        elif n_general:
            ph = ph[~general]
        bound += torch.bincount(ph, minlength=P_all)
    return bound


def _corner_spread(first: torch.Tensor, G: int) -> torch.Tensor:
    """Counts at the first corners of bilinear boxes, ``(P_all,)``, spread to the four corners (phases
    of the same family: cell phases, or one box size's) each box's impulses may land on."""
    out = torch.zeros_like(first)
    fam = first.view(-1, G, G)  # (families, sy, sx)
    for dy in (0, 1):
        for dx in (0, 1):  # the corner down and right of (sy, sx) is (sy + dy, sx + dx), wrapped
            out.view(-1, G, G).add_(torch.roll(fam, shifts=(dy, dx), dims=(1, 2)))
    return out


@functools.lru_cache(maxsize=8)
def _fold_table(grid: int, device_type: str):
    """``box_folds(grid)`` as lookup tensors indexed by box phase: ``(cell phase, row shift, column
    shift)`` (P_all, 4) int64 and ``share`` (P_all, 4) float32 (rows of cell phases unused)."""
    G = int(grid)
    P_all = phase_count(G)
    folds = box_folds(G)
    width = max(len(v) for v in folds.values())
    cp = torch.zeros(P_all, width, dtype=torch.int64)
    sy = torch.zeros_like(cp)
    sx = torch.zeros_like(cp)
    share = torch.zeros(P_all, width, dtype=torch.float32)
    for bp, pieces in folds.items():
        for n, (c, dy, dx, s) in enumerate(pieces):
            cp[bp, n], sy[bp, n], sx[bp, n], share[bp, n] = c, dy, dx, s
    return tuple(t.to(device_type) for t in (cp, sy, sx, share))


def impulse_image(make_chunks, runs, region, grid: int, r: int, work: Scratch, policy: ExecutionPolicy):
    """A table's impulse image ``(5, U, h, w)`` over its ``region`` and the phases ``used`` (U,) it holds,
    from its impulses (``make_chunks(cells=...)`` yields them: the splat's, of its ``runs``, with
    ``cells`` as cell impulses where they can be made so directly); None where it holds none.

    Only the phases that can hold impulses are convolved (:func:`phase_bound`, known before the impulses
    are made). Where more phases than the G^2 cell phases would (box phases on top of cell phases: the
    tracer's corners beside its refined pixels, a moving sample's bilinear boxes), the box phases are
    folded into the cell phases they cover where that costs less than the convolutions it saves (the same
    light: a box table is the sum of those cell tables), so no more than G^2 are: their planes added
    shifted into the cell phases' once scattered, or, where the impulses are few for the region, each box
    impulse scattered as the cell impulses it covers (:meth:`~.execution.ExecutionPolicy.fold_choice`).
    Each chunk of impulses is scattered as it is made: a table's impulses are made once and never held."""
    R0, R1, C0, C1 = region
    h, wd = R1 - R0 + 1, C1 - C0 + 1
    P = grid * grid
    dev = runs[0][0].points.device
    bound = phase_bound(runs, grid)
    fold = _fold_choice(bound, grid, h, wd, r, policy)
    if fold == "none":
        used = torch.nonzero(bound).squeeze(1)
    elif fold == "planes":  # every cell phase first, then the box phases to fold into them
        used = torch.cat([torch.arange(P, device=dev), torch.nonzero(bound[P:]).squeeze(1).add_(P)])
    else:
        used = torch.arange(P, device=dev)
    U = int(used.numel())
    if U == 0:
        return None
    compact = torch.full((phase_count(grid),), -1, dtype=torch.int64, device=dev)
    compact[used] = torch.arange(U, device=dev)
    size = N_BASE * U * h * wd
    imp = work.get(size, dev)[:size].view(N_BASE, U * h * wd).zero_()
    table = _fold_table(grid, dev.type) if fold == "impulses" else None
    for ph, ii, jj, pv in make_chunks(cells=fold == "impulses"):
        if table is not None and bool((ph >= P).any()):
            _add_folded(imp, ph, ii, jj, pv, table, P, h, wd)
        else:
            imp.index_add_(1, compact[ph].mul_(h).add_(ii).mul_(wd).add_(jj), pv)
    imp = imp.view(N_BASE, U, h, wd)
    if fold == "planes":
        folds = box_folds(grid)
        for u, bp in enumerate(used[P:].tolist(), start=P):
            for cp, sy, sx, share in folds[bp]:  # the box's light at (i, j) is its cells' at (i + sy, j + sx)
                add_shifted(imp[:, cp], imp[:, u], [(sy, sx, share)])
        return imp[:, :P], used[:P]
    return imp, used


def _add_folded(imp, ph, ii, jj, pv, table, P: int, h: int, wd: int) -> None:
    """Add impulses to the cell-phase image ``imp`` (5, P h w), each box-phase impulse as the cell-phase
    impulses its box covers (:func:`_fold_table`), those that fall outside the ``h x wd`` region left out
    (they cannot reach the frame: the region has the table's reach and the footprints' about the frame)."""
    cell = ph < P
    c = torch.nonzero(cell).squeeze(1)
    if c.numel():
        imp.index_add_(1, ph[c].mul(h).add_(ii[c]).mul_(wd).add_(jj[c]), take_columns(pv, c))
    boxes = torch.nonzero(~cell).squeeze(1)
    cp_t, sy_t, sx_t, share_t = table
    for a in range(0, int(boxes.numel()), FOLD_CHUNK):
        b = boxes[a : a + FOLD_CHUNK]
        bp = ph.index_select(0, b)
        i4 = ii.index_select(0, b)[:, None] + sy_t.index_select(0, bp)
        j4 = jj.index_select(0, b)[:, None] + sx_t.index_select(0, bp)
        share = share_t.index_select(0, bp)
        inside = (i4 >= 0) & (i4 < h) & (j4 >= 0) & (j4 < wd) & (share > 0)
        k = torch.nonzero(inside.view(-1)).squeeze(1)
        flat = cp_t.index_select(0, bp).mul_(h).add_(i4).mul_(wd).add_(j4).view(-1).index_select(0, k)
        vals = take_columns(pv, b)[:, :, None].mul(share.to(pv.dtype)).view(pv.shape[0], -1)
        imp.index_add_(1, flat, take_columns(vals, k))


def _fold_choice(bound, grid: int, h: int, wd: int, r: int, policy: ExecutionPolicy) -> str:
    """How a table's box phases are folded into its cell phases (``"none"``, ``"planes"`` or
    ``"impulses"``: :meth:`~.execution.ExecutionPolicy.fold_choice`), from ``bound``
    (:func:`phase_bound`): not at all where no more than the ``G^2`` cell phases would hold impulses; FFTs
    of the ``h x wd`` region grown by the table's radius ``r``."""
    P = grid * grid
    U = int((bound > 0).sum())
    if U <= P:
        return "none"
    boxes = int((bound[P:] > 0).sum())
    a = next_fast_size(h + 2 * r) * next_fast_size(wd + 2 * r)
    return policy.fold_choice(int(bound[P:].sum()), boxes, U - P, h, wd, a)
