"""Hidden layers: the tracer continues each primary ray past its first hit (``TraceSettings.layers``)."""

from __future__ import annotations

import numpy as np
import OpenImageIO as oiio
import pytest
import torch
from typer.testing import CliRunner

from cinelens.camera import Camera, Filmback, Lens, Shutter
from cinelens.cli.app import app
from cinelens.errors import OptionError
from cinelens.samples import CHANNELS, SampleBuffer, deepexr
from cinelens.samples.deepexr import read_deep_exr, write_deep_exr
from cinelens.scene.types import Frame, Light, Material, Primitive, Scene, Texture
from cinelens.trace import Tracer, paper_frame, resize_frame
from cinelens.trace.paper import translate
from cinelens.trace.tracer import EDGE_SLACK_PX

PLANE_ID, DISC_ID = 0, 1
PLANE_RGB = np.array([0.2, 0.6, 0.4])


def _two_planes(f_number=1.4, focus_mm=1000.0, size=24, light=True, shutter=(0.0, 0.0)):
    """A wide plane facing the camera at 1000 mm and a disc (a thin closed cylinder, radius 30 mm: 8 px
    on the film at 24 px) in front of it at 500 mm; a point light at the camera, so the disc's shadow
    on the plane lies exactly behind the disc (as seen from the camera)."""
    plane = Primitive(
        PLANE_ID,
        "/World/Plane",
        "plane",
        {"width": 4000.0, "length": 4000.0, "axis": "Z"},
        translate(0, 0, -1000),
        Material(diffuse_color=PLANE_RGB),
    )
    disc = Primitive(
        DISC_ID,
        "/World/Disc",
        "cylinder",
        {"radius": 30.0, "height": 2.0, "axis": "Z"},
        translate(0, 0, -500),
        Material(diffuse_color=np.array([0.9, 0.1, 0.1])),
    )
    lights = [Light("/World/Light", "point", np.ones(3), translate(0, 0, 0))] if light else []
    cam = Camera(Lens(50.0, f_number, focus_mm), Filmback(9.0, 9.0, size, size), Shutter(*shutter), np.eye(4))
    scene = Scene([plane, disc], lights, {PLANE_ID: "/World/Plane", DISC_ID: "/World/Disc"})
    return Frame(1.0, cam, scene)


def _canonical(buf: SampleBuffer, mask: torch.Tensor) -> torch.Tensor:
    """Indices of the masked samples sorted by film position (y, then x)."""
    idx = torch.nonzero(mask).flatten()
    xy = buf.film_xy[idx].double()
    return idx[torch.argsort(xy[:, 1] * 1e6 + xy[:, 0])]


def _fields_equal(a: SampleBuffer, ia, b: SampleBuffer, ib, names=tuple(CHANNELS)) -> None:
    for name in names:
        assert torch.equal(getattr(a, name)[ia], getattr(b, name)[ib]), name


def test_one_layer_is_the_first_hit_trace_bit_for_bit():
    """``layers=1`` is the first-hit trace (what every trace was before hidden layers; the default is 2):
    no hidden sample, and exactly the first hits of a 2-layer trace."""
    fr = resize_frame(paper_frame(), 40, 40)
    one = Tracer(fr, layers=1).run()
    two = Tracer(fr, layers=2).run()
    n = len(one.samples)
    assert not one.samples.layer.any() and two.samples.layer.any()
    first = two.samples.layer == 0
    assert int(first.sum()) == n
    _fields_equal(
        one.samples,
        _canonical(one.samples, torch.ones(n, dtype=torch.bool)),
        two.samples,
        _canonical(two.samples, first),
        [c for c in CHANNELS if c != "layer"],
    )
    # with more layers the first hits are the same samples (each pixel now sorted front to back)
    fr5 = _two_planes(size=16)
    a, b = Tracer(fr5, layers=1).run(), Tracer(fr5, layers=3).run()
    first = b.samples.layer == 0
    assert int(first.sum()) == len(a.samples) and n > 0
    _fields_equal(
        a.samples,
        _canonical(a.samples, torch.ones(len(a.samples), dtype=torch.bool)),
        b.samples,
        _canonical(b.samples, first),
        [c for c in CHANNELS if c != "layer"],
    )
    for name in ("rgb", "depth", "surface_id", "motion"):  # the pin-hole image and AOVs are the first hits'
        assert torch.equal(getattr(a, name), getattr(b, name)), name


