"""Any renderer's deep EXR as focus input: hand-written standard deep files through ``cinelens focus``.

The two-plane scene: a textured background plane in focus and, in front of it, an opaque uniform disc
out of focus, written as OpenEXR deep pixels the way renderers write them (the disc's sample, with the
pixel's coverage as its A at the silhouette, and behind it the plane's sample, hidden or not). Through a
thin lens the plane is seen through the part of the lens the disc leaves open, so with ``T`` the PSF
table the processor uses at the disc's depth and ``cov`` the disc's per-pixel coverage:

    out = (cov x front) conv T + back x (1 - cov conv T)

(the background unblurred, being in focus).
"""

from __future__ import annotations

import numpy as np
import OpenImageIO as oiio
import pytest
import torch
import torch.nn.functional as F
from typer.testing import CliRunner

from cinelens.camera import Camera, Filmback, Lens
from cinelens.cli.app import app
from cinelens.focus import FocusProcessor, build_psf_bank
from cinelens.focus.image_input import border_px, far_depth_mm
from cinelens.image import read_exr
from cinelens.samples import SampleBuffer
from cinelens.samples.deep_input import deep_samples, is_samples_file, point_depth, read_deep_image
from cinelens.samples.deepexr import write_deep_exr
from tests._splat_util import splat_arrays

runner = CliRunner()
N = 64
NEAR_MM, FAR_MM = 1000.0, 2000.0
F_MM, N_STOP, GATE_MM = 100.0, 2.0, 6.4  # 0.1 mm pixels: 12.5 px CoC radius at the disc
FG = np.array([0.9, 0.2, 0.1])
LENS = ["--focal-length", str(F_MM), "--f-stop", str(N_STOP), "--gate", str(GATE_MM), "--depth-units", "mm"]


def disc(cx=31.3, cy=32.6, r=12.0, ss=16) -> np.ndarray:
    """(N, N) fraction of each pixel inside the disc (ss x ss points per pixel)."""
    o = (np.arange(ss) + 0.5) / ss
    y, x = np.mgrid[0:N, 0:N]
    xs = x[..., None, None] + o[None, None, None, :]
    ys = y[..., None, None] + o[None, None, :, None]
    return ((xs - cx) ** 2 + (ys - cy) ** 2 < r * r).mean(axis=(-1, -2))


