"""Which camera and which raster: ``--camera``, ``UsdRender.Settings`` and the stage's cameras.

1. ``--camera /path`` wins; it must be a ``UsdGeom.Camera``.
2. Otherwise the ``UsdRender.Settings`` prim named by ``renderSettingsPrimPath`` (or the stage's
   only one): its camera, resolution, pixel aspect, ``aspectRatioConformPolicy``, purposes and
   the switches that turn depth of field and motion blur off.
3. Otherwise the stage's only camera, and a raster :data:`DEFAULT_WIDTH_PX` wide with the gate's
   aspect ratio.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pxr import Sdf, UsdGeom, UsdRender

from cinelens.errors import ShotError
from cinelens.shot.problems import ProblemBuilder

#: Largest accepted resolution per side, pixels.
MAX_RESOLUTION = 16384
#: Raster width used when a shot has no ``UsdRender.Settings``; the height follows the gate.
DEFAULT_WIDTH_PX = 1024
#: USD ``aspectRatioConformPolicy`` values cinelens honours.
CONFORM_POLICIES = (
    "expandAperture",
    "cropAperture",
    "adjustApertureWidth",
    "adjustApertureHeight",
    "adjustPixelAspectRatio",
)


@dataclass(frozen=True)
class Raster:
    """The image a shot renders to, and the render settings that shape it.

    Attributes
    ----------
    resolution : tuple[int, int]
        (width, height), pixels, each in ``1..MAX_RESOLUTION``.
    pixel_aspect : float
        Pixel width / height.
    conform_policy : str
        One of :data:`CONFORM_POLICIES`.
    purposes : tuple of str
        ``includedPurposes``: the prim purposes rendered.
    disable_depth_of_field, disable_motion_blur : bool
    """

    resolution: tuple[int, int]
    pixel_aspect: float = 1.0
    conform_policy: str = "expandAperture"
    purposes: tuple[str, ...] = ("default", "render")
    disable_depth_of_field: bool = False
    disable_motion_blur: bool = False


def render_settings(stage, file: str):
    """The ``UsdRender.Settings`` the shot renders with, or None."""
    settings_prims = [q for q in stage.Traverse() if q.IsA(UsdRender.Settings)]
    sp = stage.GetMetadata("renderSettingsPrimPath") if stage.HasMetadata("renderSettingsPrimPath") else ""
    if sp:
        q = stage.GetPrimAtPath(sp)
        if not q or not q.IsA(UsdRender.Settings):
            raise ShotError(f"{file}: renderSettingsPrimPath <{sp}> is not a RenderSettings prim")
        return UsdRender.Settings(q)
    if len(settings_prims) == 1:
        return UsdRender.Settings(settings_prims[0])
    if len(settings_prims) > 1:
        names = ", ".join(f"<{q.GetPath()}>" for q in settings_prims)
        raise ShotError(
            f"{file}: several RenderSettings prims ({names}) and no renderSettingsPrimPath "
            "stage metadata saying which to use"
        )
    return None


def render_camera(stage, settings, camera: str | None, problem: ProblemBuilder) -> str:
    """The prim path of the camera to render: ``camera``, the settings' camera or the only one."""
    file = problem.root_file
    cameras = [q for q in stage.Traverse() if q.IsA(UsdGeom.Camera)]
    if camera:
        cq = stage.GetPrimAtPath(camera) if _is_prim_path(camera) else None
        if not cq or not cq.IsA(UsdGeom.Camera):
            listed = ", ".join(str(q.GetPath()) for q in cameras) or "none"
            raise ShotError(f"{file}: --camera {camera}: not a Camera prim (cameras in the shot: {listed})")
        return str(cq.GetPath())
    if settings is not None:
        rel = settings.GetCameraRel()
        targets = rel.GetForwardedTargets() if rel else []
        if targets:
            cq = stage.GetPrimAtPath(targets[0])
            if not cq or not cq.IsA(UsdGeom.Camera):
                raise problem(
                    f"camera <{targets[0]}> is not a Camera prim",
                    prim=settings.GetPrim(),
                    attr=rel,
                    kind="camera",
                )
            return str(cq.GetPath())
    if not cameras:
        raise ShotError(f"{file}: no camera: the shot has no UsdGeom.Camera prim")
    if len(cameras) > 1:
        listed = ", ".join(str(q.GetPath()) for q in cameras)
        raise ShotError(
            f"{file}: ambiguous camera: {len(cameras)} cameras ({listed}) and no RenderSettings "
            "camera; pick one with --camera"
        )
    return str(cameras[0].GetPath())


