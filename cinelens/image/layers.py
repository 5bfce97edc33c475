"""The layers of a frame EXR: one schema for ``cinelens shot render`` and ``cinelens trace``.

=====================================  ===============================================================
channels                               meaning
=====================================  ===============================================================
R, G, B                                the beauty image, scene-linear (the pin-hole image for
                                       ``cinelens trace``)
A                                      alpha (coverage); 1 for the pin-hole image
Z                                      axial depth in the shot's **scene units** (the unit is the
                                       ``cinelens:depth_units`` attribute), as renderers write it
depth.mm                               the same depth in millimetres (cinelens's unit; the ``Z`` of
                                       earlier versions)
id                                     surface id as float32 (exact below 2**24, the shot reader's id
                                       limit; -1 = miss)
motion.x, motion.y                     film displacement from shutter open to close, px (+y down)
forward.u, forward.v                   the same motion as Nuke's VectorBlur reads it: px per frame,
                                       +u right, **+v up** (Nuke's origin is the bottom-left corner)
CryptoObject00 .. 02 (.R .G .B .A)     Cryptomatte of the surfaces' prim paths, 6 ranks
                                       (:mod:`cinelens.image.cryptomatte`), when samples are given
pinhole.R, pinhole.G, pinhole.B        the pin-hole image, when the beauty is the lens's
=====================================  ===============================================================

Z, id and motion come from the sample nearest each pixel centre (the tracer's AOVs); Cryptomatte
from all the samples in the pixel.

``forward`` is ``motion`` over the shutter's length: ``forward.u = motion.x / (close - open)``,
``forward.v = -motion.y / (close - open)``. The tracer's motion is linear over the shutter, so
this is the displacement to the next frame, which is what Nuke's ``forward`` layer holds (The
Foundry's Ocula / VectorGenerator docs: forward vectors map a pixel of this frame to the next
one; the NDK Developer Guide, "Coordinate System": pixel coordinates with 0,0 the lower left,
hence +v up). With the shutter closed (open = close) there is no motion data and forward is 0.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cinelens.image import cryptomatte
from cinelens.image.depth_units import unit_name
from cinelens.image.exr_header import standard_attributes, string_attributes

#: Layer keys of :func:`frame_layers`, in file order (a key with commas names a layer's channels).
BEAUTY = "R,G,B"
ALPHA = "A"
DEPTH = "Z"
DEPTH_MM = "depth.mm"
SURFACE_ID = "id"
MOTION = "motion.x,motion.y"
FORWARD = "forward.u,forward.v"
PINHOLE = "pinhole.R,pinhole.G,pinhole.B"


def _numpy(a: Any) -> np.ndarray:
    """A numpy array from an array or a (CPU or GPU) torch tensor, without importing torch."""
    if hasattr(a, "detach"):
        a = a.detach().cpu().numpy()
    return np.asarray(a)


def forward_vectors(motion: np.ndarray, shutter: tuple[float, float]) -> np.ndarray:
    """Nuke's forward motion, px per frame, +v up, (H, W, 2), from the film motion over the shutter.

    ``motion`` (H, W, 2) is the displacement from shutter open to close in raster px (+y down);
    ``shutter`` is (open, close) in frames. Zero when the shutter is closed.
    """
    m = np.asarray(motion, np.float32)
    length = float(shutter[1]) - float(shutter[0])
    if not length > 0:
        return np.zeros_like(m)
    return np.stack([m[..., 0] / length, -m[..., 1] / length], -1).astype(np.float32)


def samples_cryptomatte(samples: Any, ranks: int = cryptomatte.DEFAULT_RANKS) -> cryptomatte.Cryptomatte:
    """The Cryptomatte of a frame's point samples (a :class:`~cinelens.samples.SampleBuffer`:
    ``film_xy``, ``weight``, ``surface_id``, ``width_px``, ``height_px``, ``id_to_path``; its first hits
    only, where it has a ``layer``: a hidden sample is not seen through the pin-hole)."""
    layer = getattr(samples, "layer", None)
    first = slice(None) if layer is None else _numpy(layer) == 0
    return cryptomatte.encode(
        _numpy(samples.film_xy)[first],
        _numpy(samples.weight)[first],
        _numpy(samples.surface_id)[first],
        int(samples.width_px),
        int(samples.height_px),
        dict(samples.id_to_path),
        ranks=ranks,
    )


def frame_layers(
    beauty: np.ndarray,
    alpha: np.ndarray,
    depth: np.ndarray,
    surface_id: np.ndarray,
    motion: np.ndarray,
    pinhole: np.ndarray | None = None,
    *,
    mm_per_unit: float = 1.0,
    shutter: tuple[float, float] = (0.0, 0.0),
    crypto: cryptomatte.Cryptomatte | None = None,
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
    mm_per_unit : float
        Millimetres per scene unit: ``Z`` is ``depth / mm_per_unit``.
    shutter : (float, float)
        Shutter open / close, frames relative to the frame (for ``forward.u/v``).
    crypto : Cryptomatte, optional
        The frame's Cryptomatte (:func:`samples_cryptomatte`); its header goes in through
        :func:`frame_metadata`.
    """
    depth_mm = np.asarray(depth, np.float32)
    layers = {
        BEAUTY: np.asarray(beauty, np.float32),
        ALPHA: np.asarray(alpha, np.float32),
        DEPTH: (depth_mm.astype(np.float64) / float(mm_per_unit)).astype(np.float32),
        DEPTH_MM: depth_mm,
        SURFACE_ID: np.asarray(surface_id).astype(np.float32),
        MOTION: np.asarray(motion, np.float32),
        FORWARD: forward_vectors(motion, shutter),
    }
    if crypto is not None:
        layers.update(crypto.layers())
    if pinhole is not None:
        layers[PINHOLE] = np.asarray(pinhole, np.float32)
    return layers


