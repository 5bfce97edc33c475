"""Any renderer's flat image (RGB(A) + Z) as focus-processor input.

Every pixel becomes a sample at its centre standing for the pixel (weight 1 px^2, footprint 0.5 px on
every side), with three corrections that a flat image needs to blur like a render through a lens:

* **Beyond the border** the image is extended by edge replication (as compositors extend an image) by the
  largest CoC radius + half the longest motion path + :data:`BORDER_MARGIN_PX` (at most the image's larger
  side), so that the blurred frame's edges are covered as its middle is: an opaque image stays opaque to
  its edges. The extra samples lie
  outside the frame; the focus processor clips them.
* **Mixed pixels** on depth discontinuities are split into their two surfaces or given the other
  surface's depth (:mod:`cinelens.focus.edge_pixels`); before that, on steps of a few pixels' blur the
  farther side's pixels behind a sharper occluder take its depth (:mod:`cinelens.focus.edge_guard`).
* **Far background.** Depths at or beyond :func:`far_depth_mm` (``inf``, Blender's no-hit 1e10, any very
  large value) are put at that depth: a finite depth whose CoC equals infinity's within
  :data:`FAR_TOLERANCE_PX`.

An A channel means premultiplied RGB (OpenEXR's convention); it becomes the samples' alpha with their
premultiplied RGB, and where A is 0 the sample is transparent (alpha 0, RGB 0). (The layered composite
takes a fractional alpha as the coverage it is: :mod:`cinelens.samples.coverage`.)
"""

from __future__ import annotations

import math

import numpy as np
import torch

from cinelens.errors import LensError, SampleError
from cinelens.focus.edge_guard import sharp_side_depths
from cinelens.focus.edge_pixels import EDGE_COC_PX, EdgeSplit, split_edge_pixels
from cinelens.optics.thin_lens import DEFAULT_FILM
from cinelens.samples.buffer import SampleBuffer

#: A depth's CoC radius is within this of infinity's beyond :func:`far_depth_mm`, px.
FAR_TOLERANCE_PX: float = 0.01
#: Border extension beyond the largest CoC radius (and half the longest motion path), px.
BORDER_MARGIN_PX: int = 2
#: A values this far outside [0, 1] are file rounding (clipped); farther is an error.
ALPHA_TOLERANCE: float = 1e-3


def far_depth_mm(camera, film: str = DEFAULT_FILM, tolerance_px: float = FAR_TOLERANCE_PX) -> float:
    """The far-background depth: beyond it the CoC radius equals infinity's within ``tolerance_px``.

    The CoC radius on a film at distance V behind a lens of diameter A focused at U is
    ``r(z) = (A/2) V |1/U - 1/z|`` (eq. (8) / 2), in px divided by the pixel pitch p. So
    ``|r(z) - r(inf)| <= K / z`` with ``K = A V / (2 p)`` (:meth:`~cinelens.camera.Lens.coc_scale_px`),
    and ``z_far = K / tolerance_px``. It is at least 100 times the focus distance and the focal length, so
    that no surface in front of it is moved (a pinhole, K = 0: every depth has the same, zero, CoC).
    Returns mm.
    """
    lens = camera.lens
    k_px = lens.coc_scale_px(camera.filmback, film)
    return float(max(k_px / tolerance_px, 100.0 * lens.focus_distance_mm, 100.0 * lens.focal_length_mm))


def defocus_px(depth_mm, camera, film: str = DEFAULT_FILM) -> np.ndarray:
    """Signed CoC radius of ``depth_mm`` (any shape, mm) through ``camera``, px, float64 numpy
    (:meth:`cinelens.camera.Lens.signed_coc_radius_px`: eq. (8) / 2 without the absolute value).

    Negative in front of the focus distance, positive behind; increasing with depth.
    """
    z = np.asarray(depth_mm, dtype=np.float64)
    return camera.lens.signed_coc_radius_px(z, camera.filmback, film)


def border_px(depth_mm, camera, film: str = DEFAULT_FILM, motion_px=None) -> int:
    """How far the image is extended beyond its border: the largest CoC radius, half the longest motion path
    (paths are centred on their pixel) and :data:`BORDER_MARGIN_PX`, px (an integer)."""
    d = defocus_px(np.array([np.min(depth_mm), np.max(depth_mm)]), camera, film)
    r = float(np.abs(d).max())
    if camera.lens.is_pinhole:
        r = 0.0
    if motion_px is not None and np.size(motion_px):
        m = np.asarray(motion_px, dtype=np.float64).reshape(-1, 2)
        r += 0.5 * float(np.sqrt((m * m).sum(axis=1)).max())
    return int(math.ceil(r)) + BORDER_MARGIN_PX


