"""One error family to the edge: every failure a user can cause is one ``cinelens: error:`` line and exit
code 2; an internal error is exit code 1 with its traceback in a log file; warnings are one line each.

Every case runs through the real CLI (``CliRunner`` on the typer app, or a ``python -m cinelens``
subprocess) on real files written here.
"""

from __future__ import annotations

import errno
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cinelens.cli.app import app
from cinelens.image import write_exr
from cinelens.image.io import read_exr

ROOT = Path(__file__).resolve().parent.parent
LENS = ["--focal-length", "50", "--f-stop", "2", "--focus", "3000", "--gate", "6x4", "--psf", "disk"]
H, W = 16, 24


def invoke(*args) -> object:
    return CliRunner().invoke(app, [str(a) for a in args])


def one_error_line(res, code: int = 2) -> str:
    """The result exited ``code`` with exactly one stderr line, ``cinelens: error: ...``; return it."""
    assert res.exit_code == code, (res.exit_code, res.output)
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("cinelens: error: "), res.stderr
    assert "Traceback" not in res.output and "nanobind:" not in res.output
    return lines[0]


def python_m(*args, env=None, timeout=120) -> subprocess.CompletedProcess:
    """``python -m cinelens ARGS`` in a subprocess (the real entry point and interpreter exit)."""
    full_env = dict(os.environ, PYTHONPATH=str(ROOT), **(env or {}))
    return subprocess.run(
        [sys.executable, "-m", "cinelens", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=full_env,
    )


def one_error_line_p(p: subprocess.CompletedProcess, code: int = 2) -> str:
    assert p.returncode == code, (p.returncode, p.stderr)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("cinelens: error: "), p.stderr
    assert "Traceback" not in p.stderr and "nanobind:" not in p.stderr
    return lines[0]


@pytest.fixture
def beauty(tmp_path) -> Path:
    """A flat RGB + Z EXR (depth in mm)."""
    rgb = np.full((H, W, 3), 0.25, np.float32)
    z = np.full((H, W), 3000.0, np.float32)
    z[:, : W // 2] = 800.0
    return write_exr(tmp_path / "in.exr", {"R,G,B": rgb, "Z": z}, {"shot": "test"})


def _deep(path: Path) -> Path:
    import OpenImageIO as oiio

    spec = oiio.ImageSpec(2, 2, 2, oiio.FLOAT)
    spec.channelnames = ("R", "Z")
    spec.deep = True
    dd = oiio.DeepData()
    dd.init(spec)
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), spec)
    out.write_deep_image(dd)
    out.close()
    return path


