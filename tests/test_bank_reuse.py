"""PSF banks reused across nearly equal lenses (docs/focus.md, "Bank reuse").

``reuse="off"`` is the default (a frame's tables never depend on what a cache holds). ``reuse="near"``:
a lens whose CoC radius at every depth of its own bank is within
REUSE_TOL_PX of an existing bank's tables takes those tables, at its own depths. ``reuse="reindex"``:
each existing table moves to the depth where the new lens gives the same signed CoC radius, and only
the radii the old bank lacks are built. These tests check both against the new lens's own radii and a
fresh bank, the tolerances, and the disk and in-process routes.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from cinelens.camera import Camera, Filmback, Lens
from cinelens.focus import FocusOptions, FocusProcessor, build_psf_bank, samples_from_image
from cinelens.focus.psf_reuse import REUSE_TOL_PX
from cinelens.render import focus_banks

FB = Filmback(30.0, 30.0, 64, 64)
DEPTHS = (270.0, 1000.0)


def _signed_radius(lens: Lens, fb: Filmback, z: np.ndarray, film: str = "fixed-fov") -> np.ndarray:
    r = np.asarray(lens.coc_radius_px(z, fb, film), dtype=np.float64)
    return np.where(z < lens.focus_distance_mm, -r, r)


def _max_radius_change(a_lens: Lens, b_lens: Lens, z: np.ndarray) -> float:
    return float(np.max(np.abs(_signed_radius(a_lens, FB, z) - _signed_radius(b_lens, FB, z))))


def test_near_lens_takes_the_whole_bank_at_its_own_depths():
    """Within REUSE_TOL_PX at every depth: the fresh bank's depths and radii, the old bank's tables,
    and an output within a thousandth of the brightest value of the fresh bank's."""
    a_lens, b_lens = Lens(55.0, 5.6, 420.0), Lens(55.0, 5.6, 420.2)
    rgb, z = _frame()
    buf = samples_from_image(rgb, z, camera=Camera(b_lens, Filmback(30.0, 30.0, 64, 64)))
    lo = float(min(buf.depth.min(), buf.depth_open.min(), buf.depth_close.min()))
    hi = float(max(buf.depth.max(), buf.depth_open.max(), buf.depth_close.max()))
    a = build_psf_bank(a_lens, FB, lo, hi, cache=False)
    fresh = build_psf_bank(b_lens, FB, lo, hi, cache=False, reuse="off")
    assert 0.0 < _max_radius_change(a_lens, b_lens, fresh.depths_mm.numpy()) < REUSE_TOL_PX
    near = build_psf_bank(b_lens, FB, lo, hi, cache=False, sources=[a], reuse="near")
    assert near.params["reused_from"] == a.params["cache_key"]
    assert near.params["reused_tables"] == len(near.tables) == len(fresh.tables)
    assert torch.equal(near.depths_mm, fresh.depths_mm) and torch.equal(
        near.coc_radius_px, fresh.coc_radius_px
    )
    assert all(any(t is u or torch.equal(t, u) for u in a.tables) for t in near.tables)
    out_n, out_f = _render(b_lens, near), _render(b_lens, fresh)
    d = float((out_n - out_f).abs().max())
    assert 0.0 < d <= 1e-3 * float(out_f[:3].max()), d


def test_a_lens_beyond_the_tolerance_builds_its_own_bank():
    """0.03 px of CoC radius apart (a 64 px focus pull's slowest frame): the very tables a fresh build
    gives, nothing reused."""
    a_lens, b_lens = Lens(55.0, 5.6, 300.0), Lens(55.0, 5.6, 305.0)
    a = build_psf_bank(a_lens, FB, *DEPTHS, cache=False)
    fresh = build_psf_bank(b_lens, FB, *DEPTHS, cache=False, reuse="off")
    assert _max_radius_change(a_lens, b_lens, fresh.depths_mm.numpy()) > REUSE_TOL_PX
    b = build_psf_bank(b_lens, FB, *DEPTHS, cache=False, sources=[a], reuse="near")
    assert "reused_from" not in b.params
    assert torch.equal(b.depths_mm, fresh.depths_mm)
    assert all(torch.equal(x, y) for x, y in zip(b.tables, fresh.tables, strict=True))


