"""Hypothesis strategies that draw hostile :class:`~tests.fuzz._runner.Case` values.

Three families, each a strategy of cases (files + a command line), shared by the pytest suite and
``python -m tests.fuzz``:

* :func:`shot_cases` -- mutations of the bundled shots and their scene layers (deleted lines and
  spans, NaN / inf / huge / tiny numbers, hostile frame ranges and units, broken sublayers and
  textures, garbage and empty files, symlink loops) under ``shot info|validate|render`` and
  ``trace``;
* :func:`exr_cases` -- real EXRs written with OpenImageIO (NaN / inf / negative / huge pixels,
  missing channels, half floats), then bytes flipped in the header or the pixels, truncated,
  emptied or swapped for another kind of file, under ``focus`` and ``filter *``;
* :func:`option_cases` -- every option of every command (read from the click tree the CLI is
  built from, so a new option is fuzzed without a change here) given huge, tiny, denormal,
  negative, NaN, inf, empty, garbage, wrong-unit and wrong-kind values.

The values that would reach outside the machine (``--scheduler`` on a real host) are left out of the
pools; ``--workers`` is capped by the machine (its cores and memory), so huge counts are in them.
"""

from __future__ import annotations

import functools
import re
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
from hypothesis import HealthCheck, Phase, settings
from hypothesis import strategies as st

from tests.fuzz._runner import ROOT, Case

#: Hypothesis settings of the tests in ``make test``: shrinking is left out, each step would be a process.
BOUNDED = settings(
    deadline=None,
    derandomize=True,  # the same examples every run; `make fuzz` is where new ones come from
    phases=[Phase.explicit, Phase.reuse, Phase.generate],
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)

SHOTS = ROOT / "shots"
BUNDLED = sorted(p.name for p in SHOTS.glob("*.usda"))
SCENES = sorted(p.name for p in (SHOTS / "scene").glob("*.usda"))

# ------------------------------------------------------------------------------------------- values
#: Numbers and number-like text every numeric field or flag is tried with.
NUMBERS = [
    "0", "-0", "-1", "-2", "1", "3", "-0.5", "1e308", "-1e308", "1e30", "1e9", "9999999999",
    "176454789386", "4131654", "99999", "1e5", "1000", "1e6", "1e-30", "4.9e-324", "2.2e-308",
    "6e-5", "0.00025", "nan", "NaN", "-nan", "inf", "-inf", "+Infinity", "", " ", "abc", "12mm",
    "3 m", "1,2", "0x10", "1_000", "1e", "--", "٣",
]  # fmt: skip
INTS = [
    "0",
    "-1",
    "-2",
    "1",
    "2",
    "3",
    "4",
    "7",
    "99999",
    "2147483648",
    "1" + "0" * 30,
    "",
    "x",
    "1.5",
    "1e3",
]
CHOICES = ["tpu", "meta", "", "-2", "CUDA", "cuda:7", "cpu:0", "mps", "xla", "cpu", " cpu ", "nope", "ÿ"]
PATHS = [
    "", ".", "/", "{dir}", "{dir}/missing/out.exr", "{dir}/p.xyz", "{dir}/out.png", "{dir}/out",
    "{dir}/loop.exr", "{dir}/in.exr", "{dir}/sub/", "/dev/null", "{dir}/ü ñ.exr", "{dir}/" + "x" * 300,
]  # fmt: skip
#: What the shot text mutations put in place of a number or insert between tokens.
TOKENS = [
    "-1", "0", "1e30", "nan", "inf", "-inf", '"x"', "(", ")", "{", "}", "[", "]", "<", ">", "=",
    ",", "</Nope>", "@./missing.usda@", "@./gone.png@", "@./loop.usda@", "def", "over", "Camera",
    "float", "double[]", "\n", "2:", "9999999999", "1e9", "-0.5", "Mesh", "Sphere", "timeSamples",
]  # fmt: skip
STAGE_KEYS = ["startTimeCode", "endTimeCode", "timeCodesPerSecond", "framesPerSecond", "metersPerUnit"]
STAGE_VALUES = ["1e9", "9999999999", "1e308", "-1e9", "1e-30", "0", "-24", "nan", "inf", "-inf", "0.5", "1e6"]

