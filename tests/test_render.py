"""``cinelens shot render``: outputs, atomic writes, resume, failures, the frame farm."""

from __future__ import annotations

import errno
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from cinelens.cli.app import app
from cinelens.image import read_exr
from cinelens.render import RenderOptions, frame_paths, plan_frames, render_frame, render_key
from cinelens.samples.deepexr import read_deep_exr
from tests.sequences import camera_override

ROOT = Path(__file__).resolve().parent.parent
FOCUS_PULL = ROOT / "shots" / "focus_pull.usda"
RES = "24x24"
runner = CliRunner()


def render(*args: str):
    return runner.invoke(app, ["shot", "render", *args])


def summary(result) -> dict:
    assert result.exit_code in (0, 1, 2), result.output
    return json.loads(result.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    out = tmp_path_factory.mktemp("render")
    r = render(str(FOCUS_PULL), "-o", str(out), "--frames", "1,48", "--resolution", RES, "--json")
    return out, summary(r)


def test_outputs_per_frame_and_per_shot(rendered):
    out, s = rendered
    assert s["rendered"] == 2 and s["failed"] == [] and s["skipped"] == 0
    for f in (1, 48):
        p = frame_paths(out, "focus_pull", f)
        img = read_exr(p["exr"])
        assert (img.width, img.height) == (24, 24)
        for ch in (
            "R",
            "G",
            "B",
            "A",
            "Z",
            "id",
            "motion.x",
            "motion.y",
            "pinhole.R",
            "pinhole.G",
            "pinhole.B",
        ):
            assert ch in img.channels
        assert img.metadata["complete"] == 1 and len(img.metadata["render_key"]) == 32
        assert img.metadata["focal_length_mm"] == pytest.approx(55.0)
        assert p["png"].read_bytes()[:4] == b"\x89PNG"
        assert np.isfinite(img.pixels).all() and img.channel("A").max() > 0.99
    meta1 = read_exr(frame_paths(out, "focus_pull", 1)["exr"]).metadata
    meta48 = read_exr(frame_paths(out, "focus_pull", 48)["exr"]).metadata
    assert meta1["focus_distance_mm"] == pytest.approx(290.0) and meta48[
        "focus_distance_mm"
    ] == pytest.approx(980.0)
    assert Path(s["contact_sheet"]).is_file() and Path(s["preview"]).read_bytes()[:3] == b"GIF"
    assert set(s["stage_seconds"]) >= {"trace", "focus", "filters", "write"}
    assert not list(out.glob(".*tmp*")), "temporary files left behind"


def test_samples_out_writes_the_deep_samples_of_each_frame(tmp_path):
    out = tmp_path / "out"
    s = summary(
        render(
            str(FOCUS_PULL), "-o", str(out), "--frames", "1", "--resolution", RES, "--samples-out", "--json"
        )
    )
    assert s["rendered"] == 1 and s["failed"] == []
    (frame,) = s["frames"]
    path = frame_paths(out, "focus_pull", 1)["samples"]
    assert frame["paths"]["samples"] == str(path) and path.is_file()
    samples = read_deep_exr(path)
    assert len(samples) == frame["samples"] > 0
    assert (samples.width_px, samples.height_px) == (24, 24)
    assert samples.id_to_path and torch.isfinite(samples.depth).all()
    assert read_exr(frame_paths(out, "focus_pull", 1)["exr"]).metadata["samples"] == len(samples)


def test_existing_frames_need_resume_or_overwrite(rendered):
    out, _ = rendered
    r = render(str(FOCUS_PULL), "-o", str(out), "--frames", "1,48", "--resolution", RES)
    assert r.exit_code == 2
    line = r.output.strip()
    assert line.count("\n") == 0 and "--resume" in line and "--overwrite" in line


def test_resume_skips_complete_frames_and_redoes_damaged_or_stale_ones(tmp_path, rendered):
    src, _ = rendered
    out = tmp_path / "frames"
    out.mkdir()
    for f in src.glob("focus_pull.00*"):
        (out / f.name).write_bytes(f.read_bytes())
    args = [str(FOCUS_PULL), "-o", str(out), "--frames", "1,48", "--resolution", RES, "--json"]
    mtime = frame_paths(out, "focus_pull", 48)["exr"].stat().st_mtime_ns
    s = summary(render(*args, "--resume"))
    assert s["skipped"] == 2 and s["rendered"] == 0
    # A truncated EXR is present but not complete: it is rendered again.
    exr1 = frame_paths(out, "focus_pull", 1)["exr"]
    exr1.write_bytes(exr1.read_bytes()[:500])
    s = summary(render(*args, "--resume"))
    assert (s["rendered"], s["skipped"]) == (1, 1)
    assert [f["frame"] for f in s["frames"] if f["status"] == "rendered"] == [1.0]
    assert frame_paths(out, "focus_pull", 48)["exr"].stat().st_mtime_ns == mtime
    # Other pixel settings: nothing is complete for this render.
    s = summary(render(*args, "--resume", "--aa-levels", "1"))
    assert s["rendered"] == 2


def test_a_failing_frame_is_reported_and_the_others_render(tmp_path):
    shot = camera_override(
        tmp_path / "broken_pull.usda", FOCUS_PULL, "float focusDistance.timeSamples = { 1: 29, 2: 1, 3: 29 }"
    )
    out = tmp_path / "out"
    r = render(str(shot), "-o", str(out), "--frames", "1-3", "--resolution", RES, "--json")
    assert r.exit_code == 2  # a lens the shot asks for: the input's failure
    s = json.loads(r.stdout.strip().splitlines()[-1])
    assert s["rendered"] == 2 and [f["frame"] for f in s["failed"]] == [2.0]
    assert "focus" in s["failed"][0]["error"].lower()
    assert frame_paths(out, "broken_pull", 1)["exr"].is_file()
    assert frame_paths(out, "broken_pull", 3)["exr"].is_file()
    assert not frame_paths(out, "broken_pull", 2)["exr"].exists()
    assert "1 of 3 frames failed: 2" in r.stderr
    assert f"cinelens: failed: {out / 'broken_pull.0002.exr'} (frame 2): " in r.stderr
    again = r.stderr.strip().splitlines()[-1].split("to render them again: ")[1]
    assert again == f"cinelens shot render {shot} -o {out} --frames 2 --resolution {RES} --resume"


def test_full_disk_loses_no_work(tmp_path, monkeypatch):
    import cinelens.image

    options = RenderOptions(str(tmp_path), resolution=(16, 16))
    key = render_key(FOCUS_PULL, options)
    real = cinelens.image.write_exr

    def full(path, *a, **k):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(cinelens.image, "write_exr", full)
    r = render_frame(5.0, str(FOCUS_PULL), options, key)
    assert r.status == "failed" and "No space left on device" in r.error
    assert not frame_paths(tmp_path, "focus_pull", 5)["exr"].exists()
    monkeypatch.setattr(cinelens.image, "write_exr", real)
    assert render_frame(5.0, str(FOCUS_PULL), options, key).status == "rendered"
    todo, skipped, _ = plan_frames(str(FOCUS_PULL), options, "5", resume=True, overwrite=False)
    assert (todo, skipped) == ([], [5.0])


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--frames", "0-3"], "--frames"),
        (["--frames", "a-b"], "--frames"),
        (["--resolution", "64"], "--resolution"),
        (["--resolution", "99999x64"], "--resolution"),
        (["--scale", "-1"], "--scale"),
        (["--device", "tpu"], "--device"),
        (["--film", "imax"], "--film"),
        (["--resume", "--overwrite"], "--resume"),
    ],
)
def test_bad_options_are_one_line(tmp_path, args, needle):
    r = render(str(FOCUS_PULL), "-o", str(tmp_path), *args)
    assert r.exit_code == 2, r.output
    assert r.output.strip().count("\n") == 0 and needle in r.output