@pytest.mark.parametrize("model", ["lommel", "disk", "polygon"])
def test_reused_tables_sit_where_the_new_lens_gives_their_radius(model):
    a_lens, b_lens = Lens(55.0, 5.6, 300.0), Lens(55.0, 5.6, 320.0)
    a = build_psf_bank(a_lens, FB, *DEPTHS, model=model, cache=False)
    b = build_psf_bank(b_lens, FB, *DEPTHS, model=model, cache=False, sources=[a], reuse="reindex")
    n = b.params["reused_tables"]
    assert b.params["reused_from"] == a.params["cache_key"]
    assert n >= len(a.tables) // 2 and n < len(b.tables) + 1
    zb = b.depths_mm.numpy()
    # each node's stored radius is the new lens's radius at the node's depth ...
    np.testing.assert_allclose(b.coc_radius_px.numpy(), b_lens.coc_radius_px(zb, FB, "fixed-fov"), atol=1e-9)
    # ... and each reused table is one of the old bank's, unchanged, at the same signed radius
    sa = _signed_radius(a_lens, FB, a.depths_mm.numpy())
    sb = _signed_radius(b_lens, FB, zb)
    hits = 0
    for k, t in enumerate(b.tables):
        j = int(np.argmin(np.abs(sa - sb[k])))
        if abs(sa[j] - sb[k]) < 1e-9 and a.tables[j].shape == t.shape and torch.equal(a.tables[j], t):
            hits += 1
    assert hits == n
    # the bank covers the range, ascending, the focus plane a node, radii at most max_step apart
    assert zb[0] <= DEPTHS[0] and zb[-1] >= DEPTHS[1] and np.all(np.diff(zb) > 0)
    assert np.min(np.abs(zb - 320.0)) < 1e-9
    assert np.max(np.diff(sb)) <= 0.25 + 1e-9


def _frame(res: int = 64):
    """A flat image: a sphere at 290-310 mm before a tilted plane from 500 to 900 mm, and highlights."""
    v, u = np.mgrid[0:res, 0:res] / res
    z = 500.0 + 400.0 * u
    sph = ((u - 0.4) ** 2 + (v - 0.5) ** 2) < 0.2**2
    z[sph] = 300.0
    chk = (np.floor(u * 8) + np.floor(v * 8)) % 2
    rgb = np.stack([0.2 + 0.6 * chk, 0.3 + 0 * u, 0.6 - 0.4 * v], -1)
    rgb[sph] = [0.9, 0.4, 0.1]
    rgb[(u * 10 % 1 < 0.1) & (v < 0.2)] = 8.0
    return rgb.astype(np.float32), z.astype(np.float32)


def _render(lens: Lens, bank) -> torch.Tensor:
    cam = Camera(lens, Filmback(30.0, 30.0, 64, 64))
    rgb, z = _frame()
    buf = samples_from_image(rgb, z, camera=cam)
    return FocusProcessor(bank=bank)(buf, cam).image[0]


