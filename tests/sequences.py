"""Sequence regression references: every bundled shot rendered where its lens shows, frame by frame.

Each :class:`Case` is a shot's frame at a size where its largest CoC is about 8 px across or more (9 px on
the focus pull, 15 on the defocus ramp; the highlights' f/8 at 15 m stays sub-pixel at any size), chosen
as its first, middle and last frame and the frames where something happens (the pull's midpoint, a fade's
crossovers, every Table-1 setting of the paper's shot), plus the paper film (breathing) and a flat RGB + Z
frame through ``cinelens focus`` (the mixed-pixel split). ``tests/test_sequences.py`` renders them again and
compares the premultiplied linear RGBA (and the sRGB preview PNG) with ``tests/golden/``.

Tolerance. The frames are deterministic: the same code on this machine renders them bit for bit (two runs,
and 1 against 2 torch threads, measured: identical). What may differ on another CPU is float rounding (the
float32 FFTs: ~1e-7 of a tile's values), and the references are stored as half floats (relative error up
to 4.9e-4). A pixel fails when ``|actual - expected| > ATOL * peak + RTOL * |expected|`` (``peak``: the
reference's largest RGB value), with RTOL 2e-3 (4x the half-float step) and ATOL 1e-5 (100x the FFT's
rounding); the preview PNG may differ by 1 code value. A frame fails when any pixel does.

``make golden`` (``python -m tests.sequences review``) renders every case into ``tests/_artifacts/golden/``
with a contact sheet (reference | new | difference x 20 per case) and a token; only ``make golden
ACCEPT=<token>`` (``python -m tests.sequences accept <token>``) copies the reviewed renders into
``tests/golden/`` — the token is the digest of those renders, so nothing unreviewed lands.
"""

from __future__ import annotations

import hashlib
import shutil
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
SHOTS = ROOT / "shots"
GOLDEN = ROOT / "tests" / "golden"
ARTIFACTS = ROOT / "tests" / "_artifacts"
REVIEW = ARTIFACTS / "golden"
AA_LEVELS = 1

RTOL = 2e-3
ATOL = 1e-5
PNG_CODES = 1


@dataclass(frozen=True)
class Case:
    """One reference frame: ``shot`` (a file stem in shots/) at ``frame``, ``size`` x ``size`` px."""

    shot: str
    frame: float
    size: int
    why: str
    film: str | None = None  # "paper": the film at the focused image distance (breathing)
    flat: bool = False  # the frame's pin-hole RGB + Z through `cinelens focus` (not the tracer's samples)
    source: Path | None = None  # another shot file to render instead (a perturbed copy)

    @property
    def name(self) -> str:
        from cinelens.render import frame_label

        kind = "-paper" if self.film == "paper" else "-flat" if self.flat else ""
        return f"{self.shot}{kind}.{frame_label(self.frame)}"

    @property
    def path(self) -> Path:
        return Path(self.source) if self.source else SHOTS / f"{self.shot}.usda"


