"""The tracer: intersections, camera geometry, textures, shadows, reflections, sampler, motion."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from cinelens.camera import Camera, Filmback, Lens, Shutter
from cinelens.errors import OptionError
from cinelens.scene.types import Frame, Light, Material, MeshData, PatchData, Primitive, Scene, Texture
from cinelens.trace import Tracer, paper_frame
from cinelens.trace.paper import paper_texture, rotate, translate
from cinelens.trace.sampler import adaptive_sample
from cinelens.trace.shapes import intersect_shape
from tests.reference.trace import inside_shape, reference_adaptive_sample, reference_intersect


def _frame(prims, lights=(), size=32, focal=50.0, gate=36.0, shutter=(0.0, 0.0), cam=np.eye(4), **cams):
    camera = Camera(Lens(focal, 0.0, 1000.0), Filmback(gate, gate, size, size), Shutter(*shutter), cam)
    scene = Scene(list(prims), list(lights), {p.surface_id: p.path for p in prims})
    return Frame(1.0, camera, scene, **cams)


def _prim(i, kind, params, M, **mat):
    return Primitive(i, f"/World/P{i}", kind, params, M, Material(**mat))


SHAPES = [
    ("sphere", {"radius": 1.0}),
    ("cube", {"size": 1.6}),
    ("plane", {"width": 2.0, "length": 1.2, "axis": "Y"}),
    ("cylinder", {"radius": 0.7, "height": 1.5, "axis": "X"}),
    ("cone", {"radius": 0.8, "height": 1.6, "axis": "Y"}),
    ("capsule", {"radius": 0.5, "height": 1.0, "axis": "Z"}),
]


@pytest.mark.parametrize(("kind", "params"), SHAPES)
def test_analytic_intersection_matches_brute_force(kind, params):
    rng = np.random.default_rng(7)
    n = 400
    o = rng.normal(size=(n, 3))
    o = 4.0 * o / np.linalg.norm(o, axis=1, keepdims=True)
    target = rng.uniform(-1.0, 1.0, size=(n, 3))
    d = target - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    h = intersect_shape(
        kind, params, torch.tensor(o, dtype=torch.float64), torch.tensor(d, dtype=torch.float64)
    )
    fast = h.t.numpy()
    ref = reference_intersect(kind, params, o, d, t_max=8.0, steps=3000)
    both = np.isfinite(fast) & np.isfinite(ref)
    # Hit/miss agree except for grazing rays the march can step over.
    assert np.mean(np.isfinite(fast) == np.isfinite(ref)) > 0.98
    assert both.sum() > 0.3 * n
    np.testing.assert_allclose(fast[both], ref[both], atol=1e-6)
    # Normals are outward: they face the incoming ray at first contact from outside (a
    # double-sided plane has no outside).
    if kind != "plane":
        nrm = h.normal.numpy()[both]
        assert np.all((nrm * d[both]).sum(1) <= 1e-9)


@pytest.mark.parametrize(
    ("kind", "params"), SHAPES + [("cylinder", {"radius": 0.05, "height": 6.0, "axis": "Y"})]
)
def test_bounding_box_culls_no_ray_that_hits_the_shape(kind, params):
    """The world box a shape is culled against (where it is much tighter than its bounding sphere) keeps
    every ray that meets the shape before its end, whatever the shape's rotation, scale and position,
    and rays along the box's faces; a long thin pole is culled against its box, a sphere against its
    sphere."""
    from cinelens.trace.compile import _world_box
    from cinelens.trace.intersect import _box_candidates
    from cinelens.trace.shapes import bounding_half_extents, bounding_radius

    rng = np.random.default_rng(3)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    M = np.eye(4)
    M[:3, :3] = q * np.array([1.7, 0.6, 1.1])
    M[:3, 3] = (10.0, -4.0, 2.5)
    radius = bounding_radius(kind, params) * np.linalg.norm(M[:3, :3], 2)
    box = _world_box(M, bounding_half_extents(kind, params), radius)
    if kind == "sphere":
        assert box is None
        return
    if kind == "cylinder" and params["radius"] < 0.1:
        assert box is not None
    if box is None:
        return
    lo, hi = (torch.tensor(v, dtype=torch.float32) for v in box)
    n = 4000
    o = rng.normal(size=(n, 3))
    o = M[:3, 3] + 3.0 * radius * o / np.linalg.norm(o, axis=1, keepdims=True)
    half = np.asarray(bounding_half_extents(kind, params))
    target = (rng.uniform(-1.0, 1.0, size=(n, 3)) * half) @ M[:3, :3].T + M[:3, 3]  # in the shape's box
    d = target - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d[:40] = 0.0
    d[:40, 0] = 1.0  # parallel to two slabs
    o[:40, 1:] = M[1:3, 3] + rng.uniform(-1.0, 1.0, size=(40, 2)) * radius
    o[:40, 0] = M[0, 3] - 3.0 * radius
    t_max = rng.uniform(0.5, 6.0, size=n) * radius
    Minv = np.linalg.inv(M)
    h = intersect_shape(
        kind, params, torch.tensor(o @ Minv[:3, :3].T + Minv[:3, 3]), torch.tensor(d @ Minv[:3, :3].T)
    )
    hit = np.nonzero(h.t.numpy() < t_max)[0]
    assert hit.size > 50
    cand = _box_candidates(
        (lo, hi),
        torch.tensor(o, dtype=torch.float32),
        torch.tensor(d, dtype=torch.float32),
        torch.tensor(t_max, dtype=torch.float32),
    ).numpy()
    assert set(hit.tolist()) <= set(cand.tolist())
    assert cand.size < n  # it culls


def test_point_light_cull_gives_the_shadows_of_the_per_shape_cull():
    """Shadow rays to one point light culled for all shapes at once (the cone each bounding sphere
    subtends from the light) give the same transmittance, bit for bit, as each shape's own cull, with
    shapes all around the light, one whose bounding sphere holds the light, a translucent one, and
    origins inside shapes' spheres; and the cone cull does cull."""
    from cinelens.trace.compile import compile_scene
    from cinelens.trace.intersect import point_light_candidates, transmittance
    from cinelens.trace.settings import TraceSettings

    rng = np.random.default_rng(5)
    light = np.array([0.0, 50.0, -400.0])
    prims = []
    for n in range(14):
        kind, params = SHAPES[n % len(SHAPES)]
        M = translate(*(light + rng.uniform(-150.0, 150.0, size=3))) @ np.diag([30.0, 30.0, 30.0, 1.0])
        prims.append(_prim(n, kind, params, M, opacity=0.5 if n == 3 else 1.0))
    prims.append(
        _prim(20, "sphere", {"radius": 1.0}, translate(*(light + [5.0, 0, 0])) @ np.diag([20.0] * 3 + [1.0]))
    )
    scene = compile_scene(_frame(prims), TraceSettings(), torch.device("cpu"))
    n = 20000
    o = torch.tensor(light + rng.uniform(-300.0, 300.0, size=(n, 3)), dtype=torch.float32)
    L = torch.tensor(light, dtype=torch.float32)
    dl = L - o
    dist = torch.linalg.norm(dl, dim=-1)
    d = dl / dist[:, None]
    each = transmittance(scene, o, d, dist - 1e-3)
    once = transmittance(scene, o, d, dist - 1e-3, L)
    assert torch.equal(each, once)
    assert float((each < 1).float().mean()) > 0.05  # shadows there are
    coned = point_light_candidates(scene, o, L)
    assert 14 not in coned and len(coned) == 14  # the sphere about the light is culled ray by ray
    assert all(c.numel() < n for c in coned.values())


