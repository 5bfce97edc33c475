"""The accumulation of P&C 1981 eq. (20): every sample's pixel-integrated PSF, summed per pixel.

The paper's algorithm (§3.2, last paragraph) takes one sample at a time: it picks the two nearest depth
tables, interpolates them linearly into a temporary table, displaces its centre to the sample's pixel and
adds the four values (three numerators and the denominator of eq. (20)) of every pixel it overlaps. That
literal form is the slow twin ``tests.reference.focus.reference_splat`` (float64 numpy, used by tests and
as the benchmark's baseline only).

:func:`splat` is the fast path. Eq. (20) is linear in the tables, so splatting the interpolated table
``(1 - t) T_k + t T_k+1`` is the same as putting weight ``(1 - t)`` into an impulse image of table ``k``
and ``t`` into one of table ``k + 1`` (one impulse image per sub-pixel offset), convolving each impulse
image with its table and summing. Each table's convolution (:mod:`.convolution`) is done directly
(``conv2d``, small kernels) or by FFT (large kernels), whichever the device's cost model
(:mod:`.execution`) says is cheaper, over tiles of the region the table's samples reach, so memory stays
bounded. The tables come prepared and phased from :mod:`.tables`, the impulses from :mod:`.footprints`.

Both return the same accumulation ``acc`` of shape ``(5, C, H, W)``: base channels
``[w a r, w a g, w a b, w a, fifth]`` (``w`` the sample weight, ``a`` the 1/z^2 attenuation or 1, ``r, g, b``
the intensity) each convolved with PSF channel ``c`` of ``C`` (1 for a mono bank, 3 for a chromatic one).
Eq. (20) is then ``acc[c, c] / acc[3, c]`` (``acc[c, 0] / acc[3, 0]`` for a mono bank) and ``acc[4]`` is
what :class:`FifthChannel` says: the coverage (the opaque film area the samples cover at each pixel, 1
where the samples tile the film), or eq. (20)'s denominator over every sample.

Coverage that tiles. Every sample stands for a film area, its ``footprint`` (one to four squares about its
position, :class:`cinelens.samples.SampleBuffer`), and carries its ``weight`` spread uniformly over it. The
sub-pixel lattice divides each pixel into ``G x G`` cells of side ``1/G`` px (``G = len(bank.offsets)``);
table phase ``iy G + ix`` is the PSF of a point at the centre of cell ``(iy, ix)``: ``offsets[g] = (g + 1/2) /
G``. :func:`~.footprints.footprint_cells` splits each footprint exactly over the cells it overlaps, and each
piece is splatted with its cell's table. Where the footprints tile the film every cell holds exactly its own
area ``1/G^2`` and every table sums to 1, so the coverage ``acc[4]`` is exactly 1 whatever the sample pattern
(the tracer's adaptive corners, a flat image's pixel centres, motion paths, overscan); and as a cell never
straddles a pixel boundary, an in-focus table keeps each cell's light in its own pixel. The paper's four
tables (G = 2) sit at a pixel's corner, centre and edge midpoints; here they sit at the centres of its
quarters, so that the cells tile the pixel (docs/focus.md).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from enum import StrEnum

import torch

from cinelens.errors import OptionError, check_choice
from cinelens.focus.convolution import (
    COARSE_PX_PER_FACTOR,
    N_BASE,
    clusters,
    coarse_convolve_table,
    coarse_factor,
    convolve_table,
)
from cinelens.focus.execution import ExecutionPolicy, policy_for
from cinelens.focus.footprints import (
    BILINEAR,
    bilinear_corners,
    bilinear_impulses,
    box_cell_impulses,
    footprint_cells,
    footprint_kinds,
    sample_ranges,
)
from cinelens.focus.gather import take_columns
from cinelens.focus.impulses import Scratch, impulse_image
from cinelens.focus.points import Points
from cinelens.focus.tables import PSF_FLOOR, cropped, interpolation, phase_tables

#: How each table is convolved: ``conv2d``, FFT, or whichever the cost model finds cheaper per tile.
METHODS = ("auto", "direct", "fft")


class FifthChannel(StrEnum):
    """What the accumulation's fifth base channel ``acc[4]`` holds."""

    #: The opaque film area ``w alpha`` of the samples: the coverage (1 where opaque samples tile the film).
    COVERAGE = "coverage"
    #: Every sample's ``w a``, transparent ones included: eq. (20)'s denominator over all samples (the
    #: composite divides colour and opacity by it).
    DENOMINATOR = "denominator"


