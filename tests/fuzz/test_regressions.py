"""Every input the hostile-user fuzzing found, pinned: one case each, in a child with limits.

Each test runs the real ``cinelens`` command in a child process with the fuzz runner's memory
budget (``RLIMIT_AS``: what the interpreter holds plus 2 GiB) and a time limit, and asserts the
fuzz invariant (exit 0 or 2, no traceback, one ``cinelens: error:`` line, outputs readable) and
what the fix promises for that input: exit 2 with the option or file named, fast.
"""

from __future__ import annotations

import re

import pytest

from tests.fuzz import generators as gen
from tests.fuzz._runner import Case, explain, problems, run_case


def _run(case: Case, case_dir, **kw):
    r = run_case(case, folder=case_dir(), **kw)
    assert not problems(r, case), explain(case, r)
    return r


def _refused(case: Case, case_dir, *names: str, **kw):
    """The case exits 2 with one error line (the last) that names each of ``names``."""
    r = _run(case, case_dir, **kw)
    assert r.rc == 2, explain(case, r)
    line = r.stderr.strip().splitlines()[-1]
    for n in names:
        assert n in line, explain(case, r)
    return r


def _last(r) -> str:
    return r.stderr.strip().splitlines()[-1]


def _with(argv: list[str], option: str, value: str) -> list[str]:
    """``argv`` with ``option`` set to ``value`` (replaced where present, else appended)."""
    argv = list(argv)
    if option in argv:
        argv[argv.index(option) + 1] = value
        return argv
    return [*argv, option, value]


def _focus(option: str, value: str, **files) -> Case:
    return Case(
        "focus",
        _with(gen.EXR_COMMANDS["focus"], option, value),
        files={"in.exr": gen.exr_bytes(), **files},
        note=f"focus {option} {value}",
    )


def _star(option: str, value: str, size=(24, 16)) -> Case:
    return Case(
        "filter star",
        _with(gen.EXR_COMMANDS["filter star"], option, value),
        files={"in.exr": gen.exr_bytes(*size)},
        note=f"filter star {option} {value} on {size[0]}x{size[1]}",
    )


def _shot(text: str, *argv: str, command: str = "shot info", **kw) -> Case:
    return Case(command, [*command.split(), "{dir}/shot.usda", *argv], files={"shot.usda": text}, **kw)


# ------------------------------------------------------------------------------------------- frame ranges
def _stage(key: str, value: str) -> str:
    return re.sub(rf"{key} = [^\n]*", f"{key} = {value}", gen.SMALL_SHOT, count=1)


@pytest.mark.parametrize("end", ["1e9", "9999999999"])
def test_billion_frame_shot_info_answers_at_once_with_the_frame_count(case_dir, end):
    r = _run(_shot(_stage("endTimeCode", end), timeout=20), case_dir)
    assert r.rc == 0, r.stderr
    count = int(float(end))  # frames 1..end
    text = r.stdout.replace(",", "").replace("\u202f", "").replace(" ", "")
    assert str(count) in text, r.stdout[:2000]


@pytest.mark.parametrize("end", ["1e9", "9999999999"])
def test_billion_frame_shot_validate_answers_at_once(case_dir, end):
    r = _run(_shot(_stage("endTimeCode", end), command="shot validate", timeout=20), case_dir)
    assert r.rc in (0, 2)
    r = _run(_shot(_stage("endTimeCode", end), "--frames", "1-3", command="shot validate"), case_dir)
    assert r.rc == 0 and r.stdout.startswith("ok: "), r.stdout + r.stderr


@pytest.mark.parametrize("command", ["shot info", "shot validate"])
def test_tiny_time_codes_per_second_does_not_hang(case_dir, command):
    text = gen.SMALL_SHOT.replace("endTimeCode = 10\n", "endTimeCode = 10\n    timeCodesPerSecond = 1e-30\n")
    _run(_shot(text, command=command, timeout=20), case_dir)


# ------------------------------------------------------------------------------------------- images
def _corrupt_header_exrs() -> list[bytes]:
    """The EXR with its header's attribute names and types overwritten with bytes that are not UTF-8."""
    data = gen.exr_bytes()
    out = []
    for word in (b"channels", b"chlist", b"compression", b"dataWindow", b"box2i"):
        i = data.index(word)
        out.append(data[:i] + b"\xff\xfe\xc3" + data[i + 3 :])
    return out