def test_rays_from_one_point_hit_what_the_per_shape_cull_hits(monkeypatch):
    """A pin-hole camera's rays (one origin) culled for all shapes at once give the same nearest hits,
    bit for bit, as each shape's own cull, the origin inside one shape's bounding sphere."""
    from cinelens.trace import intersect as intersect_module
    from cinelens.trace.compile import compile_scene
    from cinelens.trace.settings import TraceSettings

    rng = np.random.default_rng(6)
    eye = np.array([0.0, 0.0, 0.0])
    prims = []
    for n in range(12):
        kind, params = SHAPES[n % len(SHAPES)]
        M = translate(*(eye + rng.uniform(-200.0, 200.0, size=3))) @ np.diag([40.0, 40.0, 40.0, 1.0])
        prims.append(_prim(n, kind, params, M))
    prims.append(
        _prim(20, "sphere", {"radius": 1.0}, translate(10.0, 0.0, 0.0) @ np.diag([30.0] * 3 + [1.0]))
    )
    scene = compile_scene(_frame(prims), TraceSettings(), torch.device("cpu"))
    d = torch.tensor(rng.normal(size=(20000, 3)), dtype=torch.float32)
    d = d / torch.linalg.norm(d, dim=-1, keepdim=True)
    o = torch.zeros_like(d)
    once = intersect_module.intersect(scene, o, d)
    monkeypatch.setattr(intersect_module, "_common_origin", lambda o: None)
    each = intersect_module.intersect(scene, o, d)
    assert torch.equal(once.t, each.t) and torch.equal(once.prim, each.prim)
    assert int((once.prim >= 0).sum()) > 1000


def test_sphere_silhouette_radius_matches_projection():
    D, r, F, gate, W = 500.0, 40.0, 50.0, 36.0, 96
    sph = _prim(0, "sphere", {"radius": r}, translate(0, 0, -D))
    tr = Tracer(_frame([sph], size=W, focal=F, gate=gate), aa_levels=0, max_depth=0)
    s = tr.trace()
    hit = (s.surface_id == 0).sum().item()
    # Corner samples: each stands for 1 px^2, so the hit count is the disc's area in px^2.
    radius_px = math.sqrt(hit / math.pi)
    expected_px = F * math.tan(math.asin(r / D)) / (gate / W)  # silhouette cone's half-angle
    assert abs(radius_px - expected_px) < 0.3