def samples_from_image(
    rgb,
    depth_mm,
    *,
    alpha=None,
    motion_px=None,
    camera=None,
    film: str = DEFAULT_FILM,
    extend: bool = True,
    split_edges: bool = True,
    guard_edges: bool = True,
    edge_threshold_px: float = EDGE_COC_PX,
    source: str = "image",
    depth_channel: str = "Z",
    alpha_channel: str = "A",
    focal_length_mm: float | None = None,
    device="cpu",
):
    """A SampleBuffer from a flat image (any renderer's beauty + Z, with or without A).

    Parameters
    ----------
    rgb : array, (H, W, 3) scene-linear; premultiplied by ``alpha`` when it is given
    depth_mm : array, (H, W), mm (already converted from the file's units); ``inf`` and very large values
        are the far background (:func:`far_depth_mm`)
    alpha : array, (H, W), optional
        The file's A channel, in [0, 1]. None: opaque.
    motion_px : array, (H, W, 2), optional
        Film displacement over the shutter interval, px, +y down; the path is centred on the pixel
        (buffer shutter (-0.5, 0.5) frames), as renderers' vector passes are.
    camera : Camera, optional
        The lens and filmback the image will be focused through: they set the far depth, the border
        extension and which depth steps are discontinuities. Without it: one sample per pixel, no
        extension, no split, and infinite depths are an error.
    film : {"fixed-fov", "paper"}
        The film convention of the focus processor (the CoC's scale).
    extend, split_edges : bool
        The border extension and the mixed-pixel split (module notes); both need ``camera``.
    guard_edges : bool
        A sharp occluder's silhouette over a background blurred by a few pixels at most
        (:data:`~cinelens.focus.edge_guard.GUARD_MAX_PX`): the background's pixels on the step take the
        occluder's depth (:mod:`cinelens.focus.edge_guard`), before the split; needs ``camera``.
    edge_threshold_px : float
        CoC-radius difference that makes a depth step a discontinuity, px.
    source, depth_channel, alpha_channel : str
        Named in error messages (file name, channels).
    focal_length_mm : float, optional
        Depths inside it are an error (default: the camera's focal length).

    Returns
    -------
    SampleBuffer
        One sample per pixel of the extended image, row by row (frame pixel ``(x, y)`` at
        ``(x + 0.5, y + 0.5)``; the extension's ``border_px`` beyond the frame), then the far parts of split
        pixels. ``metadata``: ``source``, ``border_px``, ``far_depth_mm``,
        ``split_pixels``, ``reassigned_pixels``, ``sky_edge_pixels``, ``guarded_pixels``.

    Raises
    ------
    SampleError
        NaN, negative or zero depths, NaN/inf colours or motion, A outside [0, 1] or NaN: how many pixels
        and the first one.
    LensError
        Depths inside the focal length.
    """
    rgb = np.asarray(rgb, dtype=np.float32)
    z = np.asarray(depth_mm, dtype=np.float64)
    h, w = z.shape
    if focal_length_mm is None and camera is not None:
        focal_length_mm = camera.lens.focal_length_mm
    names = (source, depth_channel, alpha_channel)
    a, m = _checked_pixels(rgb, z, alpha, motion_px, focal_length_mm, names)
    meta = {"source": source}
    z = _far_background(z, camera, film, meta, names)
    z, n_sky = _sky_edge_depths(z, a, meta.get("far_depth_mm"))
    meta["sky_edge_pixels"] = n_sky
    rgba = np.concatenate([rgb, a[..., None]], axis=-1)
    rgba[a <= 0] = 0.0  # transparent: no light
    pad = border_px(z, camera, film, m) if (camera is not None and extend) else 0
    # At most the image's larger side (at most 9 x its pixels): a blur wider than the image gets the
    # image's own extent of replication, and one too wide to render is the processor's to refuse (it
    # estimates the PSF bank and its memory before building anything).
    pad = min(pad, max(h, w))
    meta["guarded_pixels"] = 0
    if camera is not None and guard_edges and not camera.lens.is_pinhole:
        # (on the frame: the extension replicates the guarded depths)
        z, meta["guarded_pixels"] = sharp_side_depths(z, defocus_px(z, camera, film), a)
    es = None
    if camera is not None and split_edges and not camera.lens.is_pinhole:
        # On the frame, then replicated with it (the extension's flat copy of a slope is no edge).
        es = _replicate(split_edge_pixels(rgba, z, defocus_px(z, camera, film), edge_threshold_px), h, w, pad)
    z, rgba, m = _extended(z, rgba, m, pad)
    xy, col, depth, weight, mv, n_split, n_moved = _sample_arrays(z, rgba, m, es, pad)
    meta.update(border_px=pad, split_pixels=n_split, reassigned_pixels=n_moved)
    return _buffer(xy, col, depth, weight, mv, w, h, pad, meta, device)


