"""Sequence regression tests: every bundled shot against its references, and checks beyond pixels.

References live in tests/golden/ (``make golden`` regenerates them after a reviewed change; see
tests/sequences.py for the tolerances). On a mismatch the actual and diff images are written to
tests/_artifacts/.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cinelens.image import read_exr
from cinelens.render import RenderOptions, frame_paths, render_frame, render_key
from tests import sequences

CASES = [(shot, f) for shot in sequences.shots() for f in sequences.shot_frames(shot)]


@pytest.mark.parametrize(("shot", "frame"), CASES, ids=[f"{s.stem}-{f:g}" for s, f in CASES])
def test_frame_matches_reference(shot: Path, frame: float, tmp_path):
    ref = sequences.golden_path(shot, frame)
    assert ref.is_file(), f"no reference {ref.name}: run `make golden` and review the frames"
    expected = read_exr(ref).layer("R", "G", "B", "A")
    actual = sequences.render_small(shot, frame, tmp_path)
    result = sequences.compare(actual, expected)
    if not result.ok:
        where = sequences.write_artifacts(ref.stem, actual, expected)
        pytest.fail(f"{shot.name} frame {frame:g} differs from its reference: {result}; images in {where}")


def test_a_perturbed_lens_fails_the_comparison(tmp_path):
    """The tolerance catches a real regression: the focus pull's first frame at f/4 instead of f/5.6."""
    shot = sequences.SHOTS / "focus_pull.usda"
    perturbed = sequences.camera_override(tmp_path / "focus_pull.usda", shot, "float fStop = 4")
    expected = read_exr(sequences.golden_path(shot, 1.0)).layer("R", "G", "B", "A")
    same = sequences.compare(sequences.render_small(shot, 1.0, tmp_path / "a"), expected)
    changed = sequences.compare(sequences.render_small(perturbed, 1.0, tmp_path / "b"), expected)
    assert same.ok, str(same)
    assert not changed.ok, f"f/4 passed as f/5.6: {changed}"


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