def test_missing_shot_is_one_line(tmp_path):
    r = render(str(tmp_path / "nope.usda"))
    assert r.exit_code == 2 and "nope.usda" in r.output and "Traceback" not in r.output


def test_local_cluster_matches_serial(tmp_path, rendered):
    pytest.importorskip("dask.distributed")
    serial, _ = rendered
    out = tmp_path / "farm"
    cmd = [
        sys.executable,
        "-m",
        "cinelens",
        "shot",
        "render",
        str(FOCUS_PULL),
        "-o",
        str(out),
        "--frames",
        "1,48",
        "--resolution",
        RES,
        "--workers",
        "2",
        "--json",
    ]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    assert json.loads(p.stdout.strip().splitlines()[-1])["rendered"] == 2
    for f in (1, 48):
        a = read_exr(frame_paths(serial, "focus_pull", f)["exr"])
        b = read_exr(frame_paths(out, "focus_pull", f)["exr"])
        np.testing.assert_array_equal(a.pixels, b.pixels)
        assert a.metadata["render_key"] == b.metadata["render_key"]


# In the child: the real CLI, with a real SIGINT sent to its main thread on an event rather than
# at a moment on the clock: when two frames are done and the third frame's first file is about to
# be renamed into place (a Ctrl-C in the middle of writing).
_CTRL_C_CHILD = """
import os, signal, sys, threading, time
# Ctrl-C as a terminal delivers it, whatever the test runner left to its children: a process inherits an
# ignored SIGINT or a blocked one (its parent's signal mask), and would then never see the interrupt.
signal.signal(signal.SIGINT, signal.default_int_handler)
signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
import cinelens.image.atomic as atomic
import cinelens.render as render
from cinelens.cli import app

real_render, real_replace, done = render.render_frame, os.replace, []

def render_frame(*args, **kwargs):
    result = real_render(*args, **kwargs)
    done.append(result.frame)
    print(f"frame {result.frame:g} done", file=sys.stderr, flush=True)
    return result

def replace(src, dst):
    if len(done) == 2:
        # (said, so that a run where the interrupt goes unseen shows why)
        handler = signal.getsignal(signal.SIGINT)
        blocked = sorted(signal.pthread_sigmask(signal.SIG_BLOCK, []))
        where = threading.current_thread().name
        print(f"interrupting in {where}: SIGINT {handler}, blocked {blocked}", file=sys.stderr, flush=True)
        signal.pthread_kill(threading.main_thread().ident, signal.SIGINT)
        time.sleep(60)  # the interrupt arrives here, before the rename
    return real_replace(src, dst)

render.render_frame, atomic.os.replace = render_frame, replace
app(sys.argv[1:], prog_name="cinelens")
"""