#: A small shot of its own (64x48, frames 1-10): camera, render settings, sphere, mesh, light.
SMALL_SHOT = """#usda 1.0
(
    metersPerUnit = 0.01
    startTimeCode = 1
    endTimeCode = 10
)

def Camera "Cam"
{
    float focalLength = 50
    float horizontalAperture = 36
    float verticalAperture = 24
    float fStop.timeSamples = { 1: 2.8, 10: 8 }
    float focusDistance = 100
    double shutter:open = -0.25
    double shutter:close = 0.25
    custom float cinelens:fade:amount = 0.5
    rel cinelens:focusTarget = </Ball>
}

def RenderSettings "Settings"
{
    rel camera = </Cam>
    uniform int2 resolution = (64, 48)
}

def Sphere "Ball"
{
    double radius = 2
    double3 xformOp:translate = (0, 0, -50)
    uniform token[] xformOpOrder = ["xformOp:translate"]
}

def Mesh "Tri"
{
    uniform token subdivisionScheme = "none"
    point3f[] points = [(0, 0, -40), (1, 0, -40), (0, 1, -40)]
    int[] faceVertexCounts = [3]
    int[] faceVertexIndices = [0, 1, 2]
    normal3f[] normals = [(0, 0, 1)] (interpolation = "constant")
}

def SphereLight "Key"
{
    float inputs:radius = 0
    float inputs:intensity = 2
}
"""

_NUMBER = re.compile(r"(?<![\w.])-?\d+(\.\d+)?(e-?\d+)?")


def _text(path: Path) -> str:
    return path.read_text()


@functools.cache
def _bundled(name: str) -> str:
    return _text(SHOTS / name)


@functools.cache
def _scene(name: str) -> str:
    return _text(SHOTS / "scene" / name)


def _scene_files(mutated: dict[str, str] | None = None) -> dict[str, str]:
    files = {f"scene/{n}": _scene(n) for n in SCENES}
    files.update(mutated or {})
    return files


# ------------------------------------------------------------------------------------------- shot text
@st.composite
def mutated_text(draw, text: str, max_edits: int = 4) -> str:
    """``text`` with 1..max_edits edits: tokens in, spans or lines out, numbers swapped, cut short."""
    for _ in range(draw(st.integers(1, max_edits))):
        op = draw(st.sampled_from(["insert", "delete", "line", "number", "stage", "truncate"]))
        pos = draw(st.integers(0, len(text)))
        if op == "insert":
            text = text[:pos] + draw(st.sampled_from(TOKENS)) + text[pos:]
        elif op == "delete":
            text = text[:pos] + text[pos + draw(st.integers(1, 20)) :]
        elif op == "line":
            lines = text.split("\n")
            i = draw(st.integers(0, len(lines) - 1))
            text = "\n".join(lines[:i] + lines[i + draw(st.integers(1, 3)) :])
        elif op == "truncate":
            text = text[: max(pos, 12)]
        elif op == "stage":
            key = draw(st.sampled_from(STAGE_KEYS))
            value = draw(st.sampled_from(STAGE_VALUES))
            if re.search(rf"\b{key}\s*=", text):
                text = re.sub(rf"\b{key}\s*=\s*[^\n]*", f"{key} = {value}", text, count=1)
            else:
                text = text.replace("(\n", f"(\n    {key} = {value}\n", 1)
        else:
            nums = list(_NUMBER.finditer(text))
            if nums:
                m = nums[draw(st.integers(0, len(nums) - 1))]
                text = text[: m.start()] + draw(st.sampled_from(NUMBERS[:26])) + text[m.end() :]
    return text