def _cases() -> list[Case]:
    c = [
        Case("focus_pull", 1, 192, "first: focused on the sphere, the background blurred"),
        Case("focus_pull", 24, 192, "middle: focus moving fast (43 mm a frame)"),
        Case("focus_pull", 30, 192, "the pull's midpoint (630 mm)"),
        Case("focus_pull", 48, 192, "last: focused on the background, the sphere blurred"),
        Case("focus_track", 1, 128, "first"),
        Case("focus_track", 24, 128, "middle: the focus follows the target"),
        Case("focus_track", 48, 128, "last"),
        Case("defocus_ramp", 1, 128, "first: f/22"),
        Case("defocus_ramp", 24, 128, "middle: f/8"),
        Case("defocus_ramp", 48, 128, "last: f/2.8, CoCs up to 15 px across"),
        Case("fade", 1, 256, "first: faded out"),
        Case("fade", 7, 256, "the fade-in's crossover (amount 0.45)"),
        Case("fade", 24, 256, "middle: no fade"),
        Case("fade", 42, 256, "the fade-out's crossover (amount 0.5)"),
        Case("motion", 1, 192, "first"),
        Case("motion", 24, 192, "middle (the sphere moves at one speed: each frame is its fastest)"),
        Case("motion", 48, 192, "last"),
        Case("highlights", 1, 128, "first: street lamps, star filter"),
        Case("highlights", 12, 128, "middle"),
        Case("highlights", 24, 128, "last"),
    ]
    c += [
        Case("potmesil1981", f, 128, "the paper's Table 1" + (": pin-hole" if f == 1 else ""))
        for f in range(1, 14)
    ]
    c += [
        Case("focus_pull", 30, 128, "the paper film: the frame breathes with focus", film="paper"),
        Case("focus_pull", 1, 128, "flat RGB + Z through cinelens focus (mixed-pixel split)", flat=True),
    ]
    return c


CASES: list[Case] = _cases()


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


def case(name: str) -> Case:
    """The case called ``name`` (``focus_pull.0024``)."""
    return next(c for c in CASES if c.name == name)


@dataclass
class Rendered:
    """A case's output: RGBA (H, W, 4) premultiplied linear, its preview (H, W, 3) uint8, its EXR."""

    rgba: np.ndarray
    png: np.ndarray
    exr: object


#: The flat case's lens (the focus pull's first frame, wide open): focus on the sphere, the wall far behind.
FLAT_LENS = ("--focal-length", 55.0, "--f-stop", 2.8, "--focus", 290.0, "--gate", "36x36")


def render(c: Case, out_dir: Path) -> Rendered:
    """Render one case into ``out_dir``; RuntimeError naming it if the frame fails."""
    from cinelens.image import read_exr
    from cinelens.render import RenderOptions, frame_paths, render_frame, render_key

    out_dir.mkdir(parents=True, exist_ok=True)
    options = RenderOptions(str(out_dir), resolution=(c.size, c.size), aa_levels=AA_LEVELS, film=c.film)
    r = render_frame(float(c.frame), str(c.path), options, render_key(c.path, options))
    if r.status != "rendered":
        raise RuntimeError(f"{c.name}: {r.error}")
    paths = frame_paths(out_dir, c.shot, float(c.frame))
    if c.flat:
        return _flat(read_exr(paths["exr"]), out_dir / f"{c.name}.exr")
    return Rendered(
        read_exr(paths["exr"]).layer("R", "G", "B", "A"), _read_png(paths["png"]), read_exr(paths["exr"])
    )


def _flat(traced, dst: Path) -> Rendered:
    """The traced frame's pin-hole RGB and Z, as any renderer writes them, through ``focus_file``."""
    from cinelens.image import read_exr, write_exr
    from cinelens.render.focus_files import focus_file
    from cinelens.render.focus_job import FocusJob

    src = dst.with_name(dst.stem + ".input.exr")
    write_exr(
        src, {"R,G,B": traced.layer("pinhole.R", "pinhole.G", "pinhole.B"), "Z": traced.channel("depth.mm")}
    )
    lens = dict(zip(FLAT_LENS[::2], FLAT_LENS[1::2], strict=True))
    job = FocusJob(
        focal_length_mm=lens["--focal-length"],
        f_number=lens["--f-stop"],
        focus_distance_mm=lens["--focus"],
        gate=lens["--gate"],
        depth_units="mm",
    )
    out = focus_file(src, dst, job)
    if out.status != "done":
        raise RuntimeError(f"{dst.name}: {out.error}")
    return Rendered(
        read_exr(dst).layer("R", "G", "B", "A"), _read_png(dst.with_suffix(".png")), read_exr(dst)
    )


def _read_png(path) -> np.ndarray:
    from PIL import Image

    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"))