@dataclass(frozen=True)
class SplatOptions:
    """How :func:`splat` accumulates.

    Attributes
    ----------
    fifth : FifthChannel
        What ``acc[4]`` accumulates.
    attenuation : bool
        Multiply each weight by the 1/z^2 of eq. (20).
    z_ref_mm : float
        Constant scale of the attenuation (see :func:`base_values`).
    method : {"auto", "direct", "fft"}
        How each table is convolved (:data:`METHODS`).
    tile_px : int
        Output tiles are at most ``tile_px**2`` px (any shape, :func:`~.convolution.tile_grid`); bounds the
        memory of one convolution.
    floor : float
        Table entries below this fraction of the peak are dropped (:func:`~.tables.prepare_tables`).
    chunk : int or None
        Samples handled at a time in the per-sample passes (bounds their temporaries); None: the
        execution policy's.
    coarse : bool
        Convolve a table whose CoC radius is over :data:`~.convolution.COARSE_PX_PER_FACTOR` times ``k``
        on a grid ``k`` times coarser (:func:`~.convolution.coarse_convolve_table`); off: every table at
        the frame's resolution.
    policy : ExecutionPolicy or None
        The device's execution choices (:mod:`.execution`); None: :func:`~.execution.policy_for` the
        points' device.
    """

    fifth: FifthChannel = FifthChannel.COVERAGE
    attenuation: bool = False
    z_ref_mm: float = 1.0
    method: str = "auto"
    tile_px: int = 1024
    floor: float = PSF_FLOOR
    chunk: int | None = None
    coarse: bool = True
    coarse_px_per_factor: float = COARSE_PX_PER_FACTOR
    policy: ExecutionPolicy | None = None

    def __post_init__(self) -> None:
        check_choice("method", self.method, METHODS)
        object.__setattr__(self, "fifth", FifthChannel(self.fifth))


def base_values(
    rgb: torch.Tensor,
    depth_mm: torch.Tensor,
    weight: torch.Tensor,
    alpha: torch.Tensor | None = None,
    *,
    attenuation: bool,
    z_ref_mm: float,
    dtype: torch.dtype = torch.float64,
    fifth: FifthChannel = FifthChannel.COVERAGE,
) -> torch.Tensor:
    """Per-sample base channels ``[w a R, w a G, w a B, w a alpha, fifth]``, (5, N) in ``dtype``.

    ``R, G, B`` are premultiplied by the opacity ``alpha`` (1 without one); ``fifth`` is ``w alpha``
    (:attr:`FifthChannel.COVERAGE`) or ``w a`` (:attr:`FifthChannel.DENOMINATOR`). ``a = (z_ref / z)^2``
    is the paper's 1/z^2 factor (eq. (20)) scaled by the constant ``z_ref^2`` so it stays near 1 in
    float32 (the scale cancels in the normalised eq. (20)); ``a = 1`` without attenuation. ``a`` is
    computed in float64 whatever ``dtype`` (the reference uses float64, the fast path float32).
    """
    w = weight.to(dtype)
    wa = (
        w * (z_ref_mm / depth_mm.to(torch.float64)).square_().to(dtype) if attenuation else w
    )  # P&C 1981, eq. (20): 1/z^2
    coverage = FifthChannel(fifth) is FifthChannel.COVERAGE
    vals = torch.empty(N_BASE, w.shape[0], dtype=dtype, device=w.device)
    torch.mul(rgb.to(dtype).T, wa, out=vals[:3])
    if alpha is None:
        vals[3] = wa
        vals[4] = w if coverage else wa
    else:
        a = alpha.to(dtype)
        torch.mul(wa, a, out=vals[3])
        if coverage:
            torch.mul(w, a, out=vals[4])
        else:
            vals[4] = wa
    return vals


