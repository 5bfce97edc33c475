"""read_shot round trips: author real USD with pxr, read it back, compare at several times."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from pxr import Gf, Sdf, UsdGeom, UsdLux, UsdShade

from cinelens.shot import ShotWarning, assign_ids, read_shot
from cinelens.shot import ids as ids_mod
from tests._shot_util import add_camera, add_settings, new_stage, simple_shot


def _mm_gf(stage, gf_matrix):
    """Reference conversion: Gf row-vector matrix -> column-vector, world mm."""
    k = UsdGeom.GetStageMetersPerUnit(stage) * 1000.0
    return np.diag([k, k, k, 1.0]) @ np.array(gf_matrix).T


# --------------------------------------------------------------------------------------- camera
@pytest.mark.parametrize("mpu", [1.0, 0.01, 0.001])
def test_camera_round_trip_and_units(tmp_path, mpu):
    path = tmp_path / "cam.usda"
    stage = new_stage(path, mpu, 1, 10)
    unit_mm = mpu * 1000.0
    tenth = 10.0 / unit_mm  # mm -> tenths of a scene unit
    cam = UsdGeom.Camera.Define(stage, "/World/Cam")
    fl = cam.CreateFocalLengthAttr()
    fl.Set(35.0 * tenth, 1)
    fl.Set(85.0 * tenth, 10)
    cam.CreateHorizontalApertureAttr(36.0 * tenth)
    cam.CreateVerticalApertureAttr(24.0 * tenth)
    cam.CreateHorizontalApertureOffsetAttr(1.0 * tenth)
    fs = cam.CreateFStopAttr()
    fs.Set(1.4, 1)
    fs.Set(8.0, 10)
    fd = cam.CreateFocusDistanceAttr()
    fd.Set(2000.0 / unit_mm, 1)
    fd.Set(6000.0 / unit_mm, 10)
    cam.CreateClippingRangeAttr(Gf.Vec2f(10.0 / unit_mm, 1e5 / unit_mm))
    cam.CreateShutterOpenAttr(-0.25)
    cam.CreateShutterCloseAttr(0.25)
    cam.CreateExposureAttr(1.5)
    xf = UsdGeom.Xformable(cam)
    tr = xf.AddTranslateOp()
    tr.Set(Gf.Vec3d(0, 1600 / unit_mm, 8000 / unit_mm), 1)
    tr.Set(Gf.Vec3d(1000 / unit_mm, 1600 / unit_mm, 5000 / unit_mm), 10)
    rot = xf.AddRotateXYZOp()
    rot.Set(Gf.Vec3f(-5, 0, 0), 1)
    rot.Set(Gf.Vec3f(-5, 18, 0), 10)
    add_settings(stage, resolution=(96, 64))
    stage.GetRootLayer().Save()

    shot = read_shot(path)
    assert (shot.start, shot.end, shot.fps) == (1, 10, 24)
    assert shot.resolution == (96, 64) and shot.camera_path == "/World/Cam"
    assert shot.mm_per_unit == pytest.approx(unit_mm)
    for t in (1.0, 10.0, 5.5, 3.25):  # on samples and between them
        a = (t - 1) / 9
        c = shot.camera_at(t).camera
        assert c.lens.focal_length_mm == pytest.approx(35 + 50 * a, rel=1e-6)
        assert c.lens.f_number == pytest.approx(1.4 + 6.6 * a, rel=1e-6)
        assert c.lens.focus_distance_mm == pytest.approx(2000 + 4000 * a, rel=1e-6)
        assert (c.filmback.width_mm, c.filmback.height_mm) == pytest.approx((36.0, 24.0), rel=1e-6)
        assert c.filmback.offset_x_mm == pytest.approx(1.0, rel=1e-6)
        assert c.clipping_range_mm == pytest.approx((10.0, 1e5), rel=1e-6)
        assert c.exposure == pytest.approx(1.5)
        assert (c.shutter.open, c.shutter.close) == (-0.25, 0.25)
        # Transform: position in mm, rotation = Gf's (no scale), column vectors.
        gf = np.array(cam.ComputeLocalToWorldTransform(t)).T
        np.testing.assert_allclose(c.world_from_camera[:3, :3], gf[:3, :3], atol=1e-9)
        np.testing.assert_allclose(c.world_from_camera[:3, 3], gf[:3, 3] * unit_mm, atol=1e-6 * 8000)
        np.testing.assert_allclose(c.position_mm, [1000 * a, 1600, 8000 - 3000 * a], atol=1e-6 * 8000)
    # The frame carries the camera at shutter open / close (t -/+ 0.25).
    fr = shot.frame(5.5)
    assert fr.camera_open.lens.focal_length_mm == pytest.approx(35 + 50 * (5.25 - 1) / 9, rel=1e-6)
    assert fr.camera_close.lens.focal_length_mm == pytest.approx(35 + 50 * (5.75 - 1) / 9, rel=1e-6)
    np.testing.assert_allclose(
        fr.camera_open.position_mm, [1000 * 4.25 / 9, 1600, 8000 - 3000 * 4.25 / 9], atol=1e-3
    )
    # Before the first / after the last sample values are held (USD's rule).
    assert shot.camera_at(-3).camera.lens.f_number == pytest.approx(1.4)
    assert shot.camera_at(40).camera.lens.f_number == pytest.approx(8.0)


def test_camera_scale_is_removed_and_fov_matches_usd(tmp_path):
    path = tmp_path / "scaled.usda"
    stage = new_stage(path, 0.01)
    parent = UsdGeom.Xform.Define(stage, "/Rig")
    parent.AddScaleOp().Set(Gf.Vec3f(3, 3, 3))
    parent.AddTranslateOp().Set(Gf.Vec3d(1, 2, 3))
    cam = add_camera(stage, "/Rig/Cam", mm_focal=50, mm_gate=(36, 24))
    UsdGeom.Xformable(cam).AddRotateYOp().Set(30.0)
    stage.GetRootLayer().Save()
    c = read_shot(path).camera_at(1).camera
    r = c.world_from_camera[:3, :3]
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    # Parent scale applies to the translation: (1, 2, 3) cm * 3 = (30, 60, 90) mm.
    np.testing.assert_allclose(c.position_mm, [30, 60, 90], atol=1e-9)
    # The view axis is -z rotated 30 degrees about y.
    np.testing.assert_allclose(
        -r[:, 2], [-math.sin(math.radians(30)), 0, -math.cos(math.radians(30))], atol=1e-12
    )
    hfov = math.degrees(2 * math.atan(c.filmback.width_mm / 2 / c.lens.focal_length_mm))
    assert hfov == pytest.approx(cam.GetCamera(1).horizontalFieldOfView, rel=1e-6)
    # No render settings: default width, height from the gate's aspect.
    assert read_shot(path).resolution == (1024, 683)


def test_exposure_attributes_fold_into_stops(tmp_path):
    path = tmp_path / "exp.usda"
    stage = new_stage(path)
    cam = add_camera(stage)
    cam.CreateExposureAttr(1.0)
    cam.CreateExposureIsoAttr(400.0)
    cam.CreateExposureTimeAttr(1 / 48)
    cam.CreateExposureFStopAttr(2.8)
    stage.GetRootLayer().Save()
    c = read_shot(path).camera_at(1).camera
    # USD evaluates the float32 attributes in single precision: agree to 1e-5 (1.4e-5 stops).
    assert 2**c.exposure == pytest.approx(cam.ComputeLinearExposureScale(1), rel=1e-5)


def test_conform_policies(tmp_path):
    path = tmp_path / "conform.usda"
    stage = new_stage(path)
    add_camera(stage, mm_gate=(36, 24))
    rs = add_settings(stage, resolution=(100, 100))
    stage.GetRootLayer().Save()
    fb = read_shot(path).camera_at(1).camera.filmback
    assert (fb.width_mm, fb.height_mm) == pytest.approx((36, 36))  # expandAperture (USD's fallback)
    rs.CreateAspectRatioConformPolicyAttr("cropAperture")
    stage.GetRootLayer().Save()
    fb = read_shot(path).camera_at(1).camera.filmback
    assert (fb.width_mm, fb.height_mm) == pytest.approx((24, 24))


def test_render_settings_and_camera_choice(tmp_path):
    path = tmp_path / "two.usda"
    stage = new_stage(path)
    add_camera(stage, "/World/A", mm_focal=35)
    add_camera(stage, "/World/B", mm_focal=85)
    add_settings(stage, camera="/World/B", resolution=(32, 16))
    stage.GetRootLayer().Save()
    shot = read_shot(path)
    assert shot.camera_path == "/World/B" and shot.resolution == (32, 16)
    assert shot.camera_at(1).camera.lens.focal_length_mm == pytest.approx(85)
    over = read_shot(path, camera="/World/A")
    assert over.camera_path == "/World/A" and over.resolution == (32, 16)
    assert over.camera_at(1).camera.lens.focal_length_mm == pytest.approx(35)


def test_settings_attributes(tmp_path):
    path = tmp_path / "settings.usda"
    stage = new_stage(path, 0.01, 1, 12)
    cam = add_camera(stage, f_stop=4, focus_units=100)
    p = cam.GetPrim()
    fade = p.CreateAttribute("cinelens:fade:amount", Sdf.ValueTypeNames.Float)
    fade.Set(1.0, 1)
    fade.Set(0.0, 12)
    p.CreateAttribute("cinelens:fade:color", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(1, 1, 1))
    p.CreateAttribute("cinelens:aperture:blades", Sdf.ValueTypeNames.Int).Set(7)
    p.CreateAttribute("cinelens:aperture:rotation", Sdf.ValueTypeNames.Float).Set(12.5)
    p.CreateAttribute("cinelens:psf:model", Sdf.ValueTypeNames.Token).Set("disk")
    p.CreateAttribute("cinelens:filter:star:points", Sdf.ValueTypeNames.Int).Set(6)
    p.CreateAttribute("cinelens:distortion:k1", Sdf.ValueTypeNames.Float).Set(-0.05)
    p.CreateAttribute("cinelens:fade:amout", Sdf.ValueTypeNames.Float).Set(0.5)  # a typo: warned about
    stage.GetRootLayer().Save()
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        shot = read_shot(path)
    assert any(issubclass(w.category, ShotWarning) and "cinelens:fade:amout" in str(w.message) for w in rec)
    fr = shot.frame(6.5)
    assert fr.settings["fade_amount"] == pytest.approx(0.5)
    assert fr.settings["fade_color"] == (1.0, 1.0, 1.0)
    assert fr.settings["psf_model"] == "disk" and fr.settings["star_points"] == 6
    assert fr.settings["distortion_k1"] == pytest.approx(-0.05)
    assert fr.settings["film"] == "fixed-fov" and fr.settings["vignetting"] is False  # defaults
    ap = fr.camera.lens.aperture
    assert (ap.blades, ap.rotation_deg) == (7, 12.5)
    assert shot.frame(1).settings["fade_amount"] == 1.0


# --------------------------------------------------------------------------------------- geometry
def test_every_shape_transform_and_params(tmp_path):
    path = tmp_path / "shapes.usda"
    stage = new_stage(path, 0.01)
    add_camera(stage)
    rig = UsdGeom.Xform.Define(stage, "/World/Rig")
    rig.AddTranslateOp().Set(Gf.Vec3d(1, 2, -30))
    rig.AddRotateXYZOp().Set(Gf.Vec3f(10, 20, 30))
    rig.AddScaleOp().Set(Gf.Vec3f(2, 2, 2))
    made = {
        "Sphere": UsdGeom.Sphere.Define(stage, "/World/Rig/S"),
        "Cube": UsdGeom.Cube.Define(stage, "/World/Rig/C"),
        "Cylinder": UsdGeom.Cylinder.Define(stage, "/World/Rig/Cy"),
        "Cone": UsdGeom.Cone.Define(stage, "/World/Rig/Co"),
        "Capsule": UsdGeom.Capsule.Define(stage, "/World/Rig/Ca"),
        "Plane": UsdGeom.Plane.Define(stage, "/World/Rig/P"),
    }
    made["Sphere"].CreateRadiusAttr(1.5)
    made["Cube"].CreateSizeAttr(3.0)
    made["Cylinder"].CreateAxisAttr("Y")
    made["Cylinder"].CreateRadiusAttr(0.5)
    made["Cylinder"].CreateHeightAttr(4.0)
    made["Plane"].CreateWidthAttr(6.0)
    for i, g in enumerate(made.values()):
        g.AddTranslateOp().Set(Gf.Vec3d(i, -i, 0.5 * i))
        g.AddRotateZOp().Set(15.0 * i)
    mesh = UsdGeom.Mesh.Define(stage, "/World/Rig/M")
    mesh.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (1, 1, 0)])
    mesh.CreateFaceVertexCountsAttr([3])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2])
    mesh.CreateSubdivisionSchemeAttr("none")
    mesh.AddScaleOp().Set(Gf.Vec3f(1, 3, 1))
    patch = UsdGeom.NurbsPatch.Define(stage, "/World/Rig/N")
    patch.CreatePointsAttr([(u, v, 0) for v in range(4) for u in range(4)])
    patch.CreateUVertexCountAttr(4)
    patch.CreateVVertexCountAttr(4)
    patch.CreateUOrderAttr(4)
    patch.CreateVOrderAttr(4)
    patch.CreateUKnotsAttr([0, 0, 0, 0, 1, 1, 1, 1])
    patch.CreateVKnotsAttr([0, 0, 0, 0, 1, 1, 1, 1])
    patch.AddTranslateOp().Set(Gf.Vec3d(0, 0, -5))
    stage.GetRootLayer().Save()

    fr = read_shot(path).frame(1)
    by_path = {p.path: p for p in fr.scene.primitives}
    assert {p.kind for p in fr.scene.primitives} == {
        "sphere",
        "cube",
        "cylinder",
        "cone",
        "capsule",
        "plane",
        "mesh",
        "patch",
    }
    cache = UsdGeom.XformCache(1)
    for p in fr.scene.primitives:
        ref = _mm_gf(stage, cache.GetLocalToWorldTransform(stage.GetPrimAtPath(p.path)))
        np.testing.assert_allclose(p.world_from_object, ref, atol=1e-9)
        # A point of the object maps where Gf's row-vector transform puts it, in mm.
        local = np.array([0.3, -0.7, 1.1])
        gf_world = np.array(
            cache.GetLocalToWorldTransform(stage.GetPrimAtPath(p.path)).Transform(Gf.Vec3d(*local))
        )
        np.testing.assert_allclose((p.world_from_object @ np.r_[local, 1])[:3], gf_world * 10.0, atol=1e-9)
    assert by_path["/World/Rig/S"].params["radius"] == 1.5
    assert by_path["/World/Rig/C"].params["size"] == 3.0
    assert by_path["/World/Rig/Cy"].params == {
        "double_sided": False,
        "radius": 0.5,
        "height": 4.0,
        "axis": "Y",
    }
    assert by_path["/World/Rig/Co"].params["axis"] == "Z"  # USD's fallback, even on a Y-up stage
    assert (
        by_path["/World/Rig/Ca"].params["radius"] == 0.5 and by_path["/World/Rig/Ca"].params["height"] == 1.0
    )
    assert by_path["/World/Rig/P"].params["width"] == 6.0 and by_path["/World/Rig/P"].params["double_sided"]
    pd = by_path["/World/Rig/N"].patch
    assert (pd.u_count, pd.v_count, pd.u_order, pd.v_order) == (4, 4, 4, 4) and pd.points.shape == (16, 3)


def test_hand_computed_transform(tmp_path):
    """translate (1, 2, 3) cm then scale 2: object point (1, 0, 0) lands at (30, 20, 30) mm."""
    path = tmp_path / "hand.usda"
    stage = new_stage(path, 0.01)
    add_camera(stage)
    c = UsdGeom.Cube.Define(stage, "/World/Box")
    c.AddTranslateOp().Set(Gf.Vec3d(1, 2, 3))
    c.AddScaleOp().Set(Gf.Vec3f(2, 2, 2))
    stage.GetRootLayer().Save()
    p = read_shot(path).frame(1).scene.primitives[0]
    np.testing.assert_allclose(p.world_from_object @ [1, 0, 0, 1], [30, 20, 30, 1])


def test_mesh_triangulation_and_primvar_interpolations(tmp_path):
    path = tmp_path / "mesh.usda"
    stage = new_stage(path, 0.01)
    add_camera(stage)
    m = UsdGeom.Mesh.Define(stage, "/World/M")
    m.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (2, 0, 0)])
    m.CreateFaceVertexCountsAttr([4, 3])  # a quad and a triangle
    m.CreateFaceVertexIndicesAttr([0, 1, 2, 3, 1, 4, 2])
    m.CreateSubdivisionSchemeAttr("none")
    m.CreateNormalsAttr([(0, 0, 1), (0, 0.6, 0.8)])
    m.SetNormalsInterpolation("uniform")
    st = UsdGeom.PrimvarsAPI(m).CreatePrimvar(
        "st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying
    )
    st.Set([(0, 0), (1, 0), (1, 1), (0, 1)])
    st.SetIndices(Vt_int([0, 1, 2, 3, 1, 0, 2]))
    stage.GetRootLayer().Save()
    md = read_shot(path).frame(1).scene.primitives[0].mesh
    np.testing.assert_array_equal(md.triangles, [[0, 1, 2], [0, 2, 3], [1, 4, 2]])
    np.testing.assert_allclose(md.normals[:2], np.broadcast_to([0, 0, 1], (2, 3, 3)))
    np.testing.assert_allclose(md.normals[2], np.broadcast_to([0, 0.6, 0.8], (3, 3)), atol=1e-7)
    np.testing.assert_allclose(md.uv[0], [(0, 0), (1, 0), (1, 1)])
    np.testing.assert_allclose(md.uv[1], [(0, 0), (1, 1), (0, 1)])
    np.testing.assert_allclose(md.uv[2], [(1, 0), (0, 0), (1, 1)])
    assert md.points_open is None

    # vertex normals, left-handed winding, a hole
    m.SetNormalsInterpolation("vertex")
    m.CreateNormalsAttr([(0, 0, 1)] * 4 + [(1, 0, 0)])
    m.CreateOrientationAttr("leftHanded")
    m.CreateHoleIndicesAttr([0])
    stage.GetRootLayer().Save()
    md = read_shot(path).frame(1).scene.primitives[0].mesh
    np.testing.assert_array_equal(md.triangles, [[1, 2, 4]])
    np.testing.assert_allclose(md.normals[0], [(0, 0, 1), (0, 0, 1), (1, 0, 0)])


def Vt_int(values):
    from pxr import Vt

    return Vt.IntArray(values)


def test_deforming_mesh_and_moving_prim_at_shutter_times(tmp_path):
    path = tmp_path / "motion.usda"
    stage = new_stage(path, 0.01, 1, 10)
    cam = add_camera(stage)
    cam.CreateShutterOpenAttr(-0.5)
    cam.CreateShutterCloseAttr(0.5)
    m = UsdGeom.Mesh.Define(stage, "/World/M")
    pa = m.CreatePointsAttr()
    pa.Set([(0, 0, 0), (1, 0, 0), (0, 1, 0)], 1)
    pa.Set([(0, 0, 9), (1, 0, 9), (0, 1, 9)], 10)
    m.CreateFaceVertexCountsAttr([3])
    m.CreateFaceVertexIndicesAttr([0, 1, 2])
    m.CreateSubdivisionSchemeAttr("none")
    s = UsdGeom.Sphere.Define(stage, "/World/S")
    op = s.AddTranslateOp()
    op.Set(Gf.Vec3d(0, 0, 0), 1)
    op.Set(Gf.Vec3d(9, 0, 0), 10)
    stage.GetRootLayer().Save()
    fr = read_shot(path).frame(4)
    mesh, sphere = fr.scene.primitives
    np.testing.assert_allclose(mesh.mesh.points[:, 2], 3.0)
    np.testing.assert_allclose(mesh.mesh.points_open[:, 2], 2.5)
    np.testing.assert_allclose(mesh.mesh.points_close[:, 2], 3.5)
    np.testing.assert_allclose(sphere.world_from_object[:3, 3], [30, 0, 0])
    np.testing.assert_allclose(sphere.world_from_object_open[:3, 3], [25, 0, 0])
    np.testing.assert_allclose(sphere.world_from_object_close[:3, 3], [35, 0, 0])


def test_velocities_extrapolate_points(tmp_path):
    path = tmp_path / "vel.usda"
    stage = new_stage(path, 0.01, 1, 10, fps=24)
    cam = add_camera(stage)
    cam.CreateShutterOpenAttr(-0.25)
    cam.CreateShutterCloseAttr(0.25)
    m = UsdGeom.Mesh.Define(stage, "/World/M")
    m.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (0, 1, 0)])
    m.CreateVelocitiesAttr([(0, 0, 24)] * 3)  # scene units per second: 1 unit per frame
    m.CreateFaceVertexCountsAttr([3])
    m.CreateFaceVertexIndicesAttr([0, 1, 2])
    m.CreateSubdivisionSchemeAttr("none")
    stage.GetRootLayer().Save()
    md = read_shot(path).frame(2).scene.primitives[0].mesh
    np.testing.assert_allclose(md.points_open[:, 2], -0.25)
    np.testing.assert_allclose(md.points_close[:, 2], 0.25)


def test_visibility_and_purpose(tmp_path):
    path = tmp_path / "vis.usda"
    stage = new_stage(path, 0.01, 1, 10)
    add_camera(stage)
    a = UsdGeom.Sphere.Define(stage, "/World/A")
    vis = a.CreateVisibilityAttr()
    vis.Set(UsdGeom.Tokens.inherited, 1)
    vis.Set(UsdGeom.Tokens.invisible, 5)
    g = UsdGeom.Sphere.Define(stage, "/World/Guide")
    g.CreatePurposeAttr(UsdGeom.Tokens.guide)
    UsdGeom.Sphere.Define(stage, "/World/Hidden/B")
    UsdGeom.Imageable(stage.DefinePrim("/World/Hidden", "Xform")).CreateVisibilityAttr(
        UsdGeom.Tokens.invisible
    )
    r = UsdGeom.Sphere.Define(stage, "/World/Render")
    r.CreatePurposeAttr(UsdGeom.Tokens.render)
    stage.GetRootLayer().Save()
    shot = read_shot(path)
    assert [p.path for p in shot.frame(1).scene.primitives] == ["/World/A", "/World/Render"]
    assert [p.path for p in shot.frame(6).scene.primitives] == ["/World/Render"]
    assert "/World/Guide" not in shot.path_to_id
    # ids cover every renderable prim, visible or not, and are the same at every frame
    assert shot.frame(6).scene.id_to_path == shot.frame(1).scene.id_to_path == shot.id_to_path


def test_unsupported_prims_warned_once(tmp_path):
    path = tmp_path / "odd.usda"
    stage = new_stage(path)
    add_camera(stage)
    UsdGeom.BasisCurves.Define(stage, "/World/Hair")
    UsdGeom.BasisCurves.Define(stage, "/World/Hair2")
    UsdLux.DomeLight.Define(stage, "/World/Sky")
    UsdGeom.Sphere.Define(stage, "/World/Ok")
    stage.GetRootLayer().Save()
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        shot = read_shot(path)
    ours = [w for w in rec if issubclass(w.category, ShotWarning)]
    assert len(ours) == 1
    text = str(ours[0].message)
    assert "BasisCurves (2: /World/Hair, /World/Hair2)" in text and "DomeLight (1: /World/Sky)" in text
    assert [p for p, _, _ in shot.primitives] == ["/World/Ok"]


# --------------------------------------------------------------------------------------- ids
def test_surface_ids_stable_small_and_distinct(tmp_path, monkeypatch):
    paths = [f"/World/Geo/P{i}" for i in range(500)]
    ids = assign_ids(paths)
    assert ids == assign_ids(list(reversed(paths)))  # order-independent
    assert len(set(ids.values())) == 500 and all(0 <= i < 2**24 for i in ids.values())
    assert all(float(np.float32(i)) == i for i in ids.values())  # exact in float32
    simple_shot(tmp_path / "s.usda")
    shot = read_shot(tmp_path / "s.usda")
    assert shot.path_to_id["/World/Ball"] == ids_mod.path_hash_id("/World/Ball")
    # Collisions are resolved deterministically, in sorted path order.
    monkeypatch.setattr(ids_mod, "path_hash_id", lambda p: 7)
    assert assign_ids(["/b", "/a", "/c"]) == {"/a": 7, "/b": 8, "/c": 9}


# --------------------------------------------------------------------------------------- materials
def _material(stage, path, tex_path=None):
    mat = UsdShade.Material.Define(stage, path)
    sh = UsdShade.Shader.Define(stage, path + "/Surface")
    sh.CreateIdAttr("UsdPreviewSurface")
    sh.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(0.25)
    sh.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(1.0)
    sh.CreateInput("ior", Sdf.ValueTypeNames.Float).Set(1.33)
    sh.CreateInput("specularColor", Sdf.ValueTypeNames.Color3f).Set((0.5, 0.5, 0.5))
    mat.CreateSurfaceOutput().ConnectToSource(sh.ConnectableAPI(), "surface")
    if tex_path:
        tex = UsdShade.Shader.Define(stage, path + "/Tex")
        tex.CreateIdAttr("UsdUVTexture")
        tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(tex_path))
        tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set("clamp")
        tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
        sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(
            tex.ConnectableAPI(), "rgb"
        )
        bump = UsdShade.Shader.Define(stage, path + "/Bump")
        bump.CreateIdAttr("UsdUVTexture")
        bump.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(tex_path))
        bump.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("raw")
        bump.CreateOutput("r", Sdf.ValueTypeNames.Float)
        sh.CreateInput("cinelens:bump", Sdf.ValueTypeNames.Float).ConnectToSource(bump.ConnectableAPI(), "r")
        sh.CreateInput("cinelens:bumpScale", Sdf.ValueTypeNames.Float).Set(0.1)
    else:
        sh.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set((0.8, 0.1, 0.1))
    return mat


def _png(path):
    from cinelens.image import write_png

    path.parent.mkdir(parents=True, exist_ok=True)
    write_png(path, np.full((4, 4, 3), 0.5, np.float32))
    return path


def test_texture_resolved_relative_to_referenced_layer_in_another_folder(tmp_path, monkeypatch):
    asset = tmp_path / "assets" / "props" / "ball.usda"
    asset.parent.mkdir(parents=True)
    tex = _png(asset.parent / "tex" / "ball.png")
    astage = new_stage(asset)
    root = UsdGeom.Xform.Define(astage, "/Ball")
    astage.SetDefaultPrim(root.GetPrim())
    s = UsdGeom.Sphere.Define(astage, "/Ball/Geo")
    mat = _material(astage, "/Ball/Looks/Mat", "./tex/ball.png")
    UsdShade.MaterialBindingAPI.Apply(s.GetPrim()).Bind(mat)
    astage.GetRootLayer().Save()

    shot_path = tmp_path / "shots" / "seq" / "shot.usda"
    shot_path.parent.mkdir(parents=True)
    stage = new_stage(shot_path)
    add_camera(stage)
    ref = stage.DefinePrim("/World/Prop")
    ref.GetReferences().AddReference("../../assets/props/ball.usda")
    stage.GetRootLayer().Save()
    monkeypatch.chdir(tmp_path / "shots")  # the cwd must not matter
    prim = read_shot(shot_path).frame(1).scene.primitives[0]
    assert prim.path == "/World/Prop/Geo"
    m = prim.material
    assert m.diffuse_color.path == str(tex.resolve()) and m.diffuse_color.color_space == "sRGB"
    assert m.diffuse_color.wrap_s == "clamp" and m.diffuse_color.wrap_t == "repeat"
    assert m.bump.path == str(tex.resolve()) and m.bump.channel == "r" and m.bump.color_space == "raw"
    assert (m.roughness, m.metallic, m.ior, m.bump_scale) == pytest.approx((0.25, 1.0, 1.33, 0.1))
    np.testing.assert_allclose(m.specular_color, 0.5)
    assert m.path == "/World/Prop/Looks/Mat"


def test_display_color_without_material(tmp_path):
    path = tmp_path / "dc.usda"
    stage = new_stage(path)
    add_camera(stage)
    s = UsdGeom.Sphere.Define(stage, "/World/S")
    s.CreateDisplayColorAttr([(0.2, 0.4, 0.6)])
    t = UsdGeom.Sphere.Define(stage, "/World/T")
    UsdShade.MaterialBindingAPI.Apply(t.GetPrim()).Bind(_material(stage, "/World/Looks/Red"))
    stage.GetRootLayer().Save()
    a, b = read_shot(path).frame(1).scene.primitives
    np.testing.assert_allclose(a.material.diffuse_color, [0.2, 0.4, 0.6], atol=1e-7)
    np.testing.assert_allclose(b.material.diffuse_color, [0.8, 0.1, 0.1], atol=1e-7)


# --------------------------------------------------------------------------------------- lights
def test_lights(tmp_path):
    path = tmp_path / "lights.usda"
    stage = new_stage(path, 0.01)
    add_camera(stage)
    p = UsdLux.SphereLight.Define(stage, "/World/Point")
    p.CreateRadiusAttr(0.0)
    p.CreateIntensityAttr(2.0)
    p.CreateExposureAttr(1.0)
    p.CreateColorAttr(Gf.Vec3f(1, 0.5, 0.25))
    p.AddTranslateOp().Set(Gf.Vec3d(1, 2, 3))
    s = UsdLux.SphereLight.Define(stage, "/World/Ball")
    s.CreateRadiusAttr(0.5)
    d = UsdLux.DistantLight.Define(stage, "/World/Sun")
    d.CreateAngleAttr(1.0)
    d.AddRotateXOp().Set(-90.0)
    r = UsdLux.RectLight.Define(stage, "/World/Soft")
    r.CreateWidthAttr(2.0)
    r.CreateHeightAttr(1.0)
    r.AddScaleOp().Set(Gf.Vec3f(3, 1, 1))
    stage.GetRootLayer().Save()
    shot = read_shot(path)
    lights = {lg.path: lg for lg in shot.frame(1).scene.lights}
    pt = lights["/World/Point"]
    assert pt.kind == "point"
    np.testing.assert_allclose(pt.color, [4, 2, 1])
    np.testing.assert_allclose(pt.position_mm, [10, 20, 30])
    assert pt.surface_id == shot.path_to_id["/World/Point"]
    assert lights["/World/Ball"].kind == "sphere" and lights["/World/Ball"].radius_mm == pytest.approx(5.0)
    sun = lights["/World/Sun"]
    assert sun.kind == "distant" and sun.angle_deg == 1.0
    np.testing.assert_allclose(sun.direction, [0, -1, 0], atol=1e-12)  # -z rotated -90 about x: down
    rect = lights["/World/Soft"]
    assert rect.kind == "rect" and (rect.width_mm, rect.height_mm) == pytest.approx((60, 10))


# --------------------------------------------------------------------------------------- focus
def test_focus_target_hand_computed_depth(tmp_path):
    """A camera panned 30 degrees left; the target's bbox centre depth computed by hand."""
    path = tmp_path / "track.usda"
    stage = new_stage(path, 0.001, 1, 3)  # millimetre stage: lens values in tenths of a mm
    cam = add_camera(stage, mm_focal=50, f_stop=2.8, focus_units=5000)
    UsdGeom.Xformable(cam).AddRotateYOp().Set(30.0)
    target = UsdGeom.Xform.Define(stage, "/World/Actor")
    op = target.AddTranslateOp()
    op.Set(Gf.Vec3d(-100, 20, -300), 1)
    op.Set(Gf.Vec3d(-400, 20, -900), 3)
    body = UsdGeom.Cube.Define(stage, "/World/Actor/Body")
    body.CreateSizeAttr(40.0)
    body.AddTranslateOp().Set(Gf.Vec3d(0, 50, 0))  # bbox centre 50 mm above the actor's origin
    cam.GetPrim().CreateRelationship("cinelens:focusTarget").SetTargets([Sdf.Path("/World/Actor")])
    stage.GetRootLayer().Save()
    shot = read_shot(path)
    axis = np.array([-math.sin(math.radians(30)), 0.0, -math.cos(math.radians(30))])
    for t, p in ((1, (-100, 70, -300)), (3, (-400, 70, -900)), (2, (-250, 70, -600))):
        fr = shot.frame(t)
        assert fr.focus_source == "target:/World/Actor"
        assert fr.camera.lens.focus_distance_mm == pytest.approx(float(np.dot(p, axis)), rel=1e-9)
    # A point on the target instead of its centre (target object space).
    cam.GetPrim().CreateAttribute("cinelens:focusTarget:point", Sdf.ValueTypeNames.Point3f).Set(
        Gf.Vec3f(0, 0, 0)
    )
    stage.GetRootLayer().Save()
    fr = read_shot(path).frame(1)
    assert fr.camera.lens.focus_distance_mm == pytest.approx(float(np.dot((-100, 20, -300), axis)), rel=1e-6)
    assert read_shot(path).describe([1])["frames"][0]["focus_source"] == "target:/World/Actor"