def golden_exr(c: Case) -> Path:
    return GOLDEN / f"{c.name}.exr"


def golden_png(c: Case) -> Path:
    return GOLDEN / f"{c.name}.png"


def read_golden(c: Case) -> tuple[np.ndarray, np.ndarray]:
    from cinelens.image import read_exr

    return read_exr(golden_exr(c)).layer("R", "G", "B", "A").astype(np.float32), _read_png(golden_png(c))


@dataclass
class Comparison:
    """How a render differs from its reference: the worst pixel against the tolerance, and a summary."""

    excess: float  # the worst |diff| over the tolerance there (> 1: fails)
    where: tuple[int, int, str]  # (row, column, channel) of the worst pixel
    diff: float  # |diff| there
    value: float  # the reference there
    psnr_db: float  # over the reference's peak
    png_codes: int  # largest preview difference, 8-bit codes
    failing: float  # fraction of pixels over the tolerance

    @property
    def ok(self) -> bool:
        return self.excess <= 1.0 and self.png_codes <= PNG_CODES

    def __str__(self) -> str:
        y, x, ch = self.where
        return (
            f"PSNR {self.psnr_db:.1f} dB; worst {ch} at (row {y}, column {x}): {self.diff:.3g} vs the "
            f"reference's {self.value:.3g} ({self.excess:.2f}x the tolerance); {100 * self.failing:.2f}% of "
            f"pixels over it; preview off by {self.png_codes} code(s) (limit {PNG_CODES})"
        )


def compare(actual: Rendered, expected_rgba: np.ndarray, expected_png: np.ndarray) -> Comparison:
    """Compare a render with its reference (see the module's tolerance)."""
    a, e = actual.rgba.astype(np.float64), expected_rgba.astype(np.float64)
    if a.shape != e.shape:
        return Comparison(np.inf, (0, 0, "shape"), np.inf, 0.0, -np.inf, 255, 1.0)
    peak = max(float(np.abs(e[..., :3]).max()), 1e-12)
    d = np.abs(a - e)
    excess = d / (ATOL * peak + RTOL * np.abs(e))
    k = np.unravel_index(int(np.argmax(excess)), excess.shape)
    mse = float((d[..., :3] ** 2).mean())
    psnr = 10 * np.log10(peak**2 / mse) if mse > 0 else np.inf
    codes = (
        int(np.abs(actual.png.astype(int) - expected_png.astype(int)).max())
        if actual.png.shape == expected_png.shape
        else 255
    )
    return Comparison(
        float(excess[k]),
        (int(k[0]), int(k[1]), "RGBA"[int(k[2])]),
        float(d[k]),
        float(e[k]),
        float(psnr),
        codes,
        float((excess > 1).any(axis=-1).mean()),
    )


def write_artifacts(name: str, actual: Rendered, expected: np.ndarray) -> Path:
    """Write ``<name>.actual.exr`` / ``.png``, ``<name>.expected.png`` and ``<name>.diff.png`` (x 20)."""
    from cinelens.image import write_exr, write_png

    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    write_exr(ARTIFACTS / f"{name}.actual.exr", {"R,G,B,A": actual.rgba})
    write_png(ARTIFACTS / f"{name}.actual.png", actual.rgba[..., :3])
    write_png(ARTIFACTS / f"{name}.expected.png", expected[..., :3])
    write_png(ARTIFACTS / f"{name}.diff.png", _diff_image(actual.rgba, expected), linear=False)
    return ARTIFACTS


def _diff_image(actual: np.ndarray, expected: np.ndarray) -> np.ndarray:
    peak = max(float(np.abs(expected[..., :3]).max()), 1e-12)
    return np.clip(np.abs(actual - expected)[..., :3] / peak * 20.0, 0, 1)