def check_raster(bank, height: int, width: int) -> tuple[int, int]:
    """``(G, C)`` of ``bank`` (sub-pixel offsets per axis, PSF channels); an empty raster is an error."""
    if int(height) < 1 or int(width) < 1:
        raise OptionError("raster", f"{width}x{height}", "a raster of at least 1x1 px")
    grid = len(bank.offsets)
    C = int(bank.tables[0].shape[0])
    return grid, C


class _Indexed:
    """:func:`splat`'s first pass over a view of :class:`~.points.Points`, a chunk at a time: each
    sample's nearer table k0, interpolation weight t, and its impulse: pixel and box phase (an off-lattice
    box: its first bilinear corner, the other three made per table), or phase -1 for a footprint split over
    cells (found again per table); then the samples ordered by table."""

    def __init__(self, ps: Points, bank, K: int, grid: int, chunk: int):
        n, dev = len(ps), ps.device
        self.points = ps
        key_dtype = torch.int16 if K < 2**15 else torch.int32
        self.t_all = torch.empty(n, dtype=torch.float32, device=dev)
        key = torch.empty(n, dtype=key_dtype, device=dev)
        self.i_all = torch.empty(n, dtype=torch.int32, device=dev)
        self.j_all = torch.empty(n, dtype=torch.int32, device=dev)
        self.ph_all = torch.empty(n, dtype=torch.int16, device=dev)
        self.fx_all = self.fy_all = self.bil_all = None  # off-lattice boxes: bilinear fractions, which
        reach = 0.0
        for a in range(0, n, chunk):
            b = min(a + chunk, n)
            k0, _, _, t = interpolation(bank, ps.span(ps.depth, a, b))
            self.t_all[a:b], key[a:b] = t, k0
            x, y, fp = ps.positions(ps.span, a, b)
            kind, i, j, ph = footprint_kinds(x, y, fp, grid)
            bil = torch.nonzero(kind == BILINEAR).squeeze(1)
            if bil.numel():  # its first corner, and a mark: the other three are made per table
                if self.fx_all is None:
                    self.fx_all = torch.zeros(n, dtype=torch.float32, device=dev)
                    self.fy_all = torch.zeros(n, dtype=torch.float32, device=dev)
                    self.bil_all = torch.zeros(n, dtype=torch.bool, device=dev)
                bi, bj, bp, fy, fx = bilinear_corners(x[bil], y[bil], fp[bil, 0] * 2, grid)
                i[bil], j[bil], ph[bil] = bi, bj, bp
                self.fx_all[a + bil], self.fy_all[a + bil] = fx, fy
                self.bil_all[a + bil] = True
            general = ph == -1
            if bool(general.any()):
                reach = max(reach, float(fp[general].max()))
            self.i_all[a:b], self.j_all[a:b], self.ph_all[a:b] = i, j, ph
        self.reach = int(math.ceil(reach)) + 1 if reach > 0 else 1
        irregular = self.ph_all == -1
        if self.bil_all is not None:
            irregular |= self.bil_all
        self.irregular = irregular if bool(irregular.any()) else None
        # P&C 1981, §3.2: linear interpolation between the two nearest tables, moved out of the sum by
        # linearity: (1 - t) of a sample goes to table k0, t to table k0 + 1. With the samples sorted by k0
        # (one stable sort of small integer keys), table k's contributions are two runs: k0 == k and
        # k0 == k - 1.
        self.order = torch.sort(key, stable=True).indices.to(torch.int32)  # (int32: 4 bytes a sample)
        counts = torch.bincount(key, minlength=K).tolist()
        # Runs whose weights are all 0 for a table (t == 1 everywhere, or t == 0) give it nothing.
        self.lower = torch.bincount(key, weights=(self.t_all < 1).to(torch.float32), minlength=K).tolist()
        self.upper = torch.bincount(key, weights=(self.t_all > 0).to(torch.float32), minlength=K).tolist()
        self.starts = [0]
        for c in counts:
            self.starts.append(self.starts[-1] + c)

    def plain(self, idx: torch.Tensor) -> bool:
        """Whether each of the samples ``idx`` is one impulse at the phase pass 1 gave it (no off-lattice
        box, no footprint split over cells)."""
        if self.irregular is None:
            return True
        return not bool(self.irregular.index_select(0, idx).any())

    def runs(self, k: int) -> list:
        """Table ``k``'s runs of this set's samples, each ``(self, indices (m,), their pixel rows and
        columns (m,), up)``: the samples whose nearer table is k (weight 1 - t; ``up`` False) and those
        whose nearer table is k - 1 (weight t; ``up`` True), where any weight is non-zero."""
        st, spans = self.starts, []
        if self.lower[k] > 0:
            spans.append((st[k], st[k + 1], False))
        if k and self.upper[k - 1] > 0:
            spans.append((st[k - 1], st[k], True))
        out = []
        for a, b, up in spans:
            idx = self.order[a:b]
            out.append((self, idx, self.i_all.index_select(0, idx), self.j_all.index_select(0, idx), up))
        return out


