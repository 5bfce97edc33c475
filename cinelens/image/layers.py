"""The layers of a frame EXR: one schema for ``cinelens shot render`` and ``cinelens trace``.

=====================================  ===============================================================
channels                               meaning
=====================================  ===============================================================
R, G, B                                the beauty image, scene-linear (the pin-hole image for
                                       ``cinelens trace``)
A                                      alpha (coverage); 1 for the pin-hole image
Z                                      axial depth, mm
id                                     surface id as float32 (exact below 2**24, the shot reader's id
                                       limit; -1 = miss)
motion.x, motion.y                     film displacement from shutter open to close, px
pinhole.R, pinhole.G, pinhole.B        the pin-hole image, when the beauty is the lens's
=====================================  ===============================================================

Z, id and motion come from the sample nearest each pixel centre (the tracer's AOVs).
"""

from __future__ import annotations

import numpy as np

#: Layer keys of :func:`frame_layers`, in file order (a key with commas names a layer's channels).
BEAUTY = "R,G,B"
ALPHA = "A"
DEPTH = "Z"
SURFACE_ID = "id"
MOTION = "motion.x,motion.y"
PINHOLE = "pinhole.R,pinhole.G,pinhole.B"


def frame_layers(
    beauty: np.ndarray,
    alpha: np.ndarray,
    depth: np.ndarray,
    surface_id: np.ndarray,
    motion: np.ndarray,
    pinhole: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """A frame's layers as :func:`~cinelens.image.write_exr` takes them, float32.

    Parameters
    ----------
    beauty : numpy.ndarray, (H, W, 3)
        Scene-linear RGB.
    alpha : numpy.ndarray, (H, W)
    depth : numpy.ndarray, (H, W)
        Axial depth, mm.
    surface_id : numpy.ndarray, (H, W)
        Integer surface ids (-1: miss).
    motion : numpy.ndarray, (H, W, 2)
        Film motion over the shutter, px.
    pinhole : numpy.ndarray, (H, W, 3), optional
        The pin-hole image, stored beside a beauty image that is not it.
    """
    layers = {
        BEAUTY: np.asarray(beauty, np.float32),
        ALPHA: np.asarray(alpha, np.float32),
        DEPTH: np.asarray(depth, np.float32),
        SURFACE_ID: np.asarray(surface_id).astype(np.float32),
        MOTION: np.asarray(motion, np.float32),
    }
    if pinhole is not None:
        layers[PINHOLE] = np.asarray(pinhole, np.float32)
    return layers
