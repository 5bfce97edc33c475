"""A bank's PSF tables as the splat uses them: floored and cropped, with every phase, interpolated by depth.

:func:`prepare_tables` drops each table's entries below :data:`PSF_FLOOR` of its peak (keeping its sum)
and crops it to its support; :func:`phase_tables` adds the box phases (:data:`~.footprints.BOX_CELLS`: the
exact combinations of the cell tables a box's pieces would use) and a one-pixel border; both are made per
table on first use (:class:`LazyTables`) and kept for as long as their bank lives. :func:`interpolation`
is the paper's linear interpolation between the two nearest tables (§3.2); :func:`infocus_taps` is where
an in-focus table (a delta) puts each phase's light.
"""

from __future__ import annotations

import functools
import weakref
from collections.abc import Sequence

import torch

from cinelens._heap import page_out_mapped
from cinelens.focus.footprints import BOX_CELLS, box_weights, phase_count

#: Table entries below this fraction of their table's peak are set to zero (and the table rescaled to its
#: sum), in both implementations: diffraction tails reach ~100 px at 1e-12 of the peak and would otherwise
#: make every table the size of the largest.
PSF_FLOOR = 1e-4

#: Interpolation weights closer than this to 0 or 1 are snapped to 0 or 1 (in both implementations), so a
#: sample lying on a table's depth does not reach the next table with a sliver of weight: a plane at one
#: depth (the far background of a flat image, a card) is float32 depths a few ulps either side of its
#: table (t ~ 1e-5), and each sliver would cost the neighbouring table a convolution of the whole plane.
#: The snap moves a sample's CoC radius by at most 1e-3 of a table step (2.5e-4 px at the 0.25 px step).
T_SNAP = 1e-3


class LazyTables(Sequence):
    """The tables of a bank as some function of each, made when first asked for and kept: a frame uses
    the few tables its depths fall between, while a 4K bank holds hundreds (and with its box phases
    each is 12 planes)."""

    def __init__(self, n: int, make):
        self._n, self._make, self._made = int(n), make, {}

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, k):
        if isinstance(k, slice):
            return [self[i] for i in range(*k.indices(self._n))]
        k = int(k)
        if k < 0:
            k += self._n
        if not 0 <= k < self._n:
            raise IndexError(k)
        hit = self._made.get(k)
        if hit is None:
            hit = self._made[k] = self._make(k)
        return hit


class _PerBank:
    """Values made from a bank, kept exactly as long as the bank lives (keyed by the bank's identity and
    a key of the caller's; an entry goes with its bank, so an identity is never reused while cached)."""

    def __init__(self):
        self._items: dict = {}

    def get(self, bank, key, make):
        k = (id(bank), key)
        hit = self._items.get(k)
        if hit is None:
            hit = self._items[k] = make(weakref.ref(bank))
            weakref.finalize(bank, self._items.pop, k, None)
        return hit


_PREPARED = _PerBank()
_PHASED = _PerBank()


def prepare_tables(bank, floor: float = PSF_FLOOR) -> LazyTables:
    """The bank's tables with entries below ``floor x peak`` zeroed, rescaled and cropped to their support.

    Each (channel, offset) slice keeps its sum (1 for the contract's tables); the result is cropped to the
    smallest centred odd square holding every non-zero entry. Made per table when first used; kept for as
    long as the bank lives. A bank built floored at ``floor`` (:func:`~.psf_bank.build_psf_bank`'s
    ``floor``) is that already: its tables are used as they are.
    """
    if bank.params.get("floor") == float(floor):  # built floored so (build_psf_bank's floor): as they are
        return _PREPARED.get(
            bank, float(floor), lambda ref: LazyTables(len(bank.tables), lambda k: ref().tables[k])
        )
    return _PREPARED.get(
        bank,
        float(floor),
        lambda ref: LazyTables(
            len(bank.tables), lambda k: _floored_and_released(ref().tables[k], float(floor))
        ),
    )


def _floored_and_released(t: torch.Tensor, floor: float) -> torch.Tensor:
    """:func:`floored`, then the raw table's pages handed back if it was read from a mapped cache entry
    (the prepared table is kept; the raw one is re-read from the file should it be needed again)."""
    out = floored(t, floor)
    page_out_mapped(t)
    return out


