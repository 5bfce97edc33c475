"""Sequence regression tests: every bundled shot against its references, and checks beyond pixels.

References live in tests/golden/ (``make golden`` regenerates them after a reviewed change; see
tests/sequences.py for the tolerances). On a mismatch the actual and diff images are written to
tests/_artifacts/.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from cinelens.image import read_exr
from cinelens.render import RenderOptions, frame_paths, render_frame, render_key
from tests import sequences


@pytest.fixture(scope="module")
def renders(tmp_path_factory) -> dict[str, sequences.Rendered]:
    """Every reference case rendered once for this module (about 25 s on 2 cores)."""
    out = tmp_path_factory.mktemp("sequences")
    return {c.name: sequences.render(c, out / c.name) for c in sequences.CASES}


@pytest.mark.parametrize("case", sequences.CASES, ids=[c.name for c in sequences.CASES])
def test_frame_matches_reference(case: sequences.Case, renders):
    ref = sequences.golden_exr(case)
    assert ref.is_file(), f"no reference {ref.name}: run `make golden` and review the frames"
    expected, png = sequences.read_golden(case)
    actual = renders[case.name]
    result = sequences.compare(actual, expected, png)
    if not result.ok:
        where = sequences.write_artifacts(case.name, actual, expected)
        pytest.fail(f"{case.name} ({case.why}) differs from its reference: {result}; images in {where}")


@pytest.mark.parametrize("case", sequences.CASES, ids=[c.name for c in sequences.CASES])
def test_light_is_kept_and_nothing_is_negative(case: sequences.Case, renders):
    """The focus stage moves light, it does not make or lose it: away from the frame's border the frame's
    total is within 0.5 % of the pin-hole image's (fades and the paper film's breathing aside, which change
    it on purpose); no value is negative; an opaque shot's alpha is 1 to 1e-4."""
    r = renders[case.name]
    assert (r.rgba >= 0).all(), f"{case.name}: {(r.rgba < 0).sum()} negative values, min {r.rgba.min()}"
    if case.shot != "highlights":  # the only shot with sky
        assert r.rgba[..., 3].min() >= 1 - 1e-4, f"{case.name}: alpha down to {r.rgba[..., 3].min()}"
    if case.flat or case.film == "paper" or (case.shot == "fade" and case.frame != 24):
        return
    m = case.size // 16
    inner = (slice(m, case.size - m), slice(m, case.size - m))
    pin = r.exr.layer("pinhole.R", "pinhole.G", "pinhole.B")[inner].astype(np.float64).sum()
    out = r.rgba[..., :3][inner].astype(np.float64).sum()
    assert out / pin == pytest.approx(1.0, abs=5e-3), f"{case.name}: light {out / pin:.5f} of the pin-hole's"


def test_a_perturbed_lens_fails_the_comparison(tmp_path):
    """The tolerance catches a small real change: the focus pull's first frame at f/5.5 instead of f/5.6."""
    c = sequences.case("focus_pull.0001")
    perturbed = sequences.camera_override(tmp_path / "focus_pull.usda", c.path, "float fStop = 5.5")
    expected, png = sequences.read_golden(c)
    changed = sequences.compare(
        sequences.render(dataclasses.replace(c, source=perturbed), tmp_path / "a"), expected, png
    )
    assert not changed.ok, f"f/5.5 passed as f/5.6: {changed}"


def _render(shot: str, frame: float, out: Path, size: int):
    path = Path(shot) if Path(shot).is_absolute() else sequences.SHOTS / shot
    options = RenderOptions(str(out), resolution=(size, size), aa_levels=1)
    r = render_frame(frame, str(path), options, render_key(path, options))
    assert r.status == "rendered", r.error
    return read_exr(frame_paths(out, path.stem, frame)["exr"])


def _luma(img) -> np.ndarray:
    rgb = img.layer("R", "G", "B")
    return rgb @ np.array([0.2126, 0.7152, 0.0722])


def _sharpness(luma: np.ndarray, mask: np.ndarray) -> float:
    """Mean squared Laplacian of log luminance inside ``mask`` (local contrast, exposure-free)."""
    L = np.log(np.maximum(luma, 1e-4))
    lap = -4 * L[1:-1, 1:-1] + L[:-2, 1:-1] + L[2:, 1:-1] + L[1:-1, :-2] + L[1:-1, 2:]
    m = mask[1:-1, 1:-1]
    return float((lap[m] ** 2).mean())


def _dilate(mask: np.ndarray, k: int) -> np.ndarray:
    """Grow a mask by k pixels (4-neighbourhood)."""
    out = mask.copy()
    for _ in range(k):
        grown = out.copy()
        grown[1:, :] |= out[:-1, :]
        grown[:-1, :] |= out[1:, :]
        grown[:, 1:] |= out[:, :-1]
        grown[:, :-1] |= out[:, 1:]
        out = grown
    return out


def _interior(mask: np.ndarray, k: int = 2) -> np.ndarray:
    """Erode a mask by k pixels (so silhouettes against other surfaces do not count)."""
    out = mask.copy()
    for _ in range(k):
        out[1:-1, 1:-1] &= out[:-2, 1:-1] & out[2:, 1:-1] & out[1:-1, :-2] & out[1:-1, 2:]
        out[[0, -1], :] = False
        out[:, [0, -1]] = False
    return out