# --------------------------------------------------------------------------------------- bundled
def test_paper_scene_values():
    from tests._shot_util import SHOTS

    shot = read_shot(SHOTS / "potmesil1981.usda")
    assert shot.resolution == (512, 512) and (shot.start, shot.end) == (1, 13)
    fr = shot.frame(1)
    lens, fb = fr.camera.lens, fr.camera.filmback
    assert lens.focal_length_mm == 55 and (fb.width_mm, fb.height_mm) == (30, 30) and lens.f_number == 0
    prims = {p.path.rsplit("/", 1)[-1]: p for p in fr.scene.primitives}
    depth = {k: -(fr.camera.camera_from_world @ p.world_from_object[:, 3])[2] for k, p in prims.items()}
    assert depth["Cube"] == pytest.approx(550) and depth["BrownSphere"] == pytest.approx(290)
    # radius 2 cm -> 20 mm: shape params stay in object units, the matrix carries the mm.
    w = prims["BrownSphere"].world_from_object
    assert prims["BrownSphere"].params["radius"] * np.linalg.norm(w[:3, 0]) == pytest.approx(20)
    bg = prims["Background"]
    assert bg.params["radius"] * np.linalg.norm(bg.world_from_object[:3, 0]) == pytest.approx(980)
    cube_pts = prims["Cube"].mesh.points
    assert np.ptp(cube_pts, axis=0) * 10 == pytest.approx([100, 100, 100])
    assert prims["Cube"].material.diffuse_color.path.endswith("grace_hopper.jpg")
    assert prims["BrownSphere"].material.bump.path.endswith("wrinkle.png")
    (light,) = fr.scene.lights
    assert light.kind == "point"
    assert np.linalg.norm(light.position_mm) < 980 and np.linalg.norm(fr.camera.position_mm) < 980
    # frames 2..13: the paper's twelve figures
    table = [
        (shot.frame(t).camera.lens.f_number, shot.frame(t).camera.lens.focus_distance_mm)
        for t in range(2, 14)
    ]
    assert table == [(n, u) for n in (5.6, 11, 22) for u in (2000, 980, 550, 290)]


