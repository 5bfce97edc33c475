"""Silhouettes and coverage through real renders: the defects a premultiplied focus core must not have.

1. Every pixel of the bundled shots' frames is covered (alpha 1): no seam where depth layers meet, no hole
   under a blurred foreground, in both compositing modes (``cinelens shot render``, 128x128).
2. A sphere over empty sky (a shot written here with pxr): the sky is transparent (alpha 0, RGB 0), the
   sphere opaque, and its blurred fringe a ring of fractional alpha as wide as the circle of confusion.
3. A steeply receding plane whose depths span dozens of PSF tables, with an object in front: no column of
   the focused image steps by more than the plane's own gradient allows (no slab boundary shows).
4. In focus (every CoC below 0.1 px, or a pinhole) the focus processor gives back the tracer's pin-hole
   image on an adaptively antialiased frame: the footprints of the adaptive leaves tile each pixel exactly.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest
import torch
from pxr import Gf, UsdGeom, UsdLux
from typer.testing import CliRunner

from cinelens.camera import Camera, Filmback, Lens
from cinelens.cli.app import app
from cinelens.focus import FocusProcessor
from cinelens.image import read_exr
from cinelens.render import RenderOptions, render_frame
from cinelens.samples.buffer import SampleBuffer
from cinelens.shot import read_shot
from cinelens.trace import Tracer
from tests._shot_util import SHOTS, add_camera, add_settings, new_stage

runner = CliRunner()
MPU = 0.01  # centimetre stages: 1 scene unit = 10 mm


def _units(mm: float) -> float:
    """Millimetres in scene units of a centimetre stage."""
    return mm / (1000.0 * MPU)


def _header_premultiplied(path: Path):
    """``cinelens:alpha_premultiplied`` as OpenImageIO reads it from the file (not cinelens's reader)."""
    inp = oiio.ImageInput.open(str(path))
    try:
        return inp.spec().getattribute("cinelens:alpha_premultiplied")
    finally:
        inp.close()


def footprint_image(samples: SampleBuffer, values: torch.Tensor) -> torch.Tensor:
    """Box-filter per-sample ``values`` (N, C) over the samples' footprints: (H, W, C) float64.

    Each of a sample's four footprint squares (``SampleBuffer.footprint``, side ``s`` px, in the quadrant
    (x-, y-), (x+, y-), (x-, y+), (x+, y+) about ``film_xy``) adds ``s^2 x value`` to the pixel holding the
    square's centre; squares outside the raster (overscan) are left out. The tracer's squares are quarters
    of its adaptive leaves, which never straddle a pixel, so for the tracer's samples this is its pin-hole
    image (the area-weighted mean of each pixel's leaves' corner means), and with ``values`` = alpha the
    pin-hole coverage.
    """
    W, H = samples.width_px, samples.height_px
    x, y = samples.film_xy[:, 0].double(), samples.film_xy[:, 1].double()
    v = values.double().reshape(len(samples), -1)
    out = torch.zeros(H * W, v.shape[1], dtype=torch.float64)
    for q, (sx, sy) in enumerate(((-1, -1), (1, -1), (-1, 1), (1, 1))):
        s = samples.footprint[:, q].double()
        px = torch.floor(x + sx * s / 2).long()
        py = torch.floor(y + sy * s / 2).long()
        ok = (s > 0) & (px >= 0) & (px < W) & (py >= 0) & (py < H)
        out.index_add_(0, (py * W + px)[ok], (v * (s * s)[:, None])[ok])
    return out.reshape(H, W, -1)


def _where(mask: np.ndarray) -> str:
    ys, xs = np.nonzero(mask)
    return f"{len(ys)} px, first (y={ys[0]}, x={xs[0]})" if len(ys) else "none"


# --------------------------------------------------------------------------------------------------------
# 1. The bundled shots are covered everywhere
# --------------------------------------------------------------------------------------------------------

FULL_COVERAGE = [
    ("focus_pull", 1, None),
    ("focus_pull", 24, None),
    ("focus_pull", 48, None),
    ("motion", 24, None),
    ("focus_pull", 24, "paper"),
]


@pytest.mark.parametrize(
    ("shot", "frame", "compositing"),
    FULL_COVERAGE,
    ids=[f"{s}-{f}-{c or 'layered'}" for s, f, c in FULL_COVERAGE],
)
def test_bundled_shot_frames_are_covered_everywhere(tmp_path, shot, frame, compositing):
    """The bundled scenes have a background behind everything: every pixel sees an opaque surface, so
    alpha is 1 everywhere (1e-4: float32 sums of a few hundred coverages). A seam between depth layers,
    a layer cut where its depths skip a table, or a hole under a blurred foreground (the farther layer
    not continued under it) shows as a pixel below that; focus_pull 1 / 24 / 48 put the focus on the
    near sphere, between, and on the far cube; motion 24 smears a layer along its path."""
    args = ["shot", "render", str(SHOTS / f"{shot}.usda"), "-o", str(tmp_path), "-f", str(frame)]
    args += ["-r", "128x128", "-q"] + (["--compositing", compositing] if compositing else [])
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    exr = tmp_path / f"{shot}.{frame:04d}.exr"
    e = read_exr(exr)
    a, rgb = e.channel("A"), e.pixels[..., :3]
    assert a.shape == (128, 128)
    y, x = np.unravel_index(int(a.argmin()), a.shape)
    assert a.min() >= 1.0 - 1e-4, f"alpha {a.min():.6f} at (y={y}, x={x}), expected 1; {_where(a < 1 - 1e-4)}"
    assert a.max() <= 1.0 + 1e-6
    assert rgb.min() >= 0.0, f"negative RGB {rgb.min()} ({_where(rgb.min(axis=-1) < 0)})"
    assert _header_premultiplied(exr) == 1


# --------------------------------------------------------------------------------------------------------
# 2. A blurred sphere over empty sky
# --------------------------------------------------------------------------------------------------------

SKY_N = 128  # raster, px (square)
SKY_GATE_MM = 36.0
SKY_FOCAL_MM = 50.0
SKY_F_STOP = 1.4
SKY_FOCUS_MM = 3000.0  # far behind the sphere: it is blurred
SKY_DIST_MM = 600.0  # sphere centre, on the optical axis
SKY_RADIUS_MM = 60.0


def _sky_shot(path: Path) -> Path:
    """A camera at the origin looking down -z, one sphere on its axis, a distant light, nothing else."""
    stage = new_stage(path, MPU, 1, 1)
    UsdGeom.Xform.Define(stage, "/World")
    add_camera(
        stage,
        mm_focal=SKY_FOCAL_MM,
        mm_gate=(SKY_GATE_MM, SKY_GATE_MM),
        f_stop=SKY_F_STOP,
        focus_units=_units(SKY_FOCUS_MM),
    )
    add_settings(stage, resolution=(SKY_N, SKY_N))
    ball = UsdGeom.Sphere.Define(stage, "/World/Ball")
    ball.CreateRadiusAttr(_units(SKY_RADIUS_MM))
    ball.AddTranslateOp().Set(Gf.Vec3d(0.0, 0.0, -_units(SKY_DIST_MM)))
    ball.CreateDisplayColorAttr([(0.8, 0.5, 0.2)])
    sun = UsdLux.DistantLight.Define(stage, "/World/Sun")
    sun.CreateIntensityAttr(1.0)
    sun.AddRotateXYZOp().Set(Gf.Vec3f(-30.0, 20.0, 0.0))
    stage.GetRootLayer().Save()
    return path


@pytest.fixture(scope="module")
def sky(tmp_path_factory):
    """The sky shot, its silhouette (radius ``R`` px about the frame centre, CoC radius ``r`` px at the
    silhouette's depth) and a render per compositing mode (render_frame, disk PSF: its support is the CoC)."""
    root = tmp_path_factory.mktemp("sky")
    shot = _sky_shot(root / "sky.usda")
    frame = read_shot(str(shot)).frame(1.0)
    lens, fb = frame.camera.lens, frame.camera.filmback
    theta = math.asin(SKY_RADIUS_MM / SKY_DIST_MM)  # half-angle of the sphere's tangent cone
    R = SKY_FOCAL_MM * math.tan(theta) / fb.pixel_pitch_mm
    z_edge = (SKY_DIST_MM**2 - SKY_RADIUS_MM**2) / SKY_DIST_MM  # axial depth of the tangent circle
    r = float(lens.coc_radius_px(z_edge, fb, "fixed-fov"))
    yy, xx = np.mgrid[0:SKY_N, 0:SKY_N] + 0.5
    dist = np.hypot(xx - SKY_N / 2, yy - SKY_N / 2)  # pixel centre to the silhouette's centre, px
    renders = {}
    for mode in ("layered", "paper"):
        res = render_frame(1.0, str(shot), RenderOptions(str(root / mode), psf="disk", compositing=mode), "k")
        assert res.status == "rendered", res.error
        renders[mode] = read_exr(res.paths["exr"])
    return {"R": R, "r": r, "dist": dist, "renders": renders}


@pytest.mark.parametrize("mode", ["layered", "paper"])
def test_sky_is_transparent_and_the_sphere_opaque(sky, mode):
    """Rays that hit nothing are transparent film: alpha exactly 0 (and premultiplied RGB exactly 0)
    beyond the sphere's blur (silhouette R + CoC r + 2 px for the pixel and its footprints), 1 at the
    sphere's centre; alpha in [0, 1] and RGB >= 0 everywhere."""
    e = sky["renders"][mode]
    a, rgb, dist = e.channel("A"), e.pixels[..., :3], sky["dist"]
    R, r = sky["R"], sky["r"]
    assert 3.0 < r < 6.0 and 15.0 < R < 20.0  # really blurred, and the ring well inside the frame
    far = dist > R + r + 2.0
    assert np.all(a[far] == 0.0), f"alpha {a[far].max()} on the sky ({_where(far & (a != 0))}), expected 0"
    assert np.all(rgb[a == 0.0] == 0.0), f"RGB {np.abs(rgb[a == 0.0]).max()} where alpha is 0, expected 0"
    c = SKY_N // 2
    centre = a[c - 1 : c + 1, c - 1 : c + 1]
    assert centre.min() >= 1.0 - 1e-6, f"alpha {centre.min()} at the sphere's centre, expected 1"
    assert rgb[c, c].min() > 0.01  # lit
    assert a.min() >= 0.0 and a.max() <= 1.0 + 1e-6
    assert rgb.min() >= 0.0
    assert e.metadata["alpha_premultiplied"] == 1


def _ring(sky, mode):
    """Fractional-alpha pixels (1e-6 < alpha < 1 - 1e-6: float32 rounding of the composite's sums) and
    the nearest and farthest of them from the silhouette's centre, px."""
    a, dist = sky["renders"][mode].channel("A"), sky["dist"]
    frac = (a > 1e-6) & (a < 1.0 - 1e-6)
    return a, frac, float(dist[frac].min()), float(dist[frac].max())


def test_fringe_is_a_ring_as_wide_as_the_coc(sky):
    """Layered compositing (the default): the sphere over nothing is a sharp disk of radius R blurred by
    the CoC, so alpha is fractional only within r of the silhouette: the ring's width is 2 r (within 3 px:
    the rim's tables reach 4.8 px against the silhouette's 4.3, and the pixel and the footprints add half a
    pixel on each side), inside it the sphere covers the film (alpha 1)."""
    R, r, dist = sky["R"], sky["r"], sky["dist"]
    a, frac, inner, outer = _ring(sky, "layered")
    interior = dist < R - r - 2.0
    y, x = np.unravel_index(int(np.where(interior, a, 2.0).argmin()), a.shape)
    assert a[interior].min() >= 1.0 - 1e-6, (
        f"alpha {a[y, x]:.6f} at (y={y}, x={x}), {dist[y, x]:.1f} px from the centre inside the sphere's "
        f"blur ring (R={R:.2f}, r={r:.2f} px), expected 1"
    )
    assert R - r - 2.0 <= inner and outer <= R + r + 2.0, (inner, outer, R, r)
    assert abs((outer - inner) - 2.0 * r) <= 3.0, (
        f"ring {inner:.2f}..{outer:.2f} px, CoC diameter {2 * r:.2f}"
    )


def test_paper_fringe_lies_outside_the_silhouette(sky):
    """``mode="paper"`` (eq. (20) over all samples, composite.py's docstring): alpha is 1 wherever only
    opaque samples reach, so inside the silhouette it stays 1 up to the sky's own (small) CoC, and the
    sphere's light spread over the sky makes the fringe fractional out to R + r."""
    R, r = sky["R"], sky["r"]
    _, frac, inner, outer = _ring(sky, "paper")
    assert frac.any()
    assert R - 3.0 <= inner <= R, (inner, R)  # the sky's CoC radius at 1e7 mm is about 1 px
    assert R + r - 2.0 <= outer <= R + r + 2.0, (outer, R, r)


# --------------------------------------------------------------------------------------------------------
# 3. A steep plane across many PSF tables: no slab boundary shows
# --------------------------------------------------------------------------------------------------------

PW, PH = 64, 16  # raster, px
Z_NEAR, Z_FAR = 300.0, 3000.0  # the plane's depth at the left and right edges of the traced area, mm
#: 50 mm f/1.4 on a 6.7 mm gate (0.105 mm px), focused at 545 mm, where 1/z is halfway between the plane's
#: ends: the CoC radius goes 12.8 -> 0 -> 12.8 px across the traced area, 0.27 px per column, more than the
#: bank's 0.25 px between tables, so neighbouring columns of the plane skip tables (a slab boundary unless
#: the layers are joined where the surface continues).
PLANE_CAMERA = Camera(
    Lens(50.0, 1.4, 2.0 / (1.0 / Z_NEAR + 1.0 / Z_FAR)), Filmback(6.7, 6.7 * PH / PW, PW, PH)
)
OBJ = (36, 42, 4, 12)  # x0, x1, y0, y1 of a square in front of the plane, px
Z_OBJ = 500.0  # mm (the plane is at 620 mm behind it)


def _r_px(z_mm: float) -> float:
    """CoC radius of PLANE_CAMERA at depth z, px (fixed-fov film, eq. (8) with the film at F)."""
    return float(PLANE_CAMERA.lens.coc_radius_px(z_mm, PLANE_CAMERA.filmback, "fixed-fov"))


#: Margin traced around the frame: the largest CoC radius and 2 px (as the renderer's overscan).
PM = math.ceil(max(_r_px(Z_NEAR), _r_px(Z_FAR), _r_px(Z_OBJ))) + 2


def _plane_depth(x) -> torch.Tensor:
    """A plane seen through a pinhole has 1/z affine in film position: 300 mm at the traced area's left
    edge (x = -PM), 3000 mm at its right edge (x = PW + PM)."""
    t = (torch.as_tensor(x, dtype=torch.float64) + PM) / (PW + 2 * PM)
    return 1.0 / (1.0 / Z_NEAR + (1.0 / Z_FAR - 1.0 / Z_NEAR) * t)


def _plane_samples(pattern: str, colour: str) -> SampleBuffer:
    """The plane (surface 1) and the square in front (surface 2) as samples over the frame plus the
    margin: at pixel centres (footprint 0.5: the pixel) or at pixel corners (the tracer's level-0
    lattice, each standing for the pixel-sized square centred on it); the plane's colour constant or a
    ramp along x."""
    off, extra = (0.5, 0) if pattern == "centres" else (0.0, 1)
    xs = torch.arange(-PM, PW + PM + extra, dtype=torch.float64) + off
    ys = torch.arange(-PM, PH + PM + extra, dtype=torch.float64) + off
    Y, X = torch.meshgrid(ys, xs, indexing="ij")
    X, Y = X.flatten(), Y.flatten()
    x0, x1, y0, y1 = OBJ
    obj = (X >= x0) & (X < x1) & (Y >= y0) & (Y < y1)
    if colour == "flat":
        rgb = torch.tensor([0.6, 0.4, 0.2], dtype=torch.float64).expand(len(X), 3)
    else:
        rgb = torch.stack([0.2 + 0.6 * X / PW, torch.full_like(X, 0.4), 0.8 - 0.6 * X / PW], 1)
    rgb = torch.where(obj[:, None], torch.tensor([0.1, 0.9, 0.1], dtype=torch.float64), rgb)
    return SampleBuffer(
        film_xy=torch.stack([X, Y], 1).float(),
        rgb=rgb.float(),
        depth=torch.where(obj, torch.full_like(X, Z_OBJ), _plane_depth(X)).float(),
        surface_id=torch.where(obj, 2, 1).int(),
        width_px=PW,
        height_px=PH,
        overscan_px=float(PM),
    )


def _check_plane(pattern: str, colour: str, mode: str, columns: np.ndarray) -> None:
    """Focus the plane and check alpha and the column-to-column change on ``columns`` (W,) bool.

    Eq. (20) at a pixel is a weighted mean of the colours of the samples whose PSFs reach it. Of a
    constant colour that is the colour (float32 sums: 1e-5); of a ramp of slope g per column, the colour
    at the weights' centroid, which moves by 1 column per column plus at most the change of the PSF
    radius per column: the CoC radius is K |1/U - 1/z| and 1/z is affine in x on a plane, so |dr/dx| is
    one constant (0.27 px per column here). So no column may change by more than the pin-hole image's
    change x (1 + 2 |dr/dx|) (twice, for the PSF's shape beyond its radius) plus 1e-5. A seam between
    depth layers (a slab boundary, a layer cut where the depths skip a table) is a step of a fraction of
    the colour, and a dip of alpha: the film is covered everywhere (the square is in front of the plane),
    so alpha is 1 in every checked column.
    """
    buf = _plane_samples(pattern, colour)
    res = FocusProcessor(mode=mode)(buf, PLANE_CAMERA)
    assert len(res.bank.tables) >= 80 and float(res.bank.coc_radius_px.max()) > 10.0  # many tables, blurred
    k = torch.searchsorted(res.bank.depths_mm.double(), _plane_depth(torch.arange(PW) + 0.5))
    assert int(k.diff().abs().max()) >= 2  # neighbouring columns' depths skip a table

    a = res.alpha[0, 0].numpy()
    low = (a < 1.0 - 1e-5) & columns[None, :]
    assert not low.any(), f"alpha {a[low].min():.6f}, expected 1; {_where(low)}; column minima " + str(
        {int(j): round(float(a[:, j].min()), 4) for j in np.nonzero(low.any(axis=0))[0]}
    )

    out = res.rgb[0].permute(1, 2, 0).double().numpy()  # (H, W, 3), premultiplied by alpha = 1
    pin = footprint_image(buf, buf.rgb).numpy()
    step = np.abs(np.diff(out, axis=1)).max(axis=0)  # (W - 1, 3): the largest change column to column
    pin_step = np.abs(np.diff(pin, axis=1)).max(axis=0)
    drdx = (_r_px(Z_NEAR) + _r_px(Z_FAR)) / (PW + 2 * PM)  # r falls to 0 at the focus and rises again
    allowed = pin_step * (1.0 + 2.0 * drdx) + 1e-5
    pairs = columns[:-1] & columns[1:]
    over = (step > allowed) & pairs[:, None]
    j, c = np.unravel_index(int(np.where(pairs[:, None], step - allowed, -1).argmax()), step.shape)
    assert not over.any(), (
        f"column {j} -> {j + 1} channel {c} changes by {step[j, c]:.3g}, "
        f"the plane allows {allowed[j, c]:.3g} (pin-hole change {pin_step[j, c]:.3g}); "
        f"columns over: {np.nonzero(over.any(axis=1))[0].tolist()}"
    )


def _away_from_the_square() -> np.ndarray:
    """Columns farther from the square than its CoC radius plus the plane's there, plus 2 px, (W,) bool."""
    x0, x1 = OBJ[0], OBJ[1]
    reach = _r_px(Z_OBJ) + max(_r_px(float(_plane_depth(x))) for x in (x0, x1)) + 2.0
    keep = np.ones(PW, bool)
    keep[max(0, math.floor(x0 - reach)) : math.ceil(x1 + reach)] = False
    return keep


#: Columns whose light comes from the frame only: farther from the edges than the edge's CoC radius + 1.
EDGE_PX = math.ceil(max(_r_px(float(_plane_depth(0.0))), _r_px(float(_plane_depth(float(PW)))))) + 1


@pytest.mark.parametrize("mode", ["layered", "paper"])
@pytest.mark.parametrize("colour", ["flat", "ramp"])
@pytest.mark.parametrize("pattern", ["centres", "corners"])
def test_receding_plane_has_no_slab_seams(pattern, colour, mode):
    """Inside the frame (away from the square's blur and from the frame's edges, which the next test
    checks): no seam where the plane's depths skip tables (:func:`_check_plane`)."""
    columns = _away_from_the_square()
    columns[:EDGE_PX] = columns[PW - EDGE_PX :] = False
    assert columns.sum() >= 16
    _check_plane(pattern, colour, mode, columns)


@pytest.mark.parametrize(
    "mode",
    [
        "layered",
        "paper",
    ],
)
def test_receding_plane_has_no_seams_at_the_frame_edges(mode):
    """The frame's edge columns too: the tracer's overscan margin is the same plane (light from it blurs
    into the frame), so the layers must be joined there as inside the frame."""
    _check_plane("centres", "flat", mode, _away_from_the_square())


# --------------------------------------------------------------------------------------------------------
# 4. In focus, the focus processor returns the tracer's pin-hole image
# --------------------------------------------------------------------------------------------------------

FW, FH = 64, 48


def _in_focus_shot(path: Path, f_stop: float) -> Path:
    """A sphere half over a wall and half over empty sky (sharp edges: adaptive antialiasing splits them),
    depths 440..895 mm, focus 600 mm; at f/64 with a 50 mm lens every CoC is below 0.06 px."""
    stage = new_stage(path, MPU, 1, 1)
    UsdGeom.Xform.Define(stage, "/World")
    add_camera(stage, mm_focal=50.0, mm_gate=(36.0, 27.0), f_stop=f_stop, focus_units=_units(600.0))
    add_settings(stage, resolution=(FW, FH))
    ball = UsdGeom.Sphere.Define(stage, "/World/Ball")
    ball.CreateRadiusAttr(_units(60.0))
    ball.AddTranslateOp().Set(Gf.Vec3d(_units(-40.0), 0.0, _units(-500.0)))
    ball.CreateDisplayColorAttr([(0.8, 0.5, 0.2)])
    wall = UsdGeom.Cube.Define(stage, "/World/Wall")
    wall.CreateSizeAttr(1.0)
    wall.AddTranslateOp().Set(Gf.Vec3d(_units(150.0), 0.0, _units(-900.0)))
    wall.AddScaleOp().Set(Gf.Vec3f(_units(400.0), _units(600.0), _units(10.0)))
    wall.CreateDisplayColorAttr([(0.2, 0.6, 0.9)])
    sun = UsdLux.DistantLight.Define(stage, "/World/Sun")
    sun.CreateIntensityAttr(1.0)
    sun.AddRotateXYZOp().Set(Gf.Vec3f(-30.0, 20.0, 0.0))
    stage.GetRootLayer().Save()
    return path


@pytest.fixture(scope="module")
def in_focus(tmp_path_factory):
    """Traced frames (aa_levels=2) of the in-focus shot: a pinhole (f-number 0) and f/64, each with no
    overscan and with 3 px of it."""
    root = tmp_path_factory.mktemp("in_focus")
    out = {}
    for f_stop in (0.0, 64.0):
        frame = read_shot(str(_in_focus_shot(root / f"f{int(f_stop)}.usda", f_stop))).frame(1.0)
        for margin in (0, 3):
            out[f_stop, margin] = (frame, Tracer(frame, aa_levels=2, overscan_px=margin, device="cpu").run())
    return out


@pytest.mark.parametrize("mode", ["layered", "paper"])
@pytest.mark.parametrize("margin", [0, 3])
@pytest.mark.parametrize("f_stop", [0.0, 64.0], ids=["pinhole", "f64"])
def test_in_focus_output_is_the_pinhole_image(in_focus, f_stop, margin, mode):
    """With every CoC below 0.1 px (disk PSF: no diffraction rings) each sample's light stays in the
    cells its footprint covers, so pixel by pixel the focus output is the footprints' box filter of the
    samples: the tracer's pin-hole image (premultiplied: misses carry RGB 0) and the pin-hole coverage,
    to 1e-4. Antialiased edges (mixed pixels, sub-pixel leaves) and the sky (alpha 0) are in the frame."""
    frame, traced = in_focus[f_stop, margin]
    samples, lens, fb = traced.samples, frame.camera.lens, frame.camera.filmback
    assert traced.counts[1] > 0 and traced.counts[2] > 0  # adaptive antialiasing really split pixels
    if f_stop:
        d = samples.depth.double()  # the sky's samples too (at the far clipping depth)
        assert max(float(lens.coc_radius_px(float(z), fb, "fixed-fov")) for z in (d.min(), d.max())) < 0.1
    # the footprints tile the traced area, and their box filter is the tracer's pin-hole image
    span = (FW + 2 * margin) * (FH + 2 * margin)
    assert float(samples.footprint.double().pow(2).sum()) == pytest.approx(span, rel=1e-9)
    np.testing.assert_allclose(samples.footprint.double().pow(2).sum(1), samples.weight.double(), rtol=1e-6)
    pin_rgb = traced.rgb.double()
    np.testing.assert_allclose(footprint_image(samples, samples.rgb), pin_rgb, atol=1e-6)
    pin_a = footprint_image(samples, samples.alpha)[..., 0].numpy()
    assert np.any((pin_a > 0.01) & (pin_a < 0.99)) and pin_a.min() == 0.0 and pin_a.max() == 1.0
    assert float(samples.rgb[samples.alpha == 0].abs().max()) == 0.0

    res = FocusProcessor(mode=mode, psf="disk")(samples, frame.camera)
    rgb = res.rgb[0].permute(1, 2, 0).double().numpy()
    a = res.alpha[0, 0].double().numpy()
    err = np.abs(rgb - pin_rgb.numpy()).max(axis=-1)
    y, x = np.unravel_index(int(err.argmax()), err.shape)
    assert err.max() <= 1e-4, f"RGB {rgb[y, x]} at (y={y}, x={x}), pin-hole {pin_rgb[y, x].numpy()}"
    y, x = np.unravel_index(int(np.abs(a - pin_a).argmax()), a.shape)
    assert np.abs(a - pin_a).max() <= 1e-4, f"alpha {a[y, x]} at (y={y}, x={x}), pin-hole {pin_a[y, x]}"