def test_output_with_a_reused_bank_is_as_close_to_a_converged_bank_as_a_fresh_one():
    """Against a bank four times as finely spaced (a stand-in for the converged tables), the output of
    a reused bank errs no more than a fresh bank's (max and mean, within 25 %): the reuse moves the
    nodes, and the spacing bound, not the node placement, sets the error."""
    a_lens, b_lens = Lens(55.0, 5.6, 400.0), Lens(55.0, 5.6, 420.0)
    rgb, z = _frame()
    cam = Camera(b_lens, Filmback(30.0, 30.0, 64, 64))
    buf = samples_from_image(rgb, z, camera=cam)
    lo = float(min(buf.depth.min(), buf.depth_open.min(), buf.depth_close.min()))
    hi = float(max(buf.depth.max(), buf.depth_open.max(), buf.depth_close.max()))
    a = build_psf_bank(a_lens, FB, lo * 0.99, hi, cache=False)
    reused = build_psf_bank(b_lens, FB, lo, hi, cache=False, sources=[a], reuse="reindex")
    assert reused.params["reused_tables"] > len(reused.tables) // 2
    fresh = build_psf_bank(b_lens, FB, lo, hi, cache=False, reuse="off")
    fine = build_psf_bank(b_lens, FB, lo, hi, cache=False, reuse="off", max_step_px=0.0625)
    out_r, out_f, out_fine = (_render(b_lens, b) for b in (reused, fresh, fine))
    assert float((out_r - out_f).abs().max()) > 0.0  # the nodes did move
    err_r, err_f = (out_r - out_fine).abs(), (out_f - out_fine).abs()
    assert float(err_f.max()) > 0.0
    assert float(err_r.max()) <= 1.25 * float(err_f.max())
    assert float(err_r.mean()) <= 1.25 * float(err_f.mean())


def test_a_diffraction_pattern_that_would_move_builds_a_new_bank():
    """Lommel tables are the pattern I(u, v ρ): on the fixed-FOV film v depends on the f-number only, so a
    zoom at one f-stop reuses, while a change of f-stop (the pattern's scale, and with it the support
    and the tail's energy) or the paper's film under a focus pull (v follows V_U) builds anew; the disk
    model depends on the CoC radius alone and reuses across all three."""
    a_lens = Lens(55.0, 5.6, 600.0)
    a = build_psf_bank(a_lens, FB, *DEPTHS, cache=False)
    zoom = build_psf_bank(Lens(60.0, 5.6, 600.0), FB, *DEPTHS, cache=False, sources=[a], reuse="reindex")
    assert zoom.params["reused_from"] == a.params["cache_key"]
    stop = build_psf_bank(Lens(55.0, 5.7, 600.0), FB, *DEPTHS, cache=False, sources=[a], reuse="reindex")
    assert "reused_from" not in stop.params
    eps = abs(
        Lens(55.0, 5.7, 600.0).airy_radius_px(FB, "fixed-fov", 550.0)
        / a_lens.airy_radius_px(FB, "fixed-fov", 550.0)
        - 1
    )
    assert eps * 256.0 > REUSE_TOL_PX  # the criterion, not another difference, refused it
    pa = build_psf_bank(a_lens, FB, *DEPTHS, film="paper", cache=False)
    pull = build_psf_bank(
        Lens(55.0, 5.6, 610.0), FB, *DEPTHS, film="paper", cache=False, sources=[pa], reuse="reindex"
    )
    assert "reused_from" not in pull.params
    d = build_psf_bank(a_lens, FB, *DEPTHS, model="disk", cache=False)
    for lens, film, src in (
        (Lens(55.0, 5.7, 600.0), "fixed-fov", d),
        (Lens(60.0, 5.6, 600.0), "fixed-fov", d),
        (
            Lens(55.0, 5.6, 610.0),
            "paper",
            build_psf_bank(a_lens, FB, *DEPTHS, model="disk", film="paper", cache=False),
        ),
    ):
        e = build_psf_bank(
            lens, FB, *DEPTHS, model="disk", film=film, cache=False, sources=[src], reuse="reindex"
        )
        assert e.params["reused_from"] == src.params["cache_key"], (lens, film)


