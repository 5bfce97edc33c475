"""A focused frame as a standard deep OpenEXR: one sample per layer of the layered composite per pixel.

``cinelens focus --deep-out FILE.exr`` writes, beside the flat output, a deep scanline EXR that any
compositor reads (Nuke, Houdini, OpenImageIO): per pixel one point sample per layer that adds anything to
it (:mod:`cinelens.focus.deep_layers`), sorted front to back, with the channels

=====  =======  ===============================================================
R,G,B  float    scene-linear colour, premultiplied by A
A      float    the layer's alpha at the pixel
Z      float    the layer's depth, mm (its pin-hole mean depth, pushed out where it is blurred)
ZBack  float    = Z (point samples: OpenEXR's "hard surface" samples)
=====  =======  ===============================================================

Flattening it by OpenEXR's rules ("Interpreting OpenEXR Deep Pixels": front-to-back "over" of the sorted
samples; OpenImageIO's ``ImageBufAlgo.flatten``) gives the flat output to float32 rounding. The header
carries the flat output's ``cinelens:*`` metadata, ``cinelens:depth_units = "mm"`` (so ``cinelens focus``
and other tools read ``Z`` as millimetres) and ``cinelens:deep_output`` (layers, samples). The file is
written atomically (:mod:`cinelens.image.atomic`).

OpenImageIO's Python ``DeepData`` has only per-value setters; mapping the bound method over whole channel
lists keeps the loop at C level (as :mod:`cinelens.samples.deepexr` does).
"""

from __future__ import annotations

import os
from collections import deque
from itertools import repeat
from pathlib import Path
from typing import Any

import numpy as np
import OpenImageIO as oiio

from cinelens.image.atomic import write_deep_atomic
from cinelens.image.io import PREMULTIPLIED, set_metadata

#: The deep output's channels, in file order.
DEEP_OUT_CHANNELS = ("R", "G", "B", "A", "Z", "ZBack")


def write_deep_layers(
    path: str | os.PathLike,
    deep,
    metadata: dict[str, Any] | None = None,
    *,
    compression: str = "zips",
) -> Path:
    """Write ``deep`` (:func:`cinelens.focus.deep_layers.deep_layers`) as a deep scanline EXR, atomically.

    Parameters
    ----------
    path : path-like
        Target ``.exr``.
    deep : cinelens.focus.deep_layers.DeepLayers
        The samples, sorted front to back within each pixel (numpy: ``width``, ``height``, ``pixel`` (N,),
        ``rgba`` (N, 4) premultiplied, ``depth`` (N,) mm, ``layer`` (N,), ``counts`` (H * W,)).
    metadata : dict, optional
        Stored as the flat output's are (``cinelens:<key>``; standard attributes as given); the depth unit,
        the premultiplied flag and a ``deep_output`` record are added.
    compression : str
        ``zips`` (what OpenEXR uses for deep data) or ``none``.

    Raises
    ------
    ImageIOError
        ``<path>: cannot write: <reason>`` (the folder, the disk, OpenImageIO); nothing is left under
        ``path``.
    """
    W, H = int(deep.width), int(deep.height)
    counts = deep.counts
    spec = oiio.ImageSpec(W, H, len(DEEP_OUT_CHANNELS), oiio.FLOAT)
    spec.channelnames = DEEP_OUT_CHANNELS
    spec.alpha_channel = 3
    spec.z_channel = 4
    spec.deep = True
    spec.attribute("compression", compression)
    meta = dict(metadata or {})
    meta[PREMULTIPLIED] = True
    meta["depth_units"] = "mm"
    meta["deep_output"] = {
        "layers": int(deep.layer.max()) + 1 if len(deep) else 0,
        "samples": len(deep),
        "max_samples_per_pixel": int(counts.max()) if counts.size else 0,
        "empty_pixels": int((counts == 0).sum()),
    }
    set_metadata(spec, meta)

    dd = oiio.DeepData()
    dd.init(spec)
    nz = np.flatnonzero(counts)
    deque(map(dd.set_samples, nz.tolist(), counts[nz].tolist()), maxlen=0)
    pix = deep.pixel
    first = np.cumsum(counts) - counts
    sidx = np.arange(len(deep)) - first[pix]
    pl, sl = pix.tolist(), sidx.tolist()
    rgba = np.asarray(deep.rgba, np.float32)
    z = np.asarray(deep.depth, np.float32)
    cols = (rgba[:, 0], rgba[:, 1], rgba[:, 2], rgba[:, 3], z, z)
    for c, vals in enumerate(cols):
        deque(map(dd.set_deep_value, pl, repeat(c), sl, vals.tolist()), maxlen=0)
    return write_deep_atomic(path, spec, dd)
