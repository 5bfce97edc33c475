"""The standard OpenEXR header attributes of a frame, from its camera and the shot.

OpenEXR's standard attributes (openexr.com, *Standard Attributes* and the *Technical
Introduction*, "Projection, Camera Coordinate System and Screen Window"), written through
OpenImageIO under the names OpenImageIO maps to them (checked on the file by reading the EXR
header itself, ``tests/test_exr_conventions.py``):

====================  ==========  ===========================================================
EXR attribute         type        value
====================  ==========  ===========================================================
worldToCamera         m44f        world -> OpenEXR camera space: left-handed, +x right, +y
                                  up, +z the view direction (USD camera space with z
                                  flipped), world in **scene units**
worldToNDC            m44f        world -> NDC: ``(X, Y, Z, W) = (p, 1) M``, ``x = X / W``,
                                  ``y = Y / W``; (0, 0) the top-left and (1, 1) the bottom-right
                                  corner of the display window; ``Z / W`` = 1 / depth
                                  (scene units^-1)
framesPerSecond       rational    the shot's ``framesPerSecond`` (NTSC rates as n*1000/1001)
chromaticities        chromat.    Rec.709 / sRGB primaries, D65 white (IEC 61966-2-1)
screenWindowWidth     float       gate width / focal length: the display window's width on
                                  the z = 1 plane
screenWindowCenter    v2f         gate offset / focal length (0, 0 for a centred gate)
pixelAspectRatio      float       the gate's pixel pitch x / y
====================  ==========  ===========================================================

OpenEXR matrices act on **row** vectors (``p' = p M``, Imath's convention): each matrix here is
the transpose of its column-vector form. cinelens's cameras are in millimetres and USD camera
space (right-handed, looking down -z, :mod:`cinelens.camera.camera`); the conversion to scene
units is ``D^-1 M D`` with ``D = diag(mm_per_unit, mm_per_unit, mm_per_unit, 1)``.
"""

from __future__ import annotations

from fractions import Fraction
from typing import Any, NamedTuple

import numpy as np

from cinelens.camera.camera import Camera

#: Rec.709 / sRGB primaries and the D65 white point, CIE 1931 xy (ITU-R BT.709-6, IEC 61966-2-1).
REC709_CHROMATICITIES = (0.64, 0.33, 0.30, 0.60, 0.15, 0.06, 0.3127, 0.3290)


class ExrAttribute(NamedTuple):
    """A header attribute written under its own name with an OpenImageIO type (``"matrix"``,
    ``"rational2i"``, ``"float[8]"``, ``"string"``...) rather than as ``cinelens:<key>``."""

    type: str
    value: Any


def frames_per_second(fps: float) -> tuple[int, int]:
    """The frame rate as a rational: 24 -> (24, 1), 23.976 -> (24000, 1001), 12.5 -> (25, 2)."""
    f = float(fps)
    for n in (24, 30, 48, 60, 120):
        if abs(f - n * 1000 / 1001) < 1e-3:
            return n * 1000, 1001
    r = Fraction(f).limit_denominator(1001)
    return int(r.numerator), int(r.denominator)


def _scene_units(m: np.ndarray, mm_per_unit: float) -> np.ndarray:
    """A 4 x 4 rigid transform between mm spaces as one between scene-unit spaces."""
    d = np.diag([mm_per_unit, mm_per_unit, mm_per_unit, 1.0])
    return np.linalg.inv(d) @ np.asarray(m, np.float64) @ d


def world_to_camera(camera: Camera, mm_per_unit: float = 1.0) -> np.ndarray:
    """OpenEXR's worldToCamera (column-vector form, 4 x 4, scene units): USD camera space, z flipped."""
    flip = np.diag([1.0, 1.0, -1.0, 1.0])
    return flip @ _scene_units(camera.camera_from_world, mm_per_unit)


def world_to_ndc(camera: Camera, mm_per_unit: float = 1.0) -> np.ndarray:
    """OpenEXR's worldToNDC (column-vector form, 4 x 4): world (scene units) -> homogeneous NDC.

    From :meth:`Camera.project` and :meth:`Filmback.film_to_raster`: with ``d = -z`` the depth
    in USD camera space, ``ndc_x = (F / w) x / d + 1/2 - ox / w`` and
    ``ndc_y = -(F / h) y / d + 1/2 + oy / h`` (F focal length, w x h gate, (ox, oy) its offset).
    """
    fb = camera.filmback
    f = camera.lens.focal_length_mm
    w, h = fb.width_mm, fb.height_mm
    ox, oy = fb.offset_x_mm, fb.offset_y_mm
    proj = np.array(
        [
            [f / w, 0.0, -(0.5 - ox / w), 0.0],
            [0.0, -f / h, -(0.5 + oy / h), 0.0],
            [0.0, 0.0, 0.0, 1.0],
            [0.0, 0.0, -1.0, 0.0],
        ]
    )
    return proj @ _scene_units(camera.camera_from_world, mm_per_unit)


def _row_major(m: np.ndarray) -> tuple[float, ...]:
    """A column-vector matrix as OpenEXR stores it (row vectors: the transpose), 16 floats."""
    return tuple(float(v) for v in np.asarray(m, np.float64).T.ravel())


def standard_attributes(camera: Camera, *, mm_per_unit: float = 1.0, fps: float | None = None) -> dict:
    """The standard EXR attributes of a frame seen through ``camera`` (see the module table).

    Parameters
    ----------
    camera : Camera
        The frame's camera (millimetres).
    mm_per_unit : float
        Millimetres per scene unit of the shot (the matrices are in scene units).
    fps : float, optional
        The shot's frame rate; no ``framesPerSecond`` without it.

    Returns
    -------
    dict[str, ExrAttribute]
        For :func:`cinelens.image.write_exr`'s metadata.
    """
    fb = camera.filmback
    f = camera.lens.focal_length_mm
    out = {
        "worldToCamera": ExrAttribute("matrix", _row_major(world_to_camera(camera, mm_per_unit))),
        "worldToNDC": ExrAttribute("matrix", _row_major(world_to_ndc(camera, mm_per_unit))),
        "chromaticities": ExrAttribute("float[8]", REC709_CHROMATICITIES),
        "screenWindowWidth": ExrAttribute("float", float(fb.width_mm / f)),
        "screenWindowCenter": ExrAttribute(
            "float[2]", (float(fb.offset_x_mm / f), float(fb.offset_y_mm / f))
        ),
        "PixelAspectRatio": ExrAttribute("float", float(fb.pixel_pitch_x_mm / fb.pixel_pitch_y_mm)),
    }
    if fps:
        out["framesPerSecond"] = ExrAttribute("rational2i", frames_per_second(fps))
    return out


#: Attributes a file's reader keeps (as :class:`ExrAttribute`) so that a tool writing the image
#: again (``cinelens filter``) keeps them: the camera's and the Cryptomatte header.
CARRIED = ("worldToCamera", "worldToNDC", "framesPerSecond", "chromaticities")
CARRIED_PREFIX = "cryptomatte/"


def carried_attribute(name: str, type_name: str, value: Any) -> ExrAttribute | None:
    """The :class:`ExrAttribute` of a header attribute read back, if it is one to carry."""
    if name in CARRIED or (name.startswith(CARRIED_PREFIX) and type_name == "string"):
        return ExrAttribute(type_name, value)
    return None


def string_attributes(values: dict[str, str]) -> dict[str, ExrAttribute]:
    """Plain string attributes under their own names (the Cryptomatte header, for one)."""
    return {k: ExrAttribute("string", str(v)) for k, v in values.items()}