def test_disc_in_front_of_a_plane_gives_one_hidden_plane_sample_per_covered_corner():
    fr = _two_planes()
    tr = Tracer(fr, layers=2)
    # the disc (500 mm) is blurred on a lens focused at 1000 mm, the plane is sharp
    c_disc = float(tr.coc_px(torch.tensor([500.0])))
    assert c_disc > 2.0 and float(tr.coc_px(torch.tensor([1000.0]))) < 1e-6
    buf = tr.trace()
    disc = (buf.layer == 0) & (buf.surface_id == DISC_ID)
    hidden = buf.layer == 1
    assert set(buf.layer.unique().tolist()) == {0, 1}
    # every hidden sample stands behind a corner of the disc, with that corner's film area
    ids = torch.nonzero(disc).flatten().tolist()
    key = {tuple(xy): i for i, xy in zip(ids, buf.film_xy[disc].tolist(), strict=True)}
    ih = torch.nonzero(hidden).flatten()
    front = torch.tensor([key[tuple(xy)] for xy in buf.film_xy[ih].tolist()])
    _fields_equal(buf, ih, buf, front, ("film_xy", "weight", "footprint"))
    # the plane, not the disc's own back cap: a closed object's far side is skipped
    assert (buf.surface_id[hidden] == PLANE_ID).all()
    assert torch.allclose(buf.depth[hidden], torch.full_like(buf.depth[hidden], 1000.0), rtol=1e-5)
    assert (buf.alpha[hidden] == 1).all()
    # kept in the band the disc's blur can uncover: within c_disc (+ slack) of its silhouette (8 px
    # from the film centre), none deep inside it
    rad = (buf.film_xy - 12.0).norm(dim=-1)
    has = torch.zeros(len(buf), dtype=torch.bool)
    has[front] = True
    assert (has[disc & (rad > 8.0 - c_disc)]).all()
    assert not (has[disc & (rad < 8.0 - c_disc - EDGE_SLACK_PX - 1.5)]).any()
    assert bool((disc & (rad < 8.0 - c_disc - EDGE_SLACK_PX - 1.5)).any())
    assert buf.metadata["hidden_samples"] == [int(hidden.sum())]


def test_hidden_samples_are_shaded_with_the_occluders_shadow():
    fr = _two_planes()
    shadowed = Tracer(fr, layers=2, max_depth=0).trace()
    lit = Tracer(fr, layers=2, max_depth=0, shadows=False).trace()
    h1, h2 = _canonical(shadowed, shadowed.layer == 1), _canonical(lit, lit.layer == 1)
    ambient = 0.1 * torch.tensor(PLANE_RGB, dtype=torch.float32)
    # behind the disc the plane lies in the disc's shadow (light at the camera): the ambient term only
    assert torch.allclose(shadowed.rgb[h1], ambient.expand(h1.numel(), 3), atol=1e-6)
    # without shadow rays the same samples are lit: ambient + diffuse * N.L (> 0.9 here)
    assert (lit.rgb[h2] > ambient + 0.8 * torch.tensor(PLANE_RGB, dtype=torch.float32)).all()
    # a visible plane sample far from the disc is lit too (the shading is the visible samples')
    vis = (shadowed.layer == 0) & (shadowed.surface_id == PLANE_ID)
    assert float(shadowed.rgb[vis].max()) > 0.5


def test_more_layers_than_surfaces_add_nothing():
    fr = _two_planes(size=16)
    two = Tracer(fr, layers=2).trace()
    many = Tracer(fr, layers=6).trace()
    _fields_equal(two, slice(None), many, slice(None))
    assert many.metadata["hidden_samples"][1:] == [0, 0, 0, 0]


def test_no_hidden_samples_where_no_lens_can_uncover_them():
    pinhole = Tracer(_two_planes(f_number=0.0, size=16), layers=3).trace()
    assert not pinhole.layer.any()
    # a tiny aperture: every CoC under the threshold
    tiny = Tracer(_two_planes(f_number=2000.0, size=16), layers=3).trace()
    assert not tiny.layer.any()
    # the threshold decides: 0 keeps the surface behind the disc at its silhouette
    all_ = Tracer(_two_planes(f_number=2000.0, size=16), layers=3, layer_coc_px=0.0).trace()
    assert int((all_.layer == 1).sum()) > 0