def test_field_of_view_matches_gate_and_focal_length():
    D, F, gate, W = 800.0, 35.0, 24.0, 40
    half = D * gate / (2 * F)  # the plane exactly fills the frame
    plane = _prim(0, "plane", {"width": 2 * half, "length": 2 * half, "axis": "Z"}, translate(0, 0, -D))
    s = Tracer(_frame([plane], size=W, focal=F, gate=gate), aa_levels=0, max_depth=0, overscan_px=3).trace()
    x, y = s.film_xy[:, 0], s.film_xy[:, 1]
    inside = (x > 0.25) & (x < W - 0.25) & (y > 0.25) & (y < W - 0.25)
    outside = (x < -0.25) | (x > W + 0.25) | (y < -0.25) | (y > W + 0.25)
    assert bool((s.surface_id[inside] == 0).all())
    assert bool((s.surface_id[outside] == -1).all())
    assert s.film_xy[:, 0].min() == -3 and s.film_xy[:, 0].max() == W + 3
    # Depth is axial: the same for every point of a fronto-parallel plane.
    np.testing.assert_allclose(s.depth[s.surface_id == 0].numpy(), D, rtol=1e-5)


def test_texture_orientation_top_left_mark(tmp_path):
    from cinelens.image import write_exr

    tex_path = tmp_path / "tex.exr"
    write_exr(tex_path, {"R,G,B": paper_texture(64)})
    D, F, gate, W = 400.0, 40.0, 20.0, 32
    half = D * gate / (2 * F)
    plane = _prim(
        0,
        "plane",
        {"width": 2 * half, "length": 2 * half, "axis": "Z"},
        translate(0, 0, -D),
        diffuse_color=Texture(str(tex_path), color_space="raw"),
    )
    r = Tracer(_frame([plane], size=W, focal=F, gate=gate), aa_levels=0, max_depth=0, ambient=1.0).run()
    img = r.rgb.numpy()
    # The mark covers the top-left eighth of the image: raster pixels (0..3, 0..3) here.
    assert img[1, 1, 0] > 0.9 and img[1, 1, 1] < 0.05
    for y, x in ((1, W - 2), (W - 2, 1), (W - 2, W - 2)):
        assert not (img[y, x, 0] > 0.9 and img[y, x, 1] < 0.05)


def test_cube_face_texture_is_upright():
    f = paper_frame(64)
    cube = f.scene.primitives[0]
    cube.world_from_object = translate(0, 0, -400)
    cube.world_from_object_open = cube.world_from_object_close = cube.world_from_object
    f.scene.primitives = [cube]
    f.scene.lights = []
    r = Tracer(f, aa_levels=0, max_depth=0, ambient=1.0).run()
    img = r.rgb.numpy()
    red = (img[..., 0] > 0.8) & (img[..., 1] < 0.1) & (img[..., 2] < 0.1)
    ys, xs = np.nonzero(red)
    assert len(ys) > 4
    # The front (+z) face spans the frame centre; its mark is in its top-left corner.
    assert ys.mean() < 32 and xs.mean() < 32


def _lit_scene(**mat):
    ground = _prim(
        0,
        "plane",
        {"width": 2000.0, "length": 2000.0, "axis": "Y"},
        translate(0, -100, -600),
        diffuse_color=np.array([0.8, 0.8, 0.8]),
        **mat,
    )
    ball = _prim(
        1, "sphere", {"radius": 40.0}, translate(0, -20, -600), diffuse_color=np.array([0.9, 0.1, 0.1])
    )
    light = Light("/World/Light", "point", np.ones(3), translate(0, 400, -600))
    return ground, ball, light


def test_shadow_lies_where_geometry_says():
    ground, ball, light = _lit_scene()
    fr = _frame([ground, ball], [light], size=8, focal=50.0, gate=36.0)
    tr = Tracer(fr, max_depth=0, ambient=0.0)
    # Straight below the ball (light overhead) the ground is in shadow; 200 mm to the side it is lit.
    cam = fr.camera
    pts = torch.tensor([[0.0, -100.0, -600.0], [200.0, -100.0, -600.0]], dtype=torch.float64)
    x, y, _ = cam.project(pts)
    out = tr.trace_points(x.float(), y.float())
    # The line of sight from the camera (origin) to (0, -100, -600) passes 79 mm from the ball's
    # centre, so the ground there is visible.
    assert int(out["surface_id"][0]) == 0 and int(out["surface_id"][1]) == 0
    assert float(out["rgb"][0].sum()) < 1e-6
    assert float(out["rgb"][1].sum()) > 0.1
    no_shadow = Tracer(fr, max_depth=0, ambient=0.0, shadows=False).trace_points(x.float(), y.float())
    assert float(no_shadow["rgb"][0].sum()) > 0.1