def test_focus_pull_is_eased_and_monotonic():
    from tests._shot_util import SHOTS

    shot = read_shot(SHOTS / "focus_pull.usda")
    d = [shot.camera_at(t).camera.lens.focus_distance_mm for t in shot.frames()]
    assert len(d) == 48 and d[0] == pytest.approx(290) and d[-1] == pytest.approx(980)
    assert all(b >= a for a, b in zip(d, d[1:], strict=False))
    steps = np.diff(d)
    assert steps[8] < steps[20] and steps[-9] < steps[30]  # slow start, slow end


def _triangulate_reference(counts, indices, holes, left_handed):
    """Slow, obvious twin of the vectorised fan triangulation: (triangles, face of each, corners)."""
    tris, faces, corners = [], [], []
    start = 0
    for f, n in enumerate(counts):
        if n >= 3 and f not in holes:
            for k in range(1, n - 1):
                c = [start, start + k, start + k + 1]
                if left_handed:
                    c = [c[0], c[2], c[1]]
                corners.append(c)
                tris.append([indices[i] for i in c])
                faces.append(f)
        start += n
    return tris, faces, corners


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_mesh_fast_path_matches_reference_twin(tmp_path, seed):
    rng = np.random.default_rng(seed)
    n_points = 30
    counts = rng.integers(3, 7, size=25).tolist()
    indices = rng.integers(0, n_points, size=sum(counts)).tolist()
    holes = sorted(set(rng.integers(0, 25, size=3).tolist()))
    left = bool(seed % 2)
    interp = ["faceVarying", "vertex", "uniform"][seed]
    n_vals = {"faceVarying": sum(counts), "vertex": n_points, "uniform": len(counts)}[interp]
    normals = rng.normal(size=(n_vals, 3))
    uv = rng.random(size=(sum(counts), 2))
    path = tmp_path / "poly.usda"
    stage = new_stage(path)
    add_camera(stage)
    m = UsdGeom.Mesh.Define(stage, "/World/M")
    m.CreatePointsAttr([tuple(p) for p in rng.normal(size=(n_points, 3))])
    m.CreateFaceVertexCountsAttr(counts)
    m.CreateFaceVertexIndicesAttr(indices)
    m.CreateHoleIndicesAttr(holes)
    m.CreateSubdivisionSchemeAttr("none")
    m.CreateOrientationAttr("leftHanded" if left else "rightHanded")
    m.CreateNormalsAttr([tuple(v) for v in normals])
    m.SetNormalsInterpolation(interp)
    pv = UsdGeom.PrimvarsAPI(m).CreatePrimvar(
        "st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying
    )
    pv.Set([tuple(v) for v in uv])
    stage.GetRootLayer().Save()
    md = read_shot(path).frame(1).scene.primitives[0].mesh
    tris, faces, corners = _triangulate_reference(counts, indices, holes, left)
    np.testing.assert_array_equal(md.triangles, tris)
    for i in range(len(tris)):
        for j in range(3):
            ref = {"faceVarying": corners[i][j], "vertex": tris[i][j], "uniform": faces[i]}[interp]
            np.testing.assert_allclose(md.normals[i, j], normals[ref], rtol=1e-6, atol=1e-6)
            np.testing.assert_allclose(md.uv[i, j], uv[corners[i][j]], rtol=1e-6, atol=1e-6)