def raster(settings, cam: UsdGeom.Camera, start: float, problem: ProblemBuilder) -> Raster:
    """The raster of the render ``settings`` (or the default one for the camera's gate at ``start``)."""
    if settings is None:
        hap = cam.GetHorizontalApertureAttr().Get(start)
        vap = cam.GetVerticalApertureAttr().Get(start)
        try:
            aspect = float(hap) / float(vap)
            w_px, h_px = DEFAULT_WIDTH_PX, max(1, round(DEFAULT_WIDTH_PX / aspect))
        except (TypeError, ValueError, ZeroDivisionError, OverflowError):
            w_px, h_px = DEFAULT_WIDTH_PX, DEFAULT_WIDTH_PX
        _check_resolution(w_px, h_px, problem)
        return Raster((w_px, h_px))
    prim = settings.GetPrim()
    ra = settings.GetResolutionAttr()
    res = ra.Get()
    try:
        w_px, h_px = int(res[0]), int(res[1])
    except (TypeError, ValueError, IndexError):
        raise problem(f"invalid resolution {res!r}", prim=prim, attr=ra, kind="resolution") from None
    pa = settings.GetPixelAspectRatioAttr()
    pixel_aspect = float(pa.Get()) if pa.Get() is not None else 1.0
    if not (math.isfinite(pixel_aspect) and pixel_aspect > 0):
        raise problem(f"invalid pixelAspectRatio {pixel_aspect!r}: expected a number > 0", prim=prim, attr=pa)
    pol = settings.GetAspectRatioConformPolicyAttr().Get()
    policy = str(pol) if pol else "expandAperture"
    if policy not in CONFORM_POLICIES:
        raise problem(
            f"invalid aspectRatioConformPolicy {policy!r}: expected one of " + ", ".join(CONFORM_POLICIES),
            prim=prim,
            attr=settings.GetAspectRatioConformPolicyAttr(),
        )
    dof_off = (
        bool(settings.GetDisableDepthOfFieldAttr().Get())
        if hasattr(settings, "GetDisableDepthOfFieldAttr")
        else False
    )
    mb_off = bool(settings.GetDisableMotionBlurAttr().Get()) or (
        bool(settings.GetInstantaneousShutterAttr().Get())
        if hasattr(settings, "GetInstantaneousShutterAttr")
        else False
    )
    ip = settings.GetIncludedPurposesAttr().Get()
    purposes = tuple(str(x) for x in ip) if ip else ("default", "render")
    _check_resolution(w_px, h_px, problem, prim, ra)
    if policy == "adjustPixelAspectRatio":
        hap = cam.GetHorizontalApertureAttr().Get(start) or 1.0
        vap = cam.GetVerticalApertureAttr().Get(start) or 1.0
        pixel_aspect = float(hap) / float(vap) * h_px / w_px
    return Raster((w_px, h_px), pixel_aspect, policy, purposes, dof_off, mb_off)


def _check_resolution(w_px: int, h_px: int, problem: ProblemBuilder, prim=None, attr=None) -> None:
    for side, v in (("width", w_px), ("height", h_px)):
        if not 1 <= v <= MAX_RESOLUTION:
            raise problem(
                f"resolution {w_px}x{h_px}: {side} {v} px is outside 1..{MAX_RESOLUTION}",
                prim=prim,
                attr=attr,
                kind="resolution",
            )


def _is_prim_path(text: str) -> bool:
    return (
        bool(text)
        and Sdf.Path.IsValidPathString(text)
        and Sdf.Path(text).IsAbsolutePath()
        and Sdf.Path(text).IsPrimPath()
    )
