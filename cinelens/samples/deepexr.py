"""A :class:`SampleBuffer` as a deep OpenEXR file, through OpenImageIO.

Each pixel of the deep image holds the samples whose film position falls in it (pixel
``(floor(x), floor(y))``; a sample at ``-1 < x < 0`` whose offset ``1 + x`` would round in
float32 goes to pixel 0 with the negative offset ``x``, so the split stays exact). The data
window is widened past the display window (the frame) to hold the overscan margin and the
corner samples on the frame's right and bottom edges. Channels
(:data:`DEEP_CHANNELS`):

====================  ======  =====================================================
channel               type    meaning
====================  ======  =====================================================
R, G, B               float   scene-linear colour, premultiplied by A
A                     float   opacity (1: a surface; 0: a ray that hit nothing, transparent)
Z                     float   depth, mm (axial)
ZBack                 float   = Z (every sample is an opaque point: OpenEXR's "hard surface" sample)
id                    uint    surface id, stored as its 32-bit pattern (-1 = 0xFFFFFFFF)
subpixel.x/y          float   film position minus the pixel's corner, px
motion.x/y            float   film displacement from shutter open to close, px
depth.open/close      float   depth at shutter open / close, mm
weight                float   film area the sample stands for, px^2
footprint.0 .. .3     float   the film area's four quadrant squares, px (SampleBuffer.footprint)
layer                 uint    0 a first hit, k >= 1 the k-th surface hidden behind it (SampleBuffer.layer)
====================  ======  =====================================================

Files without the ``footprint`` channels (older cinelens versions) read with the default footprint (a
box of the sample's weight centred on it); files without ``layer`` read as first hits only (layer 0);
``ZBack`` is not read back (it is ``Z``).

A buffer with hidden samples (any ``layer`` > 0) is written with each pixel's samples sorted front to
back by ``Z`` (stably), as OpenEXR's deep compositing rules want; the tracer's layered buffers are already
in that order. Samples at the same film point then run first hit, hidden surfaces behind it, by depth.
A buffer of first hits only keeps its own order within a pixel (the tracer's lattice order).

Metadata (string attributes holding JSON): ``cinelens:buffer`` (raster, overscan, shutter),
``cinelens:id_to_path`` (the surface id table), ``cinelens:metadata`` (the buffer's metadata:
camera, lens, frame), plus ``cinelens:camera`` and ``cinelens:lens`` for tools.

Reading gives back the same buffer bit for bit when its samples were in pixel order (the
tracer's output order); otherwise samples come back sorted by pixel, stably.

OpenImageIO's Python ``DeepData`` has no bulk setter, only per-value calls; mapping the bound
method over whole channel lists (``map(dd.set_deep_value, ...)``) keeps the Python overhead to a
C-level loop (see docs/trace.md for timings).
"""

from __future__ import annotations

import json
import os
from collections import deque
from itertools import repeat
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import torch

from cinelens.errors import ImageReadError, SampleError
from cinelens.image.atomic import oiio_error, write_deep_atomic
from cinelens.image.io import open_image, reading
from cinelens.samples.buffer import SampleBuffer

#: Deep channel names, in file order.
DEEP_CHANNELS = (
    "R",
    "G",
    "B",
    "A",
    "Z",
    "ZBack",
    "id",
    "subpixel.x",
    "subpixel.y",
    "motion.x",
    "motion.y",
    "depth.open",
    "depth.close",
    "weight",
    "footprint.0",
    "footprint.1",
    "footprint.2",
    "footprint.3",
    "layer",
)

#: Channels a file may lack (they were added later; reading falls back to the defaults).
OPTIONAL_CHANNELS = ("ZBack", "footprint.0", "footprint.1", "footprint.2", "footprint.3", "layer")

#: Channels stored as 32-bit unsigned integers.
UINT_CHANNELS = ("id", "layer")


def _layout(buf: SampleBuffer, fx: np.ndarray) -> tuple[int, int, int, int]:
    """Data window origin and size covering every sample's pixel ``fx`` (N, 2): (x0, y0, width, height)."""
    if len(buf):
        x0 = min(0, int(fx[:, 0].min()))
        y0 = min(0, int(fx[:, 1].min()))
        x1 = max(buf.width_px, int(fx[:, 0].max()) + 1)
        y1 = max(buf.height_px, int(fx[:, 1].max()) + 1)
    else:
        x0, y0, x1, y1 = 0, 0, buf.width_px, buf.height_px
    return x0, y0, x1 - x0, y1 - y0


