"""A table's impulse image: the impulses of its samples scattered onto its region, one plane per phase
that holds any, with box phases folded into the cell phases they cover where that is cheaper (the same
light: a box table is the sum of the cell tables its box covers, :func:`~.footprints.box_folds`)."""

from __future__ import annotations

import torch

from cinelens.focus.convolution import N_BASE, next_fast_size
from cinelens.focus.execution import ExecutionPolicy
from cinelens.focus.footprints import add_shifted, box_folds, phase_count


class Scratch:
    """A float32 buffer reused from table to table, grown as needed."""

    def __init__(self):
        self.buf = None

    def get(self, n: int, device) -> torch.Tensor:
        if self.buf is None or self.buf.numel() < n:
            self.buf = None
            self.buf = torch.empty(n, dtype=torch.float32, device=device)
        return self.buf


#: Impulses (each 5 float32 values and 3 int64 indices) a table's pass holds at most, whatever the memory
#: budget: past it, or past an eighth of the budget, its impulses are made again instead of held.
MAX_HELD_IMPULSES = 1 << 24
#: Bytes an impulse held costs.
IMPULSE_BYTES = 5 * 4 + 3 * 8


def held_impulse_limit() -> int:
    """How many impulses a table's pass may hold (:data:`MAX_HELD_IMPULSES`, or an eighth of the memory
    budget's worth when that is less; at least 2^20)."""
    from cinelens.budget import max_memory

    budget = max_memory()
    if budget is None:
        return MAX_HELD_IMPULSES
    return max(1 << 20, min(MAX_HELD_IMPULSES, budget // (8 * IMPULSE_BYTES)))


def _held(make_chunks, P_all: int, limit: int):
    """Pass over a table's impulses: ``(hold (P_all,), pieces)``, the impulses per phase and the chunks
    themselves, or None in place of the chunks where there are more than ``limit`` impulses (they are made
    again when scattered: the memory of a table's impulses stays that of ``limit``)."""
    hold, pieces, n = None, [], 0
    for p in make_chunks():
        count = torch.bincount(p[0], minlength=P_all)
        hold = count if hold is None else hold + count
        if pieces is not None:
            pieces.append(p)
            n += int(p[0].numel())
            if n > limit:
                pieces = None
    if hold is None:
        hold = torch.zeros(P_all, dtype=torch.int64)
    return hold, pieces


def impulse_image(make_chunks, runs, region, grid: int, r: int, work: Scratch, policy: ExecutionPolicy):
    """A table's impulse image ``(5, U, h, w)`` over its ``region`` and the phases ``used`` (U,) it holds,
    from its impulses (``make_chunks()`` yields them: the splat's, of its ``runs``); None where it holds
    none.

    Only the phases that hold impulses are convolved. Where more phases than the G^2 cell phases hold
    impulses (box phases on top of cell phases: the tracer's corners beside its refined pixels, a moving
    sample's bilinear boxes), the box phases are folded into the cell phases they cover (the same light: a
    box table is the sum of those cell tables), so no more than G^2 are. Where every sample is one impulse
    at the phase it was given (no bilinear or split footprints), the phases are known before the impulses
    are made, and each chunk is scattered as it is made instead of held until the table's last (folding
    gathers each box phase's impulses: they are all made first). Held impulses are bounded
    (:func:`held_impulse_limit`): past it they are counted, then made again for each pass that reads them."""
    R0, R1, C0, C1 = region
    h, wd = R1 - R0 + 1, C1 - C0 + 1
    P, P_all = grid * grid, phase_count(grid)
    dev = runs[0][0].points.device
    plain = all(q.plain(idx) for q, idx, *_ in runs)
    pieces = None
    if plain:
        hold = sum(
            torch.bincount(q.ph_all.index_select(0, idx).long(), minlength=P_all) for q, idx, *_ in runs
        )
        fold = _worth_folding(hold, grid, h, wd, r, policy)
    if not plain or fold:
        hold, pieces = _held(make_chunks, P_all, held_impulse_limit())
        hold = hold.to(dev)
        fold = _worth_folding(hold, grid, h, wd, r, policy)
    used = torch.arange(P, device=dev) if fold else torch.nonzero(hold).squeeze(1)
    U = int(used.numel())
    if U == 0:
        return None
    compact = torch.full((P_all,), -1, dtype=torch.int64, device=dev)
    compact[used] = torch.arange(U, device=dev)
    size = N_BASE * U * h * wd
    buf = work.get(size + (N_BASE * h * wd if fold else 0), dev)
    imp = buf[:size].view(N_BASE, U * h * wd).zero_()

    def again():  # the impulses once more: those held, else made again
        return pieces if pieces is not None else make_chunks()

    if fold:
        _fold_boxes(imp.view(N_BASE, U, h, wd), buf[size : size + N_BASE * h * wd], again, hold, grid)
    else:
        for ph, ii, jj, pv in again():
            imp.index_add_(1, compact[ph].mul_(h).add_(ii).mul_(wd).add_(jj), pv)
    return imp.view(N_BASE, U, h, wd), used


def _worth_folding(hold, grid: int, h: int, wd: int, r: int, policy: ExecutionPolicy) -> bool:
    """Whether to fold a table's box phases into its cell phases (:func:`_fold_boxes`): when more than the
    ``G^2`` cell phases hold impulses and the convolutions it saves cost more than the folding
    (:meth:`~.execution.ExecutionPolicy.worth_folding`, FFTs of the ``h x wd`` region grown by the table's
    radius ``r``)."""
    P = grid * grid
    U = int((hold > 0).sum())
    if U <= P:
        return False
    boxes = int((hold[P:] > 0).sum())
    a = next_fast_size(h + 2 * r) * next_fast_size(wd + 2 * r)
    return policy.worth_folding(boxes, U - P, h, wd, a)


def _fold_boxes(imp, scratch, pieces, hold, grid: int) -> None:
    """Add a table's impulses (``pieces()`` yields them, once per pass) into the cell-phase impulse image
    ``imp`` (5, G^2, h, w) (zeroed), each box phase's impulses folded into the cell phases its box covers
    (:func:`box_folds`): gathered into ``scratch`` (5 h w values) one box phase at a time, then added
    shifted with each cell's share."""
    P = grid * grid
    _, _, h, wd = imp.shape
    folds = box_folds(grid)
    flat = imp.view(imp.shape[0], -1)
    box_phases = torch.nonzero(hold[P:]).squeeze(1).add(P).tolist()
    for ph, ii, jj, pv in pieces():
        cell = ph < P
        if bool(cell.all()):
            flat.index_add_(1, ph.mul(h).add_(ii).mul_(wd).add_(jj), pv)
        elif bool(cell.any()):
            c = torch.nonzero(cell).squeeze(1)
            flat.index_add_(1, ph[c].mul_(h).add_(ii[c]).mul_(wd).add_(jj[c]), pv.index_select(1, c))
    tmp = scratch.view(imp.shape[0], h, wd)
    for bp in box_phases:
        tmp.zero_()
        tflat = tmp.view(imp.shape[0], -1)
        for ph, ii, jj, pv in pieces():
            sel = torch.nonzero(ph == bp).squeeze(1)
            if sel.numel():
                tflat.index_add_(1, ii[sel].mul(wd).add_(jj[sel]), pv.index_select(1, sel))
        for cp, sy, sx, share in folds[bp]:  # the box's light at (i, j) is its cells' at (i + sy, j + sx)
            add_shifted(imp[:, cp], tmp, [(sy, sx, share)])