def test_ctrl_c_keeps_finished_frames_and_resume_completes_the_rest(tmp_path):
    out = tmp_path / "out"
    args = [
        "shot",
        "render",
        str(FOCUS_PULL),
        "-o",
        str(out),
        "--frames",
        "1-6",
        "--resolution",
        RES,
        "--quiet",
    ]
    p = subprocess.run(
        [sys.executable, "-c", _CTRL_C_CHILD, *args], capture_output=True, text=True, timeout=300, cwd=ROOT
    )
    err = p.stderr
    assert p.returncode == 130, err
    assert err.strip().splitlines()[-1] == "cinelens: error: interrupted"
    assert "frame 2 done" in err and "frame 3 done" not in err and "Traceback" not in err
    assert not [f.name for f in out.iterdir() if ".tmp" in f.name], "a half-written file was left behind"
    done = sorted(out.glob("focus_pull.*.exr"))
    assert [f.name for f in done] == ["focus_pull.0001.exr", "focus_pull.0002.exr"]
    assert sorted(f.name for f in out.glob("*.png")) == ["focus_pull.0001.png", "focus_pull.0002.png"]
    for f in done:
        assert read_exr(f).metadata["complete"] == 1
    s = summary(
        render(str(FOCUS_PULL), "-o", str(out), "--frames", "1-6", "--resolution", RES, "--resume", "--json")
    )
    assert s["skipped"] == len(done) and s["rendered"] == 6 - len(done)


def test_an_output_folder_that_cannot_be_made_is_one_line_before_any_frame(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    r = render(str(FOCUS_PULL), "-o", str(blocker / "out"), "--frames", "1", "--resolution", RES)
    assert r.exit_code == 2, r.output
    line = r.output.strip()
    assert (
        "\n" not in line and f"--output {blocker / 'out'}: cannot create the folder: Not a directory" in line
    )


def test_a_frame_that_fails_on_an_internal_error_exits_1(tmp_path, monkeypatch):
    import cinelens.render.frame as frame_module

    def broken(*args):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(frame_module, "_apply_filters", broken)
    out = tmp_path / "out"
    r = render(str(FOCUS_PULL), "-o", str(out), "--frames", "1", "--resolution", RES)
    assert r.exit_code == 1, r.output
    assert "internal error ZeroDivisionError: a bug" in r.stderr
    assert r.stderr.strip().splitlines()[-1].endswith(f"--frames 1 --resolution {RES} --resume")
    assert not list(out.glob("*.exr"))
