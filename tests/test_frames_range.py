"""Frame ranges are lazy: a billion-frame shot answers ``info`` and ``validate`` at once; a frame
grid that floats cannot tell apart, or a render of too many frames, is one line; an unreadable
shot path (a link loop) is one line for every command."""

from __future__ import annotations

import json
import os
import time

import pytest
from pxr import UsdGeom
from typer.testing import CliRunner

from cinelens.cli.app import app
from cinelens.errors import ShotError
from cinelens.render import MAX_RENDER_FRAMES
from cinelens.shot import read_shot
from cinelens.shot.frames import (
    CHECK_FRAME_LIMIT,
    TABLE_FRAME_LIMIT,
    FrameRange,
    checked_frames,
    format_frames,
    parse_frames,
)
from tests._shot_util import simple_shot

runner = CliRunner()


def test_frame_range_is_a_lazy_sized_indexable_sequence():
    r = FrameRange.spanning(1.0, 1e9, 1.0)
    assert len(r) == 1_000_000_000 and r.first == 1.0 and r.last == 1e9
    assert r[0] == 1.0 and r[-1] == 1e9 and r[499] == 500.0
    assert list(r[:3]) == [1.0, 2.0, 3.0] and len(r[::1000]) == 1_000_000
    assert r.index(500.4) == 499 and r.index(0.0) is None and 5.0 in r and 5.5 not in r
    # the old list's values, bit for bit
    half = FrameRange.spanning(1.0, 4.0, 0.5)
    assert list(half) == [1.0 + k * 0.5 for k in range(7)]
    assert len(FrameRange.spanning(3.0, 3.0, 1.0)) == 1


def test_checked_frames_is_every_frame_up_to_the_limit_and_a_bounded_choice_beyond():
    small = FrameRange.spanning(1, 48, 1)
    assert checked_frames(small, [7.0]) == list(small)
    big = FrameRange.spanning(1, 1e9, 1)
    keys = [1.0, 12.3, 5e8, 2e9]  # 2e9 is outside the range
    picked = checked_frames(big, keys, limit=50)
    assert len(picked) == 50 and picked == sorted(picked) and len(set(picked)) == 50
    assert {1.0, 12.0, 5e8, 1e9} <= set(picked)
    # more key frames than room: first and last stay, the keys are thinned evenly
    many = checked_frames(big, [float(k) for k in range(2, 10_000)], limit=20)
    assert len(many) == 20 and many[0] == 1.0 and many[-1] == 1e9
    # a --frames list longer than the limit
    listed = parse_frames("1-5000")
    picked = checked_frames(listed, [2500.2], limit=10)
    assert len(picked) == 10 and {1.0, 2500.0, 5000.0} <= set(picked)


def test_format_frames_reads_back_through_parse_frames():
    frames = [3.0, 1.0, 2.0, 7.0, 9.5, 1_000_001.0]
    text = format_frames(frames)
    assert text == "1-3,7,9.5,1000001"
    assert sorted(parse_frames(text)) == sorted(frames)


def _long_shot(path, end: float, tcps: float = 24.0):
    stage = simple_shot(path)
    stage.SetEndTimeCode(end)
    stage.SetTimeCodesPerSecond(tcps)
    cam = UsdGeom.Camera.Get(stage, "/World/Cam")
    cam.GetFStopAttr().Set(4.0, 1.0)
    cam.GetFStopAttr().Set(8.0, 5e8)
    stage.GetRootLayer().Save()
    return path