def test_mirror_reflects_the_ball():
    ground, ball, light = _lit_scene(roughness=0.0, metallic=1.0)
    ground.material.diffuse_color = np.array([0.9, 0.9, 0.9])
    fr = _frame([ground, ball], [light], size=8)
    cam = fr.camera
    # Mirror point on the ground plane y = -100 that reflects the ball's centre (0, -20, -600):
    # image of the centre is (0, -180, -600); the line from the eye crosses y = -100 at z = -600 * 100 / 180.
    z = -600.0 * 100.0 / 180.0
    pts = torch.tensor([[0.0, -100.0, z], [300.0, -100.0, z]], dtype=torch.float64)
    x, y, _ = cam.project(pts)
    on = Tracer(fr, max_depth=1, ambient=0.3).trace_points(x.float(), y.float())
    off = Tracer(fr, max_depth=0, ambient=0.3).trace_points(x.float(), y.float())
    assert int(on["surface_id"][0]) == 0
    red = on["rgb"][0] - off["rgb"][0]
    assert float(red[0]) > 0.1 and float(red[0]) > 3 * float(red[1])  # the ball is red
    side = on["rgb"][1] - off["rgb"][1]
    assert float(side[0]) < float(red[0])


def test_clear_glass_with_unit_ior_is_invisible():
    ground, ball, light = _lit_scene()
    glass = _prim(
        2,
        "plane",
        {"width": 500.0, "length": 500.0, "axis": "Z"},
        translate(0, 0, -300),
        opacity=0.0,
        ior=1.0,
    )
    a = Tracer(_frame([ground, ball], [light], size=24), max_depth=2, aa_levels=0).run()
    b = Tracer(_frame([ground, ball, glass], [light], size=24), max_depth=2, aa_levels=0).run()
    np.testing.assert_allclose(a.rgb.numpy(), b.rgb.numpy(), atol=2e-3)
    assert bool((b.surface_id == 2).any())  # the glass is the first hit, yet shows what is behind it


def test_adaptive_sampler_counts_on_a_synthetic_edge():
    W, H, edge = 12, 7, 5.3

    def trace(x, y):
        v = (x >= edge).float()[:, None].expand(-1, 3)
        return {"rgb": v.contiguous()}

    res = adaptive_sample(W, H, 0, 2, 25.0, trace)
    # Level 1: the column of pixels holding the edge splits: per pixel 1 centre + 2 side midpoints,
    # plus the H + 1 top/bottom midpoints shared down the column.
    # Level 2: in each split pixel the two quarter squares holding the edge split again.
    assert res.counts == [(W + 1) * (H + 1), 4 * H + 1, 8 * H + 1]
    w = res.weights()
    assert abs(float(w.sum()) - W * H) < 1e-4
    res0 = adaptive_sample(W, H, 0, 2, 255.0, trace)
    assert res0.counts == [(W + 1) * (H + 1), 0]


def test_paper_scene_samples_and_image():
    r = Tracer(paper_frame(96), overscan_px=2.5).run()
    s = r.samples
    s.validate()
    assert r.rgb.shape == (96, 96, 3)
    assert s.overscan_px == 3
    assert len(s) > 99 * 99  # corners of the frame and the margin, plus subdivision
    assert r.counts[1] > 0
    assert set(torch.unique(s.surface_id).tolist()) == {0, 1, 2}
    # the first hits tile the frame and its margin (hidden samples stand for film behind them)
    np.testing.assert_allclose(float(s.weight[s.layer == 0].sum()), (96 + 6) ** 2, rtol=1e-6)
    assert s.id_to_path[1] == "/World/BrownSphere"
    # Depths near the paper's distances: sphere ~290 mm, cube ~550 mm, background ~980 mm.
    assert 265 < float(s.depth[s.surface_id == 1].min()) < 290
    assert 450 < float(s.depth[s.surface_id == 0].min()) < 550
    assert 900 < float(s.depth[s.surface_id == 2].max()) < 990


def test_determinism_same_frame_twice():
    f = paper_frame(48, shutter=(-0.25, 0.25), cube_motion_mm=(20.0, 0.0, 0.0))
    a = Tracer(f).trace()
    b = Tracer(f).trace()
    for name in ("film_xy", "rgb", "depth", "surface_id", "motion", "depth_open", "depth_close", "weight"):
        assert torch.equal(getattr(a, name), getattr(b, name)), name


def test_object_motion_vectors_match_finite_differences():
    delta = np.array([30.0, -10.0, 40.0])
    f = paper_frame(48, shutter=(-0.25, 0.25), cube_motion_mm=tuple(delta))
    tr = Tracer(f, aa_levels=0, max_depth=0)
    s = tr.trace()
    cube = s.surface_id == 0
    static = s.surface_id == 2
    assert int(cube.sum()) > 50
    assert float(s.motion[static].abs().max()) == 0.0
    # Finite differences of the projection of each cube point moved by -delta/2 and +delta/2.
    x, y = s.film_xy[cube, 0].double(), s.film_xy[cube, 1].double()
    o, d = f.camera.pinhole_rays(x, y)
    hits = tr.intersect(o.float(), d.float())
    P = hits.p.double()
    dd = torch.tensor(delta, dtype=torch.float64)
    xo, yo, zo = f.camera.project(P - dd / 2)
    xc, yc, zc = f.camera.project(P + dd / 2)
    np.testing.assert_allclose(s.motion[cube, 0].numpy(), (xc - xo).numpy(), atol=2e-3)
    np.testing.assert_allclose(s.motion[cube, 1].numpy(), (yc - yo).numpy(), atol=2e-3)
    np.testing.assert_allclose(s.depth_close[cube].numpy(), zc.numpy(), rtol=1e-5)
    np.testing.assert_allclose(s.depth_open[cube].numpy(), zo.numpy(), rtol=1e-5)