def splat(
    points: Points, bank, height: int, width: int, options: SplatOptions | None = None, *, more=()
) -> torch.Tensor:
    """Eq. (20)'s accumulation, batched: one impulse image per depth table, convolved with the table.

    Parameters
    ----------
    points : Points
        The points (a table, or a view of some rows of one moved onto this grid: gathered a chunk at a time,
        never copied whole).
    bank : PsfBank
    height, width : output raster, px.
    options : SplatOptions, optional
        What the fifth channel holds, the attenuation, the convolution method, tiles, floor, chunk and
        execution policy (:class:`SplatOptions`).
    more : sequence of Points
        Further points splatted with these (into the same impulse images: one convolution per table for
        all of them).

    Returns
    -------
    torch.Tensor, (5, C, height, width) float32, on the points' device

    Memory: 15 bytes per sample (its table, interpolation weight, pixel and phase) and 4 for the sort
    order, the temporaries of ``chunk`` samples and their footprint pieces (about 4 per sample; a table's
    are all held only where its box phases are folded or footprints split), one impulse image of 5 x P
    float32 values per pixel of the largest table's region, and one tile's FFTs. The points of a view are
    never copied whole.
    """
    opts = options or SplatOptions()
    grid, C = check_raster(bank, height, width)
    H, W = int(height), int(width)
    dev = points.device
    policy = opts.policy or policy_for(dev)
    chunk = max(1, int(opts.chunk if opts.chunk is not None else policy.chunk_samples))
    acc = torch.zeros(N_BASE, C, H, W, dtype=torch.float32, device=dev)
    tables = phase_tables(bank, opts.floor)
    K = len(tables)
    radii = bank.coc_radius_px.tolist()  # each table's CoC radius, px
    sets = [_Indexed(ps, bank, K, grid, chunk) for ps in (points, *more) if len(ps) > 0]
    if not sets:
        return acc
    # How far a split footprint reaches beyond its sample's pixel, px.
    reach = max(q.reach for q in sets)
    work = Scratch()  # the impulse image, reused from table to table
    for k in range(K):
        # The table's runs, set by set: (set, its samples' indices, their pixels, whether by upper weight).
        runs = [run for q in sets for run in q.runs(k)]
        if not runs:
            continue
        S = int(tables[k].shape[-1])
        r = S // 2  # (the padded table's: an impulse's light reaches at most r px from its pixel)
        region, clipped = _table_region(runs, reach, r, H, W)
        if region is None:
            continue
        made = impulse_image(
            functools.partial(_table_impulses, runs, chunk, region, clipped, grid, opts),
            runs,
            region,
            grid,
            r,
            work,
            policy,
        )
        del runs
        if made is None:  # every impulse lies outside the region (beyond the table's reach): nothing to add
            continue
        imp4, used = made
        R0, R1, C0, C1 = region
        factor = coarse_factor(radii[k], opts.coarse_px_per_factor) if opts.coarse else 1
        if factor > 1:  # a large blur: on a coarser grid
            conv = dict(method=opts.method, tile_px=opts.tile_px, policy=policy)
            coarse_convolve_table(acc, tables[k].to(device=dev), imp4, used, R0, C0, factor, grid, **conv)
            continue
        kern = cropped(tables[k].to(device=dev).index_select(1, used.to(tables[k].device)))
        h, wd = R1 - R0 + 1, C1 - C0 + 1
        occupied = imp4[N_BASE - 1].amax(0) > 0 if h * wd >= policy.cluster_min_px else None
        U = int(used.numel())
        spectra: dict = {}  # the table's FFTs per FFT size, for all its clusters
        for a0, a1, b0, b1 in clusters(policy, occupied, h, wd, kern.shape[-1], U, C):
            part = imp4[:, :, a0:a1, b0:b1]
            convolve_table(
                acc,
                kern,
                part,
                R0 + a0,
                C0 + b0,
                method=opts.method,
                tile_px=opts.tile_px,
                policy=policy,
                spectra=spectra,
            )
        del spectra
    return acc