def damaged(kind: str, good: Path, tmp_path: Path) -> Path:
    """A damaged copy of the EXR ``good``: truncated, corrupt, empty, deep (the wrong kind), header."""
    data = good.read_bytes()
    p = tmp_path / f"{kind}.exr"
    if kind == "truncated":
        p.write_bytes(data[: len(data) // 2])
    elif kind == "corrupt":
        p.write_bytes(b"not an exr at all" * 4)
    elif kind == "empty":
        p.write_bytes(b"")
    elif kind == "deep":
        _deep(p)
    elif kind == "header":
        # The NUL ending the attribute name "channels" replaced: OIIO's message quotes the bytes
        # that follow, which are not UTF-8 (the binding raised UnicodeDecodeError converting it).
        assert b"channels\x00" in data
        p.write_bytes(data.replace(b"channels\x00", b"channels\xff", 1))
    return p


DAMAGE = ["truncated", "corrupt", "empty", "deep", "header"]


# ------------------------------------------------------------------------------------- reading errors


@pytest.mark.parametrize("kind", DAMAGE)
@pytest.mark.parametrize("command", ["focus", "star", "fade"])
def test_unreadable_images_are_input_errors(tmp_path, beauty, kind, command):
    bad = damaged(kind, beauty, tmp_path)
    out = tmp_path / "out.exr"
    if command == "focus":
        res = invoke("focus", bad, *LENS, "-o", out)
    elif command == "star":
        res = invoke("filter", "star", bad, "-o", out)
    else:
        res = invoke("filter", "fade", bad, "-o", out, "--level", "0.5")
    line = one_error_line(res)
    assert str(bad) in line
    assert not out.exists()


@pytest.mark.parametrize(
    "args",
    [
        ["focus", "{d}/nope.exr", *LENS, "-o", "{d}/o.exr"],
        ["filter", "star", "{d}/nope.exr", "-o", "{d}/o.exr"],
    ],
)
def test_a_missing_input_exits_2_in_every_command(tmp_path, args):
    line = one_error_line(invoke(*[a.format(d=tmp_path) for a in args]))
    assert line == f"cinelens: error: {tmp_path}/nope.exr: no such file"


def test_damaged_header_through_the_real_entry_point_leaks_nothing(tmp_path, beauty):
    bad = damaged("header", beauty, tmp_path)
    line = one_error_line_p(python_m("filter", "star", bad, "-o", tmp_path / "o.exr"))
    assert str(bad) in line


# ------------------------------------------------------------------------------------- writing errors


def test_an_output_folder_that_is_a_file_is_one_line(tmp_path, beauty):
    blocker = tmp_path / "file"
    blocker.write_text("")
    p = python_m("focus", beauty, *LENS, "-o", blocker / "out.exr")
    line = one_error_line_p(p)
    assert str(blocker) in line


def test_a_filter_output_folder_that_is_a_file_is_one_line(tmp_path, beauty):
    blocker = tmp_path / "file"
    blocker.write_text("")
    line = one_error_line(invoke("filter", "star", beauty, "-o", blocker / "o.exr"))
    assert line == f"cinelens: error: {blocker}/o.exr: the output directory {blocker} is not a directory"


def test_a_full_disk_is_one_line_with_the_path(tmp_path, beauty, monkeypatch):
    import cinelens.image

    def full(path, *a, **k):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(cinelens.image, "write_exr", full)
    out = tmp_path / "o.exr"
    line = one_error_line(invoke("filter", "star", beauty, "-o", out))
    assert line == f"cinelens: error: {out}: No space left on device"


# ------------------------------------------------------------------------------------- internal errors


def test_an_internal_error_exits_1_with_its_traceback_in_a_log(tmp_path, monkeypatch):
    import cinelens.cli.dof as dof_cli

    def boom(*a, **k):
        raise RuntimeError("boom\nsecond line")

    monkeypatch.setattr(dof_cli, "compute_rows", boom)
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state"))
    line = one_error_line(invoke("dof", "-F", "50", "-n", "2", "-U", "3000"), code=1)
    assert line.startswith(
        "cinelens: error: internal error (RuntimeError: boom second line); the traceback is in "
    )
    logs = list((tmp_path / "state" / "cinelens").glob(f"crash-*-{os.getpid()}.log"))
    assert len(logs) == 1 and str(logs[0]) in line
    text = logs[0].read_text()
    assert "Traceback" in text and "RuntimeError: boom" in text and "cinelens dof -F 50" in text


def test_the_crash_log_falls_back_to_the_temp_dir(tmp_path, monkeypatch):
    import tempfile

    import cinelens.cli.dof as dof_cli

    def boom(*a, **k):
        raise KeyError("x")

    blocker = tmp_path / "state"
    blocker.write_text("")  # not a folder: the state dir cannot be made
    monkeypatch.setattr(dof_cli, "compute_rows", boom)
    monkeypatch.setenv("XDG_STATE_HOME", str(blocker))
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    line = one_error_line(invoke("dof", "-F", "50", "-n", "2", "-U", "3000"), code=1)
    logs = list((tmp_path / "tmp" / "cinelens").glob("crash-*.log"))
    assert len(logs) == 1 and str(logs[0]) in line and "KeyError" in logs[0].read_text()


def test_an_internal_error_in_a_subprocess_prints_no_traceback(tmp_path):
    code = (
        "import sys, cinelens.cli.dof as d\n"
        "def boom(*a, **k):\n    raise ZeroDivisionError('inside')\n"
        "d.compute_rows = boom\n"
        "from cinelens.cli import main\n"
        "main(['dof', '-F', '50', '-n', '2', '-U', '3000'])\n"
    )
    p = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=60,
        env=dict(os.environ, PYTHONPATH=str(ROOT), XDG_STATE_HOME=str(tmp_path)),
    )
    line = one_error_line_p(p, code=1)
    log = Path(line.split("the traceback is in ")[1].split(";")[0])
    assert log.parent == tmp_path / "cinelens" and "ZeroDivisionError: inside" in log.read_text()


# ------------------------------------------------------------------------------------- warnings


def test_python_warnings_are_one_line_each(monkeypatch):
    import warnings

    import cinelens.cli.dof as dof_cli

    real = dof_cli.compute_rows

    def noisy(*a, **k):
        warnings.warn("first\nwarning", UserWarning, stacklevel=1)
        warnings.warn("second", RuntimeWarning, stacklevel=1)
        return real(*a, **k)

    monkeypatch.setattr(dof_cli, "compute_rows", noisy)
    res = invoke("dof", "-F", "50", "-n", "2", "-U", "3000", "--json")
    assert res.exit_code == 0, res.output
    assert res.stderr.splitlines() == ["cinelens: warning: first warning", "cinelens: warning: second"]


def test_shot_warnings_in_shot_render_are_one_cinelens_line(tmp_path):
    from pxr import UsdGeom

    from tests._shot_util import simple_shot

    stage = simple_shot(tmp_path / "odd.usda", resolution=(16, 12))
    UsdGeom.BasisCurves.Define(stage, "/World/Hair")
    stage.GetRootLayer().Save()
    p = python_m(
        "shot", "render", tmp_path / "odd.usda", "-o", tmp_path / "out", "--frames", "1", "--aa-levels", "0"
    )
    assert p.returncode == 0, p.stderr
    warns = [ln for ln in p.stderr.splitlines() if "warn" in ln.lower()]
    assert warns and all(ln.startswith("cinelens: warning: ") for ln in warns), p.stderr
    assert any("BasisCurves" in ln for ln in warns)
    assert "ShotWarning" not in p.stderr and "nanobind:" not in p.stderr


# ------------------------------------------------------------------------------------- --device


DEVICE_COMMANDS = {
    "focus": ["focus", "{in}", *LENS, "-o", "{d}/o.exr"],
    "star": ["filter", "star", "{in}", "-o", "{d}/o.exr"],
    "diffraction": ["filter", "diffraction", "{in}", "-o", "{d}/o.exr"],
    "distort": ["filter", "distort", "{in}", "-o", "{d}/o.exr", "--k1", "0.1"],
    "fade": ["filter", "fade", "{in}", "-o", "{d}/o.exr", "--level", "0.5"],
    "dissolve": ["filter", "dissolve", "{in}", "{in}", "-o", "{d}/o.#.exr", "--overlap", "1"],
    "trace": ["trace", str(ROOT / "shots" / "focus_pull.usda"), "-o", "{d}/t"],
    "render": ["shot", "render", str(ROOT / "shots" / "focus_pull.usda"), "-o", "{d}/r"],
}


@pytest.mark.parametrize("device", ["tpu", "meta", "", "-2", "cuda:x", "cuda:99999"])
@pytest.mark.parametrize("command", list(DEVICE_COMMANDS))
def test_bad_devices_are_one_line(tmp_path, beauty, command, device):
    args = [a.format(**{"in": beauty, "d": tmp_path}) for a in DEVICE_COMMANDS[command]]
    line = one_error_line(invoke(*args, "--device", device))
    assert line.startswith(f"cinelens: error: --device: invalid value {device!r}: expected ")
    assert not (tmp_path / "o.exr").exists()


def test_cuda_without_a_gpu_is_one_line(tmp_path, beauty):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    line = one_error_line(invoke("filter", "star", beauty, "-o", tmp_path / "o.exr", "--device", "cuda"))
    assert "no CUDA device" in line


def test_parse_device_accepts_cpu_and_cuda_forms():
    import torch

    from cinelens.cli._common import parse_device
    from cinelens.errors import OptionError

    assert parse_device(" CPU ") == "cpu"
    if torch.cuda.is_available():
        assert parse_device("cuda") == "cuda" and parse_device("cuda:0") == "cuda:0"
    else:
        with pytest.raises(OptionError, match="no CUDA device"):
            parse_device("cuda:0")


# ------------------------------------------------------------------------------------- focus, dof


@pytest.mark.parametrize("stops", ["1e308", "-1e308", "65", "inf"])
def test_focus_checks_the_exposure_before_writing_anything(tmp_path, beauty, stops):
    out = tmp_path / "o.exr"
    line = one_error_line(invoke("focus", beauty, *LENS, "-o", out, "--exposure", stops))
    assert "--exposure" in line
    assert list(tmp_path.iterdir()) == [beauty]


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["-n", "4.9e-324"], "hyperfocal distance"),
        (["-n", "2", "--coc", "1e-320"], "hyperfocal distance"),
        (["-n", "1e-310", "--criterion", "paper"], "hyperfocal distance"),
        (["-n", "2", "-U", "1e308", "--units", "ft"], "--focus"),
    ],
)
def test_dof_values_that_overflow_are_one_line(args, needle):
    base = ["-F", "55", "-U", "2000"]
    if "-U" in args:
        base = ["-F", "55"]
    line = one_error_line(invoke("dof", *base, *args))
    assert needle in line