def write_deep_exr(path: str | os.PathLike, buf: SampleBuffer, *, compression: str = "zips") -> Path:
    """Write ``buf`` as a deep EXR (atomically).

    Parameters
    ----------
    path : path-like
        Target ``.exr``.
    buf : SampleBuffer
    compression : str
        Deep EXR compression: ``zips`` (what OpenEXR uses for deep data) or ``none``.

    Returns
    -------
    pathlib.Path
    """
    b = buf.to("cpu")
    n = len(b)
    xy = b.film_xy.numpy()
    pxy = np.floor(xy).astype(np.float32)
    sub = (xy - pxy).astype(np.float32)
    # x = floor(x) + (x - floor(x)) is exact in float32 except for tiny negative x in (-1, 0),
    # where 1 + x rounds; those samples go to pixel 0 with a negative offset x (exact).
    inexact = (pxy + sub) != xy
    pxy = np.where(inexact, np.ceil(xy), pxy).astype(np.float32)
    sub = (xy - pxy).astype(np.float32)
    if not np.array_equal(pxy + sub, xy):
        raise SampleError(f"{path}: film positions cannot be split into pixel + sub-pixel exactly")
    x0, y0, width, height = _layout(b, pxy)
    pix = (
        ((pxy[:, 1].astype(np.int64) - y0) * width + (pxy[:, 0].astype(np.int64) - x0))
        if n
        else np.zeros(0, int)
    )
    layered = bool(n) and bool((b.layer != 0).any())
    if layered:  # front to back within each pixel (stable: ties keep the buffer's order)
        order = np.argsort(b.depth.numpy(), kind="stable")
        order = order[np.argsort(pix[order], kind="stable")]
    else:
        order = np.argsort(pix, kind="stable")
    pix = pix[order]
    counts = np.bincount(pix, minlength=width * height)
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    sidx = np.arange(n) - first[pix]

    spec = oiio.ImageSpec(width, height, len(DEEP_CHANNELS), oiio.FLOAT)
    spec.x, spec.y = x0, y0
    spec.full_x, spec.full_y, spec.full_width, spec.full_height = 0, 0, b.width_px, b.height_px
    spec.channelnames = DEEP_CHANNELS
    spec.channelformats = tuple(oiio.UINT if c in UINT_CHANNELS else oiio.FLOAT for c in DEEP_CHANNELS)
    spec.alpha_channel = 3
    spec.z_channel = 4
    spec.deep = True
    spec.attribute("compression", compression)
    meta = dict(b.metadata)
    spec.attribute(
        "cinelens:buffer",
        json.dumps(
            {
                "width_px": b.width_px,
                "height_px": b.height_px,
                "overscan_px": b.overscan_px,
                "shutter": list(b.shutter),
                "samples": n,
            }
        ),
    )
    spec.attribute("cinelens:id_to_path", json.dumps({str(k): v for k, v in sorted(b.id_to_path.items())}))
    spec.attribute("cinelens:metadata", json.dumps(meta))
    for key in ("camera", "lens"):
        if key in meta:
            spec.attribute(f"cinelens:{key}", json.dumps(meta[key]))

    dd = oiio.DeepData()
    dd.init(spec)
    nz = np.nonzero(counts)[0]
    deque(map(dd.set_samples, nz.tolist(), counts[nz].tolist()), maxlen=0)
    cols = {
        "R": b.rgb[:, 0].numpy(),
        "G": b.rgb[:, 1].numpy(),
        "B": b.rgb[:, 2].numpy(),
        "A": b.alpha.numpy(),
        "Z": b.depth.numpy(),
        "ZBack": b.depth.numpy(),
        "subpixel.x": sub[:, 0],
        "subpixel.y": sub[:, 1],
        "motion.x": b.motion[:, 0].numpy(),
        "motion.y": b.motion[:, 1].numpy(),
        "depth.open": b.depth_open.numpy(),
        "depth.close": b.depth_close.numpy(),
        "weight": b.weight.numpy(),
        **{f"footprint.{q}": b.footprint[:, q].numpy() for q in range(4)},
    }
    pl, sl = pix.tolist(), sidx.tolist()
    for c, name in enumerate(DEEP_CHANNELS):
        if name in UINT_CHANNELS:
            src = b.surface_id if name == "id" else b.layer
            ids = src.numpy().astype(np.int32).view(np.uint32)[order]
            deque(map(dd.set_deep_value_uint, pl, repeat(c), sl, ids.tolist()), maxlen=0)
        else:
            vals = np.asarray(cols[name], np.float32)[order]
            deque(map(dd.set_deep_value, pl, repeat(c), sl, vals.tolist()), maxlen=0)
    return write_deep_atomic(path, spec, dd)


