"""Authoring helpers for the shot tests: real USD stages written with pxr, then read back."""

from __future__ import annotations

from pathlib import Path

from pxr import Gf, Sdf, Usd, UsdGeom, UsdRender

ROOT = Path(__file__).resolve().parent.parent
SHOTS = ROOT / "shots"


def new_stage(path: Path, mpu: float = 0.01, start: float = 1, end: float = 10, fps: float = 24):
    """A fresh stage at ``path`` with units and a frame range (a new layer even if the file existed)."""
    layer = Sdf.Layer.FindOrOpen(str(path))
    if layer is not None:
        layer.Clear()
        stage = Usd.Stage.Open(layer)
    else:
        stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageMetersPerUnit(stage, mpu)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    stage.SetStartTimeCode(start)
    stage.SetEndTimeCode(end)
    stage.SetTimeCodesPerSecond(fps)
    stage.SetFramesPerSecond(fps)
    return stage


def add_camera(
    stage,
    path: str = "/World/Cam",
    *,
    mm_focal: float = 50.0,
    mm_gate=(36.0, 24.0),
    f_stop=None,
    focus_units=None,
    mpu: float | None = None,
):
    """A camera with lens values given in millimetres (converted to tenths of a scene unit)."""
    mpu = UsdGeom.GetStageMetersPerUnit(stage) if mpu is None else mpu
    mm = 10.0 / (1000.0 * mpu)  # mm -> tenths of a scene unit
    cam = UsdGeom.Camera.Define(stage, path)
    cam.CreateFocalLengthAttr(mm_focal * mm)
    cam.CreateHorizontalApertureAttr(mm_gate[0] * mm)
    cam.CreateVerticalApertureAttr(mm_gate[1] * mm)
    if f_stop is not None:
        cam.CreateFStopAttr(f_stop)
    if focus_units is not None:
        cam.CreateFocusDistanceAttr(focus_units)
    return cam


def add_settings(stage, camera: str = "/World/Cam", resolution=(64, 48), path: str = "/Render/Settings"):
    rs = UsdRender.Settings.Define(stage, path)
    rs.CreateCameraRel().SetTargets([Sdf.Path(camera)])
    rs.CreateResolutionAttr(Gf.Vec2i(*resolution))
    rs.CreatePixelAspectRatioAttr(1.0)
    return rs


def simple_shot(
    path: Path,
    *,
    mpu: float = 0.01,
    f_stop: float = 4.0,
    focus_mm: float = 1000.0,
    resolution=(64, 48),
    sphere=True,
):
    """A camera at the origin, a sphere of radius 10 mm at 500 mm, render settings. Saved."""
    stage = new_stage(path, mpu)
    UsdGeom.Xform.Define(stage, "/World")
    add_camera(stage, f_stop=f_stop, focus_units=focus_mm / (1000.0 * mpu))
    add_settings(stage, resolution=resolution)
    if sphere:
        s = UsdGeom.Sphere.Define(stage, "/World/Ball")
        s.CreateRadiusAttr(10.0 / (1000.0 * mpu))
        s.AddTranslateOp().Set(Gf.Vec3d(0, 0, -500.0 / (1000.0 * mpu)))
    stage.GetRootLayer().Save()
    return stage


def write_text(path: Path, text: str) -> Path:
    path.write_text(text)
    layer = Sdf.Layer.Find(str(path.resolve()))
    if layer is not None:  # a layer still open in this process: make it re-read the file
        try:
            layer.Reload(force=True)
        except Exception:  # noqa: BLE001 - broken text is what some tests write; read_shot reports it
            pass
    return path