def test_info_and_validate_of_a_billion_frame_shot_answer_at_once(tmp_path):
    end = 1e9
    shot = _long_shot(tmp_path / "long.usda", end)
    count = int(end)
    t0 = time.perf_counter()
    r = runner.invoke(app, ["shot", "info", str(shot), "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert d["frame_count"] == count and d["frames_listed"] == count
    rows = [row["frame"] for row in d["frames"]]
    assert len(rows) == TABLE_FRAME_LIMIT and {1.0, 5e8, end} <= set(rows)
    f_stops = {row["frame"]: row["f_stop"] for row in d["frames"]}
    assert f_stops[1.0] == 4.0 and f_stops[5e8] == 8.0
    text = runner.invoke(app, ["shot", "info", str(shot)])
    shown = " ".join(text.stdout.split())
    assert text.exit_code == 0 and f"frames 1-{count} ({count:,} frames) at 24 fps" in shown
    assert f"{TABLE_FRAME_LIMIT} of {count:,} frames shown" in shown
    v = runner.invoke(app, ["shot", "validate", str(shot)])
    assert v.exit_code == 0, v.output
    assert f"1,000 of {count:,} frames checked" in v.stdout
    vj = json.loads(runner.invoke(app, ["shot", "validate", str(shot), "--json"]).stdout)
    assert (vj["frames_checked"], vj["frames_listed"]) == (CHECK_FRAME_LIMIT, count)
    assert time.perf_counter() - t0 < 30


def test_a_short_shot_is_still_checked_at_every_frame(tmp_path):
    shot = _long_shot(tmp_path / "short.usda", 10.0)
    v = runner.invoke(app, ["shot", "validate", str(shot)])
    assert v.exit_code == 0 and ": 10 frames, 1 prim, 0 lights" in v.stdout
    assert len(read_shot(shot).checked_frames()) == 10


@pytest.mark.parametrize("command", [["shot", "info"], ["shot", "validate"], ["shot", "render"], ["trace"]])
def test_a_frame_too_short_to_tell_apart_is_one_line(tmp_path, command):
    shot = _long_shot(tmp_path / "tiny_tcps.usda", 48.0, tcps=1e-30)
    t0 = time.perf_counter()
    cwd = os.getcwd()
    os.chdir(tmp_path)  # `shot render` and `trace` write into the working folder by default
    try:
        r = runner.invoke(app, [*command, str(shot)])
    finally:
        os.chdir(cwd)
    assert time.perf_counter() - t0 < 20
    assert r.exit_code == 2, r.output
    lines = r.output.strip().splitlines()
    assert "timeCodesPerSecond 1e-30" in r.output and "Traceback" not in r.output
    assert len(lines) == 1 or command == ["shot", "validate"]
    with pytest.raises(ShotError, match="too short to tell frames 1-48 apart"):
        read_shot(shot)


def test_render_of_too_many_frames_refuses_with_the_count_and_the_limit(tmp_path):
    shot = _long_shot(tmp_path / "long.usda", 1e9)
    r = runner.invoke(app, ["shot", "render", str(shot), "-o", str(tmp_path / "out")])
    assert r.exit_code == 2, r.output
    line = r.output.strip()
    assert "\n" not in line and "1,000,000,000 frames" in line and f"{MAX_RENDER_FRAMES:,}" in line
    assert not (tmp_path / "out").exists() or not list((tmp_path / "out").iterdir())


@pytest.mark.parametrize(
    "command", [["shot", "info"], ["shot", "validate"], ["shot", "render"], ["trace"]], ids=" ".join
)
def test_a_link_loop_or_an_unreadable_path_is_one_line(tmp_path, command):
    loop = tmp_path / "loop.usda"
    os.symlink(loop, loop)
    plain = tmp_path / "plain.usda"
    plain.write_text("#usda 1.0\n")
    cwd = os.getcwd()
    os.chdir(tmp_path)  # `shot render` and `trace` write into the working folder by default
    try:
        for path, reason in (
            (loop, "Too many levels of symbolic links"),
            (plain / "x.usda", "Not a directory"),
        ):
            r = runner.invoke(app, [*command, str(path)])
            assert r.exit_code == 2, r.output
            assert "Traceback" not in r.output and reason in r.output, r.output
            lines = [ln for ln in r.output.strip().splitlines() if not ln.startswith("cinelens: warning")]
            assert len(lines) <= 2 and str(path) in lines[0]
    finally:
        os.chdir(cwd)


def test_an_end_time_code_of_9999999999_is_counted_not_listed(tmp_path):
    shot = read_shot(_long_shot(tmp_path / "longer.usda", 9999999999.0))
    frames = shot.frames()
    assert len(frames) == 9_999_999_999 and frames.last == 9999999999.0
    picked = shot.checked_frames()
    assert len(picked) == CHECK_FRAME_LIMIT and {1.0, 5e8, 9999999999.0} <= set(picked)