SHOT_COMMANDS = (
    "shot info",
    "shot validate",
    "shot info --frames",
    "shot validate --frames",
    "shot render",
    "trace",
)


def _shot_command(draw, shot: str, commands: tuple[str, ...]) -> tuple[str, list[str]]:
    which = draw(st.sampled_from(commands))
    if which == "shot info":
        return "shot info", ["shot", "info", shot]
    if which == "shot validate":
        return "shot validate", ["shot", "validate", shot]
    if which == "shot info --frames":
        return "shot info", ["shot", "info", shot, "--frames", "1", "--json"]
    if which == "shot validate --frames":
        return "shot validate", ["shot", "validate", shot, "--frames", "1-3"]
    if which == "trace":
        return "trace", ["trace", shot, "-o", "{dir}/out", "--scale", "0.125", "--aa-levels", "0"]
    return "shot render", [
        "shot", "render", shot, "--frames", "1", "--resolution", "16x12", "-o", "{dir}/render",
        "--aa-levels", "0", "--quiet",
    ]  # fmt: skip


@st.composite
def shot_cases(draw, commands: tuple[str, ...] = SHOT_COMMANDS) -> Case:
    """A mutated shot (or scene layer, or a broken file in its place) under one of ``commands``."""
    kind = draw(
        st.sampled_from(["small", "small", "bundled", "bundled", "scene", "texture", "file", "sublayer"])
    )
    links = {
        "textures": "{root}/shots/textures",
        "loop.usda": "{dir}/loop2.usda",
        "loop2.usda": "{dir}/loop.usda",
    }
    files: dict[str, bytes | str] = {}
    shot = "{dir}/shot.usda"
    forbid: tuple[str, ...] = ()
    if kind == "small":
        files["shot.usda"] = draw(mutated_text(SMALL_SHOT))
        note = "mutated SMALL_SHOT (tests/fuzz/generators.py)"
    elif kind == "bundled":
        name = draw(st.sampled_from(BUNDLED))
        files.update(_scene_files())
        files["shot.usda"] = draw(mutated_text(_bundled(name)))
        note = f"mutated shots/{name}"
    elif kind == "scene":
        name = draw(st.sampled_from(SCENES))
        host = "highlights.usda" if name == "street_night.usda" else "focus_pull.usda"
        files.update(_scene_files({f"scene/{name}": draw(mutated_text(_scene(name), 3))}))
        files["shot.usda"] = _bundled(host)
        note = f"shots/{host} over a mutated shots/scene/{name}"
        forbid = ("cannot evaluate",)
    elif kind == "texture":
        files.update(_scene_files())
        files["shot.usda"] = _bundled("potmesil1981.usda")
        del links["textures"]
        tex = draw(st.sampled_from(["grace_hopper.jpg", "wrinkle.png"]))
        other = "wrinkle.png" if tex == "grace_hopper.jpg" else "grace_hopper.jpg"
        links[f"textures/{other}"] = f"{{root}}/shots/textures/{other}"
        how = draw(st.sampled_from(["empty", "garbage", "truncated", "loop", "dir"]))
        raw = (SHOTS / "textures" / tex).read_bytes()
        if how == "loop":
            links[f"textures/{tex}"] = f"{{dir}}/textures/{tex}"
        elif how == "dir":
            files[f"textures/{tex}/x"] = b""
        else:
            files[f"textures/{tex}"] = {
                "empty": b"",
                "garbage": draw(st.binary(min_size=1, max_size=64)),
                "truncated": raw[: draw(st.integers(1, len(raw) - 1))],
            }[how]
        note = f"shots/potmesil1981.usda with textures/{tex} {how}"
    elif kind == "sublayer":
        files.update(_scene_files())
        base = _bundled(draw(st.sampled_from(BUNDLED)))
        target = draw(
            st.sampled_from(
                ["./gone.usda", "./loop.usda", "./shot.usda", "/dev/null", "./scene", "./empty.usda"]
            )
        )
        files["empty.usda"] = b""
        files["shot.usda"] = re.sub(r"subLayers = \[@[^@]*@\]", f"subLayers = [@{target}@]", base)
        note = f"a bundled shot whose sublayer is {target}"
    else:
        how = draw(st.sampled_from(["empty", "garbage", "header+garbage", "loop", "dir", "missing"]))
        if how == "loop":
            shot = "{dir}/loop.usda"
        elif how == "dir":
            files["shot.usda/x"] = b""
        elif how == "missing":
            shot = "{dir}/nope.usda"
        else:
            files["shot.usda"] = {
                "empty": b"",
                "garbage": draw(st.binary(max_size=200)),
                "header+garbage": b"#usda 1.0\n" + draw(st.binary(max_size=200)),
            }[how]
        note = f"the shot file is {how}"
    command, argv = _shot_command(draw, shot, commands)
    return Case(command, argv, files=files, links=links, forbid=forbid, note=note)