def contact_sheet(rows: list[tuple[str, np.ndarray, np.ndarray | None]], path: Path) -> Path:
    """One row per case: the reference, the new render and their difference x 20, labelled (PNG)."""
    from PIL import Image, ImageDraw

    from cinelens.image import to_display

    cell, label_w = 128, 300
    sheet = Image.new("RGB", (label_w + 3 * cell, cell * len(rows)), (24, 24, 24))
    draw = ImageDraw.Draw(sheet)
    for i, (name, new, old) in enumerate(rows):
        tiles = [old if old is not None else np.zeros_like(new), new]
        imgs = [to_display(t[..., :3]) for t in tiles]
        imgs.append(
            (_diff_image(new, old) * 255).astype(np.uint8) if old is not None else np.zeros_like(imgs[0])
        )
        for j, im in enumerate(imgs):
            tile = Image.fromarray(np.asarray(im, np.uint8)).resize((cell, cell), Image.NEAREST)
            sheet.paste(tile, (label_w + j * cell, i * cell))
        draw.text((6, i * cell + 6), name + ("" if old is not None else "  (new)"), fill=(230, 230, 230))
    path.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(path)
    return path


def _token(folder: Path) -> str:
    h = hashlib.blake2b(digest_size=8)
    for c in CASES:
        for p in (folder / f"{c.name}.exr", folder / f"{c.name}.png"):
            h.update(p.read_bytes())
    return h.hexdigest()


def review() -> str:
    """Render every case into tests/_artifacts/golden/ with a contact sheet; return the accept token."""
    from cinelens.image import write_exr

    if REVIEW.exists():
        shutil.rmtree(REVIEW)
    REVIEW.mkdir(parents=True)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for c in CASES:
            r = render(c, Path(tmp) / c.name)
            write_exr(
                REVIEW / f"{c.name}.exr",
                {"R,G,B,A": r.rgba},
                {
                    "shot": f"{c.shot}.usda",
                    "frame": float(c.frame),
                    "resolution_px": [c.size, c.size],
                    "why": c.why,
                },
                half=("R", "G", "B", "A"),
            )
            _save_png(REVIEW / f"{c.name}.png", r.png)
            old = read_golden(c)[0] if golden_exr(c).is_file() and golden_png(c).is_file() else None
            if old is not None and old.shape != r.rgba.shape:
                old = None  # a new size: shown as a new reference
            rows.append((f"{c.name}: {c.why}"[:44], r.rgba, old))
            print(f"  {c.name}", flush=True)
    sheet = contact_sheet(rows, REVIEW / "contact_sheet.png")
    return f"{_token(REVIEW)}  (contact sheet: {sheet.relative_to(ROOT)})"


def _save_png(path: Path, rgb: np.ndarray) -> None:
    from PIL import Image

    Image.fromarray(rgb).save(path)


def accept(token: str) -> int:
    """Copy the reviewed renders into tests/golden/ if ``token`` is theirs; return how many."""
    if not REVIEW.is_dir() or _token(REVIEW) != token:
        raise SystemExit(
            "the token is not the reviewed renders': run `make golden`, look at the contact sheet"
        )
    for old in GOLDEN.glob("*"):
        old.unlink()
    GOLDEN.mkdir(parents=True, exist_ok=True)
    for c in CASES:
        for suffix in (".exr", ".png"):
            shutil.copy2(REVIEW / f"{c.name}{suffix}", GOLDEN / f"{c.name}{suffix}")
    return len(CASES)


if __name__ == "__main__":
    args = sys.argv[1:]
    if args == ["review"]:
        print(f"rendering {len(CASES)} reference frames into {REVIEW.relative_to(ROOT)}/")
        token = review()
        print(f"look at the contact sheet, then accept them: make golden ACCEPT={token.split()[0]}\n{token}")
    elif len(args) == 2 and args[0] == "accept":
        print(f"{accept(args[1])} reference frames written to {GOLDEN.relative_to(ROOT)}/")
    else:
        sys.exit("usage: python -m tests.sequences review | accept TOKEN")
