"""Motion blur by stretching each sample's CoC along its film-space path (P&C 1981 §1, §5; P&C 1983).

A CoC stretched along a motion path is the CoC convolved with the path. Convolution is linear, so the
stretch is done by putting the sample's weight along its projected path: ``M`` points at the midpoints of
``M`` equal sub-intervals of the shutter, each with weight ``w / M``, at the position and depth the sample
has at that time (so the CoC, which depends on the depth, changes along the path). The accumulation then
treats these points as ordinary samples and each lands in the depth table of its own depth.

Path convention (:mod:`cinelens.samples.buffer`): at shutter time ``s`` (frames, relative to the frame)
a sample is at ``film_xy + motion * s / (close_b - open_b)``, where ``(open_b, close_b)`` is the buffer's
shutter, and its depth runs linearly from ``depth_open`` at ``open_b`` to ``depth_close`` at ``close_b``.
The exposure is the camera's shutter ``(open, close)``. A buffer without a shutter interval (0, 0) holding
motion is read as a path centred on the frame time: ``film_xy + motion * (u - 1/2)``, ``u`` in [0, 1].

The number of points is ``M = ceil(max(path length, CoC radius change) / step_px)``, at least 1. A sample
that does not move (zero motion and constant depth) gives exactly one point equal to itself, so zero
motion reproduces the static result exactly.

Only the points that can matter are made: with ``keep_box`` (the raster grown by the farthest reach of a
point's light and footprint) the part of each path inside the box is found in closed form (the path is a
segment; its points' parameters are ``(k + 1/2) / M``) and only its points are generated, each still with
weight ``w / M``. A point outside cannot reach the frame, so the image is the same, and a path of 10 000
px across a 24 px frame costs what its 24 px inside cost.
"""

from __future__ import annotations

import torch

from cinelens.budget import check_memory, format_number
from cinelens.errors import OptionError

#: Memory per point of the expanded paths while they are built (indices, times, positions, depths,
#: weights, colours, float64 temporaries), bytes: the estimate held against the memory budget.
PATH_BYTES_PER_POINT: int = 160


def path_params(shutter_buffer, shutter_camera):
    """``(s_open, s_close, b_open, b_dur, centred)`` of the path formula (module docstring), frames."""
    b_open, b_close = (float(v) for v in shutter_buffer)
    c_open, c_close = (float(v) for v in shutter_camera)
    b_dur = b_close - b_open
    if b_dur > 0:
        return c_open, c_close, b_open, b_dur, False
    dur = c_close - c_open
    return 0.0, 1.0 if dur > 0 else 0.0, 0.0, 1.0, True


def step_counts(
    motion_px,
    depth_open,
    depth_close,
    *,
    exposure_fraction: float,
    step_px: float,
    radius_px_fn=None,
    max_steps: int = 4096,
) -> torch.Tensor:
    """Points per sample: ``ceil(max(path length, |CoC radius change|) / step_px)``, in ``1 .. max_steps``."""
    length = torch.linalg.norm(motion_px.double(), dim=-1) * exposure_fraction
    if radius_px_fn is not None:
        dr = (
            radius_px_fn(depth_close.double()) - radius_px_fn(depth_open.double())
        ).abs() * exposure_fraction
        length = torch.maximum(length, dr)
    m = torch.ceil(length / step_px - 1e-9).long()
    return m.clamp(1, max_steps)


def expand_paths(
    x_px,
    y_px,
    rgb,
    depth_mm,
    weight,
    motion_px,
    depth_open,
    depth_close,
    *,
    shutter_buffer=(0.0, 0.0),
    shutter_camera=(0.0, 0.0),
    step_px: float = 0.5,
    radius_px_fn=None,
    max_steps: int = 4096,
    with_source: bool = True,
    keep_box: tuple[float, float, float, float] | None = None,
):
    """Replace each moving sample by the points of its path over the camera's shutter.

    Parameters
    ----------
    x_px, y_px : (N,) raster position at the frame time, px.
    rgb : (N, 3); depth_mm, weight : (N,)
    motion_px : (N, 2) film displacement from the buffer's shutter open to close, px.
    depth_open, depth_close : (N,) depth at the buffer's shutter open / close, mm.
    shutter_buffer, shutter_camera : (open, close), frames relative to the frame.
    step_px : float
        Largest spacing of the points along the path (and of the CoC radius change), px.
    radius_px_fn : callable, optional
        CoC radius in px as a function of depth (mm), to refine paths whose depth changes.
    keep_box : (x0, y0, x1, y1), optional
        Make only the points of the moving samples' paths inside this box, px (the module docstring).

    Returns
    -------
    x, y, rgb, depth, weight : the points, (M_total, ...) tensors; weight is ``w / M`` per point.
    src : torch.LongTensor, (M_total,), or None with ``with_source=False`` and no moving sample
        Index of the sample each point comes from.
    """
    if not step_px > 0:
        raise OptionError("motion step", step_px, "a step > 0 px")
    s_open, s_close, b_open, b_dur, centred = path_params(shutter_buffer, shutter_camera)
    dev = depth_mm.device
    n = int(depth_mm.shape[0])
    moving = None
    if s_close > s_open and n:
        moving = (motion_px != 0).any(dim=-1) | (depth_open != depth_close)
    if moving is None or not bool(moving.any()):  # every point is its sample
        return x_px, y_px, rgb, depth_mm, weight, torch.arange(n, device=dev) if with_source else None
    frac = (s_close - s_open) / b_dur
    m = step_counts(
        motion_px,
        depth_open,
        depth_close,
        exposure_fraction=frac,
        step_px=step_px,
        radius_px_fn=radius_px_fn,
        max_steps=max_steps,
    )
    m = torch.where(moving, m, torch.ones_like(m))
    params = (s_open, s_close, b_open, b_dur, centred)
    first = torch.zeros_like(m)  # each sample's first point made, and how many
    count = m
    if keep_box is not None:
        first, count = _inside(m, moving, x_px, y_px, motion_px, params, keep_box)
    total = int(count.sum())
    check_memory(
        "motion paths",
        f"the {format_number(total)} points of {n} samples' motion paths",
        PATH_BYTES_PER_POINT * total,
    )
    src = torch.repeat_interleave(torch.arange(n, device=dev), count)
    x, y, z, w = _path_points(
        src, m, first, count, moving, x_px, y_px, depth_mm, weight, motion_px, depth_open, depth_close, params
    )
    return x, y, rgb[src], z, w, src