def texture() -> np.ndarray:
    """(N, N, 3) the background plane's colour: stripes and a gradient (a fill could not guess it)."""
    y, x = np.mgrid[0:N, 0:N].astype(np.float64)
    return np.stack(
        [0.2 + 0.15 * np.sin(x / 2.3), 0.4 + 0.3 * ((x // 4 + y // 4) % 2), 0.1 + 0.8 * y / N], -1
    )


def scene_pixels(cov, back):
    """Per pixel, its deep samples front to back: (R, G, B, A, Z) tuples (colour premultiplied)."""
    px = {}
    for i in range(N):
        for j in range(N):
            s = []
            c = float(cov[i, j])
            if c > 0:
                s.append((*(c * FG), c, NEAR_MM))
            s.append((*back[i, j], 1.0, FAR_MM))
            px[(i, j)] = s
    return px


def write_deep(path, pixels, *, channels=("R", "G", "B", "A", "Z"), tile=None, extra=0, width=N, height=N):
    """A deep EXR holding ``pixels[(row, col)]`` = list of per-sample value tuples, through OpenImageIO's
    DeepData; ``extra`` more float channels (``id.*``) of junk that readers must ignore."""
    names = tuple(channels) + tuple(f"id.{k}" for k in range(extra))
    spec = oiio.ImageSpec(width, height, len(names), oiio.FLOAT)
    spec.channelnames = names
    if "A" in names:
        spec.alpha_channel = names.index("A")
    if "Z" in names:
        spec.z_channel = names.index("Z")
    spec.deep = True
    spec.attribute("compression", "zips")
    if tile:
        spec.tile_width = spec.tile_height = tile
    dd = oiio.DeepData()
    dd.init(spec)
    for (i, j), samples in pixels.items():
        p = i * width + j
        dd.set_samples(p, len(samples))
        for s, vals in enumerate(samples):
            for c, v in enumerate(tuple(vals) + (7.0,) * extra):
                dd.set_deep_value(p, c, s, float(v))
    out = oiio.ImageOutput.create(str(path))
    assert out is not None and out.open(str(path), spec), oiio.geterror()
    assert out.write_deep_image(dd), out.geterror()
    out.close()
    return path


def pixel_kernel(bank, depth_mm: float, reach: int = 40) -> torch.Tensor:
    """(2 reach + 1)^2 float64: where the processor puts a pixel-centre sample's light at ``depth_mm`` (one
    sample standing for its pixel, splatted alone through the bank's tables: their discretisation and the
    footprint's split over the table phases included)."""

    def one(v):
        return torch.tensor(v, dtype=torch.float32)

    c = reach + 0.5
    acc = splat_arrays(
        one([c]),
        one([c]),
        one([[1.0, 1.0, 1.0]]),
        one([depth_mm]),
        one([1.0]),
        bank,
        2 * reach + 1,
        2 * reach + 1,
        alpha=one([1.0]),
        footprint=torch.full((1, 4), 0.5),
        last="denominator",
    )
    return acc[3, 0].double()


def blurred(cov: np.ndarray, bank, depth_mm: float) -> np.ndarray:
    """``cov conv K`` (N, N), K the processor's kernel for a pixel at ``depth_mm`` (:func:`pixel_kernel`)."""
    k = pixel_kernel(bank, depth_mm)
    r = k.shape[-1] // 2
    v = F.pad(torch.tensor(cov, dtype=torch.float64)[None, None], (r,) * 4, mode="replicate")
    return F.conv2d(v, k.flip(-1, -2)[None, None])[0, 0].numpy()  # conv2d correlates: flipped, a convolution


def focus_cli(src, out, focus_mm=FAR_MM, *extra):
    r = runner.invoke(
        app, ["focus", str(src), *LENS, "--focus", str(focus_mm), "--no-preview", "-o", str(out), *extra]
    )
    return r


def focused(src, tmp_path, name="out.exr"):
    r = focus_cli(src, tmp_path / name)
    assert r.exit_code == 0, r.output
    img = read_exr(tmp_path / name)
    return img.pixels.astype(np.float64), img.metadata


def closed_form(cov, back):
    """(N, N, 3): the blurred disc over the plane in focus, and the blurred coverage ``cov conv K``."""
    cam = Camera(Lens(F_MM, N_STOP, FAR_MM), Filmback(GATE_MM, GATE_MM, N, N))
    bank = build_psf_bank(cam.lens, cam.filmback, NEAR_MM, FAR_MM, model="lommel", film="fixed-fov")
    b = blurred(cov, bank, NEAR_MM)[..., None]
    return b * FG + (1 - b) * back, b[..., 0]


def _scene_error(tmp_path):
    cov, back = disc(), texture()
    src = write_deep(tmp_path / "deep.exr", scene_pixels(cov, back), extra=2)
    got, meta = focused(src, tmp_path)
    want, b = closed_form(cov, back)
    span = float(want.max() - want.min())
    return np.abs(got[..., :3] - want).max(axis=-1) / span, got, meta, cov, back, b


def test_disc_over_textured_plane_is_the_thin_lens_closed_form(tmp_path):
    err, got, meta, cov, back, b = _scene_error(tmp_path)
    # Where the disc's layer is whole (on the disc and its inner fringe) the result is the closed form.
    on = cov > 0
    assert err[on].max() <= 1e-3, (err[on].max(), np.unravel_index(np.where(on, err, 0).argmax(), err.shape))
    assert err.max() <= 0.03  # and the outer fringe
    assert np.abs(got[..., 3] - 1.0).max() <= 1e-5  # the plane covers the film: opaque everywhere
    assert meta["deep_input"]["max_layers"] == 2
    # The fringe on the disc shows the texture behind it through the open part of the lens: without the
    # plane's hidden samples (first hits only) the composite has to guess it, and the guess is wrong there.
    first_hits = {k: v[:1] if v[0][3] >= 1 else v for k, v in scene_pixels(cov, back).items()}
    got2, _ = focused(write_deep(tmp_path / "first_hits.exr", first_hits), tmp_path, "out2.exr")
    span = float(got[..., :3].max() - got[..., :3].min())
    err2 = np.abs(got2[..., :3] - got[..., :3]).max(axis=-1) / span
    assert err2[on].max() > 0.05, err2[on].max()


def test_disc_over_textured_plane_everywhere(tmp_path):
    err = _scene_error(tmp_path)[0]
    assert err.max() <= 1e-3, (err.max(), np.unravel_index(err.argmax(), err.shape))


def test_untidy_samples_give_the_tidy_result(tmp_path):
    cov, back = disc(), texture()
    tidy = scene_pixels(cov, back)
    untidy = {k: v[::-1] for k, v in tidy.items()}  # back to front: not sorted by Z
    a, _ = focused(write_deep(tmp_path / "tidy.exr", tidy), tmp_path, "a.exr")
    b, _ = focused(write_deep(tmp_path / "untidy.exr", untidy), tmp_path, "b.exr")
    assert np.array_equal(a, b)


def _over(samples):
    """OpenEXR's flattening of one pixel's sorted (R, G, B, A) samples: front-to-back over."""
    out, t = np.zeros(4), 1.0
    for r, g, b, a in samples:
        out += t * np.array([r, g, b, a])
        t *= 1.0 - a
    return out


def _piece(sample, x):
    """The front fraction ``x`` of a volume sample (R, G, B, A): opacity ``1 - (1 - A)^x``, colour scaled by
    the opacities' ratio ("Interpreting OpenEXR Deep Pixels", splitting a volume sample)."""
    c, a = np.array(sample[:3]), sample[3]
    a2 = -np.expm1(x * np.log1p(-a))
    return (*(c * a2 / a), a2)


def _merge(s1, s2):
    """Two samples of the same depth range merged as that document's code does."""
    (c1, a1), (c2, a2) = (np.array(s1[:3]), s1[3]), (np.array(s2[:3]), s2[3])
    am = a1 + a2 - a1 * a2
    u1, u2 = -np.log1p(-a1), -np.log1p(-a2)
    return (*((c1 * u1 / a1 + c2 * u2 / a2) * am / (u1 + u2)), am)


def test_overlapping_volumes_are_split_and_merged_as_openexr_says(tmp_path):
    """A volumetric sample overlapping another and coincident point samples: tidied (split at every front
    and back, coincident pieces merged), each pixel flattens to the hand-tidied samples' over."""
    ch = ("R", "G", "B", "A", "Z", "ZBack")
    va, vb = (0.2, 0.1, 0.0, 0.4), (0.3, 0.3, 0.3, 0.5)
    pa, pb = (0.5, 0.0, 0.0, 0.5), (0.0, 0.5, 0.0, 0.5)
    pixels = {
        (0, 0): [(*va, 10.0, 30.0), (*vb, 20.0, 40.0)],  # two volumes overlapping over 20..30
        (0, 1): [(*pa, 15.0, 15.0), (*pb, 15.0, 15.0)],  # coincident points
        (1, 0): [(0.1, 0.1, 0.1, 1.0, 50.0, 50.0), (0.2, 0.2, 0.0, 0.3, 12.0, 20.0)],  # unsorted, no overlap
        (1, 1): [],
    }
    src = write_deep(tmp_path / "vol.exr", pixels, channels=ch, width=2, height=2)
    px = read_deep_image(src)
    assert px.tidied == 2
    want = {
        0: [_piece(va, 0.5), _merge(_piece(va, 0.5), _piece(vb, 0.5)), _piece(vb, 0.5)],
        1: [_merge(pa, pb)],
        2: [(0.2, 0.2, 0.0, 0.3), (0.1, 0.1, 0.1, 1.0)],
    }
    for p in range(3):
        sel = px.pixel == p
        assert np.all(np.diff(px.z[sel]) >= 0)
        np.testing.assert_allclose(np.column_stack([px.rgb[sel], px.alpha[sel]]), want[p], atol=2e-6)
        np.testing.assert_allclose(
            _over(np.column_stack([px.rgb[sel], px.alpha[sel]])), _over(want[p]), atol=2e-6
        )
    buf = deep_samples(px, far_mm=1e6)
    assert torch.equal(
        buf.footprint, torch.full_like(buf.footprint, 0.5)
    )  # every sample stands for its pixel
    film = torch.floor(buf.film_xy).long()
    inside = (film >= 0).all(1) & (film < 2).all(1)
    pixel = (film[:, 1] * 2 + film[:, 0])[inside]
    w, rgb, a = buf.weight[inside].double(), buf.rgb[inside].double(), buf.alpha[inside].double()
    layer, z = buf.layer[inside], buf.depth[inside].double()
    for p in range(4):
        sel = pixel == p
        first = sel & (layer == 0)
        # The first hits tile the pixel (the transparent remainder where the samples leave film open), and
        # they alone give the pixel's flattened colour and alpha: OpenEXR's front-to-back over.
        assert abs(float(w[first].sum()) - 1.0) < 1e-6
        flat = _over(want[p]) if p < 3 else np.zeros(4)
        np.testing.assert_allclose((w[first, None] * rgb[first]).sum(0).numpy(), flat[:3], atol=2e-6)
        np.testing.assert_allclose(float((w[first] * a[first]).sum()), flat[3], atol=2e-6)
        # Each deep sample keeps its whole opacity as film area (seen + hidden), opaque, at its own depth.
        if p < 3:
            q = px.pixel == p
            zs = point_depth(px.z[q], px.zback[q], px.alpha[q]).astype(np.float32)  # where buf puts them
            got = [float(w[sel & (a > 0) & (z == float(d))].sum()) for d in zs]
            np.testing.assert_allclose(got, [s[3] for s in want[p]], atol=2e-6)
            hidden = sel & (layer > 0)
            assert bool((a[hidden] == 1).all())
    assert sorted(buf.layer[inside][pixel == 0].tolist()) == [
        0,
        0,
        0,
        0,
        1,
        2,
    ]  # 3 seen, 2 hidden, the rest open
    assert float(buf.alpha[inside][pixel == 3].sum()) == 0.0  # the empty pixel: transparent film
    # a volume is a point where half its opacity is reached: the midpoint when faint, the front when opaque
    np.testing.assert_allclose(
        point_depth(np.array([10.0, 10, 10]), np.array([30.0] * 3), [0.0, 1.0, 0.5]),
        [20.0, 10.0, 10 + 20 * np.log(0.75) / np.log(0.5)],
    )


def test_tiled_deep_file_reads_as_the_scanline_one(tmp_path):
    cov, back = disc(), texture()
    pix = scene_pixels(cov, back)
    a = read_deep_image(write_deep(tmp_path / "scan.exr", pix))
    b = read_deep_image(write_deep(tmp_path / "tiled.exr", pix, tile=16))
    assert len(a) == len(b) == sum(len(v) for v in pix.values())
    for f in ("pixel", "rgb", "alpha", "z", "zback"):
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
    spec = oiio.ImageInput.open(str(tmp_path / "tiled.exr")).spec()
    assert spec.tile_width == 16
    r = focus_cli(tmp_path / "tiled.exr", tmp_path / "t.exr")
    assert r.exit_code == 0, r.output


def test_cinelens_samples_file_keeps_its_own_reader(tmp_path):
    n = 4
    buf = SampleBuffer(
        film_xy=torch.tensor([[0.25, 0.5], [1.5, 1.5], [2.5, 3.75], [3.5, 0.5]]),
        rgb=torch.rand(n, 3),
        depth=torch.full((n,), 1500.0),
        surface_id=torch.arange(n, dtype=torch.int32),
        width_px=4,
        height_px=4,
    )
    p = write_deep_exr(tmp_path / "samples.exr", buf)
    inp = oiio.ImageInput.open(str(p))
    assert is_samples_file(inp.spec())
    inp.close()
    inp = oiio.ImageInput.open(str(write_deep(tmp_path / "std.exr", {(0, 0): [(0.1, 0.1, 0.1, 1.0, 5.0)]})))
    assert not is_samples_file(inp.spec())
    inp.close()


def _one_line_exit_2(r, *words):
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, r.output
    for w in words:
        assert w in lines[0], r.output


@pytest.mark.parametrize(
    "case,pixels,channels,words",
    [
        ("no Z", {(0, 0): [(0.1, 0.1, 0.1, 1.0)]}, ("R", "G", "B", "A"), ("no depth channel",)),
        (
            "NaN",
            {(0, 0): [(np.nan, 0.1, 0.1, 1.0, 5.0)]},
            ("R", "G", "B", "A", "Z"),
            ("NaN", "'R'", "x=0, y=0"),
        ),
        (
            "NaN Z",
            {(0, 1): [(0.1, 0.1, 0.1, 1.0, np.nan)]},
            ("R", "G", "B", "A", "Z"),
            ("NaN depths", "x=1, y=0"),
        ),
        (
            "negative A",
            {(1, 0): [(0.1, 0.1, 0.1, -0.5, 5.0)]},
            ("R", "G", "B", "A", "Z"),
            ("negative", "'A'"),
        ),
        ("no A", {(0, 0): [(0.1, 0.1, 0.1, 5.0)]}, ("R", "G", "B", "Z"), ("without an alpha",)),
    ],
)
def test_bad_deep_input_is_one_line_exit_2(tmp_path, case, pixels, channels, words):
    src = write_deep(tmp_path / "bad.exr", pixels, channels=channels, width=2, height=2)
    _one_line_exit_2(focus_cli(src, tmp_path / "o.exr"), str(src), *words)
    assert not (tmp_path / "o.exr").exists()


@pytest.mark.parametrize("mode", ["layered", "paper"])
def test_semi_transparent_edge_over_nothing_is_the_blurred_disc(tmp_path, mode):
    """The disc alone (no plane: the film around it open, its edge pixels' A their coverage), out of focus:
    the output is its blurred coverage ``cov conv K`` as alpha and ``FG`` times it as premultiplied colour,
    in either mode (its open film is the transparent samples that eq. (20) needs)."""
    cov = disc()
    pixels = {k: [s for s in v if s[4] == NEAR_MM] for k, v in scene_pixels(cov, texture()).items()}
    cam = Camera(Lens(F_MM, N_STOP, FAR_MM), Filmback(GATE_MM, GATE_MM, N, N))
    px = read_deep_image(write_deep(tmp_path / "disc.exr", pixels))
    z_far = far_depth_mm(cam)
    pad = border_px(np.array([NEAR_MM, z_far]), cam)
    res = FocusProcessor(mode=mode)(deep_samples(px, far_mm=z_far, border_px=pad), cam)
    b = blurred(cov, res.bank, NEAR_MM)
    alpha = res.alpha[0, 0].double().numpy()
    rgb = res.rgb[0].permute(1, 2, 0).double().numpy()
    on = cov > 0
    assert np.abs(alpha - b)[on].max() <= 1e-3, np.abs(alpha - b)[on].max()
    assert np.abs(rgb - b[..., None] * FG)[on].max() <= 1e-3
    assert np.abs(alpha - b).max() <= 0.03  # the outer fringe in the layered mode


def test_data_window_beyond_the_frame_is_overscan(tmp_path):
    """A data window wider than the display window (a renderer's overscan): samples keep their film
    position, outside the frame where the data window is."""
    spec = oiio.ImageSpec(6, 5, 5, oiio.FLOAT)
    spec.channelnames = ("R", "G", "B", "A", "Z")
    spec.x, spec.y = -1, -2
    spec.full_x, spec.full_y, spec.full_width, spec.full_height = 0, 0, 4, 2
    spec.deep = True
    dd = oiio.DeepData()
    dd.init(spec)
    for p in range(30):
        dd.set_samples(p, 1)
        for c, v in enumerate((0.1 * p, 0.0, 0.0, 1.0, 100.0 + p)):
            dd.set_deep_value(p, c, 0, v)
    out = oiio.ImageOutput.create(str(tmp_path / "os.exr"))
    assert out.open(str(tmp_path / "os.exr"), spec) and out.write_deep_image(dd)
    out.close()
    buf = deep_samples(read_deep_image(tmp_path / "os.exr"))
    assert (buf.width_px, buf.height_px) == (4, 2)
    first = buf.film_xy[torch.argmin(buf.depth)].tolist()
    assert first == [-0.5, -1.5]  # data-window pixel (0, 0) is frame pixel (-1, -2)
    assert buf.overscan_px == 2.0  # the widest margin: 2 rows above the frame
    assert np.isclose(float(buf.rgb[torch.argmax(buf.depth), 0]), 2.9)


def _transmittance_by_rank(alpha, start):
    """The front-to-back product rank by rank (the slow twin of ``front_transmittance``)."""
    trans = np.ones(len(alpha))
    for i in range(len(alpha)):
        if i > start[i]:
            trans[i] = trans[i - 1] * (1.0 - alpha[i - 1])
    return trans


def test_front_transmittance_is_the_over_product_whatever_the_count():
    from cinelens.samples.deep_input import front_transmittance

    g = np.random.default_rng(3)
    counts = g.integers(0, 7, 300)
    alpha = g.choice([0.0, 1.0, 0.3, 0.9, 1e-9, 1 - 1e-9], counts.sum()) * g.uniform(0.5, 1.0, counts.sum())
    alpha[g.random(counts.sum()) < 0.1] = 1.0  # opaque samples: everything behind them gets exactly 0
    start = np.repeat(np.concatenate([[0], np.cumsum(counts)[:-1]]), counts)
    got, want = front_transmittance(alpha, start), _transmittance_by_rank(alpha, start)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=0)
    assert ((got == 0) == (want == 0)).all()
    n = 1_000_000  # one pixel of a million samples: linear time, the closed form
    t = front_transmittance(np.full(n, 1e-6), np.zeros(n, np.int64))
    np.testing.assert_allclose(
        t[[0, 1, n // 2, n - 1]], (1 - 1e-6) ** np.array([0, 1, n // 2, n - 1]), rtol=1e-9
    )


def test_a_deep_pixel_of_fifty_thousand_samples_focuses_through_the_cli(tmp_path):
    """One pixel of 50 000 thin samples (each alpha 1e-4) in front of an opaque one: read and focused in
    linear time (the rank-by-rank product took 17 s for 200 000), its coverage the samples' over."""
    n, a = 50_000, 1e-4
    stack = [(0.5 * a, 0.2 * a, 0.1 * a, a, 600.0 + k * 1e-3) for k in range(n)] + [
        (0.1, 0.1, 0.1, 1.0, 900.0)
    ]
    pixels = {(i, j): [(0.2, 0.2, 0.2, 1.0, 900.0)] for i in range(4) for j in range(4)}
    pixels[(1, 1)] = stack
    src = write_deep(tmp_path / "many.exr", pixels, width=4, height=4)
    r = runner.invoke(
        app,
        [
            "focus",
            str(src),
            "-F",
            "55",
            "-n",
            "0",
            "-U",
            "900",
            "--no-preview",
            "-o",
            str(tmp_path / "o.exr"),
        ],
    )
    assert r.exit_code == 0, r.output
    img = read_exr(tmp_path / "o.exr").pixels.astype(np.float64)
    seen = 1 - (1 - a) ** n  # the thin samples' share of the pixel
    np.testing.assert_allclose(img[1, 1, 0], 0.5 * seen + 0.1 * (1 - seen), rtol=1e-3)
    np.testing.assert_allclose(img[1, 1, 3], 1.0, atol=1e-5)


def test_a_deep_file_s_sample_count_is_held_to_the_work_budget(tmp_path):
    """A 4 x 4 deep EXR (96 KB) of a million samples: refused in one line under a 64 MiB budget, before any
    per-sample work; focused within the default budget (measured: 0.84 GB peak, the estimate 0.48 GB)."""
    from tests.fuzz.generators import deep_pixel_bytes

    src = tmp_path / "deep.exr"
    src.write_bytes(deep_pixel_bytes(1_000_000))
    args = ["focus", str(src), "-o", str(tmp_path / "o.exr"), "--no-preview", "--focal-length", "50"]
    args += ["--f-stop", "2", "--focus", "600", "--gate", "36"]
    r = CliRunner().invoke(app, [*args, "--max-memory", "64M"])
    assert r.exit_code == 2, r.output
    assert "its 1 000 015 deep samples would need" in r.output and "64 MiB (--max-memory)" in r.output