def frame_metadata(
    *, mm_per_unit: float = 1.0, crypto: cryptomatte.Cryptomatte | None = None
) -> dict[str, Any]:
    """The header entries that go with :func:`frame_layers`: the depth unit and the Cryptomatte header.

    ``depth_units`` names ``Z``'s unit (``mm``, ``cm``, ``m``, ``in``, ``ft``, or ``"<n> mm"``)
    and ``mm_per_unit`` gives it as a number (stored as ``cinelens:`` attributes).
    """
    meta: dict[str, Any] = {"depth_units": unit_name(float(mm_per_unit)), "mm_per_unit": float(mm_per_unit)}
    if crypto is not None:
        meta.update(string_attributes(crypto.header()))
    return meta


def conventions(
    samples: Any, camera: Any = None, *, mm_per_unit: float = 1.0, fps: float | None = None
) -> tuple[dict[str, Any], dict[str, Any]]:
    """What a frame EXR carries besides cinelens's own layers, as compositing tools expect it.

    Parameters
    ----------
    samples : SampleBuffer
        The frame's point samples (for the Cryptomatte and the shutter).
    camera : Camera, optional
        The frame's camera: the standard OpenEXR attributes (:mod:`cinelens.image.exr_header`).
    mm_per_unit : float
        Millimetres per scene unit of the shot.
    fps : float, optional
        The shot's frame rate (``framesPerSecond``).

    Returns
    -------
    (dict, dict)
        Keyword arguments for :func:`frame_layers` (``mm_per_unit``, ``shutter``, ``crypto``) and
        the header entries (:func:`frame_metadata` plus the standard attributes).
    """
    mpu = float(mm_per_unit)
    crypto = samples_cryptomatte(samples)
    shutter = (float(samples.shutter[0]), float(samples.shutter[1]))
    meta = frame_metadata(mm_per_unit=mpu, crypto=crypto)
    if camera is not None:
        meta.update(standard_attributes(camera, mm_per_unit=mpu, fps=fps))
    return {"mm_per_unit": mpu, "shutter": shutter, "crypto": crypto}, meta
