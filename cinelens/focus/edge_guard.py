"""A sharp occluder's silhouette over a slightly blurred background: the background's edge pixels kept sharp.

Where a surface near focus stands in front of one blurred by a few pixels at most, a flat image's pixels on
the farther side of the step are the ones that go wrong. An antialiased pixel whose single Z sample hit the
background holds some of the occluder's light: blurred with the background's CoC it spreads that light
over the background (a bead of the occluder's colour around it, a darker ring where the occluder is
dark). And the background's own light spreads over the occluder's edge, which a lens focused on the
occluder does not do (every ray to a point of its sharp image comes from the occluder): at small blur the
two depths hold neighbouring PSF tables, so they are one layer of the layered composite, with no
occlusion between them. In both cases the pixel's true change is a few pixels' blur of the background,
while the error is the occluder's contrast.

So on such a step the farther side's pixels take the nearer side's depth (the depth a renderer's
nearest-surface Z gives a mixed pixel: the least blur either side allows), over the pixel's eight
neighbours. The farther surface's blur then starts one pixel away from the silhouette. What is given up is
the background's own blur in that one ring of pixels; it grows with the blur, which bounds the steps taken
(:data:`GUARD_MAX_PX`). Steps of the split's size (:data:`~cinelens.focus.edge_pixels.EDGE_COC_PX` and up)
are also the split's (:mod:`cinelens.focus.edge_pixels`), which runs after this on the depths it leaves.

Arrays are numpy, ``(H, W)``.
"""

from __future__ import annotations

import numpy as np

from cinelens.focus.edge_pixels import grow_mask

#: Steps of CoC radius below this (px) change nothing a pixel can show; they are left alone.
GUARD_MIN_PX: float = 0.1
#: The largest step of CoC radius (px) guarded, the whole step across a mixed band. Chosen against the
#: independent renderer (docs/validation.md): 1.5-2.5 px gain at every setting that moves, 4 px and more
#: cost the largest blurs (f/2.8) up to 0.9 dB, the lost ring's blur; every closed-form case of
#: tests/test_edge_guard.py is at least as good as without the guard up to 6 px.
GUARD_MAX_PX: float = 2.5
#: Pixels whose A is below this are partly transparent: they show what lies behind the occluder's
#: silhouette (the sky, which :func:`cinelens.focus.image_input.samples_from_image` gives its own rule), and
#: keep their depth.
OPAQUE: float = 1.0 - 1e-3

_OFFSETS = ((0, 1), (1, 0), (1, 1), (1, -1))  # the four directions of the eight neighbours


def _near_jumps(d: np.ndarray, m: float) -> np.ndarray:
    """The pixels (H, W) bool within a pixel (a 3 x 3 square) of a jump over ``m`` between 4-neighbours."""
    at = np.zeros(d.shape, dtype=bool)
    if d.shape[1] > 1:
        j = np.abs(np.diff(d, axis=1)) > m
        at[:, :-1] |= j
        at[:, 1:] |= j
    if d.shape[0] > 1:
        j = np.abs(np.diff(d, axis=0)) > m
        at[:-1] |= j
        at[1:] |= j
    return grow_mask(at, 1)


def sharp_side_depths(
    depth_mm: np.ndarray,
    defocus_px: np.ndarray,
    alpha: np.ndarray,
    max_step_px: float = GUARD_MAX_PX,
    min_step_px: float = GUARD_MIN_PX,
) -> tuple[np.ndarray, int]:
    """The depths with the farther side of every small step behind a sharper occluder taken to the
    occluder's (the module's rule), and how many pixels changed.

    Parameters
    ----------
    depth_mm : (H, W) float, mm
    defocus_px : (H, W) float, px
        Signed defocus (:func:`cinelens.focus.image_input.defocus_px`): the CoC radius, negative in front
        of focus, increasing with depth.
    alpha : (H, W) float
        Pixels under :data:`OPAQUE` keep their depth.
    max_step_px, min_step_px : float
        The steps of defocus between two neighbours that are guarded: over ``min_step_px``, at most
        ``max_step_px`` with the steps in the same direction just before and after it (a mixed pixel at
        an in-between depth cuts a larger step in two), and over twice the slope on either side in the
        same direction (a receding plane's equal steps are no step, as for the split's discontinuities).

    Returns
    -------
    (depth (H, W) float64 mm, number of pixels whose depth changed)
    """
    z = np.asarray(depth_mm, dtype=np.float64)
    d = np.asarray(defocus_px, dtype=np.float32)
    H, W = z.shape
    # Where a pair can be a step: a diagonal jump over m has a jump over m / 2 between two 4-neighbours
    # of its 2 x 2 block, so the pairs to test start within a pixel of one (a few per cent of the image).
    ys, xs = np.nonzero(_near_jumps(d, 0.5 * min_step_px))
    zf, df = z.ravel(), d.ravel()

    def at(k: int, oy: int, ox: int):  # pixel p + k o of every candidate p: (flat index, inside the image)
        y, x = ys + k * oy, xs + k * ox
        ok = (y >= 0) & (y < H) & (x >= 0) & (x < W)
        return np.clip(y, 0, H - 1) * W + np.clip(x, 0, W - 1), ok

    p = ys * W + xs
    z_p, d_p = zf[p], df[p]
    targets, depths = [], []
    for oy, ox in _OFFSETS:
        (q, q_ok), (b, has_before), (a, has_after) = at(1, oy, ox), at(-1, oy, ox), at(2, oy, ox)
        d_q, z_q = df[q], zf[q]
        # the pair (p, q = p + o), and the steps before p and after q along o
        jump = d_q - d_p
        before, after = d_p - df[b], df[a] - d_q
        s_before = np.where(before * jump > 0, np.abs(before), 0.0)
        s_after = np.where(after * jump > 0, np.abs(after), 0.0)
        # at the image's border the one side there is; a pair with neither: no telling a plane from a
        # step, left alone
        slope = np.minimum(np.where(has_before, s_before, s_after), np.where(has_after, s_after, s_before))
        mag = np.abs(jump)
        # the whole step, with the same direction's steps on either side (a mixed pixel at an in-between
        # depth halves a larger one, which is the split's)
        whole = mag + s_before + s_after
        step = (mag > min_step_px) & (whole <= max_step_px) & (mag > 2 * slope)
        step &= q_ok & (has_before | has_after)
        p_near = z_p < z_q
        # the farther of the two takes the nearer's depth where the nearer is the sharper
        far_at_q = step & p_near & (np.abs(d_p) < np.abs(d_q))
        far_at_p = step & ~p_near & (np.abs(d_q) < np.abs(d_p))
        targets += [p[far_at_p], q[far_at_q]]
        depths += [z_q[far_at_p], z_p[far_at_q]]
    t, zt = np.concatenate(targets), np.concatenate(depths)
    opaque = np.asarray(alpha).ravel()[t] >= OPAQUE
    t, zt = t[opaque], zt[opaque]
    if t.size == 0:
        return z, 0
    new = zf.copy()
    np.minimum.at(new, t, zt)
    changed = np.unique(t)
    return new.reshape(H, W), int(np.count_nonzero(new[changed] != zf[changed]))
