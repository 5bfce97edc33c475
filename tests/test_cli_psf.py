"""``cinelens psf`` through typer's CliRunner and through the installed entry point."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cinelens.cli.app import app

ARGS = [
    "psf",
    "--focal-length",
    "55",
    "--f-stop",
    "5.6",
    "--focus",
    "290",
    "--depth",
    "980",
    "--width-px",
    "96",
]


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("CINELENS_CACHE_DIR", str(tmp_path / "cache"))


def _run(args):
    import cinelens.cli  # noqa: F401  (registers the commands)

    return CliRunner().invoke(app, args)


def test_prints_coc_u_airy_and_energy():
    r = _run(ARGS)
    assert r.exit_code == 0, r.output
    out = r.output
    # fixed-fov: C = (F/n) F |1/U - 1/P| = 1.3115 mm; the default gate is dof's full frame, 36 mm wide:
    # 3.50 px at 96 px
    assert "CoC diameter:   1.3115 mm = 3.50 px" in out
    assert "full-frame" not in out and "36 x 24 mm gate" in out
    assert "u:              668.85" in out
    assert "Airy radius:    3.76 µm" in out
    assert "energy in CoC:  97.82 %" in out


def test_json_and_paper_film():
    r = _run([*ARGS, "--json", "--film", "paper"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.output)
    assert d["coc_diameter_mm"] == pytest.approx(1.3115 * 290 / 235, rel=1e-4)  # U/(U - F) more blur
    assert d["u"] == pytest.approx(668.85, abs=0.01)  # same u: the film position does not change it
    assert d["film"] == "paper" and d["table_px"] % 2 == 1


def test_the_papers_gate_is_one_option_away():
    r = _run([*ARGS, "--format", "paper-30mm"])
    assert r.exit_code == 0, r.output
    assert "CoC diameter:   1.3115 mm = 4.20 px" in r.output and "30 x 30 mm gate" in r.output


def test_default_gate_is_dofs():
    """``psf`` and ``dof`` default to the same film format (the user compares their numbers)."""
    from cinelens.camera import DEFAULT_FORMAT

    r = _run([*ARGS, "--json"])
    default = json.loads(r.output)
    r = _run([*ARGS, "--json", "--format", DEFAULT_FORMAT])
    assert json.loads(r.output)["coc_diameter_px"] == default["coc_diameter_px"]
    assert DEFAULT_FORMAT == "full-frame"


@pytest.mark.parametrize("model", ["disk", "gaussian"])
def test_other_models(model):
    r = _run([*ARGS, "--json", "--model", model])
    assert r.exit_code == 0, r.output
    d = json.loads(r.output)
    assert d["model"] == model
    assert d["energy_in_coc"] == pytest.approx(1.0 if model == "disk" else 1 - 2.718281828**-2, rel=1e-6)


def test_plot(tmp_path):
    out = tmp_path / "psf.png"
    r = _run([*ARGS, "--plot", str(out)])
    assert r.exit_code == 0, r.output
    assert out.stat().st_size > 10_000 and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert f"plot written to {out}" in r.output


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--model", "bokeh"], "--model: invalid value 'bokeh'"),
        (["--depth", "30"], "--depth: invalid value '30'"),
        (["--film", "sideways"], "--film: invalid value"),
        (["--wavelength", "90"], "--wavelength: invalid value"),
        (["--f-stop", "-1"], "--f-stop: invalid value"),
        (["--width-px", "12.5"], "--width-px: invalid value"),
        (["--plot", "noext"], "--plot: invalid value"),
        (["--format", "vista"], "--format: invalid value"),
    ],
)
def test_bad_options_are_one_line_errors(extra, message):
    args = list(ARGS)
    for i in range(0, len(extra), 2):  # replace the option when given, else append
        if extra[i] in args:
            args[args.index(extra[i]) + 1] = extra[i + 1]
        else:
            args += extra[i : i + 2]
    r = _run(args)
    assert r.exit_code == 2
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("cinelens: error: ") and message in lines[0], r.output


def test_real_entry_point(tmp_path):
    exe = Path(sys.executable).with_name("cinelens")
    env = dict(os.environ, CINELENS_CACHE_DIR=str(tmp_path / "cache"))
    ok = subprocess.run([str(exe), *ARGS, "--json"], capture_output=True, text=True, env=env, timeout=120)
    assert ok.returncode == 0, ok.stderr
    assert json.loads(ok.stdout)["coc_diameter_px"] == pytest.approx(1.3115 / 36 * 96, abs=1e-3)
    assert list((tmp_path / "cache").glob("psf-*.pt"))  # the bank went to the cache folder
    bad = subprocess.run(
        [str(exe), *ARGS[:-2], "--width-px", "0"], capture_output=True, text=True, env=env, timeout=120
    )
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "Traceback" not in bad.stderr


def test_a_registered_model_is_accepted(tmp_path):
    from cinelens.focus import PSF_MODELS, register_psf_model
    from cinelens.focus.psf_models import DiskModel

    register_psf_model("test-disk2", DiskModel())
    try:
        r = _run([*ARGS, "--json", "--model", "test-disk2", "--plot", str(tmp_path / "p.png")])
        assert r.exit_code == 0, r.output
        d = json.loads(r.output.splitlines()[0])
        assert d["energy_in_coc"] == pytest.approx(1.0, abs=1e-5)  # a disk: all of it, from its table
        assert (tmp_path / "p.png").exists()
    finally:
        PSF_MODELS.pop("test-disk2")


def test_the_plot_draws_the_coc_about_the_plotted_sample():
    """The plotted table's sample sits at its cell's centre (0.25 px right and down of the pixel's centre
    for 2 x 2 cells): the CoC circle is drawn there, and the table's centroid is there too."""
    from cinelens.camera import Filmback, Lens
    from cinelens.cli.psf import sample_position
    from cinelens.focus import build_psf_bank

    lens, fb = Lens(55.0, 5.6, 290.0), Filmback(30.0, 30.0, 64, 64)
    bank = build_psf_bank(lens, fb, 600.0, 600.0, model="disk", cache=False)
    x, y = sample_position(bank)
    assert (x, y) == (0.25, 0.25)
    table = bank.tables[0][0, -1, -1].double().numpy()
    c = table.shape[0] // 2
    cols = np.arange(table.shape[1]) - c
    assert float((table.sum(0) * cols).sum() / table.sum()) == pytest.approx(x, abs=0.02)
    assert float((table.sum(1) * cols).sum() / table.sum()) == pytest.approx(y, abs=0.02)
