"""The fuzz runner itself: its limits hold and its judge sees each kind of failure."""

from __future__ import annotations

import time

from tests.fuzz import generators as gen
from tests.fuzz._runner import (
    Case,
    Result,
    limit_memory,
    problems_of,
    run_case,
    spawn_and_wait,
    unreadable_outputs,
)


def _result(tmp_path, rc=0, stderr="", stdout="", **kw) -> Result:
    base = dict(signal=None, timed_out=False, seconds=0.1, max_rss_mb=1.0, folder=tmp_path, limit_s=5.0)
    return Result(rc=rc, stdout=stdout, stderr=stderr, **{**base, **kw})


def _kinds(r, command="focus"):
    return [k for k, _ in problems_of(r, Case(command, []))]


def test_the_memory_limit_stops_an_allocation_past_the_budget(tmp_path):
    def child():
        limit_memory(256 << 20)
        try:
            bytearray(1 << 30)
        except MemoryError:
            raise SystemExit(3) from None

    assert spawn_and_wait(child, tmp_path, 20)["rc"] == 3


def test_a_hang_is_killed_at_the_time_limit(tmp_path):
    t0 = time.monotonic()
    st = spawn_and_wait(lambda: time.sleep(60), tmp_path, 1.0)
    assert st["timed_out"] and time.monotonic() - t0 < 10


def test_the_judge_sees_each_kind_of_failure(tmp_path):
    assert _kinds(_result(tmp_path)) == []
    assert _kinds(_result(tmp_path, 2, "cinelens: warning: w\ncinelens: error: --x: bad\n")) == []
    assert "traceback" in _kinds(_result(tmp_path, 1, "Traceback (most recent call last):\nValueError: x\n"))
    assert "exit-code" in _kinds(_result(tmp_path, 1, "cinelens: error: x\n"))
    assert "stderr" in _kinds(_result(tmp_path, 2, "cinelens: error: a\ncinelens: error: b\n"))
    assert "stderr" in _kinds(_result(tmp_path, 2, "x.py:3: RuntimeWarning: overflow\ncinelens: error: a\n"))
    assert "stderr" in _kinds(_result(tmp_path, 0, "cinelens: error: but exit 0\n"))
    assert "nanobind" in _kinds(_result(tmp_path, 0, "nanobind: leaked 2 instances!\n"))
    assert "hang" in _kinds(_result(tmp_path, None, timed_out=True))
    assert "memory" in _kinds(_result(tmp_path, 1, "MemoryError\n"))
    assert "signal" in _kinds(_result(tmp_path, None, signal=11))
    assert _kinds(_result(tmp_path, 2, "3 problems in s.usda\n"), "shot validate") == []


def test_unreadable_outputs_are_found_and_temporaries_and_inputs_skipped(tmp_path):
    good = gen.exr_bytes()
    (tmp_path / "out.exr").write_bytes(good)
    (tmp_path / "in.exr").write_bytes(good[:100])  # an input, as written: not judged
    (tmp_path / ".out.tmp1-abcd.exr").write_bytes(b"")  # a temporary: not a final name
    assert unreadable_outputs(tmp_path, {"in.exr": good[:100]}) == []
    (tmp_path / "frame.png").write_bytes(b"\x89PNG\r\n\x1a\n")
    assert [b.split()[0] for b in unreadable_outputs(tmp_path, {"in.exr": good[:100]})] == ["frame.png"]


def test_a_case_runs_through_the_fork_server_and_fresh(tmp_path):
    case = Case("dof", ["dof", "-F", "50", "-n", "5.6", "-U", "2000", "--json"])
    for fresh in (False, True):
        r = run_case(case, tmp_path / str(fresh), fresh=fresh)
        assert r.rc == 0 and '"f_stop": 5.6' in r.stdout and not problems_of(r, case), r.stderr


def test_a_deep_output_reads_back_as_deep_data(tmp_path):
    """The judge reads a deep image (a samples file) as deep data: a whole one is not a corrupt output."""
    from cinelens.samples.deepexr import write_deep_exr
    from tests.fake_bank import grid_samples
    from tests.fuzz._runner import unreadable_outputs

    write_deep_exr(tmp_path / "s.samples.exr", grid_samples(4, 4, margin_px=2))  # overscan, as trace writes
    assert unreadable_outputs(tmp_path, {}) == []
