"""Mixed antialiased pixels on depth discontinuities, split into the two surfaces they show.

A flat image's pixel on a silhouette holds a colour between the two surfaces (the renderer's pixel filter
averaged both) but only one depth: the nearer surface's (a min filter), one sample's (Cycles' Z pass takes
a single sample per pixel, so it is either side's) or a coverage-weighted mean (a filtered Z). Given to the
focus processor as one sample, such a pixel blurs with one CoC: a bead of mixed colour around a defocused
object, or a sliver of the object inside a blurred background. Each such pixel is instead split into its
two surfaces — a sample of the nearer surface with the fraction ``c`` of the pixel's area and one of the
farther with ``1 - c``, each with its own colour and depth — so that each part blurs with its own CoC, as
a renderer with a lens would have blurred it.

Method (vectorised over the pixels):

1. **Discontinuities.** On the signed defocus ``d = K (1/U - 1/z)`` px (the CoC radius with the sign of the
   side of focus, :func:`cinelens.focus.image_input.defocus_px`), an edge between two neighbouring pixels
   is a discontinuity when its jump exceeds ``threshold_px`` and twice the slope on either side of it in
   the same direction (``d`` is affine in screen position on any plane, so a receding plane has equal
   jumps and is not cut). The pixels on both sides of one are edge pixels; candidates are the pixels
   within :data:`GROW` px of an edge pixel (a single-sample Z's mixed pixel may sit beside the step).
2. **The two surfaces.** In each candidate's 9 x 9 neighbourhood the pixels nearer than the midpoint of
   its 5 x 5 defocus range are the near cluster, the others the far cluster; each cluster's premultiplied
   RGBA, 1/z and defocus at the pixel are a weighted plane fit (``v0 + gx dx + gy dy``, inverse-square
   distance weights, a small ridge on the slopes) over its pure pixels (not candidates; all of its pixels
   when it has none): exact on colour ramps and on a plane's depth. The fit's depth is kept within the
   neighbourhood's; its residual variance is the side's texture.
3. **Coverage.** The pixel's RGBA is modelled as ``c f + (1 - c) b`` (the pixel filter is linear: OpenEXR
   premultiplied colour and alpha composite this way); ``c`` is its least-squares solution over R, G, B, A,
   clamped to [0, 1] — the A channel makes the solution exact for an object over transparency, where
   ``b = 0``. The colour is trusted where the sides differ (``|f - b|^2`` above :data:`CONTRAST` of their
   size and :data:`TEXTURE` x their textures' variance) and each part's colour is one its side shows
   (within :data:`SPREAD` deviations of its texture + :data:`SPAN_MARGIN` of the step). Otherwise ``c``
   is the depth's position between the two sides (right for a filtered Z; a min filter's or a single
   sample's depth gives 0 or 1) where the colour says nothing or the pixel's depth lies between the sides,
   and else the pixel is left as it is.
4. **Samples.** ``c`` within :data:`MIN_FRACTION` of 0 or 1: one sample of the pixel's colour, at the depth
   of that side (a reassignment: a Cycles pixel whose single Z sample hit the other surface). Otherwise two
   samples of the pixel's footprint with weights ``c`` and ``1 - c``, colours ``f + r`` and ``b + r`` (the
   residual ``r`` of the fit on both, so their sum is the pixel's light). A part keeps the pixel's own
   depth when it is within :data:`KEEP_OWN_DEPTH_PX` of defocus of the part's estimate (a min filter's
   pixel keeps its depth for the near sample), else the estimate. A side with A = 0 is nothing: it carries
   no light and no depth, and a faint pixel over it is a faint sample of the other side.

Arrays are numpy: images ``(H, W)`` / ``(H, W, C)``, per-pixel results ``(M,)`` / ``(M, C)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Defocus difference (px of CoC radius) above which two neighbours are different surfaces.
EDGE_COC_PX: float = 1.0
#: Half-width of the neighbourhood the two surfaces' colours and depths are estimated from, px.
RADIUS: int = 4
#: Candidates are the pixels within this many px (a square) of a discontinuity.
GROW: int = 1
#: A part keeps the pixel's own depth when it is within this defocus of the part's estimate, px (a filtered
#: Z's depth is between the two; kept, it would be a surface of its own).
KEEP_OWN_DEPTH_PX: float = 0.25
#: Each side is estimated by a weighted plane fit (colour, 1/z and defocus affine in the pixel offset: exact
#: on a plane's depth and on colour ramps); the slopes' ridge, x the weight sum.
SLOPE_RIDGE: float = 1e-3
#: The colours are trusted for the coverage only where the two sides differ by more than this many times
#: their textures' variance about their fits (c's error is about the texture's deviation over |f - b|).
TEXTURE: float = 50.0
#: A part's colour may differ from its side's fit by SPREAD standard deviations of the side's texture plus
#: SPAN_MARGIN x the step |f - b|.
SPREAD: float = 3.0
SPAN_MARGIN: float = 0.1
#: A side's fitted colour at the pixel is kept within the range of its pixels in the neighbourhood, or
#: OVERSHOOT x that range beyond it where the plane explains more than PLANE_EXPLAINS of the side's variance
#: about its mean (a ramp).
PLANE_EXPLAINS: float = 0.95
OVERSHOOT: float = 0.5
#: A side (or a part) with an alpha below this is nothing: transparent film.
CLEAR_ALPHA: float = 1e-3
#: Coverage within this of 0 or 1 gives one sample.
MIN_FRACTION: float = 0.01
#: The two surfaces' colours are told apart when ``|f - b|^2 > CONTRAST (|f|^2 + |b|^2)``.
CONTRAST: float = 1e-3
#: A fit whose residual exceeds ``FIT |f - b|`` leaves the pixel as it is.
FIT: float = 0.5
#: Weight of the candidate ring's pixels in the two sides' estimates (pure ones: 1).
RING_WEIGHT: float = 0.0
#: Candidates handled at once (bounds the neighbourhood gathers: ~5 kB per candidate).
CHUNK: int = 1 << 14


@dataclass
class EdgeSplit:
    """The candidate pixels that were split or reassigned.

    Attributes
    ----------
    index : (M,) int64
        Flat pixel index ``y * W + x``.
    coverage : (M,) float32
        Fraction ``c`` of the pixel's area on the near surface: 1 (within :data:`MIN_FRACTION`) is one
        near sample, 0 one far sample, anything between two samples.
    near_rgba, far_rgba : (M, 4) float32
        Premultiplied colour and alpha of the near and far parts (residual of the fit included).
    near_depth_mm, far_depth_mm : (M,) float64
    """

    index: np.ndarray
    coverage: np.ndarray
    near_rgba: np.ndarray
    far_rgba: np.ndarray
    near_depth_mm: np.ndarray
    far_depth_mm: np.ndarray

    def __len__(self) -> int:
        return int(self.index.shape[0])

    @property
    def split(self) -> np.ndarray:
        """(M,) bool: pixels that become two samples."""
        return (self.coverage > MIN_FRACTION) & (self.coverage < 1 - MIN_FRACTION)


def _edges(d: np.ndarray, axis: int, threshold_px: float) -> np.ndarray:
    """Discontinuities between pixel i and i + 1 along ``axis``: ``(H, W - 1)`` or ``(H - 1, W)`` bool."""
    j = np.diff(d, axis=1) if axis == 1 else np.diff(d, axis=0)
    if axis == 0:
        j = j.T
    # The slope continuing the jump's direction on either side (a plane: equal jumps; an edge: none).
    slope = np.zeros_like(j)
    same = j[:, 1:] * j[:, :-1] > 0
    slope[:, 1:] = np.where(same, np.abs(j[:, :-1]), 0)  # the jump before
    after = np.zeros_like(j)
    after[:, :-1] = np.where(same, np.abs(j[:, 1:]), 0)  # the jump after
    if j.shape[1] > 1:  # at the image's border the one side there is
        slope[:, 0], after[:, -1] = after[:, 0], slope[:, -1]
    np.minimum(slope, after, out=slope)
    mag = np.abs(j)
    e = (mag > threshold_px) & (mag > 2 * slope)
    return e.T if axis == 0 else e


def edge_candidates(defocus_px: np.ndarray, threshold_px: float = EDGE_COC_PX) -> np.ndarray:
    """Pixels on either side of a depth discontinuity, (H, W) bool (step 1 of the module's method).

    ``defocus_px`` (H, W): signed defocus, px (CoC radius, negative in front of focus).
    """
    d = np.asarray(defocus_px, dtype=np.float32)
    cand = np.zeros(d.shape, dtype=bool)
    if d.shape[1] > 1:
        e = _edges(d, 1, threshold_px)
        cand[:, :-1] |= e
        cand[:, 1:] |= e
    if d.shape[0] > 1:
        e = _edges(d, 0, threshold_px)
        cand[:-1] |= e
        cand[1:] |= e
    return cand


def grow_mask(mask: np.ndarray, r: int) -> np.ndarray:
    """``mask`` (H, W) bool dilated by a (2r + 1) square."""
    out = mask.copy()
    for _ in range(r):
        m = out.copy()
        m[1:] |= out[:-1]
        m[:-1] |= out[1:]
        n = m.copy()
        n[:, 1:] |= m[:, :-1]
        n[:, :-1] |= m[:, 1:]
        out = n
    return out


_DY, _DX = (a.ravel() for a in np.mgrid[-RADIUS : RADIUS + 1, -RADIUS : RADIUS + 1])
_R2 = (_DY * _DY + _DX * _DX).astype(np.float32)
_PROXIMITY = np.where(_R2 > 0, 1.0 / np.maximum(_R2, 1), 0.0).astype(
    np.float32
)  # inverse square, 0 at centre
_X = np.stack([np.ones_like(_R2), _DX.astype(np.float32), _DY.astype(np.float32)], 1).astype(
    np.float64
)  # (K, 3)
_XX = (_X[:, :, None] * _X[:, None, :]).reshape(-1, 9).astype(np.float32)  # (K, 9)
_DX32, _DY32 = _DX.astype(np.float32)[None], _DY.astype(np.float32)[None]
_INNER = (np.abs(_DY) <= 2) & (np.abs(_DX) <= 2)


def split_edge_pixels(
    rgba: np.ndarray,
    depth_mm: np.ndarray,
    defocus_px: np.ndarray,
    threshold_px: float = EDGE_COC_PX,
) -> EdgeSplit:
    """The mixed pixels on depth discontinuities, split into their two surfaces (the module's method).

    Parameters
    ----------
    rgba : (H, W, 4) float
        Premultiplied colour and alpha (A = 1 for an image without alpha).
    depth_mm : (H, W) float, mm, finite and > 0
    defocus_px : (H, W) float, px
        Signed defocus of ``depth_mm`` (:func:`cinelens.focus.image_input.defocus_px`): increasing with
        depth, its differences are CoC-radius differences.
    threshold_px : float
        Defocus jump that makes a discontinuity.

    Returns
    -------
    EdgeSplit
        The candidates that were split (two samples) or reassigned (one sample at the other side's depth).
    """
    H, W = depth_mm.shape
    d = np.asarray(defocus_px, dtype=np.float32)
    edge = edge_candidates(d, threshold_px)
    cand = grow_mask(edge, GROW)
    idx = np.flatnonzero(cand)
    z = np.asarray(depth_mm, dtype=np.float64).ravel()
    # One table of what the neighbourhoods are read from: premultiplied RGBA, 1/z (1/mm), defocus (px).
    table = np.empty((H * W, 7), np.float32)
    table[:, :4] = np.asarray(rgba, dtype=np.float32).reshape(-1, 4)
    table[:, 4] = 1.0 / z
    table[:, 5] = d.ravel()
    # |RGBA|^2, for the textures' variances (in float64: colours near float32's largest would overflow)
    table[:, 6] = np.minimum(np.square(table[:, :4], dtype=np.float64).sum(axis=1), np.finfo(np.float32).max)
    # How much each pixel counts as a pure sample of its surface: 1 away from the edges, RING_WEIGHT in the
    # ring GROW adds (mostly pure; a single-sample Z's stray mixed pixels are there), 0 on a discontinuity.
    pure = np.where(cand, np.where(edge, 0.0, RING_WEIGHT), 1.0).astype(np.float32).ravel()
    parts = [_solve(i, H, W, table, z, pure) for i in _chunks(idx)]
    if not parts:
        empty4 = np.zeros((0, 4), np.float32)
        return EdgeSplit(np.zeros(0, np.int64), np.zeros(0, np.float32), empty4, empty4, *(np.zeros(0),) * 2)
    return EdgeSplit(*(np.concatenate(p) for p in zip(*parts, strict=True)))


def _chunks(idx: np.ndarray):
    for s in range(0, len(idx), CHUNK):
        yield idx[s : s + CHUNK]


def _solve(idx, H, W, table, z, pure):
    """Steps 2-4 of the module's method for the candidates ``idx`` (M,): the EdgeSplit fields.

    ``table`` (H W, 7) float32: per pixel premultiplied RGBA, 1/z (1/mm), defocus (px), |RGBA|^2; ``z``
    (H W,) float64 mm; ``pure`` (H W,) float32: how much each pixel counts as a pure sample of its surface.
    """
    wcol, pw, near, lo46, hi46 = _neighbourhoods(idx, H, W, table, pure)
    ok_n, f, inv_f, d_f, var_f = _side(near, wcol, pw, lo46, hi46)
    ok_b, b, inv_b, d_b, var_b = _side(~near, wcol, pw, lo46, hi46)
    p = table[idx, :4].astype(np.float64)
    f = f.astype(np.float64)
    b = b.astype(np.float64)
    D = f - b
    den = (D * D).sum(axis=1)
    told = (den > CONTRAST * ((f * f).sum(axis=1) + (b * b).sum(axis=1))) & (den > TEXTURE * (var_f + var_b))
    c_colour = ((p - b) * D).sum(axis=1) / np.where(told, den, 1.0)
    z_p, z_f, z_b = z[idx], 1.0 / inv_f, 1.0 / inv_b
    # A filtered Z: the depth is the coverage-weighted mean z_p = c z_f + (1 - c) z_b.
    c_depth = (z_b - z_p) / np.where(z_b > z_f, z_b - z_f, 1.0)
    d_p = table[idx, 5]
    near_z = np.where(np.abs(d_p - d_f) < KEEP_OWN_DEPTH_PX, z_p, z_f)  # its own depth if it is this side's
    far_z = np.where(np.abs(d_p - d_b) < KEEP_OWN_DEPTH_PX, z_p, z_b)
    # A transparent side (nothing there: A = 0) has no depth and carries no light: the pixel's light is the
    # other side's (p / its fraction), and a pixel wholly on it is the other side's faint sample.
    clear_far = (b[:, 3] < CLEAR_ALPHA) & (f[:, 3] >= CLEAR_ALPHA)
    clear_near = (f[:, 3] < CLEAR_ALPHA) & (b[:, 3] >= CLEAR_ALPHA)
    margin2 = SPAN_MARGIN * SPAN_MARGIN * den + 1e-12
    sides = _Sides(p, f, b, var_f, var_b, den, clear_far, clear_near, margin2)
    by_colour = _parts(np.clip(c_colour, 0.0, 1.0), sides)
    by_depth = _parts(np.clip(c_depth, 0.0, 1.0), sides)
    # The colour's coverage where it is trusted and holds; else the depth's position: for a filtered Z (a
    # depth between the sides') or colours that say nothing; else the pixel is left as it is.
    colour_ok = told & by_colour[3]
    between = (np.abs(d_p - d_f) >= KEEP_OWN_DEPTH_PX) & (np.abs(d_p - d_b) >= KEEP_OWN_DEPTH_PX)
    keep = ok_n & ok_b & (colour_ok | ~told | between)
    c, near_rgba, far_rgba = (
        np.where(colour_ok if v.ndim == 1 else colour_ok[:, None], u, v)
        for u, v in zip(by_colour[:3], by_depth[:3], strict=True)
    )
    # A part with negative light where the pixel has none is no surface's (the sides' plane fits
    # extrapolated, or a Z that is no side's): the pixel is left whole, and the output never goes negative.
    keep &= _physical(p, near_rgba, c > MIN_FRACTION) & _physical(p, far_rgba, c < 1 - MIN_FRACTION)
    return (
        idx[keep],
        c[keep].astype(np.float32),
        near_rgba[keep].astype(np.float32),
        far_rgba[keep].astype(np.float32),
        near_z[keep],
        far_z[keep],
    )


def _physical(p: np.ndarray, part: np.ndarray, used: np.ndarray) -> np.ndarray:
    """(M,) bool: the part (M, 4) carries no negative colour where the pixel ``p`` (M, 4) carries none,
    or it is not used (``used`` (M,) bool: its coverage is above :data:`MIN_FRACTION`)."""
    return ~used | (part[:, :3] >= 0).all(axis=1) | (p[:, :3] < 0).any(axis=1)


def _neighbourhoods(idx, H, W, table, pure):
    """The 9 x 9 neighbourhoods (K = 81 pixels, edge-replicated beyond the image) of the candidates ``idx``
    (M,) in the (H, W) image, and their split into the two sides.

    Returns ``(wcol, pw, near, lo46, hi46)``: ``wcol`` (M, 7, K) float32, the neighbours' ``table`` rows
    (see :func:`_solve`) with the neighbours last; ``pw`` (M, K) their ``pure`` weights; ``near`` (M, K)
    bool, the neighbours nearer than the midpoint of the 5 x 5 defocus range; ``lo46``, ``hi46`` (M, 2)
    the neighbourhood's least and largest 1/z (1/mm) and defocus (px).
    """
    y, x = np.divmod(idx, W)
    nb = idx[:, None] + (_DY * W + _DX)[None]  # (M, K) neighbours' flat indices
    edge = (y < RADIUS) | (y >= H - RADIUS) | (x < RADIUS) | (x >= W - RADIUS)
    if edge.any():  # beyond the image: its edge (replicated)
        yy = np.clip(y[edge, None] + _DY[None], 0, H - 1)
        nb[edge] = yy * W + np.clip(x[edge, None] + _DX[None], 0, W - 1)
    win = np.take(table, nb, axis=0)  # (M, K, 7)
    wcol = np.ascontiguousarray(win.transpose(0, 2, 1))  # (M, 7, K): reductions over the neighbours are fast
    lo46, hi46 = wcol[:, 4:6].min(axis=2), wcol[:, 4:6].max(axis=2)
    dw = wcol[:, 5]
    inner = dw[:, _INNER]
    mid = 0.5 * (inner.min(axis=1) + inner.max(axis=1))
    near = dw < mid[:, None]
    pw = np.take(pure, nb)
    return wcol, pw, near, lo46, hi46


def _side(mask, wcol, pw, lo46, hi46):
    """One side's weighted plane fit at each candidate (step 2), over the neighbours ``mask`` (M, K) bool.

    ``wcol``, ``pw``, ``lo46``, ``hi46`` as :func:`_neighbourhoods` returns them. Returns ``(ok, rgba,
    inv_z, defocus, var)``: ``ok`` (M,) bool, the side has pixels; the fit's value at the pixel: RGBA
    (M, 4), 1/z (M,) 1/mm and defocus (M,) px, float64 (the last two kept within the neighbourhood's);
    ``var`` (M,) float64, the side's texture (weighted mean square residual over R, G, B, A).
    """
    wt = np.where(mask, _PROXIMITY * pw, np.float32(0))
    s = wt.sum(axis=1)
    none = s <= 0
    if none.any():  # no pure pixel on this side: any of its pixels
        wt[none] = np.where(mask[none], _PROXIMITY, np.float32(0))
        s[none] = wt[none].sum(axis=1)
    ok = s > 0
    s64 = np.where(ok, s, 1.0).astype(np.float64)
    sq = (wt * wcol[:, 6]).sum(axis=1).astype(np.float64)  # sum w |rgba|^2
    # Weighted least squares of v = v0 + gx dx + gy dy over the side's pixels, v0 at the pixel (ridge on
    # the slopes: a side seen along one line only gets its mean across it).
    a = (wt @ _XX).astype(np.float64)  # (M, 9): the normal matrix, symmetric
    a00, a01, a02, a11, a12, a22 = (a[:, i] for i in (0, 1, 2, 4, 5, 8))
    a11 = a11 + SLOPE_RIDGE * s64
    a22 = a22 + SLOPE_RIDGE * s64
    # Its inverse: the cofactors over the determinant.
    c00, c01, c02 = a11 * a22 - a12 * a12, a02 * a12 - a01 * a22, a01 * a12 - a02 * a11
    c11, c12, c22 = a00 * a22 - a02 * a02, a01 * a02 - a00 * a12, a00 * a11 - a01 * a01
    det = a00 * c00 + a01 * c01 + a02 * c02
    fit = ok & (det > 1e-9 * s64**3)  # else (too few pixels, or on one line): the weighted mean
    inv = np.stack([c00, c01, c02, c01, c11, c12, c02, c12, c22], 1).reshape(-1, 3, 3)
    inv = inv / np.where(fit, det, 1.0)[:, None, None]
    inv[~fit] = np.diag([1.0, 0.0, 0.0])[None] / s64[~fit, None, None]
    wx = np.stack([wt, wt * _DX32, wt * _DY32], 2)  # (M, K, 3)
    rhs = np.matmul(wcol[:, :6], wx).astype(np.float64).transpose(0, 2, 1)  # (M, 3, 6): sum w (1, dx, dy) v
    beta = np.matmul(inv, rhs)  # (M, 3, 6): value at the pixel, x and y slopes
    # The side's texture about its fit: the weighted mean square residual over R, G, B, A.
    var = np.maximum(sq - (beta[..., :4] * rhs[..., :4]).sum(axis=(1, 2)), 0.0) / s64
    v0 = beta[:, 0]
    # The fit's depth kept within the neighbourhood's 1/z and defocus (an extrapolated plane must not
    # leave them, or reach a depth behind the camera).
    v0[:, 4:6] = np.clip(v0[:, 4:6], lo46, hi46)
    # Its colour within what the side shows: a plane fitted to a texture (a checker, stripes) extrapolates
    # past anything the surface has, and a part of that colour is no surface's. Where the plane explains
    # the side (a ramp: R^2 over PLANE_EXPLAINS) it may go on past the side's pixels by OVERSHOOT of their
    # range, as a ramp does up to the edge.
    seen = (wt > 0)[:, None, :]
    c_lo = np.where(seen, wcol[:, :4], np.inf).min(axis=2)
    c_hi = np.where(seen, wcol[:, :4], -np.inf).max(axis=2)
    mean = (wt[:, None, :] * wcol[:, :4]).sum(axis=2).astype(np.float64) / s64[:, None]
    spread = np.maximum(sq / s64 - (mean * mean).sum(axis=1), 1e-30)  # about the side's mean
    ramp = (1.0 - var / spread) > PLANE_EXPLAINS
    margin = np.where(ramp[:, None], OVERSHOOT * (c_hi - c_lo), 0.0)
    v0[:, :4] = np.where(ok[:, None], np.clip(v0[:, :4], c_lo - margin, c_hi + margin), v0[:, :4])
    return ok, v0[:, :4], v0[:, 4], v0[:, 5], var


@dataclass(frozen=True)
class _Sides:
    """The pixel and its two sides' fits at M candidates (float64; see :func:`_solve`)."""

    p: np.ndarray  # (M, 4) the pixel's premultiplied RGBA
    f: np.ndarray  # (M, 4) the near side's fitted RGBA
    b: np.ndarray  # (M, 4) the far side's fitted RGBA
    var_f: np.ndarray  # (M,) the near side's texture variance
    var_b: np.ndarray  # (M,) the far side's texture variance
    den: np.ndarray  # (M,) |f - b|^2
    clear_far: np.ndarray  # (M,) bool: the far side is transparent, the near one not
    clear_near: np.ndarray  # (M,) bool: the near side is transparent, the far one not
    margin2: np.ndarray  # (M,) (SPAN_MARGIN |f - b|)^2, and a little


def _parts(c, s: _Sides):
    """(c, near RGBA, far RGBA, the fit holds) for coverages ``c`` (M,): (M,), (M, 4), (M, 4), (M,) bool."""
    p, f, b, den, clear_far, clear_near = s.p, s.f, s.b, s.den, s.clear_far, s.clear_near
    r = p - (c[:, None] * f + (1 - c[:, None]) * b)
    fits = (r * r).sum(axis=1) <= FIT * FIT * den
    c = np.where(clear_far & (c <= MIN_FRACTION), 1.0, np.where(clear_near & (c >= 1 - MIN_FRACTION), 0.0, c))
    near_rgba = np.where(clear_far[:, None], p / np.maximum(c, MIN_FRACTION)[:, None], f + r)
    far_rgba = np.where(clear_near[:, None], p / np.maximum(1 - c, MIN_FRACTION)[:, None], b + r)
    near_rgba[clear_near] = 0.0
    far_rgba[clear_far] = 0.0
    for a in (near_rgba, far_rgba):
        a[:, 3] = np.clip(a[:, 3], 0.0, 1.0)
        a[a[:, 3] < CLEAR_ALPHA] = 0.0  # a transparent part carries no light
    # Each part's colour is one its surface shows nearby (within SPREAD deviations of its texture about
    # the fit, and SPAN_MARGIN of the step): a fit that needs another (a texture the plane fits
    # mispredict) is not the pixel's.
    for part, side_rgba, var, used in (
        (near_rgba, f, s.var_f, c > MIN_FRACTION),
        (far_rgba, b, s.var_b, c < 1 - MIN_FRACTION),
    ):
        fits &= (np.square(part - side_rgba).sum(axis=1) <= SPREAD * SPREAD * var + s.margin2) | ~used
    return c, near_rgba, far_rgba, fits | clear_far | clear_near  # over nothing: the pixel's own light