def test_focus_pull_moves_the_sharp_region_from_the_sphere_to_the_background(tmp_path):
    frames = (1.0, 20.0, 28.0, 36.0, 48.0)
    ratios = []
    for f in frames:
        img = _render("focus_pull.usda", f, tmp_path, 96)
        ids = img.channel("id").astype(np.int64)
        by_path = {v: int(k) for k, v in img.metadata["id_to_path"].items()}
        sphere_id = by_path["/World/Geo/BrownSphere"]
        background_id = by_path["/World/Geo/Background"]
        luma = _luma(img)
        s = _sharpness(luma, _interior(ids == sphere_id))
        b = _sharpness(luma, _interior(ids == background_id))
        ratios.append(s / b)
    assert all(a > b for a, b in zip(ratios, ratios[1:], strict=False)), ratios
    assert ratios[0] > 4 * ratios[-1], ratios


def test_fade_brightness_follows_the_fade_curve(tmp_path):
    # fade.usda: cinelens:fade:amount keyed 1 @ 1, 0 @ 12, 0 @ 36, 1 @ 48 (linear), to black.
    means = {
        f: float(_luma(_render("fade.usda", f, tmp_path, 32)).mean())
        for f in (1.0, 4.0, 8.0, 24.0, 42.0, 48.0)
    }
    full = means[24.0]
    assert full > 0.01
    assert means[1.0] == 0.0 and means[48.0] == 0.0
    for f, amount in ((4.0, 1 - 3 / 11), (8.0, 1 - 7 / 11), (42.0, 6 / 12)):
        assert means[f] / full == pytest.approx(1 - amount, abs=0.02), (f, means)


def test_motion_blur_streaks_along_the_motion(tmp_path):
    """The moving sphere's edges soften across the motion (gradients along it drop), not along it."""
    shot = sequences.SHOTS / "motion.usda"
    static = sequences.camera_override(
        tmp_path / "static_motion.usda", shot, "double shutter:open = 0\ndouble shutter:close = 0"
    )
    size = 192
    moving = _render("motion.usda", 24.0, tmp_path, size)
    still = _render(str(static), 24.0, tmp_path, size)
    motion = moving.layer("motion.x", "motion.y")
    ids = moving.channel("id").astype(np.int64)
    sphere = ids == {v: int(k) for k, v in moving.metadata["id_to_path"].items()}["/World/Geo/BrownSphere"]
    d = motion[sphere].mean(axis=0)
    assert np.linalg.norm(d) > 2.0 and abs(d[0]) > 10 * abs(d[1])  # crossing the frame horizontally
    d /= np.linalg.norm(d)
    # The silhouette band: within 3 px of the sphere's outline in the pin-hole id layer.
    region = _dilate(sphere, 3) & ~_interior(sphere, 3)

    def energy(img):
        gy, gx = np.gradient(_luma(img))
        along, across = gx * d[0] + gy * d[1], -gx * d[1] + gy * d[0]
        return float((along[region] ** 2).sum()), float((across[region] ** 2).sum())

    (a_m, c_m), (a_s, c_s) = energy(moving), energy(still)
    print(f"gradient energy moving/still: along the motion {a_m / a_s:.3f}, across it {c_m / c_s:.3f}")
    assert a_m / a_s < 0.95, (a_m / a_s, c_m / c_s)
    assert a_m / a_s < c_m / c_s - 0.03, (a_m / a_s, c_m / c_s)


def test_the_pull_is_sharpest_on_each_subject_where_the_focus_chart_says(tmp_path):
    """For the cube (half way) and the background (the far end) the frame the images show sharpest on the
    subject is within one frame of the one whose focus distance is nearest the subject's depth (the median
    depth of its visible surface), and at that frame the depth of field of ``shot info --plot`` (its focus
    chart) covers part of the subject's visible depths (10th to 90th percentile). (The chart's own subject
    depth is the prim's centre: 36 mm behind the cube's visible faces, two frames later in the pull.)"""
    from cinelens.render import load_shot
    from cinelens.shot.focus_chart import focus_chart

    shot = load_shot(sequences.SHOTS / "focus_pull.usda")
    chart = {int(f.frame): f for f in focus_chart(shot, [float(t) for t in range(1, 49)]).frames}
    first = _render("focus_pull.usda", 1.0, tmp_path / "first", 96)
    ids, z = first.channel("id").astype(np.int64), first.channel("depth.mm")
    by_path = {v: int(k) for k, v in first.metadata["id_to_path"].items()}
    for subject in ("/World/Geo/Cube", "/World/Geo/Background"):
        depths = z[ids == by_path[subject]]
        depth, lo, hi = (float(np.percentile(depths, q)) for q in (50, 10, 90))
        predicted = min(chart, key=lambda t: abs(chart[t].focus_mm - depth))
        sharpness = {}
        for t in range(max(1, predicted - 3), min(48, predicted + 3) + 1):
            img = _render("focus_pull.usda", float(t), tmp_path / str(t), 96)
            mask = _interior(img.channel("id").astype(np.int64) == by_path[subject])
            sharpness[t] = _sharpness(_luma(img), mask)
        seen = max(sharpness, key=sharpness.get)
        assert abs(seen - predicted) <= 1, (subject, depth, predicted, sharpness)
        c = chart[seen]
        assert c.near_mm <= hi and lo <= c.far_mm, (subject, (lo, hi), seen, c)