def _table_region(runs, reach: int, r: int, H: int, W: int):
    """The pixel rows and columns ``(R0, R1, C0, C1)`` (inclusive) of a table's impulses that can reach the
    ``H x W`` frame (``r`` the table's reach, px; ``reach`` how far a split footprint lies beyond its
    sample's pixel), and whether that clips any of them; ``(None, False)`` where none can."""
    imin = min(int(ti.min()) for _, _, ti, _, _ in runs) - reach
    imax = max(int(ti.max()) for _, _, ti, _, _ in runs) + reach
    jmin = min(int(tj.min()) for _, _, _, tj, _ in runs) - reach
    jmax = max(int(tj.max()) for _, _, _, tj, _ in runs) + reach
    R0, R1 = max(imin, -r), min(imax, H - 1 + r)
    C0, C1 = max(jmin, -r), min(jmax, W - 1 + r)
    if R0 > R1 or C0 > C1:
        return None, False
    clipped = not (R0 <= imin and imax <= R1 and C0 <= jmin and jmax <= C1)
    return (R0, R1, C0, C1), clipped


def _table_impulses(runs, chunk: int, region, clip: bool, grid: int, opts: SplatOptions, cells: bool = False):
    """A table's impulses, a chunk of samples at a time: ``(phase, row, column, base values (5, m))``, rows
    and columns counted from the first of the table's region ``(R0, R1, C0, C1)`` (inclusive; with
    ``clip``, impulses outside it are left out). ``runs``: the sets' :meth:`_Indexed.runs`. With
    ``cells`` (the table's box phases are folded into its cell phases), an off-lattice box of 2 cells is
    made as the impulses of the cells it overlaps (:func:`~.footprints.box_cell_impulses`) instead of four
    bilinear box-phase impulses that would each be folded into four."""
    R0, R1, C0, C1 = region
    for q, idx, ti, tj, up in runs:
        ps = q.points

        def footprints(a, b, q=q, ps=ps, idx=idx):  # (only where some footprint is split over cells)
            cidx = idx[a:b]
            if q.irregular is None or not bool(q.irregular.index_select(0, cidx).any()):
                return None
            return ps.footprints(ps.take, cidx)

        for c0, c1 in sample_ranges(idx.shape[0], chunk, grid, footprints):
            cidx = idx[c0:c1]
            t = q.t_all.index_select(0, cidx)
            wt = ps.take(ps.weight, cidx).to(torch.float32) * (t if up else 1.0 - t)
            vals = base_values(
                ps.take(ps.rgb, cidx),
                ps.take(ps.depth, cidx),
                wt,
                None if ps.alpha is None else ps.take(ps.alpha, cidx),
                attenuation=opts.attenuation,
                z_ref_mm=opts.z_ref_mm,
                dtype=torch.float32,
                fifth=opts.fifth,
            )
            ph = q.ph_all.index_select(0, cidx).long()
            i = ti[c0:c1].long()
            j = tj[c0:c1].long()
            bil = None if q.bil_all is None else q.bil_all.index_select(0, cidx)
            if bil is not None and bool(bil.any()):
                vals, i, j, ph, cidx = _bilinear_split(
                    vals, i, j, ph, bil, q.fy_all, q.fx_all, cidx, grid, cells
                )
            if bool((ph < 0).any()):
                vals, i, j, ph = _split_impulses(vals, i, j, ph, ps, cidx, grid)
            if clip:
                inside = torch.nonzero((i >= R0) & (i <= R1) & (j >= C0) & (j <= C1)).squeeze(1)
                vals, i, j, ph = take_columns(vals, inside), i[inside], j[inside], ph[inside]
            yield ph, i - R0, j - C0, vals


