"""Sequence regression references: every bundled shot rendered small, frame by frame.

``python -m tests.sequences`` (``make golden``) renders the frames below and writes them to
``tests/golden/`` after a reviewed change; ``tests/test_sequences.py`` renders them again and
compares. On a mismatch the actual image and a diff image go to ``tests/_artifacts/``.

Tolerances (on sRGB-encoded values in [0, 1], after the OIIO test suite's ``idiff`` practice):
a frame fails when any pixel differs by more than :data:`HARD_FAIL`, or more than
:data:`FAIL_FRACTION` of the pixels differ by more than :data:`FAIL_THRESHOLD`.
"""

from __future__ import annotations

import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
SHOTS = ROOT / "shots"
GOLDEN = ROOT / "tests" / "golden"
ARTIFACTS = ROOT / "tests" / "_artifacts"
RESOLUTION = (32, 32)
AA_LEVELS = 1

FAIL_THRESHOLD = 0.02
FAIL_FRACTION = 0.01
HARD_FAIL = 0.08


def shot_frames(shot: Path) -> list[float]:
    """First, middle and last frame of a shot."""
    from cinelens.render import load_shot

    s = load_shot(shot)
    mid = float(round((s.start + s.end) / 2))
    return sorted({float(s.start), mid, float(s.end)})


def shots() -> list[Path]:
    return sorted(SHOTS.glob("*.usda"))


def golden_path(shot: Path, frame: float) -> Path:
    from cinelens.render import frame_label

    return GOLDEN / f"{shot.stem}.{frame_label(frame)}.exr"


def camera_override(path: Path, shot: Path, camera_lines: str) -> Path:
    """Write a shot at ``path`` that sublayers ``shot`` and overrides its camera with ``camera_lines``.

    The bundled shots keep their camera at ``/World/Camera`` (48 frames, centimetres).
    """
    path.write_text(
        "#usda 1.0\n(\n"
        f"    subLayers = [@{Path(shot).resolve().as_posix()}@]\n"
        "    startTimeCode = 1\n    endTimeCode = 48\n    metersPerUnit = 0.01\n)\n"
        'over "World"\n{\n    over "Camera"\n    {\n'
        + "".join(f"        {line.strip()}\n" for line in camera_lines.strip().splitlines())
        + "    }\n}\n"
    )
    return path


def render_small(shot: Path, frame: float, out_dir: Path) -> np.ndarray:
    """Render one frame at the reference size; return its RGBA (H, W, 4) float32."""
    from cinelens.image import read_exr
    from cinelens.render import RenderOptions, frame_paths, render_frame, render_key

    options = RenderOptions(str(out_dir), resolution=RESOLUTION, aa_levels=AA_LEVELS)
    r = render_frame(frame, str(shot), options, render_key(shot, options))
    if r.status != "rendered":
        raise RuntimeError(f"{shot.name} frame {frame:g}: {r.error}")
    return read_exr(frame_paths(out_dir, shot.stem, frame)["exr"]).layer("R", "G", "B", "A")


@dataclass
class Comparison:
    max_diff: float
    fraction_over: float

    @property
    def ok(self) -> bool:
        return self.max_diff <= HARD_FAIL and self.fraction_over <= FAIL_FRACTION

    def __str__(self) -> str:
        return (
            f"max |diff| {self.max_diff:.4f} (limit {HARD_FAIL}), {100 * self.fraction_over:.2f}% of pixels "
            f"over {FAIL_THRESHOLD} (limit {100 * FAIL_FRACTION:.1f}%)"
        )


def compare(actual: np.ndarray, expected: np.ndarray) -> Comparison:
    """Compare two RGBA frames on display-encoded values."""
    from cinelens.image import encode_srgb

    a = np.concatenate([encode_srgb(actual[..., :3]), np.clip(actual[..., 3:], 0, 1)], axis=-1)
    e = np.concatenate([encode_srgb(expected[..., :3]), np.clip(expected[..., 3:], 0, 1)], axis=-1)
    d = np.abs(a - e).max(axis=-1)
    return Comparison(float(d.max()), float((d > FAIL_THRESHOLD).mean()))


def write_artifacts(name: str, actual: np.ndarray, expected: np.ndarray) -> Path:
    """Write ``<name>.actual.exr``, ``<name>.expected.png`` and an amplified ``<name>.diff.png``."""
    from cinelens.image import write_exr, write_png

    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    write_exr(ARTIFACTS / f"{name}.actual.exr", {"R,G,B,A": actual})
    write_png(ARTIFACTS / f"{name}.actual.png", actual[..., :3])
    write_png(ARTIFACTS / f"{name}.expected.png", expected[..., :3])
    diff = np.clip(np.abs(actual - expected)[..., :3] * 10.0, 0, 1)
    write_png(ARTIFACTS / f"{name}.diff.png", diff, linear=False)
    return ARTIFACTS


def regenerate() -> list[Path]:
    """Render every reference frame and write it to tests/golden/ (``make golden``)."""
    from cinelens.image import write_exr

    GOLDEN.mkdir(parents=True, exist_ok=True)
    written = []
    with tempfile.TemporaryDirectory() as tmp:
        for shot in shots():
            for f in shot_frames(shot):
                rgba = render_small(shot, f, Path(tmp))
                p = write_exr(
                    golden_path(shot, f),
                    {"R,G,B,A": rgba},
                    {"shot": shot.name, "frame": f, "resolution_px": list(RESOLUTION)},
                )
                written.append(p)
                print(f"  {p.relative_to(ROOT)}", flush=True)
    return written


if __name__ == "__main__":
    if sys.argv[1:] not in ([], ["regenerate"]):
        sys.exit("usage: python -m tests.sequences [regenerate]")
    print(f"regenerating {GOLDEN.relative_to(ROOT)}/ at {RESOLUTION[0]}x{RESOLUTION[1]}")
    print(f"{len(regenerate())} reference frames written")