def _refuse(source: str, n_px: int, mask: np.ndarray, what: str, cls=SampleError):
    """Raise ``cls``: how many of the image's ``n_px`` pixels ``mask`` (H, W) bool marks as having
    ``what``, and the first of them (row by row)."""
    ys, xs = np.nonzero(mask)
    raise cls(
        f"{source}: {int(mask.sum())} of {n_px} pixels have {what} (first at x={int(xs[0])}, y={int(ys[0])})"
    )


def _checked_pixels(rgb, z, alpha, motion_px, focal_length_mm, names):
    """``(a, m)``: the alpha (H, W) float32 in [0, 1] (ones without ``alpha``) and the motion (H, W, 2)
    float32 px (None without ``motion_px``), after refusing (:func:`_refuse`) a NaN, negative or zero depth
    in ``z`` (H, W) mm, one inside ``focal_length_mm`` (None: no bound), a NaN/inf colour in ``rgb``
    (H, W, 3), an A outside [0, 1] (beyond :data:`ALPHA_TOLERANCE`) or NaN, and a NaN/inf motion vector.
    ``names``: the source, depth channel and alpha channel, for the messages."""
    source, depth_channel, alpha_channel = names
    h, w = z.shape
    if np.isnan(z).any():
        _refuse(source, h * w, np.isnan(z), f"NaN depth in channel {depth_channel!r}")
    if (z <= 0).any():
        _refuse(source, h * w, z <= 0, f"negative or zero depth in channel {depth_channel!r}")
    if focal_length_mm is not None and (z <= focal_length_mm).any():
        _refuse(
            source,
            h * w,
            z <= focal_length_mm,
            f"a depth inside the focal length {focal_length_mm:g} mm in channel {depth_channel!r}",
            LensError,
        )
    if not np.isfinite(rgb).all():
        _refuse(source, h * w, ~np.isfinite(rgb).all(axis=-1), "NaN or infinite colour values")
    if alpha is None:
        a = np.ones((h, w), np.float32)
    else:
        a = np.asarray(alpha, dtype=np.float32)
        bad = ~((a >= -ALPHA_TOLERANCE) & (a <= 1 + ALPHA_TOLERANCE))  # NaN included
        if bad.any():
            _refuse(source, h * w, bad, f"NaN or values outside [0, 1] in channel {alpha_channel!r}")
        a = np.clip(a, 0.0, 1.0)
    m = None
    if motion_px is not None:
        m = np.asarray(motion_px, dtype=np.float32).reshape(h, w, 2)
        if not np.isfinite(m).all():
            _refuse(source, h * w, ~np.isfinite(m).all(axis=-1), "NaN or infinite motion vectors")
    return a, m


def _far_background(z, camera, film: str, meta: dict, names) -> np.ndarray:
    """``z`` (H, W) mm with the far background put at :func:`far_depth_mm` (recorded in ``meta``); without
    a camera, ``z`` as it is, and an infinite depth is refused (``names`` as :func:`_checked_pixels`')."""
    source, depth_channel, _ = names
    if camera is not None:
        z_far = far_depth_mm(camera, film)
        z = np.minimum(z, z_far)
        meta["far_depth_mm"] = z_far
    elif not np.isfinite(z).all():
        _refuse(
            source,
            z.shape[0] * z.shape[1],
            ~np.isfinite(z),
            f"infinite depth in channel {depth_channel!r} (no camera to place it)",
        )
    return z


def _sky_edge_depths(z, a, z_far: float | None):
    """``(z, n)``: a pixel that something covers in part (0 < A < 1) but whose depth is the far background
    (its centre ray missed: an antialiased silhouette against an empty sky) takes the nearest depth of its
    eight neighbours that are covered and nearer (the surface that covers part of it lies there); ``n``
    such pixels. A pixel with no such neighbour (the edge of a far object, a star) keeps its depth, and so
    does a covered one (A = 1: a far surface, a mountain beside a near tree). Without a camera (no far
    depth), ``z`` as it is."""
    if z_far is None:
        return z, 0
    sky = (a > 0) & (a < 1) & (z >= z_far)
    if not sky.any():
        return z, 0
    near = np.where((a > 0) & (z < z_far), z, np.inf)
    padded = np.pad(near, 1, constant_values=np.inf)
    h, w = z.shape
    around = np.min(
        [padded[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w] for dy in (-1, 0, 1) for dx in (-1, 0, 1)], axis=0
    )
    fix = sky & np.isfinite(around)
    if not fix.any():
        return z, 0
    z = z.copy()
    z[fix] = around[fix]
    return z, int(fix.sum())