# ------------------------------------------------------------------------------------------- EXRs
@functools.cache
def exr_bytes(width: int = 24, height: int = 16, channels: str = "R,G,B,Z", fill: str = "normal",
              half: bool = False) -> bytes:  # fmt: skip
    """A real EXR written by OpenImageIO: a dim image with one hot pixel, a near / far depth split."""
    names = channels.split(",")
    px = np.full((height, width, len(names)), 0.02, np.float32)
    for i, n in enumerate(names):
        if n == "Z":
            px[..., i] = 2000.0
            px[:, : width // 3, i] = 500.0
    px[height // 2, width // 2, : min(3, len(names))] = 400.0
    special = {
        "nan": np.nan, "inf": np.inf, "negative": -5.0, "huge": 3e38, "zero": 0.0, "denormal": 1e-45,
    }  # fmt: skip
    if fill in special:
        px[: height // 2, : width // 2, :] = special[fill]
    spec = oiio.ImageSpec(width, height, len(names), oiio.HALF if half else oiio.FLOAT)
    spec.channelnames = tuple(names)
    spec.attribute("compression", "zip")
    with tempfile.TemporaryDirectory() as d:
        p = str(Path(d) / "x.exr")
        out = oiio.ImageOutput.create(p)
        assert out is not None and out.open(p, spec), oiio.geterror()
        assert out.write_image(px), out.geterror()
        out.close()
        return Path(p).read_bytes()


@st.composite
def exr_files(draw) -> tuple[dict[str, bytes | str], dict[str, str], str]:
    """(files, links, note) holding ``in.exr``: a real EXR, perhaps damaged, or something else."""
    size = draw(st.sampled_from([(24, 16), (48, 32), (1, 1), (2, 64)]))
    channels = draw(st.sampled_from(["R,G,B,Z", "R,G,B,Z", "R,G,B,A,Z", "R,G,B", "Z", "Y,Z", "R,G,Z"]))
    fill = draw(st.sampled_from(["normal", "normal", "nan", "inf", "negative", "huge", "zero", "denormal"]))
    half = draw(st.booleans())
    data = exr_bytes(*size, channels, fill, half)
    note = f"{size[0]}x{size[1]} EXR, channels {channels}, {fill} pixels{', half' if half else ''}"
    damage = draw(st.sampled_from(["none", "none", "header", "bytes", "truncate", "append", "other"]))
    files: dict[str, bytes | str] = {}
    links: dict[str, str] = {}
    if damage == "header":
        data = bytearray(data)
        for _ in range(draw(st.integers(1, 4))):
            i = draw(st.integers(0, min(len(data), 400) - 1))
            data[i] = draw(st.integers(0, 255))
        data = bytes(data)
        note += ", header bytes changed"
    elif damage == "bytes":
        data = bytearray(data)
        for _ in range(draw(st.integers(1, 8))):
            data[draw(st.integers(0, len(data) - 1))] = draw(st.integers(0, 255))
        data = bytes(data)
        note += ", bytes changed"
    elif damage == "truncate":
        data = data[: draw(st.integers(0, len(data) - 1))]
        note += f", truncated to {len(data)} bytes"
    elif damage == "append":
        data = data + draw(st.binary(min_size=1, max_size=64))
        note += ", garbage appended"
    elif damage == "other":
        other = draw(st.sampled_from(["empty", "png", "text", "garbage", "loop", "dir"]))
        note = f"in.exr is {other}"
        data = {
            "empty": b"",
            "png": (SHOTS / "textures" / "wrinkle.png").read_bytes(),
            "text": b"this is not an EXR\n",
            "garbage": draw(st.binary(min_size=1, max_size=256)),
            "loop": None,
            "dir": None,
        }[other]
        if other == "loop":
            links["in.exr"] = "{dir}/loop.exr"
            links["loop.exr"] = "{dir}/in.exr"
        elif other == "dir":
            files["in.exr/x"] = b""
    if data is not None:
        files["in.exr"] = data
    return files, links, note


EXR_COMMANDS = {
    "focus": ["focus", "{dir}/in.exr", "-o", "{dir}/out.exr", "--focal-length", "50", "--f-stop", "4",
              "--focus", "1000"],
    "filter star": ["filter", "star", "{dir}/in.exr", "-o", "{dir}/out.exr"],
    "filter diffraction": ["filter", "diffraction", "{dir}/in.exr", "-o", "{dir}/out.exr", "--size", "15"],
    "filter distort": ["filter", "distort", "{dir}/in.exr", "-o", "{dir}/out.exr", "--k1", "-0.1"],
    "filter fade": ["filter", "fade", "{dir}/in.exr", "-o", "{dir}/out.exr", "--level", "0.5"],
}  # fmt: skip


def exr_cases() -> st.SearchStrategy[Case]:
    exr_bytes()  # OpenImageIO's first write outside a draw
    return _exr_cases()


@st.composite
def _exr_cases(draw) -> Case:
    files, links, note = draw(exr_files())
    command = draw(st.sampled_from(sorted(EXR_COMMANDS)))
    return Case(command, list(EXR_COMMANDS[command]), files=files, links=links, note=note)


# ------------------------------------------------------------------------------------------- options
def _small_shot_files() -> dict[str, bytes | str]:
    return {"shot.usda": SMALL_SHOT}


def _dissolve_files() -> dict[str, bytes | str]:
    seq = exr_bytes(8, 6, "R,G,B")
    return {f"{s}.{i:04d}.exr": seq for s in ("a", "b") for i in (1, 2, 3)}


#: A valid command line for each command, and the files it needs.
BASES: dict[str, tuple[list[str], Callable[[], dict]]] = {
    "dof": (["dof", "-F", "50", "-n", "5.6", "-U", "2000"], dict),
    "psf": (["psf", "-F", "50", "-n", "5.6", "-U", "2000", "-z", "1000", "--width-px", "64"], dict),
    "focus": (EXR_COMMANDS["focus"], lambda: {"in.exr": exr_bytes()}),
    "filter star": (EXR_COMMANDS["filter star"], lambda: {"in.exr": exr_bytes()}),
    "filter diffraction": (EXR_COMMANDS["filter diffraction"], lambda: {"in.exr": exr_bytes()}),
    "filter distort": (EXR_COMMANDS["filter distort"], lambda: {"in.exr": exr_bytes()}),
    "filter fade": (EXR_COMMANDS["filter fade"], lambda: {"in.exr": exr_bytes()}),
    "filter dissolve": (
        ["filter", "dissolve", "{dir}/a.####.exr", "{dir}/b.####.exr", "-o", "{dir}/o.####.exr",
         "--overlap", "2"],
        _dissolve_files,
    ),
    "trace": (["trace", "{dir}/shot.usda", "-o", "{dir}/out", "--scale", "0.25", "--aa-levels", "0"],
              _small_shot_files),
    "shot info": (["shot", "info", "{dir}/shot.usda"], _small_shot_files),
    "shot validate": (["shot", "validate", "{dir}/shot.usda"], _small_shot_files),
    "shot render": (
        ["shot", "render", "{dir}/shot.usda", "--frames", "1", "--resolution", "16x12", "-o", "{dir}/render",
         "--aa-levels", "0", "--quiet"],
        _small_shot_files,
    ),
    "cache info": (["cache", "info"], dict),
    # (only entries unused for a century: the session's cache is shared by the tests running beside it)
    "cache clear": (["cache", "clear", "--older-than", "36500"], dict),
}  # fmt: skip

PATH_OPTIONS = {"--output", "--preview", "--plot", "--cache-dir", "--st-map"}
CHOICE_OPTIONS = {
    "--device", "--film", "--mode", "--psf", "--model", "--criterion", "--units", "--depth-units", "--format",
    "--filter", "--compositing", "--supersample",
}  # fmt: skip
#: Values in the form of the option, hostile in size or shape (tried besides NUMBERS).
SHAPED = {
    "--frames": ["1-1e9", "1-9999999999", "1-3x0", "1-3x-1", "3-1", "0", "1,1,1", "1-10x1e-9", "1e308"],
    "--frame": ["1e9", "0", "1.5", "1-2"],
    "--resolution": ["99999x99999", "16384x16384", "0x0", "16x-12", "1e9x1", "16x", "x"],
    "--camera": ["/Nope", "", "/Ball", "Cam", "/Cam.focalLength"],
    "--rgb-channels": ["R,G", "R,R,R", "Z,Z,Z", "R,G,B,A", ",,", "r,g,b"],
    "--depth-channel": ["R", "A", "", "Nope"],
    "--motion-channels": ["R,G", "Z,Z", "R", "R,G,B"],
    "--gate": ["36x24", "0x0", "full-frame", "1e308x1e308", "36x1e-30", "36x", "x24", "-36x-24"],
    "--color": ["1,2", "nan,0,0", "1e308,1e308,1e308", "-1,-1,-1", "1,2,3,4"],
    "--centre": ["1e308,1e308", "nan,0", "0", "-5,-5", "1,2,3"],
    "--supersample": ["auto", "0", "9", "99999", "-1"],
    "--cache-max": ["0", "2G", "1.5GiB", "-1G", "1e308G", "9999999T", "G", "nan", "2X"],
}
#: Option values left out (they take the machine, not cinelens, down); see the module docstring.
SAFE_VALUES = {
    "--workers": ["-1", "0", "1", "", "x", "1.5", "1000", "99999", str(2**31)],
    "--scheduler": ["", "nope", "tcp://", "tcp://[::"],
}


def command_tree() -> dict[str, list]:
    """Every leaf command's name (``filter star``) and its click parameters, from the CLI itself."""
    import typer.main

    from cinelens.cli import app

    found: dict[str, list] = {}

    def walk(cmd, prefix):
        subs = getattr(cmd, "commands", None)
        if subs:
            for name, sub in subs.items():
                walk(sub, f"{prefix} {name}".strip())
        else:
            found[prefix] = [p for p in cmd.params if p.name != "help"]

    walk(typer.main.get_command(app), "")
    return found


def _type_name(p) -> str:
    """The parameter's type as text (typer keeps the annotation; plain click keeps ``type``)."""
    td = getattr(p, "type_descriptor", None)
    if td is not None:
        a = td.annotation
        return getattr(a, "__name__", None) or str(a)
    return getattr(getattr(p, "type", None), "name", "")


@functools.cache
def _tree() -> dict[str, list[tuple[str, bool, str, tuple[str, ...]]]]:
    """(first flag, is_flag, kind, all flags) per option of each command; kind: int/path/choice/number."""
    out = {}
    for name, params in command_tree().items():
        opts = []
        for p in params:
            if not getattr(p, "opts", None) or not p.opts[0].startswith("-"):
                continue
            flags = tuple(p.opts) + tuple(getattr(p, "secondary_opts", ()))
            long = max(p.opts, key=len)
            if getattr(p, "is_flag", False):
                kind = "flag"
            elif long in SAFE_VALUES:
                kind = long
            elif long in PATH_OPTIONS or "Path" in _type_name(p):
                kind = "path"
            elif long in CHOICE_OPTIONS:
                kind = "choice"
            elif "int" in _type_name(p):
                kind = "int"
            else:
                kind = "number"
            opts.append((long, getattr(p, "is_flag", False), kind, flags))
        out[name] = opts
    return out


def _value(draw, kind: str, long: str) -> str:
    if kind in SAFE_VALUES:
        return draw(st.sampled_from(SAFE_VALUES[kind]))
    pool = {"int": INTS, "path": PATHS, "choice": CHOICES + NUMBERS[:6], "number": NUMBERS}[kind]
    return draw(st.sampled_from(SHAPED.get(long, []) + pool))


def option_cases(commands: tuple[str, ...] | None = None) -> st.SearchStrategy[Case]:
    """One command's valid base line with one to three options given hostile values."""
    tree = _tree()  # read the CLI now, not inside a draw (its imports would touch global state)
    exr_bytes(), exr_bytes(8, 6, "R,G,B")
    names = sorted(c for c in tree if c in BASES and (commands is None or c in commands))
    return _option_cases(tree, names)


@st.composite
def _option_cases(draw, tree, names: list[str]) -> Case:
    command = draw(st.sampled_from(names))
    argv, files_of = BASES[command]
    argv = list(argv)
    opts = tree[command]
    chosen = draw(st.lists(st.sampled_from(opts), min_size=1, max_size=3, unique_by=lambda o: o[0]))
    extra: list[str] = []
    for long, is_flag, kind, flags in chosen:
        if is_flag:
            extra.append(draw(st.sampled_from(flags)))
            continue
        value = _value(draw, kind, long)
        present = [i for i, a in enumerate(argv) if a in flags]
        if present:
            argv[present[0] + 1] = value
        else:
            extra += [long, value]
    links = {"loop.exr": "{dir}/loop2.exr", "loop2.exr": "{dir}/loop.exr"}
    return Case(command, argv + extra, files=files_of(), links=links, note="hostile option values")


# ------------------------------------------------------------------------------------------- extremes
def _write_bytes(write: Callable[[str], None]) -> bytes:
    with tempfile.TemporaryDirectory() as d:
        p = str(Path(d) / "x.exr")
        write(p)
        return Path(p).read_bytes()


@functools.cache
def motion_exr_bytes(value: float, width: int = 24, height: int = 16) -> bytes:
    """A 24 x 16 RGB + Z EXR with motion channels MX, MY of ``value`` px (paths far beyond the frame)."""

    def write(p: str) -> None:
        px = np.full((height, width, 6), 0.25, np.float32)
        px[..., 3] = 3000.0
        px[..., 4], px[..., 5] = value, -0.5 * value
        spec = oiio.ImageSpec(width, height, 6, oiio.FLOAT)
        spec.channelnames = ("R", "G", "B", "Z", "MX", "MY")
        out = oiio.ImageOutput.create(p)
        assert out is not None and out.open(p, spec), oiio.geterror()
        assert out.write_image(px), out.geterror()
        out.close()

    return _write_bytes(write)


@functools.cache
def deep_pixel_bytes(samples: int) -> bytes:
    """A 4 x 4 deep EXR (R, G, B, A, Z) whose pixel (1, 1) holds ``samples`` samples, the others one."""

    def write(p: str) -> None:
        w = h = 4
        spec = oiio.ImageSpec(w, h, 5, oiio.FLOAT)
        spec.channelnames = ("R", "G", "B", "A", "Z")
        spec.deep = True
        deep = oiio.DeepData()
        deep.init(spec)
        for i in range(w * h):
            deep.set_samples(i, samples if i == 5 else 1)
        for i in range(w * h):
            n = samples if i == 5 else 1
            for k in range(n):
                for c, v in enumerate((0.001, 0.002, 0.003, 0.001, 500.0 + k * 1e-3)):
                    deep.set_deep_value(i, c, k, v)
        out = oiio.ImageOutput.create(p)
        assert out is not None and out.open(p, spec), oiio.geterror()
        assert out.write_deep_image(deep), out.geterror()
        out.close()

    return _write_bytes(write)


#: ``in.exr`` spelled another way: the same path, ``./``, ``sub/..``, a hard link, a symlink.
SAME_FILE_SPELLINGS = [
    "{dir}/in.exr",
    "{dir}/./in.exr",
    "{dir}/sub/../in.exr",
    "{dir}/hl.exr",
    "{dir}/sl.exr",
]
#: The commands that write one EXR from one EXR, and the options besides -o they need.
_ONE_TO_ONE = {
    k: v for k, v in EXR_COMMANDS.items() if k in ("focus", "filter star", "filter fade", "filter distort")
}


@st.composite
def extreme_cases(draw) -> Case:
    """The extremes a careless or hostile user reaches: an output that is the input in every spelling
    (the same path, ``./``, ``sub/..``, a hard link, a symlink; ``--preview`` and ``--deep-out`` too),
    motion vectors and sub-pixels at their extremes, deep pixels of 10^5-10^6 samples, worker counts."""
    kind = draw(st.sampled_from(["same-file", "motion", "deep-pixel", "workers"]))
    if kind == "same-file":
        command = draw(st.sampled_from(sorted(_ONE_TO_ONE)))
        argv = list(_ONE_TO_ONE[command])
        spelling = draw(st.sampled_from(SAME_FILE_SPELLINGS))
        files = {"in.exr": exr_bytes(), "sub/.keep": ""}
        where = draw(st.sampled_from(["-o", "--preview", "--deep-out"] if command == "focus" else ["-o"]))
        if where == "-o":
            argv[argv.index("-o") + 1] = spelling
        else:
            argv += [where, spelling]
        links, hard = {"sl.exr": "{dir}/in.exr"}, {"hl.exr": "in.exr"}
        note = f"{where} is the input, spelled {spelling}"
        return Case(command, argv, files=files, links=links, hardlinks=hard, note=note)
    if kind == "motion":
        value = draw(st.sampled_from([1e6, -1e6, 3e4, 1e-30, 1e30, 3e38]))
        sub = draw(st.sampled_from(["1", "4", "8", "16"]))
        argv = [*EXR_COMMANDS["focus"], "--motion-channels", "MX,MY", "--subpixel", sub]
        return Case(
            "focus",
            argv,
            files={"in.exr": motion_exr_bytes(value)},
            note=f"motion {value:g} px, subpixel {sub}",
        )
    if kind == "deep-pixel":
        n = draw(st.sampled_from([100_000, 300_000, 1_000_000]))
        argv = ["focus", "{dir}/in.exr", "-o", "{dir}/out.exr", "--focal-length", "50", "--f-stop", "2",
                "--focus", "600", "--gate", "36"]  # fmt: skip
        return Case("focus", argv, files={"in.exr": deep_pixel_bytes(n)}, note=f"a deep pixel of {n} samples")
    workers = draw(st.sampled_from(["1000", "99999", str(2**31), "-1"]))
    argv = [*BASES["shot render"][0], "--workers", workers]
    return Case("shot render", argv, files=_small_shot_files(), note=f"--workers {workers}")


def all_cases() -> st.SearchStrategy[Case]:
    return st.one_of(shot_cases(), exr_cases(), option_cases(), extreme_cases())