def floored(t: torch.Tensor, floor: float) -> torch.Tensor:
    """One table of :func:`prepare_tables`: ``t`` (C, G, G, S, S) with entries below ``floor`` x its peak
    zeroed, each (channel, offset) slice rescaled to its sum, cropped to the smallest centred odd square
    holding every non-zero entry; float32, contiguous. Flooring again at the same ``floor`` changes
    nothing but rounding."""
    t64 = t.double()
    peak = t64.amax(dim=(-1, -2), keepdim=True)
    kept = torch.where(t64 >= floor * peak, t64, torch.zeros_like(t64))
    total, left = t64.sum(dim=(-1, -2), keepdim=True), kept.sum(dim=(-1, -2), keepdim=True)
    kept = kept * torch.where(left > 0, total / torch.where(left > 0, left, 1), 0)
    S = t.shape[-1]
    nz = torch.nonzero(kept.abs().sum(dim=(0, 1, 2)) > 0)
    r = int((nz - S // 2).abs().max()) if len(nz) else 0
    c = S // 2
    return kept[..., c - r : c + r + 1, c - r : c + r + 1].to(torch.float32).contiguous()


def phase_tables(bank, floor: float = PSF_FLOOR) -> LazyTables:
    """Every table with all its phases, (C, phase_count(G), S + 2, S + 2) float32, centred on the
    impulse's pixel: the cell phases of :func:`prepare_tables` (padded by one pixel), then the box phases
    (:data:`BOX_CELLS`; box ``b``, corner ``(cy, cx)`` is phase ``G^2 (1 + b) + cy G + cx``, the corner at
    ``(j + cx / G, i + cy / G)`` of pixel ``(i, j)``). Kept for as long as the bank lives."""
    prepared = prepare_tables(bank, floor)
    return _PHASED.get(
        bank, float(floor), lambda ref: LazyTables(len(prepared), lambda k: phased(prepared[k]))
    )


def phased(t: torch.Tensor) -> torch.Tensor:
    """One table of :func:`phase_tables` from its :func:`prepare_tables` table."""
    C, G, _, S, _ = t.shape
    P = G * G
    t64 = t.double()
    full = torch.zeros(C, phase_count(G), S + 2, S + 2, dtype=torch.float64, device=t.device)
    full[:, :P, 1 : S + 1, 1 : S + 1] = t64.reshape(C, P, S, S)
    for b, m in enumerate(BOX_CELLS):
        wts = box_weights(m)
        for cy in range(G):
            for cx in range(G):
                ph = P * (1 + b) + cy * G + cx
                for ty, wy in wts:
                    sy, py = divmod(cy + ty, G)  # pixel shift (-1, 0) and cell row of the piece
                    for tx, wx in wts:
                        sx, px = divmod(cx + tx, G)
                        full[:, ph, 1 + sy : 1 + sy + S, 1 + sx : 1 + sx + S] += wy * wx * t64[:, py, px]
    return full.to(torch.float32)


def cropped(kern: torch.Tensor) -> torch.Tensor:
    """``kern`` (C, U, S, S) cropped to the smallest centred odd square holding its non-zero entries."""
    S = kern.shape[-1]
    nz = torch.nonzero(kern.abs().sum(dim=(0, 1)) > 0)
    r = int((nz - S // 2).abs().max()) if len(nz) else 0
    c = S // 2
    return kern[..., c - r : c + r + 1, c - r : c + r + 1].contiguous()


def interpolation(bank, depth_mm: torch.Tensor):
    """The two nearest tables and their weights ``(k0, k1, 1 - t, t)``; ``t`` snapped (:data:`T_SNAP`)."""
    k0, t = bank.lookup(depth_mm.double())
    k0 = k0.long()
    t = t.double()
    t = t.masked_fill(t < T_SNAP, 0.0).masked_fill_(t > 1.0 - T_SNAP, 1.0)
    k1 = torch.clamp(k0 + 1, max=len(bank.tables) - 1)
    return k0, k1, 1.0 - t, t


@functools.lru_cache(maxsize=4)
def infocus_taps(grid: int) -> list[list[tuple[int, int, float]]]:
    """Each table phase's in-focus light as ``[(dy, dx, share), ...]``: a point PSF at the phase's
    position puts ``share`` of its light on pixel ``(i + dy, j + dx)`` of its pixel ``(i, j)`` (a cell's
    light stays in its pixel; a box spreads over the pixels it overlaps). Cached: do not modify."""
    delta = torch.ones(1, grid, grid, 1, 1, dtype=torch.float64)  # an in-focus table: all in its cell
    kern = phased(floored(delta, 0.0))[0].double()  # (phase_count, 3, 3)
    return [
        [(a - 1, b - 1, float(kern[p, a, b])) for a, b in torch.nonzero(kern[p]).tolist()]
        for p in range(len(kern))
    ]