def _extended(z, rgba, m, pad: int):
    """``(z, rgba, m)`` — (H, W) mm, (H, W, 4), (H, W, 2) px or None — extended by ``pad`` px on every
    side by edge replication."""
    if pad:
        z = np.pad(z, pad, mode="edge")
        rgba = np.pad(rgba, ((pad, pad), (pad, pad), (0, 0)), mode="edge")
        m = np.pad(m, ((pad, pad), (pad, pad), (0, 0)), mode="edge") if m is not None else None
    return z, rgba, m


def _sample_arrays(z, rgba, m, es: EdgeSplit | None, pad: int):
    """The samples of the extended image: its pixels row by row, then the far parts of split pixels.

    ``z`` (H, W) mm, ``rgba`` (H, W, 4), ``m`` (H, W, 2) px or None: the extended image (``pad`` px
    beyond the frame on every side); ``es``: its split and reassigned pixels, or None. Returns ``(xy, col,
    depth, weight, mv, n_split, n_moved)``: film positions (N, 2) float32 px, RGBA (N, 4) float32,
    depths (N,) float64 mm, weights (N,) float32 px^2, motion (N, 2) float32 px or None, and how many
    pixels were split and reassigned.
    """
    H, W = z.shape
    k = es.index if es is not None else np.zeros(0, np.int64)
    two = es.split if es is not None else np.zeros(0, bool)
    far = k[two]
    n_px = H * W
    n = n_px + len(far)
    xy = np.empty((n, 2), np.float32)
    xy[:n_px, 0] = np.tile(np.arange(W, dtype=np.float32) - (pad - 0.5), H)
    xy[:n_px, 1] = np.repeat(np.arange(H, dtype=np.float32) - (pad - 0.5), W)
    xy[n_px:] = xy[far]
    col = np.empty((n, 4), np.float32)
    col[:n_px] = rgba.reshape(-1, 4)
    depth = np.empty(n, np.float64)
    depth[:n_px] = z.ravel()
    weight = np.ones(n, np.float32)
    mv = None
    if m is not None:
        mv = np.empty((n, 2), np.float32)
        mv[:n_px] = m.reshape(-1, 2)
        mv[n_px:] = mv[far]
    n_split = n_moved = 0
    if es is not None:
        near = two | (es.coverage >= 0.5)  # one sample: the side the whole pixel is on
        # The near part (or the one surface) in the pixel's own sample ...
        col[k] = np.where(near[:, None], es.near_rgba, es.far_rgba)
        depth[k] = np.where(near, es.near_depth_mm, es.far_depth_mm)
        weight[k] = np.where(two, es.coverage, 1.0)
        # ... and the far part of a split pixel as a second sample with the same footprint.
        col[n_px:] = es.far_rgba[two]
        depth[n_px:] = es.far_depth_mm[two]
        weight[n_px:] = 1.0 - es.coverage[two]
        n_split = int(two.sum())
        n_moved = len(k) - n_split
    return xy, col, depth, weight, mv, n_split, n_moved


def _buffer(xy, col, depth, weight, mv, w: int, h: int, pad: int, meta: dict, device) -> SampleBuffer:
    """The SampleBuffer of :func:`_sample_arrays`' arrays on ``device``: a (w, h) px frame with ``pad``
    px of overscan, footprints 0.5 px on every side, shutter (-0.5, 0.5) frames with motion."""
    n = len(depth)
    tensor = lambda v, dt=torch.float32: torch.as_tensor(np.ascontiguousarray(v), dtype=dt, device=device)  # noqa: E731
    alpha_s = col[:, 3]
    return SampleBuffer(
        film_xy=tensor(xy),
        rgb=tensor(col[:, :3]),
        depth=tensor(depth),
        surface_id=tensor(np.where(alpha_s > 0, 0, -1), torch.int32),
        width_px=w,
        height_px=h,
        motion=tensor(mv) if mv is not None else None,
        weight=tensor(weight),
        alpha=tensor(alpha_s),
        footprint=torch.full((n, 4), 0.5, dtype=torch.float32, device=device),
        overscan_px=float(pad),
        shutter=(-0.5, 0.5) if mv is not None else (0.0, 0.0),
        metadata=meta,
    )


def _replicate(es: EdgeSplit, h: int, w: int, pad: int) -> EdgeSplit:
    """``es`` of an (h, w) image on the image extended by ``pad`` px by edge replication."""
    if not pad or not len(es):
        return es
    lut = np.full(h * w, -1, np.int64)
    lut[es.index] = np.arange(len(es))
    ys = np.clip(np.arange(h + 2 * pad) - pad, 0, h - 1)
    xs = np.clip(np.arange(w + 2 * pad) - pad, 0, w - 1)
    j = lut[(ys[:, None] * w + xs[None, :]).ravel()]
    k = np.flatnonzero(j >= 0)
    j = j[k]
    return EdgeSplit(
        k, es.coverage[j], es.near_rgba[j], es.far_rgba[j], es.near_depth_mm[j], es.far_depth_mm[j]
    )