def test_hidden_samples_move_with_their_surface():
    fr = _two_planes(size=16, shutter=(-0.25, 0.25))
    # move the plane 10 mm in x over the frame: the hidden samples carry the plane's motion
    plane = fr.scene.primitives[0]
    plane.world_from_object_open = translate(-5, 0, -1000)
    plane.world_from_object_close = translate(5, 0, -1000)
    buf = Tracer(fr, layers=2).trace()
    h = buf.layer == 1
    vis = (buf.layer == 0) & (buf.surface_id == PLANE_ID)
    assert int(h.sum()) > 0
    expected = float(buf.motion[vis][:, 0].mean())
    assert abs(expected) > 0.05
    assert torch.allclose(buf.motion[h][:, 0], torch.full_like(buf.motion[h][:, 0], expected), atol=1e-3)


def test_layered_deep_exr_round_trips_and_is_sorted_front_to_back(tmp_path):
    buf = Tracer(_two_planes(size=16), layers=2).trace()
    assert buf.layer.any()
    p = write_deep_exr(tmp_path / "s.samples.exr", buf)
    back = read_deep_exr(p)
    _fields_equal(buf, slice(None), back, slice(None))
    inp = oiio.ImageInput.open(str(p))
    spec = inp.spec()
    dd = inp.read_native_deep_image()
    inp.close()
    names = list(spec.channelnames)
    z, zb, a, lay = (names.index(c) for c in ("Z", "ZBack", "A", "layer"))
    deep_pixels = 0
    for i in range(spec.width * spec.height):
        n = dd.samples(i)
        zs = [dd.deep_value(i, z, s) for s in range(n)]
        assert zs == sorted(zs)  # front to back
        assert all(dd.deep_value(i, zb, s) == zs[s] for s in range(n))
        layers = [dd.deep_value_uint(i, lay, s) for s in range(n)]
        assert all(dd.deep_value(i, a, s) == 1.0 for s in range(n) if layers[s] > 0)
        deep_pixels += len(set(layers)) > 1
    assert deep_pixels > 10  # pixels holding a first hit and a hidden one


def test_files_without_the_layer_channel_read_as_first_hits(tmp_path, monkeypatch):
    buf = Tracer(_two_planes(size=8), layers=1).trace()  # a first-hit trace, as old files held
    old = tuple(c for c in deepexr.DEEP_CHANNELS if c not in ("layer", "ZBack"))
    monkeypatch.setattr(deepexr, "DEEP_CHANNELS", old)
    p = write_deep_exr(tmp_path / "old.samples.exr", buf)
    monkeypatch.undo()
    back = read_deep_exr(p)
    assert not back.layer.any() and back.layer.dtype == torch.int32
    _fields_equal(buf, slice(None), back, slice(None))


def test_layer_settings_are_checked():
    fr = _two_planes(size=8)
    for bad in ({"layers": 0}, {"layers": 17}, {"layers": 2.0}, {"layer_coc_px": -1.0}, {"film": "glass"}):
        with pytest.raises(OptionError):
            Tracer(fr, **bad)
    buf = SampleBuffer(torch.zeros(3, 2), torch.zeros(3, 3), torch.ones(3), torch.zeros(3), 4, 4)
    assert buf.layer.dtype == torch.int32 and not buf.layer.any()
    assert torch.equal(buf.select(torch.tensor([True, False, True])).layer, torch.zeros(2, dtype=torch.int32))


def test_cli_layers_option(tmp_path):
    shot = "shots/potmesil1981.usda"
    r = CliRunner().invoke(
        app,
        ["trace", shot, "--frame", "5", "--scale", "0.06", "--layers", "2", "--json", "-o", str(tmp_path)],
    )
    assert r.exit_code == 0, r.output
    import json

    out = json.loads(r.output)
    assert out["hidden_samples"][0] > 0
    back = read_deep_exr(out["outputs"]["samples"])
    assert int((back.layer == 1).sum()) == out["hidden_samples"][0]
    bad = CliRunner().invoke(app, ["trace", shot, "--layers", "0", "-o", str(tmp_path)])
    assert bad.exit_code == 2 and "--layers" in bad.output