@pytest.mark.parametrize("command", ["dof", "psf"])
def test_plot_formats_are_checked_before_plotting(tmp_path, command):
    out = tmp_path / "p.xyz"
    if command == "dof":
        args = ["dof", "-F", "55", "-n", "5.6", "-U", "2000", "--plot", out]
    else:
        args = ["psf", "-F", "55", "-n", "5.6", "-U", "290", "-z", "980", "--plot", out]
    line = one_error_line(invoke(*args))
    assert line.startswith("cinelens: error: --plot: invalid value ") and ".png, .svg, .pdf" in line
    assert not list(tmp_path.iterdir())


# ------------------------------------------------------------------------------------- nanobind


def test_no_nanobind_leak_messages_after_output_errors(tmp_path, beauty):
    blocker = tmp_path / "file"
    blocker.write_text("")
    for args in (
        ["filter", "star", beauty, "-o", blocker / "o.exr"],
        ["focus", beauty, *LENS, "-o", tmp_path / "o.exr", "--preview", blocker / "o.png"],
        ["filter", "fade", damaged("truncated", beauty, tmp_path), "-o", tmp_path / "f.exr", "--level", "1"],
    ):
        p = python_m(*args)
        assert p.returncode == 2 and "nanobind:" not in p.stderr, (args, p.stderr)


