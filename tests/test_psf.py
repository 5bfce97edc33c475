"""PSF tables and banks: the contract, pixel integration against the slow reference, the cache."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from cinelens.camera import Filmback, Lens
from cinelens.errors import InputError, OptionError
from cinelens.focus import (
    PSF_MODELS,
    PsfBank,
    PsfSpec,
    build_psf_bank,
    default_cache_dir,
    psf_table,
    register_psf_model,
)
from cinelens.focus import psf_models as psfmod
from cinelens.focus.pixel_area import disk_pixel_area
from cinelens.focus.psf_models import DiskModel, radial_tables
from cinelens.optics.diffraction import encircled_energy
from cinelens.optics.spectrum import band_wavelengths
from tests.reference.focus import reference_table

LENS = Lens(55.0, 5.6, 290.0)
FILM = Filmback(30.0, 30.0, 64, 64)  # the paper's gate at a test resolution


def _bank(**kw):
    kw.setdefault("cache", False)
    return build_psf_bank(LENS, FILM, kw.pop("zmin", 270.0), kw.pop("zmax", 1000.0), **kw)


@pytest.fixture(scope="module")
def lommel_bank():
    return _bank()


def test_bank_follows_the_contract(lommel_bank):
    b = lommel_bank
    k = b.depths_mm.numel()
    assert b.depths_mm.dtype == torch.float64 and b.coc_radius_px.dtype == torch.float64
    assert torch.all(b.depths_mm[1:] > b.depths_mm[:-1])
    assert b.depths_mm[0] == 270.0 and b.depths_mm[-1] == 1000.0
    assert b.coc_radius_px.shape == (k,) and len(b.tables) == k
    assert torch.equal(b.offsets, torch.tensor([0.25, 0.75], dtype=torch.float64))  # the quarters' centres
    assert b.model == "lommel" and b.film == "fixed-fov" and b.params["cache_key"]
    for t in b.tables:
        assert t.dtype == torch.float32 and t.ndim == 5 and t.shape[:3] == (1, 2, 2)
        assert t.shape[-1] == t.shape[-2] and t.shape[-1] % 2 == 1
        assert torch.all(t >= 0)
        torch.testing.assert_close(t.sum(dim=(-1, -2)), torch.ones(1, 2, 2), atol=1e-5, rtol=0)


def test_coc_radius_is_eq8_on_the_chosen_film(lommel_bank):
    from cinelens.optics import coc_diameter

    z = lommel_bank.depths_mm.numpy()
    want = coc_diameter(z, 290.0, 55.0, 5.6, film="fixed-fov") / 2 / FILM.pixel_pitch_mm
    np.testing.assert_allclose(lommel_bank.coc_radius_px.numpy(), want, rtol=1e-12)
    paper = _bank(film="paper", zmin=900.0, zmax=1000.0)
    np.testing.assert_allclose(
        paper.coc_radius_px.numpy(),
        coc_diameter(paper.depths_mm.numpy(), 290.0, 55.0, 5.6, film="paper") / 2 / FILM.pixel_pitch_mm,
    )


def test_large_cocs_are_spaced_by_a_fraction_of_their_radius():
    """Above 25 px neighbouring tables' radii are at most 1.5 % apart (0.25 px below it), the focus plane
    stays a node, and a wide aperture needs a fraction of the tables that 0.25 px everywhere would; with
    ``relative_step=0`` the spacing is 0.25 px at every radius."""
    from cinelens.focus.depth_spacing import (
        RELATIVE_FROM_PX,
        RELATIVE_STEP,
        depth_nodes,
        radius_nodes,
        step_at,
    )

    lens, fb = Lens(50.0, 1.4, 400.0), Filmback(36.0, 24.0, 1920, 1280)  # CoCs up to ~110 px

    def radius(z):
        return lens.coc_radius_px(z, fb, "fixed-fov")

    kw = dict(spacing="error-bounded", max_step_px=0.25, uniform_step_mm=10.0)
    z = depth_nodes(lens, 250.0, 5000.0, radius, relative_step=RELATIVE_STEP, **kw)
    r = radius(z)
    assert float(r.max()) > 4 * RELATIVE_FROM_PX and 400.0 in z.tolist()
    for a, b in zip(r[:-1], r[1:], strict=True):  # each side of the focus plane
        assert abs(b - a) <= step_at(min(a, b) + 1e-6, 0.25, RELATIVE_STEP) + 1e-9  # (the knee, rounded)
    dense = depth_nodes(lens, 250.0, 5000.0, radius, relative_step=0.0, **kw)
    assert np.abs(np.diff(radius(dense))).max() <= 0.25 + 1e-9
    assert len(z) < 0.6 * len(dense)
    nodes = radius_nodes(3.0, 80.0, 0.25, RELATIVE_STEP)
    assert nodes[0] == 3.0 and nodes[-1] == 80.0 and np.all(np.diff(nodes) > 0)
    below = nodes[nodes <= RELATIVE_FROM_PX]
    assert np.diff(below).max() <= 0.25 + 1e-12
    np.testing.assert_allclose(radius_nodes(3.0, 80.0, 0.25, 0.0), np.linspace(3.0, 80.0, 309))


def test_error_bounded_spacing_and_the_papers_uniform_spacing(lommel_bank):
    r = lommel_bank.coc_radius_px.numpy()
    assert np.abs(np.diff(r)).max() <= 0.25 + 1e-9
    assert 290.0 in lommel_bank.depths_mm.tolist()  # the focused depth is a node (radius 0)
    fine = _bank(max_step_px=0.1, model="disk")
    assert np.abs(np.diff(fine.coc_radius_px.numpy())).max() <= 0.1 + 1e-9
    assert fine.depths_mm.numel() > lommel_bank.depths_mm.numel()
    uni = _bank(spacing="uniform", model="disk")  # the paper: 10 mm steps
    d = np.diff(uni.depths_mm.numpy())
    assert d.max() <= 10.0 + 1e-9 and uni.depths_mm.numel() == 74
    one = _bank(zmin=500.0, zmax=500.0, model="disk")
    assert one.depths_mm.numel() == 2  # a single depth still gives k0 + 1


def test_lookup_interpolates_linearly_and_clamps(lommel_bank):
    b = lommel_bank
    z = b.depths_mm
    mid = 0.75 * z[3] + 0.25 * z[4]
    k0, t = b.lookup(torch.stack([z[0] - 50, z[3], mid, z[-1], z[-1] + 1e4]))
    assert k0.tolist()[:3] == [0, 3, 3] and k0[-1] == len(z) - 2 and k0[-2] == len(z) - 2
    torch.testing.assert_close(t, torch.tensor([0.0, 0.0, 0.25, 1.0, 1.0], dtype=torch.float64))
    assert PsfBank.attenuation(200.0) == pytest.approx(1 / 200.0**2)  # eq. (20)'s 1/z^2, kept apart
    torch.testing.assert_close(PsfBank.attenuation(torch.tensor([10.0])), torch.tensor([0.01]))
    table = b.table_for(float(mid))
    assert table.sum(dim=(-1, -2)).allclose(torch.ones(1, 2, 2), atol=1e-5)


@pytest.mark.parametrize("model", ["lommel", "disk", "gaussian"])
def test_tables_sum_to_one_are_symmetric_for_a_centred_sample_and_grow(model):
    b = _bank(model=model, zmin=290.0, zmax=1000.0)
    sizes = b.sizes
    assert sizes == sorted(sizes)  # behind the focus: more blur with depth
    second = []
    for t in b.tables:
        q = t[0].double()  # (2, 2, S, S): the centres of the pixel's four quarters
        # the four quarters mirror each other about the pixel centre
        torch.testing.assert_close(q[0, 1], q[0, 0].flip(1), atol=1e-7, rtol=0)
        torch.testing.assert_close(q[1, 0], q[0, 0].flip(0), atol=1e-7, rtol=0)
        torch.testing.assert_close(q[1, 1], q[0, 0].flip(0).flip(1), atol=1e-7, rtol=0)
        torch.testing.assert_close(q[0, 0], q[0, 0].T, atol=1e-7, rtol=0)
        c = q.mean(dim=(0, 1))  # a sample spread over its pixel: symmetric about the pixel centre
        torch.testing.assert_close(c, c.flip(0), atol=1e-7, rtol=0)
        torch.testing.assert_close(c, c.T, atol=1e-7, rtol=0)
        s = c.shape[-1]
        y, x = torch.meshgrid(torch.arange(s) - s // 2, torch.arange(s) - s // 2, indexing="ij")
        second.append(float((c * (x**2 + y**2)).sum()) if model != "lommel" else float(c[s // 2, s // 2]))
    if model == "lommel":  # the peak falls with defocus (its tail keeps every table wide)
        assert all(a >= b - 1e-6 for a, b in zip(second[:-1], second[1:], strict=True))
        assert second[0] > 0.5 > second[-1]
    else:
        assert all(a <= b + 1e-9 for a, b in zip(second[:-1], second[1:], strict=True))
    # the in-focus table keeps each quarter's light in its own pixel
    t0 = b.tables[0][0].double()
    s = t0.shape[-1] // 2
    torch.testing.assert_close(t0[:, :, s, s], torch.ones(2, 2, dtype=torch.float64), atol=0.05, rtol=0)


def _spec(u, v_per_px):
    return PsfSpec(500.0, u / v_per_px if v_per_px else 0.0, u, v_per_px, 550.0, LENS)


@pytest.mark.parametrize(("u", "vpp"), [(0.0, 3.0), (30.0, 4.0), (60.0, 6.0)])
def test_lommel_tables_match_the_slow_reference_and_converge(u, vpp):
    model = PSF_MODELS["lommel"]
    spec = _spec(u, vpp)
    offs = np.array([0.0, 0.5, 0.25])
    errs = []
    refs = {}
    for step in (1 / 8, 1 / 32):
        (t,), (radius,), _ = radial_tables(model, [spec], offs, energy_tol=2e-2, radial_step_px=step)
        half = t.shape[-1] // 2
        e = 0.0
        for iy, ix in ((0, 0), (1, 1), (2, 0)):
            key = (iy, ix, half, round(radius, 6))
            if key not in refs:
                refs[key] = reference_table(model, spec, offs[ix], offs[iy], half, nodes=24, r_max_px=radius)
            ref = refs[key]
            e = max(e, np.abs(t[iy, ix] - ref).max() / ref.max())
        errs.append(e)
    assert errs[1] < errs[0] / 4  # second-order convergence as the annuli are refined
    assert errs[1] < 2e-3


def test_lommel_support_leaves_out_less_than_the_tolerance():
    model = PSF_MODELS["lommel"]
    specs = [_spec(0.0, 40.0), _spec(200.0, 40.0), _spec(674.0, 60.0)]
    tables, radii, left = radial_tables(
        model, specs, np.array([0.0, 0.5]), energy_tol=1e-4, radial_step_px=1 / 32
    )
    for s, t, r, lo in zip(specs, tables, radii, left, strict=True):
        exact = 1.0 - encircled_energy(s.u, [r * s.v_per_px])[0]
        assert 0 <= exact < 1e-4 and lo == pytest.approx(exact, abs=1e-8)
        assert t.shape[-1] == 2 * math.ceil(r) + 1
        # zeros outside the support: pixels entirely beyond the cut radius
        half = t.shape[-1] // 2
        y, x = np.mgrid[-half : half + 1, -half : half + 1]
        far = np.hypot(np.abs(x) - 1.0, np.abs(y) - 1.0) > r + 0.01
        assert np.all(t[0, 0][far & (np.abs(x) > 1) & (np.abs(y) > 1)] == 0.0)


def test_disk_tables_are_exact_areas_and_match_lommel_in_diameter_for_large_u():
    disk = PSF_MODELS["disk"]
    spec = _spec(300.0, 60.0)  # CoC radius 5 px
    (t,) = disk.tables([spec], np.array([0.25]), energy_tol=1e-4, radial_step_px=1 / 32)
    ref = reference_table(disk, spec, 0.25, 0.25, t.shape[-1] // 2, nodes=64)
    assert np.abs(t[0, 0] - ref).max() < 5e-3 * t.max()  # reference: GL on a step function
    assert disk_pixel_area(-1.0, 1.0, -1.0, 1.0, np.array([0.5]))[0] == pytest.approx(math.pi / 4)
    assert disk_pixel_area(0.0, 1.0, 0.0, 1.0, np.array([2.0]))[0] == pytest.approx(1.0)

    def radius_at(table, frac):
        s = table.shape[-1]
        y, x = np.mgrid[:s, :s] - s // 2
        r = np.hypot(x, y).ravel()
        order = np.argsort(r)
        cum = np.cumsum(table.ravel()[order])
        return r[order][np.searchsorted(cum, frac)]

    (lt,), _, _ = radial_tables(
        PSF_MODELS["lommel"], [spec], np.array([0.5]), energy_tol=1e-4, radial_step_px=1 / 32
    )
    (dt,) = disk.tables([spec], np.array([0.5]), energy_tol=1e-4, radial_step_px=1 / 32)
    for frac in (0.5, 0.8, 0.9):
        assert radius_at(lt[0, 0], frac) == pytest.approx(radius_at(dt[0, 0], frac), abs=0.75)


def test_gaussian_has_the_disks_second_moment():
    g = PSF_MODELS["gaussian"]
    spec = _spec(300.0, 60.0)
    (t,) = g.tables([spec], np.array([0.5]), energy_tol=1e-4, radial_step_px=1 / 32)
    s = t.shape[-1]
    y, x = np.mgrid[:s, :s] - s // 2
    m2 = float((t[0, 0] * (x**2 + y**2)).sum())
    assert m2 == pytest.approx(5.0**2 / 2 + 1 / 6, rel=1e-3)  # + the pixel's own variance, 2 x 1/12
    (t2,) = g.tables([spec], np.array([0.25]), energy_tol=1e-4, radial_step_px=1 / 32)
    ref = reference_table(g, spec, 0.25, 0.25, t2.shape[-1] // 2, nodes=12)
    np.testing.assert_allclose(t2[0, 0], ref, atol=1e-7)  # exact erf integrals vs brute force


def test_pinhole_and_in_focus_tables():
    pin = build_psf_bank(Lens(55.0, 0.0, 290.0), FILM, 300.0, 900.0, cache=False)
    assert all(t.shape == (1, 2, 2, 1, 1) for t in pin.tables)
    assert float(pin.coc_radius_px.abs().max()) == 0.0
    disk = _bank(model="disk", zmin=290.0, zmax=291.0)
    assert disk.tables[0].shape[-1] == 1  # a CoC far below a pixel: one pixel


def test_chromatic_rgb_tables():
    b = _bank(chromatic="rgb", zmin=290.0, zmax=300.0, max_step_px=1.0)
    t = b.tables[0]
    assert t.shape[0] == 3
    torch.testing.assert_close(t.sum(dim=(-1, -2)), torch.ones(3, 2, 2), atol=1e-5, rtol=0)
    c = t[:, 1, 1]
    s = c.shape[-1] // 2
    assert c[2, s, s] > c[1, s, s] > c[0, s, s]  # blue's Airy disk is the smallest: the sharpest peak
    spec = _bank(chromatic="spectral", zmin=800.0, zmax=800.0, model="disk")
    assert spec.tables[0].shape[0] == 3 and spec.params["wavelengths_nm"] == band_wavelengths().tolist()


def test_offsets_grid(lommel_bank):
    b = _bank(offsets=4, zmin=600.0, zmax=610.0, model="disk")
    assert b.offsets.tolist() == [0.125, 0.375, 0.625, 0.875]
    t = b.tables[0][0]
    # moving the sample by a quarter pixel right moves mass right
    s = t.shape[-1]
    x = torch.arange(s, dtype=torch.float32) - s // 2
    cx = [(t[0, ix].sum(0) * x).sum() for ix in range(4)]
    assert cx[0] < cx[1] < cx[2] < cx[3]


def test_disk_cache_roundtrip_and_key(tmp_path, monkeypatch):
    a = build_psf_bank(LENS, FILM, 500.0, 600.0, cache_dir=tmp_path)
    files = list(tmp_path.glob("psf-*.pt"))
    assert len(files) == 1 and a.params["cache_key"] in files[0].name

    def boom(*args, **kw):
        raise RuntimeError("rebuilt instead of read from the cache")

    monkeypatch.setattr(psfmod.LommelModel, "tables", boom)
    b = build_psf_bank(LENS, FILM, 500.0, 600.0, cache_dir=tmp_path)  # must come from disk
    assert all(torch.equal(x, y) for x, y in zip(a.tables, b.tables, strict=True))
    assert torch.equal(a.depths_mm, b.depths_mm)
    monkeypatch.undo()
    # every parameter that changes the result changes the key
    keys = {a.params["cache_key"]}
    for kw in (
        {"film": "paper"},
        {"wavelength_nm": 600.0},
        {"offsets": 3},
        {"max_step_px": 0.5},
        {"energy_tol": 1e-3},
        {"model": "disk"},
    ):
        keys.add(build_psf_bank(LENS, FILM, 500.0, 600.0, cache_dir=tmp_path, **kw).params["cache_key"])
    keys.add(
        build_psf_bank(Lens(55.0, 8.0, 290.0), FILM, 500.0, 600.0, cache_dir=tmp_path).params["cache_key"]
    )
    keys.add(
        build_psf_bank(LENS, Filmback(30.0, 30.0, 72, 72), 500.0, 600.0, cache_dir=tmp_path).params[
            "cache_key"
        ]
    )
    assert len(keys) == 9 and len(list(tmp_path.glob("psf-*.pt"))) == 9
    # a corrupt cache entry is rebuilt (the tables read from it are mapped: keep a copy to compare)
    expect = [t.clone() for t in a.tables]
    tmp = files[0].with_suffix(".tmp")
    tmp.write_bytes(b"not a torch file")
    tmp.replace(files[0])  # (replaced, as cinelens writes its entries: a mapped file is never rewritten)
    c = build_psf_bank(LENS, FILM, 500.0, 600.0, cache_dir=tmp_path)
    assert all(torch.equal(x, y) for x, y in zip(expect, c.tables, strict=True))
    assert all(torch.equal(x, y) for x, y in zip(a.tables, c.tables, strict=True))


def test_default_cache_dir_honours_the_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("CINELENS_CACHE_DIR", str(tmp_path / "c"))
    assert default_cache_dir() == tmp_path / "c"
    build_psf_bank(LENS, FILM, 700.0, 710.0, model="disk")
    assert len(list((tmp_path / "c").glob("psf-*.pt"))) == 1
    monkeypatch.delenv("CINELENS_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "x"))
    assert default_cache_dir() == tmp_path / "x" / "cinelens" / "psf"


def test_register_a_model():
    class Half(DiskModel):
        def density(self, spec, x_px, y_px):
            return super().density(spec, x_px, y_px)

    register_psf_model("test-half", Half())
    try:
        b = _bank(model="test-half", zmin=600.0, zmax=620.0)
        assert b.model == "test-half"
    finally:
        PSF_MODELS.pop("test-half")
    with pytest.raises(OptionError):
        register_psf_model("bad", object())


def test_bad_arguments_are_one_line_errors():
    with pytest.raises(OptionError, match="psf model"):
        _bank(model="bokeh")
    with pytest.raises(OptionError, match="film"):
        _bank(film="sideways")
    with pytest.raises(OptionError, match="spacing"):
        _bank(spacing="log")
    with pytest.raises(OptionError, match="max_step_px"):
        _bank(max_step_px=0)
    with pytest.raises(InputError, match="depth range"):
        _bank(zmin=40.0, zmax=100.0)
    with pytest.raises(InputError, match="depth range"):
        _bank(zmin=500.0, zmax=400.0)


def test_max_radius_caps_the_support():
    small = _bank(zmin=600.0, zmax=600.0, max_radius_px=6.0, offsets=1)
    assert all(t.shape[-1] == 13 for t in small.tables)  # 2 ceil(6) + 1
    torch.testing.assert_close(small.tables[0].sum(dim=(-1, -2)), torch.ones(1, 1, 1), atol=1e-5, rtol=0)
    # a high-resolution raster: the 1e-4 tail would need ~420 px; the default cap is 256 px
    big = build_psf_bank(LENS, Filmback(30.0, 30.0, 2048, 2048), 290.0, 290.0, offsets=1, cache=False)
    assert big.tables[0].shape[-1] == 2 * 256 + 1
    tables, radii, left = radial_tables(
        PSF_MODELS["lommel"],
        [_spec(0.0, 15.0)],
        np.array([0.5]),
        energy_tol=1e-4,
        radial_step_px=1 / 32,
        max_radius_px=256.0,
    )
    assert radii[0] <= 257 and 1e-4 < left[0] < 2e-4  # 2 / (π v) at v = 256 x 15


def test_psf_table_at_any_offset(lommel_bank):
    k = len(lommel_bank.tables) - 2
    z = float(lommel_bank.depths_mm[k])
    centre = psf_table(LENS, FILM, z, offset=(0.75, 0.75))
    np.testing.assert_allclose(centre, lommel_bank.tables[k][:, 1, 1].double().numpy(), atol=1e-6)
    corner = psf_table(LENS, FILM, z, offset=(0.25, 0.25), model="disk")
    bank = _bank(model="disk", zmin=z, zmax=z + 1.0)
    np.testing.assert_allclose(corner, bank.tables[0][:, 0, 0].double().numpy(), atol=1e-6)
    odd = psf_table(LENS, FILM, z, offset=(0.1, 0.7), model="disk")
    assert odd.shape[0] == 1 and odd.sum() == pytest.approx(1.0)
    s = odd.shape[-1]
    y, x = np.mgrid[:s, :s] - s // 2
    # centre of mass at the sample: (0.1, 0.7) in the pixel = (-0.4, +0.2) from the pixel centre
    assert float((odd[0] * x).sum()) == pytest.approx(-0.4, abs=0.02)
    assert float((odd[0] * y).sum()) == pytest.approx(0.2, abs=0.02)
    with pytest.raises(OptionError):
        psf_table(LENS, FILM, z, offset=(1.0, 0.0))
    with pytest.raises(InputError):
        psf_table(LENS, FILM, 30.0)


def test_the_radius_cap_never_cuts_into_the_coc():
    spec = _spec(3000.0, 100.0)  # CoC radius 30 px
    (t,), (r,), (left,) = radial_tables(
        PSF_MODELS["lommel"],
        [spec],
        np.array([0.5]),
        energy_tol=1e-4,
        radial_step_px=1 / 16,
        max_radius_px=10.0,
    )
    assert r >= 30.0 + 12 * 3.8317 / 100.0 and left < 0.02


def test_mapped_cache_tables_are_handed_back_and_read_again_unchanged(tmp_path):
    """A bank read from the disk cache is memory-mapped; once a frame has floored a table, its raw pages
    are handed back to the kernel and read again from the file when used: the same values. A tensor that
    is not a mapped file's is left alone."""
    from cinelens._heap import page_out_mapped
    from cinelens.focus.tables import prepare_tables

    build_psf_bank(LENS, FILM, 500.0, 600.0, cache_dir=tmp_path)
    bank = build_psf_bank(LENS, FILM, 500.0, 600.0, cache_dir=tmp_path)  # read from the cache, mapped
    before = [t.clone() for t in bank.tables]
    prepared = [prepare_tables(bank)[k] for k in range(len(bank.tables))]  # each raw table paged out
    assert all(torch.equal(a, b) for a, b in zip(before, bank.tables, strict=True))
    assert all(torch.equal(p, q) for p, q in zip(prepared, prepare_tables(bank), strict=True))
    anon = torch.arange(1 << 16, dtype=torch.float32)
    page_out_mapped(anon)
    assert torch.equal(anon, torch.arange(1 << 16, dtype=torch.float32))