def test_camera_motion_vectors():
    sph = _prim(0, "sphere", {"radius": 50.0}, translate(0, 0, -500))
    base = _frame([sph], size=16, shutter=(0.0, 0.5))
    cam_o = Camera(base.camera.lens, base.camera.filmback, base.camera.shutter, translate(-5, 0, 0))
    cam_c = Camera(base.camera.lens, base.camera.filmback, base.camera.shutter, translate(5, 0, 0))
    f = Frame(1.0, base.camera, base.scene, camera_open=cam_o, camera_close=cam_c)
    s = Tracer(f, aa_levels=0, max_depth=0).trace()
    hit = s.surface_id == 0
    # The camera moves +x by 10 mm: static points at depth z move -10 F / z on film (mm).
    pitch = 36.0 / 16
    expect = -10.0 * 50.0 / s.depth[hit] / pitch
    np.testing.assert_allclose(s.motion[hit, 0].numpy(), expect.numpy(), rtol=2e-2, atol=1e-3)
    # Missed rays look at infinity: no motion from a camera translation.
    assert float(s.motion[~hit].abs().max()) < 1e-3


def _uv_sphere_mesh(r, n=48):
    th = np.linspace(0, np.pi, n)
    ph = np.linspace(0, 2 * np.pi, 2 * n, endpoint=False)
    T, P = np.meshgrid(th, ph, indexing="ij")
    pts = np.stack([r * np.sin(T) * np.sin(P), r * np.cos(T), r * np.sin(T) * np.cos(P)], -1).reshape(-1, 3)
    idx = np.arange(n * 2 * n).reshape(n, 2 * n)
    a, b = idx[:-1], np.roll(idx, -1, axis=1)[:-1]
    c, d = idx[1:], np.roll(idx, -1, axis=1)[1:]
    tris = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3), np.stack([b, c, d], -1).reshape(-1, 3)])
    return MeshData(pts, tris)


def test_mesh_through_embree_matches_analytic_sphere():
    r, D = 40.0, 400.0
    mesh = Primitive(0, "/World/Mesh", "mesh", {}, translate(0, 0, -D), mesh=_uv_sphere_mesh(r, 64))
    sph = _prim(0, "sphere", {"radius": r}, translate(0, 0, -D))
    a = Tracer(_frame([mesh], size=40), aa_levels=0, max_depth=0).trace()
    b = Tracer(_frame([sph], size=40), aa_levels=0, max_depth=0).trace()
    assert abs(int((a.surface_id == 0).sum()) - int((b.surface_id == 0).sum())) <= 8
    both = (a.surface_id == 0) & (b.surface_id == 0)
    np.testing.assert_allclose(a.depth[both].numpy(), b.depth[both].numpy(), atol=0.5)


def test_deforming_mesh_motion_uses_points_at_both_times():
    pts = np.array([[-100.0, -100, 0], [100, -100, 0], [100, 100, 0], [-100, 100, 0]])
    tris = np.array([[0, 1, 2], [0, 2, 3]])
    shift = np.array([6.0, 0.0, 0.0])
    m = MeshData(pts, tris, points_open=pts - shift / 2, points_close=pts + shift / 2)
    prim = Primitive(0, "/World/Card", "mesh", {}, translate(0, 0, -300), mesh=m)
    s = Tracer(_frame([prim], size=16, shutter=(-0.25, 0.25)), aa_levels=0, max_depth=0).trace()
    hit = s.surface_id == 0
    expect_px = 6.0 * 50.0 / 300.0 / (36.0 / 16)
    np.testing.assert_allclose(s.motion[hit, 0].numpy(), expect_px, rtol=1e-4)
    np.testing.assert_allclose(s.motion[hit, 1].numpy(), 0.0, atol=1e-4)


def test_bicubic_patch_is_a_surface():
    # A flat bicubic Bezier patch (4 x 4 control points, order 4) in z = 0, 200 mm square.
    g = np.linspace(-100, 100, 4)
    X, Y = np.meshgrid(g, g)
    pts = np.stack([X, Y, np.zeros_like(X)], -1).reshape(-1, 3)
    knots = np.array([0, 0, 0, 0, 1, 1, 1, 1.0])
    patch = PatchData(pts, 4, 4, 4, 4, knots, knots)
    prim = Primitive(0, "/World/Patch", "patch", {}, translate(0, 0, -300), patch=patch)
    s = Tracer(_frame([prim], size=16), aa_levels=0, max_depth=0).trace()
    hit = s.surface_id == 0
    assert int(hit.sum()) > 100
    np.testing.assert_allclose(s.depth[hit].numpy(), 300.0, rtol=1e-5)