def test_another_family_or_a_disjoint_range_is_never_reused():
    a = build_psf_bank(Lens(55.0, 5.6, 300.0), FB, *DEPTHS, cache=False)
    other_raster = build_psf_bank(
        Lens(55.0, 5.6, 310.0), Filmback(30.0, 30.0, 65, 64), *DEPTHS, cache=False, sources=[a]
    )
    assert "reused_from" not in other_raster.params
    other_model = build_psf_bank(
        Lens(55.0, 5.6, 310.0), FB, *DEPTHS, model="disk", cache=False, sources=[a], reuse="reindex"
    )
    assert "reused_from" not in other_model.params
    # radii the old bank never had: it is focused within its narrow range (CoCs near 0); the new range
    # lies far behind the focus (every radius larger than the old bank's largest)
    narrow = build_psf_bank(Lens(55.0, 5.6, 300.0), FB, 295.0, 305.0, cache=False)
    far = build_psf_bank(
        Lens(55.0, 5.6, 300.0), FB, 600.0, 2000.0, cache=False, sources=[narrow], reuse="reindex"
    )
    assert "reused_from" not in far.params


def test_disk_cache_reuses_across_processes_through_its_sidecar(tmp_path):
    a_lens, b_lens = Lens(55.0, 5.6, 300.0), Lens(55.0, 5.6, 300.05)
    a = build_psf_bank(a_lens, FB, *DEPTHS, cache_dir=tmp_path)
    sides = list(tmp_path.glob("psf-*.json"))
    assert len(sides) == 1 and json.loads(sides[0].read_text())["cache_key"] == a.params["cache_key"]
    b = build_psf_bank(b_lens, FB, *DEPTHS, cache_dir=tmp_path, reuse="near")  # no bank in memory: the disk's
    assert b.params["reused_from"] == a.params["cache_key"]
    again = build_psf_bank(b_lens, FB, *DEPTHS, cache_dir=tmp_path, reuse="near")  # an exact hit now
    assert torch.equal(again.depths_mm, b.depths_mm) and all(
        torch.equal(x, y) for x, y in zip(again.tables, b.tables, strict=True)
    )
    assert again.params["reused_from"] == a.params["cache_key"]  # and it says where they came from
    # reuse="off" never reads a bank made of another lens's tables: it builds (and caches) its own
    off = build_psf_bank(b_lens, FB, *DEPTHS, cache_dir=tmp_path, reuse="off")
    assert "reused_from" not in off.params and off.params["cache_key"] != b.params["cache_key"]
    assert (
        build_psf_bank(b_lens, FB, *DEPTHS, cache_dir=tmp_path).params["cache_key"] == off.params["cache_key"]
    )
    # a damaged sidecar is no candidate: the bank is built afresh
    for p in tmp_path.glob("psf-*.json"):
        p.write_text("{not json")
    c = build_psf_bank(Lens(55.0, 5.6, 300.1), FB, *DEPTHS, cache_dir=tmp_path, reuse="near")
    assert "reused_from" not in c.params
    # the re-indexing route reads the disk's tables too
    d = build_psf_bank(Lens(55.0, 5.6, 320.0), FB, *DEPTHS, cache_dir=tmp_path, reuse="reindex")
    assert d.params["reused_from"] in {a.params["cache_key"], b.params["cache_key"], c.params["cache_key"]}


def test_sequence_bank_builder_reuses_the_last_frame_s_tables(monkeypatch):
    monkeypatch.setattr(focus_banks, "_BANKS", type(focus_banks._BANKS)())
    monkeypatch.setattr(focus_banks, "BANK_STATS", {"built": 0, "reused": 0, "tables_reused": 0})
    opts = FocusOptions(psf_options={"cache": False, "reuse": "near"})
    b1 = focus_banks.cached_bank_builder(Lens(55.0, 5.6, 300.0), FB, *DEPTHS, opts, "cpu")
    b2 = focus_banks.cached_bank_builder(Lens(55.0, 5.6, 300.05), FB, *DEPTHS, opts, "cpu")
    assert "reused_from" not in b1.params and b2.params["reused_from"] == b1.params["cache_key"]
    stats = focus_banks.BANK_STATS
    assert stats["built"] == 2 and stats["tables_reused"] == b2.params["reused_tables"] > 0