def test_shot_render_layers_option_and_shot_setting(tmp_path):
    from pxr import Gf, Sdf, UsdGeom

    from cinelens.render import frame_paths
    from tests._shot_util import simple_shot

    path = tmp_path / "two.usda"
    stage = simple_shot(path, f_stop=2.0, focus_mm=1000.0, resolution=(32, 24))
    wall = UsdGeom.Cube.Define(stage, "/World/Wall")  # 4 m wide, its front face 1 m behind the ball
    wall.CreateSizeAttr(400.0)
    wall.AddTranslateOp().Set(Gf.Vec3d(0, 0, -350.0))
    stage.GetRootLayer().Save()

    def render(out, *extra):
        r = CliRunner().invoke(
            app, ["shot", "render", str(path), "-o", str(out), "--frames", "1", "--samples-out", "-q", *extra]
        )
        assert r.exit_code == 0, r.output
        return read_deep_exr(frame_paths(out, "two", 1)["samples"])

    first = render(tmp_path / "a", "--layers", "1")
    assert not first.layer.any()
    two = render(tmp_path / "b")  # the default: one hidden layer
    hidden = two.layer == 1
    assert int(hidden.sum()) > 0 and set(two.surface_id[hidden].tolist()) == {
        k for k, v in two.id_to_path.items() if v == "/World/Wall"
    }
    # the shot's cinelens:layers, and --layers over it
    cam = stage.GetPrimAtPath("/World/Cam")
    cam.CreateAttribute("cinelens:layers", Sdf.ValueTypeNames.Int).Set(1)
    stage.GetRootLayer().Save()
    assert not render(tmp_path / "c").layer.any()
    assert int((render(tmp_path / "d", "--layers", "2").layer == 1).sum()) == int(hidden.sum())
    bad = CliRunner().invoke(app, ["shot", "render", str(path), "-o", str(tmp_path / "e"), "--layers", "17"])
    assert bad.exit_code == 2 and "--layers" in bad.output