def test_bump_map_changes_shading_not_geometry():
    f = paper_frame(48)
    a = Tracer(f, max_depth=0, aa_levels=0).trace()
    f.scene.primitives[1].material.bump = None
    b = Tracer(f, max_depth=0, aa_levels=0).trace()
    ball = a.surface_id == 1
    assert torch.equal(a.surface_id, b.surface_id) and torch.equal(a.depth, b.depth)
    assert float((a.rgb[ball] - b.rgb[ball]).abs().mean()) > 1e-3


def test_settings_are_checked():
    with pytest.raises(OptionError, match="aa_levels"):
        Tracer(paper_frame(8), aa_levels=-1)
    with pytest.raises(OptionError, match="overscan"):
        Tracer(paper_frame(8), overscan_px=-2)
    with pytest.raises(OptionError, match="no_such"):
        Tracer(paper_frame(8), no_such=1)


def test_rotated_cube_normals_point_at_the_camera():
    cube = _prim(0, "cube", {"size": 100.0}, translate(0, 0, -500) @ rotate("y", 30) @ rotate("x", 20))
    tr = Tracer(_frame([cube], size=16), aa_levels=0, max_depth=0)
    o, d = tr.camera.pinhole_rays(
        torch.full((5,), 8.0, dtype=torch.float64), torch.linspace(6, 10, 5).double()
    )
    h = tr.intersect(o.float(), d.float())
    assert bool((h.prim == 0).all())
    assert bool(((h.ng * d.float()).sum(-1) < 0).all())