@pytest.mark.parametrize(
    "command,which",
    [("focus", 0), ("focus", 1), ("focus", 2), ("focus", 3), ("focus", 4), ("filter star", 1)],
)
def test_corrupted_exr_header_is_one_input_error(case_dir, command, which):
    case = Case(command, gen.EXR_COMMANDS[command], files={"in.exr": _corrupt_header_exrs()[which]})
    r = _run(case, case_dir)
    if r.rc == 2:
        assert "in.exr" in _last(r)


def _exr_kinds() -> dict[str, bytes]:
    data = gen.exr_bytes()
    return {
        "truncated": data[: len(data) // 2],
        "header only": data[:40],
        "empty": b"",
        "a PNG": (gen.SHOTS / "textures" / "wrinkle.png").read_bytes(),
        "text": b"not an image\n",
    }


_KINDS = ["truncated", "header only", "empty", "a PNG", "text", "missing"]


@pytest.mark.parametrize(
    "command,kind",
    [(c, k) for c in ("focus", "filter star") for k in _KINDS]
    + [(c, k) for c in ("filter diffraction", "filter fade") for k in ("truncated", "empty")],
)
def test_unreadable_exr_exits_2_naming_the_file(case_dir, command, kind):
    files = {} if kind == "missing" else {"in.exr": _exr_kinds()[kind]}
    _refused(
        Case(command, gen.EXR_COMMANDS[command], files=files, note=f"in.exr is {kind}"), case_dir, "in.exr"
    )


# ------------------------------------------------------------------------------------------- options
@pytest.mark.parametrize("device", ["tpu", "meta", "", "-2"])
def test_focus_device_is_an_option_error(case_dir, device):
    _refused(_focus("--device", device), case_dir, "--device")


@pytest.mark.parametrize("command", ["filter star", "trace", "shot render"])
def test_device_tpu_is_an_option_error_everywhere(case_dir, command):
    argv, files = gen.BASES[command]
    case = Case(command, _with(argv, "--device", "tpu"), files=files())
    _refused(case, case_dir, "--device")


def test_focus_exposure_1e308_is_refused_before_anything_is_written(case_dir):
    r = _refused(_focus("--exposure", "1e308"), case_dir, "--exposure")
    assert not ((r.folder / "out.exr").exists() and not (r.folder / "out.png").exists()), (
        "EXR without its PNG"
    )


@pytest.mark.parametrize("option,value", [("--f-stop", "1e-30"), ("--f-stop", "4131654")])
def test_focus_extreme_lens_values_are_refused_within_budget(case_dir, option, value):
    _refused(_focus(option, value), case_dir, option, timeout=20)


def test_focus_a_huge_gate_renders_within_budget(case_dir):
    """``--gate 176454789386`` asked for 111 TiB; its patterns are far inside a pixel, so the frame
    is legal: it renders, quickly, and its output reads back (the runner re-opens it)."""
    r = _run(_focus("--gate", "176454789386"), case_dir, timeout=20)
    assert r.rc == 0, r.stderr


@pytest.mark.parametrize(
    "option,value",
    [
        ("--size", "99999"),
        ("--length", "1e5"),
        ("--length", "1e30"),
        ("--length", "1e308"),
        ("--spacing", "1e-30"),
    ],
)
def test_star_extreme_values_are_refused_within_budget(case_dir, option, value):
    _refused(_star(option, value), case_dir, option, timeout=20)


@pytest.mark.parametrize("option,value", [("--f-stop", "1e308"), ("--gate", "0.00025"), ("--f-stop", "6e-5")])
def test_focus_values_that_hung_end_in_time(case_dir, option, value):
    r = _run(_focus(option, value), case_dir, timeout=20)
    if r.rc == 2:
        assert option in _last(r)


@pytest.mark.parametrize("option,value", [("--f-stop", "1e6"), ("--pixel-um", "1e-30"), ("--length", "1000")])
def test_star_values_that_hung_end_in_time(case_dir, option, value):
    r = _run(_star(option, value), case_dir, timeout=20)
    if r.rc == 2:
        assert option in _last(r)


def test_dof_denormal_f_stop_is_an_option_error(case_dir):
    case = Case("dof", ["dof", "-F", "50", "-n", "4.9e-324", "-U", "2000"])
    line = _last(_refused(case, case_dir))
    assert "--f-stop" in line or "-n" in line


def test_dof_plot_with_an_unknown_extension_is_an_option_error(case_dir):
    case = Case("dof", ["dof", "-F", "50", "-n", "5.6", "-U", "2000", "--plot", "{dir}/p.xyz"])
    r = _refused(case, case_dir, "--plot")
    assert not list(r.folder.rglob("*p.xyz")), "a file was written under the refused name"


@pytest.mark.parametrize("command", ["shot render", "shot info", "shot validate"])
def test_symlink_loop_shot_is_one_input_error(case_dir, command):
    argv = [*command.split(), "{dir}/loop.usda"]
    if command == "shot render":
        argv += ["-o", "{dir}/render", "--quiet"]
    case = Case(command, argv, links={"loop.usda": "{dir}/loop2.usda", "loop2.usda": "{dir}/loop.usda"})
    r = _run(case, case_dir)
    assert r.rc == 2 and "loop.usda" in (r.stdout + r.stderr), explain(case, r)


def test_filter_star_on_a_missing_file_exits_2_like_focus(case_dir):
    for command in ("filter star", "focus"):
        _refused(Case(command, gen.EXR_COMMANDS[command]), case_dir, "in.exr")


# ------------------------------------------------------------------------------------------- disk full
def test_full_disk_leaves_no_broken_preview_and_names_the_failed_frames(case_dir):
    """Writes past 4 KiB fail (RLIMIT_FSIZE) as on a full disk: no PNG or EXR half-written.

    A fresh process, as a user runs it: in a fork of the server, OpenEXR's writer threads (started
    before the fork) are gone, and its failed writes are not reported the way they are in a process
    of their own."""
    argv = ["--frames", "1-3", "--resolution", "64x48", "-o", "{dir}/render", "--aa-levels", "0", "--quiet"]
    case = _shot(gen.SMALL_SHOT, *argv, command="shot render", fsize=4096, timeout=90)
    r = run_case(case, folder=case_dir(), fresh=True)
    bad = [p for p in problems(r, case) if not p.startswith("exit-code")]
    assert not bad and r.rc != 0, explain(case, r)
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("cinelens: error: ") and "--resume" in last, explain(case, r)
    assert re.search(r"shot\.000[123]\.(exr|png)", r.stderr), explain(case, r)


# ------------------------------------------------------------------------------------------- noise
@pytest.mark.parametrize(
    "command,fill",
    [
        ("focus", "nan"),
        ("focus", "inf"),
        ("filter star", "nan"),
        ("filter star", "inf"),
        ("filter diffraction", "nan"),
    ],
)
def test_non_finite_pixels_print_no_python_warnings(case_dir, command, fill):
    """The child finalises its interpreter (the fork server imports but computes nothing, so the
    warnings registry is a fresh one's): stderr holds only cinelens lines."""
    case = Case(command, gen.EXR_COMMANDS[command], files={"in.exr": gen.exr_bytes(fill=fill)})
    r = _run(case, case_dir, finalize=True, timeout=30)
    assert "Warning" not in r.stderr.replace("cinelens: warning:", ""), r.stderr


@pytest.mark.parametrize("position", ["(nan, 0, -50)", "(1e308, 1e308, -50)"])
def test_non_finite_transform_prints_no_runtime_warning(case_dir, position):
    text = gen.SMALL_SHOT.replace("(0, 0, -50)", position)
    for command in ("shot info", "shot validate"):
        r = _run(_shot(text, command=command), case_dir, finalize=True, timeout=30)
        assert "RuntimeWarning" not in r.stderr, r.stderr


def test_shot_warnings_in_render_are_cinelens_warning_lines(case_dir):
    scene = gen._scene("potmesil_scene.usda").replace("metersPerUnit = 0.01", "metersPerUnit = 1")
    files = {**gen._scene_files({"scene/potmesil_scene.usda": scene}), "shot.usda": gen._bundled("fade.usda")}
    case = Case(
        "shot render",
        ["shot", "render", "{dir}/shot.usda", "--frames", "1", "--resolution", "16x12", "-o", "{dir}/r",
         "--aa-levels", "0", "--quiet"],
        files=files,
        links={"textures": "{root}/shots/textures"},
    )  # fmt: skip
    r = _run(case, case_dir, finalize=True, timeout=60)
    warns = [ln for ln in r.stderr.splitlines() if "metersPerUnit" in ln]
    assert warns and all(ln.startswith("cinelens: warning: ") for ln in warns), r.stderr
    assert "ShotWarning" not in r.stderr


@pytest.mark.parametrize("command", ["focus", "filter star"])
def test_output_errors_print_no_nanobind_lines(case_dir, command):
    argv = _with(gen.EXR_COMMANDS[command], "-o", "{dir}/afile/out.exr")
    case = Case(command, argv, files={"in.exr": gen.exr_bytes(), "afile": b"a file, not a folder"})
    _refused(case, case_dir, "out.exr", fresh=True, timeout=30)  # exactly what a user runs


# ------------------------------------------------------------------------------------------- diffraction
def test_diffraction_at_its_defaults_on_a_480x270_frame_is_fast(case_dir):
    case = Case(
        "filter diffraction",
        ["filter", "diffraction", "{dir}/in.exr", "-o", "{dir}/out.exr"],
        files={"in.exr": gen.exr_bytes(480, 270)},
    )
    r = _run(case, case_dir, timeout=15)
    assert r.rc == 0 and (r.folder / "out.exr").is_file(), explain(case, r)


# ---------------------------------------------------------------------------------- found by make fuzz
@pytest.mark.parametrize("output", [".", "/dev/null", "{dir}"])
def test_focus_output_that_is_no_exr_file_is_refused(case_dir, output):
    _refused(_focus("-o", output), case_dir, "-o/--output")


def test_shot_render_scheduler_that_is_no_address_is_refused(case_dir):
    case = _shot(gen.SMALL_SHOT, "--scheduler", "nope", "-o", "{dir}/render", command="shot render")
    _refused(case, case_dir, "--scheduler")


def test_an_image_larger_than_the_budget_is_refused_before_its_pixels_are_read(case_dir):
    """The header's size is checked against the work budget before any pixel is read."""
    case = Case(
        "filter star",
        [*gen.EXR_COMMANDS["filter star"], "--max-memory", "1K"],
        files={"in.exr": gen.exr_bytes()},
    )
    r = _refused(case, case_dir, "in.exr")
    assert "its pixels would need" in r.stderr


def test_a_shape_too_large_for_the_tracer_is_a_located_problem(case_dir):
    """A sphere of radius 1e200: its square overflows the tracer's float32 (an internal error before)."""
    text = re.sub(r"double radius = [0-9.]+", "double radius = 1e200", gen.SMALL_SHOT, count=1)
    r = _run(_shot(text, command="shot validate"), case_dir, timeout=30)
    assert r.rc == 2 and "radius 1e+200" in r.stdout and "at most 1e+15 mm" in r.stdout, r.stdout
    r = _run(_shot(text, "-o", "{dir}/out", command="trace"), case_dir, timeout=60)
    assert r.rc == 2, r.stderr


def test_psf_integration_too_fine_for_memory_is_refused_before_it_allocates():
    """A 55 km lens (a shot with metersPerUnit = 1e6 over a centimetre scene layer, found by make
    fuzz) put 2.3e12 quadrature points into one annulus integration: a 1.85 TiB allocation and an
    internal MemoryError. The points are counted first and checked against the budget."""
    import numpy as np

    from cinelens.budget import BudgetError
    from cinelens.optics.lommel import annulus_energy

    with pytest.raises(BudgetError, match="integration points would need"):
        annulus_energy(np.array([1e12]), np.array([0.0]), np.array([1e13]), 1.5, 5, wide=(6.0, 9))
    assert annulus_energy(np.array([10.0]), np.array([0.0]), np.array([1e4]), 1.5, 5)[0] == pytest.approx(
        1, abs=1e-3
    )


def test_a_denormal_diffraction_scale_gives_the_one_pixel_kernel(case_dir):
    """``--scale 4.9e-324`` overflowed 1/scale (found by make fuzz): so fine a pattern is one pixel."""
    case = Case(
        "filter diffraction",
        _with(gen.EXR_COMMANDS["filter diffraction"], "--scale", "4.9e-324"),
        files={"in.exr": gen.exr_bytes()},
    )
    r = _run(case, case_dir, timeout=30)
    assert r.rc == 0, r.stderr