def _disc_over_texture(tmp_path, size=48):
    """The two-plane scene with a textured plane in focus and a uniform disc out of focus, unlit: the
    plane's colour is its texture (emissive), the disc's a constant (emissive), so a sample's colour is its
    surface's radiance, the same towards every point of the lens, as in the thin-lens closed form."""
    from cinelens.image import write_exr

    n = 256  # texels across the 4000 mm plane (15.6 mm each: 4.2 px on the 48 px film at 1000 mm)
    y, x = np.mgrid[0:n, 0:n].astype(np.float64)
    tex = np.stack(
        [0.2 + 0.15 * np.sin(x / 1.3), 0.3 + 0.4 * ((x // 3 + y // 3) % 2), 0.1 + 0.6 * (y % 7) / 7], -1
    ).astype(np.float32)
    path = write_exr(tmp_path / "tex.exr", {"R,G,B": tex})
    fr = _two_planes(f_number=1.4, focus_mm=1000.0, size=size, light=False)
    plane, disc = fr.scene.primitives
    plane.material = Material(diffuse_color=np.zeros(3), emissive_color=Texture(str(path), color_space="raw"))
    disc.material = Material(diffuse_color=np.zeros(3), emissive_color=np.array([0.9, 0.2, 0.1]))
    return fr


def _resolved(buf: SampleBuffer, mask: torch.Tensor, bank, size: int) -> torch.Tensor:
    """The masked samples splatted alone through ``bank`` (the processor's own tables, at the samples'
    depths): the accumulators (5, size, size) float64 (weighted premultiplied RGB, opacity, denominator)."""
    from tests._splat_util import splat_arrays

    acc = splat_arrays(
        buf.film_xy[mask, 0],
        buf.film_xy[mask, 1],
        buf.rgb[mask],
        buf.depth[mask],
        buf.weight[mask],
        bank,
        size,
        size,
        alpha=buf.alpha[mask],
        footprint=buf.footprint[mask],
        last="denominator",
    )
    return acc[:, 0].double()


@pytest.fixture(scope="module")
def traced_disc(tmp_path_factory):
    """The disc over the textured plane traced with one hidden layer and focused by the layered mode, and
    the thin-lens closed form ``out = FG b + P (1 - b)`` evaluated with the processor's own tables.

    Through a thin lens the plane in focus is seen through the part of the lens the disc leaves open,
    ``1 - b``, ``b`` the disc's film coverage blurred by its PSF (exact for an opaque plane occluder), and
    the disc adds its colour times ``b``; ``P`` is the plane's sharp image. The PSF's own discretisation
    (its tables, their sub-pixel phases, the samples' footprints) is kept out of the comparison by
    evaluating ``b`` and ``P`` with the tables the processor used: ``b`` is the disc's first hits
    splatted alone through its bank (eq. (20)'s denominator over them), ``P`` the plane's samples (its
    first hits and the hidden samples behind the disc) splatted alone at their depth (in focus: each
    spread over its footprint), normalised."""
    from cinelens.focus import FocusProcessor

    size = 48
    fr = _disc_over_texture(tmp_path_factory.mktemp("tex"), size)
    tr = Tracer(fr, layers=2, max_depth=0, shadows=False, ambient=0.0, overscan_px=8.0)
    c_disc = float(tr.coc_px(torch.tensor([499.0])))
    assert c_disc > 4.0  # the disc (its front cap at 499 mm) is blurred by a 4.8 px CoC radius
    buf = tr.trace()
    assert int((buf.layer == 1).sum()) > 0
    res = FocusProcessor(mode="layered", film="fixed-fov")(buf, fr.camera)
    got = res.rgb[0].permute(1, 2, 0).double()
    is_disc = buf.surface_id == DISC_ID
    disc_acc = _resolved(buf, is_disc, res.bank, size)
    plane_acc = _resolved(buf, buf.surface_id == PLANE_ID, res.bank, size)
    b = disc_acc[4]
    fg = buf.rgb[is_disc][0].double()
    assert torch.equal(buf.rgb[is_disc], buf.rgb[is_disc][:1].expand(int(is_disc.sum()), 3))  # uniform
    P = plane_acc[:3].permute(1, 2, 0) / plane_acc[4].clamp_min(1e-12)[..., None]
    want = fg * b[..., None] + P * (1 - b)[..., None]
    # P is known where the plane's samples cover the pixel; deep inside the disc no hidden sample was kept
    # (no lens point sees past it), and there b > 1 - 1e-4 (the plane there weighs less than 1e-4).
    known = (plane_acc[4] > 1 - 1e-4) | (b > 1 - 1e-4)
    assert known[8:-8, 8:-8].all()  # all but the frame's border, which the overscan's edge leaves partial
    first = FocusProcessor(mode="layered", film="fixed-fov")(buf.select(buf.layer == 0), fr.camera)
    r = (
        (torch.arange(size) + 0.5 - size / 2)[None, :] ** 2
        + (torch.arange(size) + 0.5 - size / 2)[:, None] ** 2
    ).sqrt()
    return dict(
        got=got,
        want=want,
        b=b,
        fg=fg,
        P=P,
        known=known,
        span=float(want.max() - want.min()),
        first=first.rgb[0].permute(1, 2, 0).double(),
        radius_px=r,
        disc_radius_px=30.0 * 50.0 / 500.0 / (9.0 / size),
    )


def test_traced_disc_over_textured_plane_is_the_thin_lens_closed_form(traced_disc):
    t = traced_disc
    got, want, b, fg, P, known, span = (t[k] for k in ("got", "want", "b", "fg", "P", "known", "span"))
    # Everywhere the result is "over" of the disc's colour on the plane's real texture behind it: one
    # opacity ``a`` per pixel explains all three channels.
    d = fg - P
    a = ((got - P) * d).sum(-1) / (d * d).sum(-1)
    over = fg * a[..., None] + P * (1 - a[..., None])
    assert float(((got - over).abs().max(-1).values / span)[known].max()) <= 1e-3
    # Outside the disc's silhouette (its outer fringe, the open plane) that opacity is the closed form's.
    err = (got - want).abs().max(-1).values / span
    outside = known & (t["radius_px"] > t["disc_radius_px"] + 0.5)
    assert float(err[outside].max()) <= 1e-3, float(err[outside].max())
    # Inside it (the inner fringe) the disc layer's alpha is eq. (20) over the disc and a transparent
    # complement placed at pixel centres, which does not tile the film exactly with the tracer's corner
    # footprints (its denominator reaches 1.0055 here): up to 0.6 % below b.
    assert float((a - b)[known].abs().max()) <= 6e-3
    # The fringe on the disc shows the texture behind it: from first hits alone the composite guesses it.
    err1 = (t["first"] - want).abs().max(-1).values / span
    assert float(err1[known].max()) > 0.05, float(err1[known].max())


def test_traced_disc_over_textured_plane_everywhere(traced_disc):
    """Everywhere, fringe included: the layer's complement tiles each cell with the tracer's corner
    footprints (one transparent sample per sub-pixel cell), so the disc's alpha is the closed form's."""
    t = traced_disc
    err = (t["got"] - t["want"]).abs().max(-1).values / t["span"]
    assert float(err[t["known"]].max()) <= 1e-3, float(err[t["known"]].max())