def test_adaptive_sampler_matches_recursive_reference():

    W, H, m, levels = 9, 7, 1, 3

    def colour(x, y):
        inside = (x - 4.2) ** 2 + (y - 3.1) ** 2 < 2.7**2
        stripe = (x + 2 * y) % 3.0 < 0.4
        return np.where(inside, 0.9, 0.05) * np.array([1.0, 0.5, 0.2]) + np.where(stripe, 0.3, 0.0)

    def trace(x, y):
        xs, ys = x.double().numpy(), y.double().numpy()
        rgb = np.stack([colour(a, b) for a, b in zip(xs, ys, strict=True)])
        return {"rgb": torch.tensor(rgb, dtype=torch.float32)}

    res = adaptive_sample(W, H, m, levels, 25.0, trace)
    ref = reference_adaptive_sample(W, H, m, levels, 25.0, colour)
    fast = {(int(k % res.stride), int(k // res.stride)) for k in res.keys.tolist()}
    assert fast == set(ref)
    assert sum(res.counts[1:]) > 0


def test_mip_lookup_is_a_box_filter_and_wraps():
    from cinelens.trace.texture import MipTexture

    rng = np.random.default_rng(0)
    img = rng.uniform(size=(16, 16, 3)).astype(np.float32)
    mt = MipTexture(img)
    # Footprint of 4 texels: level 2, whose texels are 4x4 box means of the image.
    boxes = img.reshape(4, 4, 4, 4, 3).mean((1, 3))
    uv = torch.tensor([[(1 + 0.5) / 4, 1 - (2 + 0.5) / 4]])  # level-2 texel (row 2, col 1)
    got = mt.lookup(uv, torch.tensor([4 / 16]))
    np.testing.assert_allclose(got.numpy()[0], boxes[2, 1], rtol=1e-5)
    # Half-way between levels 2 and 3 the result blends them equally.
    lvl3 = img.reshape(2, 8, 2, 8, 3).mean((1, 3))
    got = mt.lookup(torch.tensor([[0.25, 0.75]]), torch.tensor([(2**2.5) / 16]))
    np.testing.assert_allclose(
        got.numpy()[0],
        0.5 * (mt.lookup(torch.tensor([[0.25, 0.75]]), torch.tensor([4 / 16]))[0].numpy() + lvl3[0, 0]),
        rtol=1e-5,
    )
    uv = torch.tensor([[0.3, 0.6]])
    for mode in ("repeat", "clamp", "mirror", "black"):
        inside = mt.lookup(uv, None, mode, mode)
        assert torch.isfinite(inside).all()
    np.testing.assert_allclose(
        mt.lookup(uv + 1.0, None, "repeat", "repeat").numpy(),
        mt.lookup(uv, None, "repeat", "repeat").numpy(),
        atol=1e-6,
    )
    np.testing.assert_allclose(
        mt.lookup(torch.tensor([[1.7, 0.5]]), None, "clamp", "clamp").numpy(),
        mt.lookup(torch.tensor([[0.999, 0.5]]), None, "clamp", "clamp").numpy(),
        atol=1e-6,
    )
    assert float(mt.lookup(torch.tensor([[1.7, 0.5]]), None, "black", "black").abs().max()) == 0.0


@pytest.mark.parametrize("kind", ["rect", "sphere"])
def test_area_lights_cast_soft_shadows(kind):
    ground, ball, _ = _lit_scene()
    M = translate(0, 400, -600) @ rotate("x", -90)  # emitting straight down (local -z)
    light = Light("/World/Area", kind, np.ones(3), M, radius_mm=120.0, width_mm=240.0, height_mm=240.0)
    fr = _frame([ground, ball], [light], size=8)
    tr = Tracer(fr, max_depth=0, ambient=0.0, light_samples=64)
    xs = np.array([0.0, 60.0, 400.0])  # under the ball, at the shadow's edge, far away
    pts = torch.tensor([[x, -100.0, -600.0] for x in xs], dtype=torch.float64)
    x, y, _ = fr.camera.project(pts)
    lum = tr.trace_points(x.float(), y.float())["rgb"].sum(-1)
    full = (
        Tracer(fr, max_depth=0, ambient=0.0, light_samples=64, shadows=False)
        .trace_points(x.float(), y.float())["rgb"]
        .sum(-1)
    )
    frac = (lum / full).tolist()
    assert frac[0] < 0.05
    assert 0.05 < frac[1] < 0.95  # penumbra: part of the light is hidden
    assert frac[2] > 0.999


def test_inverse_square_falloff():
    ground, _, light = _lit_scene()
    fr = _frame([ground], [light], size=8)
    pts = torch.tensor([[0.0, -100.0, -600.0]], dtype=torch.float64)
    x, y, _ = fr.camera.project(pts)
    a = Tracer(fr, max_depth=0, ambient=0.0).trace_points(x.float(), y.float())["rgb"]
    b = Tracer(fr, max_depth=0, ambient=0.0, light_falloff="inverse_square").trace_points(
        x.float(), y.float()
    )["rgb"]
    np.testing.assert_allclose((b / a).numpy(), (1000.0 / 500.0) ** 2, rtol=1e-3)


def test_fresnel_dielectric():
    from cinelens.trace.shade import fresnel_dielectric

    cos = torch.tensor([1.0, 0.5, 0.0, 0.3])
    eta = torch.tensor([1 / 1.5, 1 / 1.5, 1 / 1.5, 1.5])
    r, cost, tir = fresnel_dielectric(cos, eta)
    assert float(r[0]) == pytest.approx(((1.5 - 1) / (1.5 + 1)) ** 2, rel=1e-6)  # normal incidence: 0.04
    assert float(r[2]) == pytest.approx(1.0)  # grazing
    assert bool(tir[3]) and float(r[3]) == 1.0  # inside glass beyond the critical angle
    assert 0.04 < float(r[1]) < 1.0
    # Snell's law: sin_t = eta sin_i.
    assert float(torch.sqrt(1 - cost[1] ** 2)) == pytest.approx(float(eta[1] * math.sqrt(1 - 0.25)), rel=1e-6)


def test_camera_pan_moves_the_background_at_infinity():
    base = _frame([], size=16, shutter=(0.0, 1.0))
    pan = 2.0  # degrees about +y over the shutter: the view turns left, the world slides right
    cam_o = Camera(base.camera.lens, base.camera.filmback, base.camera.shutter, rotate("y", -pan / 2))
    cam_c = Camera(base.camera.lens, base.camera.filmback, base.camera.shutter, rotate("y", pan / 2))
    f = Frame(1.0, base.camera, base.scene, camera_open=cam_o, camera_close=cam_c)
    s = Tracer(f, aa_levels=0, max_depth=0).trace()
    centre = (s.film_xy[:, 0] == 8) & (s.film_xy[:, 1] == 8)
    expect = 50.0 * math.tan(math.radians(pan)) / (36.0 / 16)
    assert float(s.motion[centre, 0]) == pytest.approx(expect, rel=1e-3)


def _moller_trumbore(o, d, V):
    """All rays x all triangles, float64: nearest t and triangle index (reference for Embree)."""
    e1, e2 = V[:, 1] - V[:, 0], V[:, 2] - V[:, 0]
    p = np.cross(d[:, None, :], e2[None])
    det = (e1[None] * p).sum(-1)
    inv = 1.0 / np.where(np.abs(det) < 1e-12, np.nan, det)
    s = o[:, None, :] - V[None, :, 0]
    u = (s * p).sum(-1) * inv
    q = np.cross(s, e1[None])
    v = (d[:, None, :] * q).sum(-1) * inv
    t = (e2[None] * q).sum(-1) * inv
    ok = (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    t = np.where(ok, t, np.inf)
    return t.min(1), t.argmin(1)


def test_embree_mesh_hits_match_a_brute_force_reference():
    rng = np.random.default_rng(11)
    pts = rng.uniform(-60, 60, size=(60, 3))
    tris = rng.integers(0, 60, size=(40, 3))
    tris = tris[(tris[:, 0] != tris[:, 1]) & (tris[:, 1] != tris[:, 2]) & (tris[:, 0] != tris[:, 2])]
    uv = rng.uniform(size=(len(tris), 3, 2))
    M = translate(10, -5, -400) @ rotate("y", 20)
    prim = Primitive(0, "/World/Soup", "mesh", {}, M, mesh=MeshData(pts, tris, uv=uv))
    tr = Tracer(_frame([prim], size=24), max_depth=0)
    xs = torch.linspace(0, 24, 25, dtype=torch.float64)
    yy, xx = torch.meshgrid(xs, xs, indexing="ij")
    o, d = tr.camera.pinhole_rays(xx.flatten(), yy.flatten())
    h = tr.intersect(o.float(), d.float())
    V = (pts @ M[:3, :3].T + M[:3, 3])[tris]
    t_ref, tri_ref = _moller_trumbore(o.numpy(), d.numpy(), V)
    hit = np.isfinite(t_ref)
    assert hit.sum() > 50
    agree = (h.prim.numpy() == 0) == hit
    assert agree.mean() > 0.99  # edge-grazing rays may differ in float32
    both = hit & (h.prim.numpy() == 0)
    np.testing.assert_allclose(h.t.numpy()[both], t_ref[both], rtol=1e-5)
    same_tri = h.tri.numpy()[both] == tri_ref[both]
    assert same_tri.mean() > 0.99
    # The interpolated uv of a hit is the barycentric mix of its triangle's corner uvs.
    P = h.p.double().numpy()[both][same_tri]
    Vt = V[tri_ref[both][same_tri]]
    e1, e2, r = Vt[:, 1] - Vt[:, 0], Vt[:, 2] - Vt[:, 0], P - Vt[:, 0]
    G = np.stack([e1, e2], -1)
    bary = np.linalg.lstsq(G[0], r[0], rcond=None)[0]
    uvt = uv[tri_ref[both][same_tri][0]]
    expect = (1 - bary.sum()) * uvt[0] + bary[0] * uvt[1] + bary[1] * uvt[2]
    np.testing.assert_allclose(h.uv.numpy()[both][same_tri][0], expect, atol=1e-4)


@settings(max_examples=40, deadline=None)
@given(
    st.floats(0.1, 50.0),
    st.tuples(*[st.floats(-1.0, 1.0)] * 3),
    st.tuples(*[st.floats(-1.0, 1.0)] * 3),
    st.sampled_from(["sphere", "cube", "cylinder", "cone", "capsule"]),
)
def test_hits_lie_on_the_surface(size, origin_dir, aim, kind):
    """Property: a hit point is inside the solid grown by 1e-7 and outside it shrunk by 1e-7."""
    u = np.array(origin_dir)
    u = u / np.linalg.norm(u) if np.linalg.norm(u) > 1e-6 else np.array([0.0, 0.0, 1.0])
    o = 3.0 * size * u  # outside every shape (bounding radius < 1.2 size)
    d = 0.4 * size * np.array(aim) - o
    d = d / np.linalg.norm(d)
    params = {"radius": 0.5 * size, "height": size, "size": size, "axis": "Y"}
    h = intersect_shape(kind, params, torch.tensor(o[None]), torch.tensor(d[None]))
    t = float(h.t[0])
    if not math.isfinite(t):
        return
    p = (o + t * d)[None]
    grow = {k: (v * (1 + 1e-7) if isinstance(v, float) else v) for k, v in params.items()}
    shrink = {k: (v * (1 - 1e-7) if isinstance(v, float) else v) for k, v in params.items()}
    assert inside_shape(kind, grow, p)[0]
    assert not inside_shape(kind, shrink, p)[0]


def test_bad_scene_values_raise_one_line_errors():
    from cinelens.errors import ShotError

    flat = _prim(0, "sphere", {"radius": 1.0}, np.diag([1.0, 0.0, 1.0, 1.0]))
    with pytest.raises(ShotError, match="/World/P0: world_from_object"):
        Tracer(_frame([flat]))
    odd = _prim(0, "torus", {}, np.eye(4))
    with pytest.raises(ShotError, match="unsupported shape kind 'torus'"):
        Tracer(_frame([odd]))


@pytest.mark.parametrize(("a", "b", "splits"), [(0.0, 0.04, True), (0.5, 0.75, False)])
def test_threshold_is_measured_on_display_encoded_values(a, b, splits):
    # An edge through the middle of pixel column 2: two corners at a, two at b; each corner is
    # |enc(a) - enc(b)| / 2 from the mean. Dark 0 | 0.04: 28 display levels (5 linear) -> split;
    # bright 0.5 | 0.75: 18.5 display levels (32 linear) -> no split.
    def trace(x, y):
        v = torch.where(x > 2.5, b, a).float()[:, None].expand(-1, 3)
        return {"rgb": v.contiguous()}

    res = adaptive_sample(5, 3, 0, 1, 25.0, trace)
    assert (res.counts[1] > 0) == splits