def test_no_nanobind_leak_messages_after_a_star_filter(tmp_path, beauty):
    # The star kernel's spectral weights load colour-science, which holds OpenImageIO objects.
    p = python_m("filter", "star", beauty, "-o", tmp_path / "o.exr")
    assert p.returncode == 0 and "nanobind:" not in p.stderr, p.stderr


def test_no_nanobind_leak_messages_at_the_end_of_pytest(tmp_path):
    test = tmp_path / "test_images.py"
    test.write_text(
        "import numpy as np, pytest\n"
        "from cinelens.errors import ImageIOError\n"
        "from cinelens.image import read_exr, write_exr\n"
        "def test_read_errors(tmp_path):\n"
        "    p = write_exr(tmp_path / 'a.exr', {'R,G,B': np.ones((4, 4, 3), np.float32)})\n"
        "    p.write_bytes(p.read_bytes()[:100])\n"
        "    with pytest.raises(ImageIOError):\n"
        "        read_exr(p)\n"
    )
    p = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(test)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
    )
    assert p.returncode == 0, p.stdout + p.stderr
    assert "nanobind:" not in p.stdout + p.stderr


# ------------------------------------------------------------------------------------- numpy warnings


def _shot_with_camera_at(tmp_path: Path, x: str) -> Path:
    text = (ROOT / "shots" / "focus_pull.usda").read_text()
    text = text.replace("./scene/potmesil_scene.usda", str(ROOT / "shots" / "scene" / "potmesil_scene.usda"))
    text = text.replace(
        "float fStop = 5.6",
        f"float fStop = 5.6\n        double3 xformOp:translate = ({x}, 0, 0)\n"
        '        uniform token[] xformOpOrder = ["xformOp:translate"]',
    )
    path = tmp_path / f"cam_{x}.usda"
    path.write_text(text)
    return path