def _bilinear_split(vals, i, j, ph, bil, fy_all, fx_all, cidx, grid, cells: bool = False):
    """A chunk's impulses with each off-lattice box (``bil`` (n,) bool; ``i, j, ph`` its first corner)
    replaced by its four bilinear impulses (:func:`bilinear_impulses`), or with ``cells`` those of 2 cells
    by the nine cell impulses of the cells they overlap (:func:`box_cell_impulses`); zero shares left
    out. Returns the impulses' ``(vals, i, j, ph, cidx)`` (``cidx`` the sample of each)."""
    keep = torch.nonzero(~bil).squeeze(1)
    sel = torch.nonzero(bil).squeeze(1)
    src = cidx.index_select(0, sel)
    make = box_cell_impulses if cells else bilinear_impulses
    bi, bj, bp, bw = make(
        i[sel], j[sel], ph[sel], fy_all.index_select(0, src), fx_all.index_select(0, src), grid
    )
    nz = torch.nonzero(bw.view(-1) > 0).squeeze(1)
    cols = torch.remainder(nz, sel.shape[0])
    bv = take_columns(vals, sel.index_select(0, cols)).mul_(bw.view(-1)[nz].to(vals.dtype))
    return (
        torch.cat([take_columns(vals, keep), bv], 1),
        torch.cat([i[keep], bi.view(-1)[nz]]),
        torch.cat([j[keep], bj.view(-1)[nz]]),
        torch.cat([ph[keep], bp.view(-1)[nz]]),
        torch.cat([cidx.index_select(0, keep), src.index_select(0, cols)]),
    )


def _split_impulses(vals, i, j, ph, ps: Points, cidx, grid):
    """A chunk's impulses with every sample of phase -1 replaced by the cell pieces of its footprint.

    ``vals`` (5, n) base values, ``i, j, ph`` (n,) pixel and phase (or mark) of the chunk's samples,
    ``cidx`` (n,) their indices into the points ``ps`` (a view). Returns the impulses'
    ``(vals, i, j, ph)``."""
    out_v, out_i, out_j, out_p = [], [], [], []
    keep = torch.nonzero(ph >= 0).squeeze(1)
    if keep.numel():
        out_v.append(take_columns(vals, keep))
        out_i.append(i[keep])
        out_j.append(j[keep])
        out_p.append(ph[keep])
    rest = torch.nonzero(ph == -1).squeeze(1)
    if rest.numel():
        s2, i2, j2, p2, f2 = footprint_cells(*ps.positions(ps.take, cidx[rest]), grid)
        out_v.append(take_columns(vals, rest[s2]).mul_(f2.to(vals.dtype)))
        out_i.append(i2)
        out_j.append(j2)
        out_p.append(p2)
    return torch.cat(out_v, 1), torch.cat(out_i), torch.cat(out_j), torch.cat(out_p)