def read_deep_exr(path: str | os.PathLike, device: str | torch.device = "cpu") -> SampleBuffer:
    """Read a deep EXR written by :func:`write_deep_exr` back into a :class:`SampleBuffer`.

    Raises
    ------
    ImageReadError
        Missing, empty, truncated or corrupt file, or not a deep image.
    SampleError
        A deep image without the cinelens channels (the message lists what it has).
    """
    oiio, inp, p = open_image(path)
    try:
        with reading(p):
            spec = inp.spec()
            if not spec.deep:
                raise ImageReadError(
                    f"{p}: not a deep image (a flat EXR: read it with cinelens.image.read_exr)"
                )
            names = tuple(spec.channelnames)
            missing = [c for c in DEEP_CHANNELS if c not in names and c not in OPTIONAL_CHANNELS]
            if missing:
                raise SampleError(
                    f"{p}: deep image lacks the channels {', '.join(missing)}; it has {', '.join(names)}"
                )
            dd = inp.read_native_deep_image()
            if dd is None:
                raise ImageReadError(f"{p}: cannot read deep pixels: {oiio_error(inp)}")
            attrs = {a.name: a.value for a in spec.extra_attribs}
            x0, y0, width, height = spec.x, spec.y, spec.width, spec.height
            full_width, full_height = spec.full_width, spec.full_height
    finally:
        inp.close()
    try:
        info = json.loads(attrs.get("cinelens:buffer", "{}"))
        id_to_path = {int(k): v for k, v in json.loads(attrs.get("cinelens:id_to_path", "{}")).items()}
        metadata = json.loads(attrs.get("cinelens:metadata", "{}"))
    except (json.JSONDecodeError, TypeError, ValueError) as e:
        raise SampleError(f"{p}: bad cinelens metadata: {e}") from None
    npix = width * height
    counts = np.fromiter(map(dd.samples, range(npix)), dtype=np.int64, count=npix)
    n = int(counts.sum())
    pix = np.repeat(np.arange(npix), counts)
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    sidx = np.arange(n) - first[pix]
    pl, sl = pix.tolist(), sidx.tolist()
    col = {}
    for name in DEEP_CHANNELS:
        if name not in names or name == "ZBack":
            continue
        c = names.index(name)
        if name in UINT_CHANNELS:
            v = np.fromiter(map(dd.deep_value_uint, pl, repeat(c), sl), dtype=np.uint32, count=n)
            col[name] = v.view(np.int32)
        else:
            col[name] = np.fromiter(map(dd.deep_value, pl, repeat(c), sl), dtype=np.float64, count=n).astype(
                np.float32
            )
    px = (pix % width + x0).astype(np.float32)
    py = (pix // width + y0).astype(np.float32)
    film = np.stack([px + col["subpixel.x"], py + col["subpixel.y"]], -1).astype(np.float32)

    def t(a):
        return torch.as_tensor(np.ascontiguousarray(a), device=device)

    return SampleBuffer(
        film_xy=t(film),
        rgb=t(np.stack([col["R"], col["G"], col["B"]], -1)),
        depth=t(col["Z"]),
        surface_id=t(col["id"]),
        width_px=int(info.get("width_px", full_width)),
        height_px=int(info.get("height_px", full_height)),
        motion=t(np.stack([col["motion.x"], col["motion.y"]], -1)),
        depth_open=t(col["depth.open"]),
        depth_close=t(col["depth.close"]),
        weight=t(col["weight"]),
        alpha=t(np.clip(col["A"], 0.0, 1.0)),
        footprint=t(np.stack([col[f"footprint.{q}"] for q in range(4)], -1))
        if "footprint.0" in col
        else None,
        layer=t(col["layer"]) if "layer" in col else None,
        overscan_px=float(info.get("overscan_px", 0.0)),
        shutter=tuple(float(v) for v in info.get("shutter", (0.0, 0.0))),
        id_to_path=id_to_path,
        metadata=metadata,
    )