@pytest.mark.parametrize("x", ["inf", "1e308"])
def test_an_infinite_transform_is_a_located_error_not_a_numpy_warning(tmp_path, x):
    shot = _shot_with_camera_at(tmp_path, x)
    p = subprocess.run(
        [sys.executable, "-W", "error::RuntimeWarning", "-m", "cinelens", "shot", "info", str(shot)],
        capture_output=True,
        text=True,
        timeout=120,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
    )
    line = one_error_line_p(p)
    assert "</World/Camera>" in line and "transform holds NaN or infinite values" in line
    assert "RuntimeWarning" not in p.stderr


def test_previews_of_non_finite_pixels_raise_no_numpy_warning():
    import warnings

    from cinelens.image.io import to_display

    rgb = np.array([[[np.nan, np.inf, -np.inf], [3e38, 1.0, 0.0]]], np.float32)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        out = to_display(rgb, exposure=60)
    assert out.tolist() == [[[0, 255, 0], [255, 255, 0]]]


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("command", ["star", "diffraction"])
def test_convolution_filters_refuse_non_finite_pixels(tmp_path, command, value):
    rgb = np.full((H, W, 3), 0.25, np.float32)
    rgb[3, 5, 1] = value
    src = write_exr(tmp_path / "in.exr", {"R,G,B": rgb})
    out = tmp_path / "o.exr"
    line = one_error_line(invoke("filter", command, src, "-o", out))
    assert line == (
        f"cinelens: error: {src}: 1 of {H * W} pixels have NaN or infinite colour values "
        "(--rgb-channels; first at x=5, y=3); the filter would spread them over the frame"
    )
    assert not out.exists()


def test_focus_keeps_a_near_float32_max_highlight_finite(tmp_path):
    rgb = np.full((H, W, 3), 0.25, np.float32)
    rgb[4:6, 4:6] = 3e38
    z = np.full((H, W), 3000.0, np.float32)
    z[:, : W // 2] = 800.0
    src = write_exr(tmp_path / "in.exr", {"R,G,B": rgb, "Z": z})
    # Premultiplied eq. (20) is a weighted mean within each layer and the composite a convex mix, so a
    # highlight at 3e38 spreads without overflowing (the processor refuses non-finite sums if any appear).
    res = invoke("focus", src, *LENS, "-o", tmp_path / "o.exr")
    assert res.exit_code == 0, res.output
    out = read_exr(tmp_path / "o.exr").layer("R", "G", "B")
    assert np.isfinite(out).all() and float(out.max()) <= 3e38 * (1 + 1e-5)


def test_a_very_short_star_falloff_raises_no_numpy_warning(tmp_path, beauty):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        res = invoke("filter", "star", beauty, "-o", tmp_path / "o.exr", "--falloff", "1e-300")
    assert res.exit_code == 0, res.output
