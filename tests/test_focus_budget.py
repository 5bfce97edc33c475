"""``cinelens focus`` on lens values that would hang or fill the machine: refused at once, with one line that
names the flag, the estimate and the limit (exit 2), before any table is built."""

from __future__ import annotations

import re
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from cinelens.budget import BudgetError, memory_limit, set_max_memory
from cinelens.camera import Filmback, Lens
from cinelens.cli.app import app
from cinelens.focus.psf_bank import build_psf_bank
from cinelens.focus.psf_budget import estimate_psf_bank
from cinelens.image import write_exr

runner = CliRunner()
W, H = 24, 16  # the fuzzed image size
LENS = {"--focal-length": "50", "--f-stop": "2", "--focus": "3000", "--gate": "36x24"}


@pytest.fixture(autouse=True)
def _default_budget():
    yield
    set_max_memory()


def _beauty(tmp_path: Path) -> Path:
    rgb = np.full((H, W, 3), 0.5, np.float32)
    z = np.full((H, W), 3000.0, np.float32)
    z[:, W // 2 :] = 12000.0
    return write_exr(tmp_path / "beauty.exr", {"R,G,B": rgb, "Z": z})


def _focus(tmp_path, *extra, **lens):
    args = dict(LENS, **{f"--{k.replace('_', '-')}": v for k, v in lens.items()})
    flat = [x for kv in args.items() for x in kv]
    t0 = time.perf_counter()
    res = runner.invoke(
        app, ["focus", str(_beauty(tmp_path)), "-o", str(tmp_path / "o.exr"), "--no-preview", *flat, *extra]
    )
    return res, time.perf_counter() - t0


@pytest.mark.parametrize(
    "option,value,message",
    [
        (
            "f_stop",
            "1e-30",
            "--f-stop 1e-30, --focal-length 50, --focus 3000, --gate 36x24: the CoC would be",
        ),
        ("f_stop", "6e-5", "PSF tables and their FFTs would need"),
        ("f_stop", "1e308", "the Airy pattern would be"),
        ("gate", "0.00025", "PSF tables and their FFTs would need"),
        ("f_stop", "4131654", "PSF tables and their FFTs would need"),
    ],
)
def test_extreme_lens_values_are_refused_at_once(tmp_path, option, value, message):
    res, elapsed = _focus(tmp_path, "--max-memory", "8G", **{option: value})
    assert res.exit_code == 2, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("cinelens: error: "), res.output
    assert message in lines[0]
    assert f"--{option.replace('_', '-')} {value}" in lines[0]
    assert ("at most 65 536 px is supported" in lines[0]) or ("the memory budget is 8 GiB" in lines[0])
    assert elapsed < 5.0
    assert not (tmp_path / "o.exr").exists()


def test_a_gate_kilometres_wide_is_quick(tmp_path):
    # pixels 7e9 mm wide: every pattern is far inside its pixel (the annulus integration once needed 103 TiB)
    res, elapsed = _focus(tmp_path, gate="176454789386", psf="lommel")
    assert res.exit_code == 0, res.output
    assert elapsed < 10.0


def test_a_small_budget_refuses_an_ordinary_frame_and_none_lifts_it(tmp_path):
    # 64 KiB holds the 24x16 image's pixels (about 18 KiB read) but not its accumulation (about 120 KiB)
    res, _ = _focus(tmp_path, "--max-memory", "64K", psf="disk")
    assert res.exit_code == 2, res.output
    assert (  # the samples: the pixels and their border extension
        re.search(r"beauty\.exr: the accumulation of [\d\s]+ samples on 24x16 px would need", res.output)
        and "the memory budget is 64 KiB (--max-memory)" in res.output
    )
    res, _ = _focus(tmp_path, "--max-memory", "none", psf="disk")
    assert res.exit_code == 0, res.output


def test_a_refusal_says_what_the_budget_would_allow_and_that_budget_does(tmp_path):
    res, _ = _focus(tmp_path, "--max-memory", "64K", psf="disk")
    assert res.exit_code == 2, res.output
    m = re.search(r"\(--max-memory\): --max-memory (\S+) would allow it$", res.output.strip())
    assert m, res.output
    res, _ = _focus(tmp_path, "--max-memory", m.group(1), psf="disk")
    while res.exit_code == 2 and "would allow it" in res.output:  # the next stage's own figure, if any
        m = re.search(r"--max-memory (\S+) would allow it$", res.output.strip())
        res, _ = _focus(tmp_path, "--max-memory", m.group(1), psf="disk")
    assert res.exit_code == 0, res.output


def test_a_bank_on_disk_is_held_to_what_holding_it_costs_not_building_it(tmp_path):
    """Building a bank holds its float64 tables, loading it only the float32 ones: a budget between the
    two refuses the build (saying what would allow it) but takes the bank once it is on disk."""
    lens = Lens(55.0, 2.8, 1000.0)
    fb = Filmback(36.0, 24.0, 360, 240)
    from cinelens.focus import psf_bank

    kw = dict(cache_dir=tmp_path / "cache")
    estimates = []
    real = psf_bank._estimate

    def recording(*a, **k):
        estimates.append(real(*a, **k))
        return estimates[-1]

    psf_bank._estimate = recording
    try:
        with memory_limit(None):
            psf_bank.build_psf_bank(lens, fb, 500.0, 5000.0, cache=False)
    finally:
        psf_bank._estimate = real
    (est,) = estimates
    assert est.load_bytes < est.bytes
    between = (est.load_bytes + est.bytes) // 2
    with memory_limit(between), pytest.raises(BudgetError, match=r"--max-memory \S+ would allow it"):
        build_psf_bank(lens, fb, 500.0, 5000.0, **kw)
    built = build_psf_bank(lens, fb, 500.0, 5000.0, **kw)
    with memory_limit(between):
        again = build_psf_bank(lens, fb, 500.0, 5000.0, **kw)
    assert len(again.tables) == len(built.tables) == len(est.depths_mm)
    assert all(torch.equal(a, b) for a, b in zip(again.tables, built.tables, strict=True))


def test_no_limit_keeps_the_hard_caps(tmp_path):
    res, elapsed = _focus(tmp_path, "--max-memory", "none", f_stop="1e-30")
    assert res.exit_code == 2 and "at most 65 536 px is supported" in res.output
    assert elapsed < 5.0


def test_estimate_bounds_the_bank_it_builds():
    lens = Lens(50.0, 2.0, 3000.0)
    fb = Filmback(36.0, 24.0, 96, 64)
    for model in ("lommel", "disk", "gaussian", "polygon"):
        bank = build_psf_bank(lens, fb, 1000.0, 20000.0, model=model, cache=False)
        est = estimate_psf_bank(
            lens,
            fb,
            1000.0,
            20000.0,
            model=model,
            film="fixed-fov",
            wavelengths=np.array([550.0]),
            channels=1,
            offsets=2,
            spacing="error-bounded",
            max_step_px=0.25,
            uniform_step_mm=10.0,
            energy_tol=1e-4,
            max_radius_px=256.0,
        )
        assert len(est.depths_mm) == len(bank.tables)
        assert all(s >= t for s, t in zip(est.table_sides_px, bank.sizes, strict=True)), model
        built = sum(t.numel() * 4 for t in bank.tables)
        assert built <= est.bytes <= 64 * max(built, 2**20), model


def test_library_names_its_parameters():
    lens = Lens(50.0, 1e-30, 3000.0)
    fb = Filmback(36.0, 24.0, W, H)
    with pytest.raises(BudgetError, match=r"^psf bank \(depth 1000\.\.20000 mm\): the CoC would be"):
        build_psf_bank(lens, fb, 1000.0, 20000.0, cache=False)
    with memory_limit(1024), pytest.raises(BudgetError, match="the memory budget is 1 KiB"):
        build_psf_bank(Lens(50.0, 2.0, 3000.0), fb, 1000.0, 20000.0, cache=False)


def test_long_motion_paths_cost_what_their_part_inside_the_frame_costs(tmp_path):
    """Every sample streaks a million pixels (4 096 points each, of which the 24 x 16 frame holds one or two):
    only the points that can reach the frame are made, so the frame renders under a 64 MiB budget."""
    rgb = np.full((H, W, 3), 0.5, np.float32)
    z = np.full((H, W), 3000.0, np.float32)
    mv = np.full((H, W), 1e6, np.float32)
    src = write_exr(tmp_path / "mv.exr", {"R,G,B": rgb, "Z": z, "MX": mv, "MY": mv})
    args = ["focus", str(src), "-o", str(tmp_path / "o.exr"), "--no-preview", "--psf", "disk"]
    args += [x for kv in LENS.items() for x in kv] + ["--motion-channels", "MX,MY"]
    t0 = time.perf_counter()
    res = runner.invoke(app, [*args, "--max-memory", "64M"])
    assert res.exit_code == 0, res.output
    assert time.perf_counter() - t0 < 10.0


def test_paths_longer_than_the_frame_by_far_with_sub_pixels(tmp_path):
    """Z read as motion (~3000 px paths) at --subpixel 8 on a 24 x 16 frame: it grew past 10 GB before its
    paths were cut to the frame; now it renders within a 1 GiB budget."""
    src = _beauty(tmp_path)
    args = ["focus", str(src), "-o", str(tmp_path / "o.exr"), "--no-preview", "--motion-channels", "Z,Z"]
    args += [x for kv in LENS.items() for x in kv] + ["--subpixel", "8", "--max-memory", "1G"]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output


def test_sub_pixel_footprints_stream_within_the_budget(tmp_path, monkeypatch):
    """A 24 x 16 EXR whose Z is read as motion (~1000 px paths) at --subpixel 8, whose
    magnified footprints split into ~100 cells each. It peaked at 2.4 GB under a 512 MiB budget: the
    footprints' pieces were made a million samples at a time and a table's impulses were all held. Now
    no pass makes more pieces than its chunk has samples (plus one sample's), and a table's impulses are
    scattered chunk by chunk as they are made, once (its process peaks at 0.6-0.9 GB, the interpreter
    and libraries ~0.35 GB of it; counted here, not read from the heap, whose arenas vary)."""
    from cinelens.focus import footprints, impulses, pinhole, splat
    from cinelens.focus.execution import CPU_POLICY

    made, largest, passes = [0], [0], []
    real_cells, real_image = footprints.footprint_cells, impulses.impulse_image

    def counting_cells(*a, **k):
        out = real_cells(*a, **k)
        made[0] = max(made[0], int(out[0].numel()))
        return out

    def counting_image(make_chunks, *a, **k):
        calls = [0]

        def chunks(**kw):
            calls[0] += 1
            for c in make_chunks(**kw):
                largest[0] = max(largest[0], int(c[0].numel()))
                yield c

        out = real_image(chunks, *a, **k)
        passes.append(calls[0])
        return out

    for module in (footprints, splat):
        monkeypatch.setattr(module, "footprint_cells", counting_cells)
    monkeypatch.setattr(splat, "impulse_image", counting_image)
    assert pinhole.footprint_pieces.__module__ == footprints.__name__  # (it calls footprint_cells there)
    rng = np.random.default_rng(0)
    rgb = rng.random((H, W, 3)).astype(np.float32)
    z = np.linspace(600, 1400, H * W, dtype=np.float32).reshape(H, W)
    src = write_exr(tmp_path / "ok.exr", {"R,G,B": rgb, "Z": z})
    args = ["focus", str(src), "-o", str(tmp_path / "o.exr"), "--no-preview", "-q"]
    args += ["-F", "55", "-n", "2.8", "-U", "900", "--gate", "36x24", "--motion-channels", "Z,Z"]
    args += ["--subpixel", "8", "--max-memory", "512M", "--depth-units", "mm"]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    step = CPU_POLICY.chunk_samples
    assert 0 < made[0] <= footprints.PIECES_PER_SAMPLE * step + 10_000  # (one sample's pieces over)
    assert passes and set(passes) == {1}  # each table's impulses made once, never held
    assert 0 < largest[0] <= 9 * (footprints.PIECES_PER_SAMPLE * step + 10_000)  # a chunk's at a time


def test_an_allocation_that_fails_anyway_is_the_budget_line_not_a_crash_log(tmp_path, monkeypatch):
    """The machine gives less than the budget assumed (a ulimit, a container): torch's own allocation
    failure becomes one line and exit 2."""
    import torch

    from cinelens.focus import processor

    def starved(*a, **k):
        torch.empty(2**62, dtype=torch.uint8)  # a real allocation failure

    monkeypatch.setattr(processor, "resolve", starved)
    res, _ = _focus(tmp_path)
    assert res.exit_code == 2, res.output
    (line,) = res.output.strip().splitlines()[-1:]
    assert line.startswith("cinelens: error: out of memory: an allocation of 4 194 304 TiB failed")
    assert "set --max-memory below what it can give" in line and "internal error" not in res.output


def test_the_subpixel_raster_is_held_to_the_budget(tmp_path):
    res, elapsed = _focus(tmp_path, "--subpixel", "8", "--max-memory", "4M", psf="disk")
    assert res.exit_code == 2, res.output
    assert re.match(
        r"cinelens: error: --subpixel 8: the accumulation of [\d\s]+ samples on 192x128 px", res.output
    )
    assert elapsed < 5.0
