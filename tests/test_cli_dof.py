"""``cinelens dof`` through typer's runner and through the real entry point."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from typer.testing import CliRunner

from cinelens.cli.app import app
from tests.test_optics import TABLE_1

runner = CliRunner()


def run(*args: str):
    return runner.invoke(app, list(args))


def test_table_1_as_a_table():
    r = run(
        "dof",
        "--criterion",
        "paper",
        "--focal-length",
        "55",
        "--f-stop",
        "5.6,11,22",
        "--focus",
        "2000,980,550,290",
    )
    assert r.exit_code == 0, r.output
    rows = [line for line in r.output.splitlines() if line.startswith("│")]
    assert len(rows) == 12
    for line, (n, U, far, near, _) in zip(rows, TABLE_1, strict=True):
        cells = [c.strip() for c in line.strip("│").split("│")]
        assert cells[:3] == ["55", f"{n:g}", str(U)]
        assert cells[4] == str(near) and cells[5] == str(far)


def test_table_1_as_json():
    r = run("dof", "--criterion", "paper", "-F", "55", "-n", "5.6,11,22", "-U", "2000,980,550,290", "--json")
    assert r.exit_code == 0, r.output
    objs = [json.loads(line) for line in r.output.splitlines()]
    assert len(objs) == 12
    keys = {
        "focal_length_mm",
        "f_stop",
        "focus_mm",
        "hyperfocal_mm",
        "near_mm",
        "far_mm",
        "dof_mm",
        "criterion",
        "coc_mm",
    }
    for o, (n, U, far, near, _) in zip(objs, TABLE_1, strict=True):
        assert set(o) == keys
        assert (o["f_stop"], o["focus_mm"]) == (n, U)
        assert round(o["far_mm"]) == far and round(o["near_mm"]) == near
        assert o["criterion"] == "paper"


def test_infinite_far_limit():
    r = run("dof", "-F", "55", "-n", "22", "-U", "5000", "--criterion", "paper")
    assert r.exit_code == 0 and "∞" in r.output
    r = run("dof", "-F", "55", "-n", "22", "-U", "5000", "--criterion", "paper", "--json")
    o = json.loads(r.output)
    assert o["far_mm"] is None and o["dof_mm"] is None


def test_coc_criterion_format_and_units():
    r = run("dof", "-F", "50", "-n", "2.8", "-U", "3", "--units", "m", "--format", "super35", "--json")
    o = json.loads(r.output)
    assert o["coc_mm"] == 0.025 and o["focus_mm"] == 3000.0 and o["criterion"] == "coc"
    H = 50**2 / (2.8 * 0.025) + 50
    assert o["hyperfocal_mm"] == pytest.approx(H)
    assert o["near_mm"] == pytest.approx(3000 * (H - 50) / (H + 3000 - 100))
    table = run("dof", "-F", "50", "-n", "2.8", "-U", "3", "--units", "m", "--format", "super35")
    assert f"{o['near_mm'] / 1000:.3f}" in table.output and "distances in m" in table.output
    explicit = json.loads(run("dof", "-F", "50", "-n", "2.8", "-U", "3000", "--coc", "0.01", "--json").output)
    assert explicit["coc_mm"] == 0.01 and explicit["near_mm"] > o["near_mm"]
    feet = json.loads(run("dof", "-F", "50", "-n", "2.8", "-U", "10", "--units", "ft", "--json").output)
    assert feet["focus_mm"] == pytest.approx(3048.0)


def test_default_criterion_is_coc_full_frame():
    o = json.loads(run("dof", "-F", "50", "-n", "4", "-U", "2000", "--json").output)
    assert o["criterion"] == "coc" and o["coc_mm"] == 0.030


def test_plot_written(tmp_path):
    out = tmp_path / "fig5.png"
    r = run("dof", "-F", "55", "-n", "5.6,22", "-U", "980,290", "--criterion", "paper", "--plot", str(out))
    assert r.exit_code == 0, r.output
    assert out.stat().st_size > 10_000
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plot_of_table_1_gives_each_curve_its_own_colour(tmp_path, monkeypatch):
    """Table 1's twelve curves: the 11th and 12th no longer reuse the first two's colours."""
    import matplotlib.axes

    from cinelens.cli.dof import curve_colours

    drawn = []
    plot = matplotlib.axes.Axes.plot

    def recording_plot(self, *args, **kw):
        lines = plot(self, *args, **kw)
        drawn.extend(ln.get_color() for ln in lines if ln.get_linestyle() == "-")
        return lines

    monkeypatch.setattr(matplotlib.axes.Axes, "plot", recording_plot)
    out = tmp_path / "fig5.png"
    r = run(
        "dof",
        "-F",
        "55",
        "-n",
        "5.6,11,22",
        "-U",
        "2000,980,550,290",
        "--criterion",
        "paper",
        "--plot",
        str(out),
    )
    assert r.exit_code == 0, r.output
    assert len(drawn) == 12 and len({tuple(matplotlib.colors.to_rgba(c)) for c in drawn}) == 12
    for n in (1, 10, 12, 20, 37):
        assert len(set(curve_colours(n))) == n


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["-F", "55", "-n", "5.6", "-U", "40"], "--focus"),
        (["-F", "55", "-n", "5.6", "-U", "55"], "--focus"),
        (["-F", "55", "-n", "0", "-U", "2000"], "--f-stop"),
        (["-F", "55", "-n", "-2", "-U", "2000"], "--f-stop"),
        (["-F", "0", "-n", "2", "-U", "2000"], "--focal-length"),
        (["-F", "55", "-n", "2", "-U", "2000", "--coc", "0"], "--coc"),
        (["-F", "55", "-n", "2", "-U", "2000", "--coc", "-0.1"], "--coc"),
        (["-F", "55", "-n", "2", "-U", "2000", "--format", "vistavision"], "--format"),
        (["-F", "55", "-n", "2", "-U", "2000", "--units", "parsec"], "--units"),
        (["-F", "55", "-n", "2", "-U", "2000", "--criterion", "eye"], "--criterion"),
        (["-F", "fifty", "-n", "2", "-U", "2000"], "--focal-length"),
        (["-F", "55", "-n", "2,,4", "-U", "2000"], "--f-stop"),
        (["-F", "55", "-n", "2", "-U", "nan"], "--focus"),
        (["-F", "55", "-n", "2", "-U", "2000", "--criterion", "paper", "--coc", "0.03"], "--coc"),
        (["-F", "55", "-n", "2", "-U", "2000", "--plot", "noext"], "--plot"),
        (["-F", "55", "-n", "2"], "--focus"),
    ],
)
def test_bad_input_is_one_line_exit_2(args, needle):
    r = run("dof", *args)
    assert r.exit_code == 2
    lines = [line for line in r.output.splitlines() if line.strip()]
    assert len(lines) == 1, r.output
    assert lines[0].startswith("cinelens: error:") and needle in lines[0]
    assert "Traceback" not in r.output


def test_real_entry_point(cinelens_exe):
    ok = subprocess.run(
        [*cinelens_exe, "dof", "--criterion", "paper", "-F", "55", "-n", "22", "-U", "2000", "--json"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert ok.returncode == 0 and json.loads(ok.stdout)["far_mm"] == pytest.approx(10000)
    bad = subprocess.run(
        [*cinelens_exe, "dof", "-F", "55", "-n", "abc", "-U", "2000"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert bad.returncode == 2 and bad.stdout == ""
    assert bad.stderr.strip() == "cinelens: error: --f-stop: invalid value 'abc': expected a number > 0"
    mod = subprocess.run(
        [sys.executable, "-m", "cinelens", "--version"], capture_output=True, text=True, timeout=60
    )
    assert mod.returncode == 0 and mod.stdout.startswith("cinelens ")