def _position_terms(params) -> tuple[float, float]:
    """``(c0, c1)``: a point at path parameter ``t`` in (0, 1) is at ``film_xy + motion * (c0 + c1 t)``."""
    s_open, s_close, b_open, b_dur, centred = params
    c1 = (s_close - s_open) / b_dur
    c0 = (s_open - b_open) / b_dur - 0.5 if centred else s_open / b_dur
    return c0, c1


def _inside(m, moving, x_px, y_px, motion_px, params, box):
    """``(first, count)`` (N,) long: the points ``k`` in ``first .. first + count - 1`` of each moving
    sample's ``m`` are those whose position lies in ``box`` (x0, y0, x1, y1); a still sample keeps its one
    point. The segment is clipped to the box per axis (Liang-Barsky), then to the points' parameters."""
    c0, c1 = _position_terms(params)
    lo = torch.zeros(m.shape, dtype=torch.float64, device=m.device)
    hi = torch.ones_like(lo)
    for p0, d, a, b in ((x_px, motion_px[:, 0], box[0], box[2]), (y_px, motion_px[:, 1], box[1], box[3])):
        p0, d = p0.double(), d.double()
        base, rate = p0 + d * c0, d * c1  # position = base + rate * t
        flat = rate == 0
        safe = torch.where(flat, torch.ones_like(rate), rate)
        t_a, t_b = (a - base) / safe, (b - base) / safe
        inside = (base >= a) & (base <= b)
        lo = torch.where(
            flat, torch.where(inside, lo, torch.ones_like(lo)), torch.maximum(lo, torch.minimum(t_a, t_b))
        )
        hi = torch.where(
            flat, torch.where(inside, hi, torch.zeros_like(hi)), torch.minimum(hi, torch.maximum(t_a, t_b))
        )
    md = m.double()
    k_lo = torch.ceil(lo * md - 0.5 - 1e-9).clamp(min=0)
    k_hi = torch.floor(hi * md - 0.5 + 1e-9).clamp(max=md - 1)
    count = torch.where(moving, (k_hi - k_lo + 1).clamp(min=0).long(), torch.ones_like(m))
    first = torch.where(moving, k_lo.long(), torch.zeros_like(m))
    return first, count


#: Path points made at a time (bounds the float64 temporaries of :func:`_path_points`: ~30 per point).
PATH_CHUNK = 1 << 20


def _path_points(
    src, m, first, count, moving, x_px, y_px, depth_mm, weight, motion_px, depth_open, depth_close, params
):
    """The points of the paths, float64: each sample ``src`` (M_total,) at the midpoints of its ``m`` equal
    sub-intervals of the camera's shutter (:func:`path_params`' ``params``), its depth interpolated from
    shutter open to close and its weight shared equally; a still sample is its one point. Of each path
    only its points ``first .. first + count - 1`` are made (all of them without a box). Made
    :data:`PATH_CHUNK` points at a time into the outputs. Returns ``(x, y, depth, weight)``."""
    s_open, s_close, b_open, b_dur, centred = params
    dev = src.device
    total = int(src.shape[0])
    start = torch.cumsum(count, 0) - count
    x, y, z, w = (torch.empty(total, dtype=torch.float64, device=dev) for _ in range(4))
    for a in range(0, total, PATH_CHUNK):
        b = min(a + PATH_CHUNK, total)
        sc = src[a:b]
        k = torch.arange(a, b, device=dev) - start[sc] + first[sc]
        mm = m[sc].double()
        s = s_open + (k.double() + 0.5) / mm * (s_close - s_open)  # midpoints of M equal sub-intervals
        u = (s - b_open) / b_dur  # 0 at the buffer's shutter open, 1 at its close
        u_pos = u - 0.5 if centred else s / b_dur
        mv = motion_px[sc].double()
        still = ~moving[sc]
        x0, y0 = x_px[sc].double(), y_px[sc].double()
        x[a:b] = torch.where(still, x0, x0 + mv[:, 0] * u_pos)
        y[a:b] = torch.where(still, y0, y0 + mv[:, 1] * u_pos)
        z0, z1 = depth_open[sc].double(), depth_close[sc].double()
        z[a:b] = torch.where(still, depth_mm[sc].double(), z0 + (z1 - z0) * u)
        w0 = weight[sc].double()
        w[a:b] = torch.where(still, w0, w0 / mm)
    return x, y, z, w
