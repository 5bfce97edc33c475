"""Parsing helpers shared by the commands: comma lists, positive numbers, choices, units, devices."""

from __future__ import annotations

import json
import math
import os
import re
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import typer

from cinelens.errors import InputError, OptionError

#: Length units accepted by ``--units`` and their size in millimetres.
UNITS_MM: dict[str, float] = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "in": 25.4, "ft": 304.8}


def parse_number(option: str, text: str | float, *, positive: bool = True, allow_zero: bool = False) -> float:
    """Parse one number given to ``option``; raise :class:`OptionError` naming it when invalid."""
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise OptionError(option, text, _expected(positive, allow_zero)) from None
    if not math.isfinite(value):
        raise OptionError(option, text, "a finite number")
    if positive and (value < 0 or (value == 0 and not allow_zero)):
        raise OptionError(option, text, _expected(positive, allow_zero))
    return value


def parse_number_list(option: str, text: str, *, positive: bool = True) -> list[float]:
    """Parse a comma-separated list such as ``5.6,11,22`` given to ``option``."""
    parts = [p.strip() for p in str(text).split(",")]
    if not parts or any(p == "" for p in parts):
        raise OptionError(option, text, "a number or a comma-separated list of numbers, e.g. 5.6,11,22")
    return [parse_number(option, p, positive=positive) for p in parts]


def parse_choice(option: str, text: str, choices: Iterable[str]) -> str:
    """Check that ``text`` is one of ``choices`` (case-insensitive); return it lower-cased."""
    choices = list(choices)
    value = str(text).strip().lower()
    if value not in choices:
        raise OptionError(option, text, "one of " + ", ".join(choices))
    return value


def parse_sectors(text: str | int, mode: str | None = None, option: str = "--aperture-sectors") -> int | str:
    """``--aperture-sectors auto|N`` -> ``"auto"`` or N (1..64); more than 1 needs occlusion (not ``mode``
    ``"paper"``). OptionError otherwise."""
    value = str(text).strip().lower()
    if value == "auto":
        return "auto"
    try:
        n = int(value)
    except ValueError:
        raise OptionError(option, text, "auto or an integer 1..64") from None
    if not 1 <= n <= 64:
        raise OptionError(option, text, "auto or an integer 1..64")
    if n > 1 and mode == "paper":
        raise OptionError(option, text, "auto or 1 with paper compositing (it has no occlusion)")
    return n


def parse_resolution(text: str, max_px: int) -> tuple[int, int]:
    """``--resolution 512x512`` -> (512, 512), each side 1..``max_px``; OptionError otherwise."""
    try:
        w, h = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        raise OptionError("--resolution", text, "WIDTHxHEIGHT in pixels, e.g. 512x512") from None
    if not (1 <= w <= max_px and 1 <= h <= max_px):
        raise OptionError("--resolution", text, f"1..{max_px} px per side")
    return w, h


#: Image formats ``--plot`` writes (matplotlib's Agg backend), by file extension.
PLOT_FORMATS = ("png", "svg", "pdf", "eps", "ps")


def check_plot_path(path, option: str = "--plot") -> None:
    """A ``--plot`` file must end in one of :data:`PLOT_FORMATS` (checked before anything is plotted);
    its folder is created if missing."""
    if Path(path).suffix.lower().lstrip(".") not in PLOT_FORMATS:
        raise OptionError(
            option, str(path), "a file name ending in " + ", ".join("." + f for f in PLOT_FORMATS)
        )
    ensure_folder(Path(path).parent, f"{path}: the plot's folder")


#: Largest exposure change, stops, either way (2**64 ~ 1.8e19: far past any real exposure).
MAX_STOPS = 64.0


def parse_stops(option: str, text: str | float) -> float:
    """An exposure in stops: a finite number within +-:data:`MAX_STOPS` (so ``2**stops`` is finite)."""
    value = parse_number(option, text, positive=False)
    if abs(value) > MAX_STOPS:
        raise OptionError(option, text, f"a number of stops between -{MAX_STOPS:g} and {MAX_STOPS:g}")
    return value


def parse_device(text: str, option: str = "--device") -> str:
    """``--device``: ``cpu``, ``cuda`` or ``cuda:N`` (CUDA only where such a device exists).

    Returns the torch device string, lower-cased; raises :class:`OptionError` naming ``option``
    for anything else (``tpu``, ``meta``, an empty string, a number, a missing GPU).
    """
    value = str(text).strip().lower()
    m = re.fullmatch(r"cpu|cuda(?::(\d{1,4}))?", value)
    if m is None:
        raise OptionError(option, text, "cpu, cuda or cuda:N (N: a GPU index)")
    if value == "cpu":
        return value
    import torch

    count = torch.cuda.device_count() if torch.cuda.is_available() else 0
    if count == 0:
        raise OptionError(option, text, "cpu (no CUDA device is available here)")
    index = int(m.group(1) or 0)
    if index >= count:
        raise OptionError(option, text, f"cpu, cuda or cuda:0..cuda:{count - 1} ({count} GPUs here)")
    return value


def _expected(positive: bool, allow_zero: bool) -> str:
    if not positive:
        return "a number"
    return "a number >= 0" if allow_zero else "a number > 0"


def check_output(output: Path, inputs=()) -> None:
    """An output EXR given to ``-o``: a file name ending in .exr, none of ``inputs``
    (:func:`check_not_an_input`); its folder is created if missing.

    Raises :class:`OptionError` for another suffix or an input, and :class:`InputError` naming the path
    when the folder cannot be made (a file in the way, no permission).
    """
    output = Path(output)
    if output.suffix.lower() != ".exr":
        raise OptionError("-o/--output", str(output), "a path ending in .exr")
    check_not_an_input("-o/--output", output, inputs)
    ensure_folder(output.parent, f"{output}: the output directory")


def same_file(a: Path, b: Path) -> bool:
    """Whether two paths name one file: the same path once resolved (symbolic links followed), or, where
    both exist, the same file on disk (a hard link)."""
    a, b = Path(a), Path(b)
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
        return a.resolve() == b.resolve()
    except (OSError, RuntimeError):  # an unreadable path or a link loop: not provably the same
        return False


def check_not_an_input(flag: str, output: Path, inputs) -> None:
    """Refuse an output that is one of the command's ``inputs`` (the same file, a hard link or a symbolic
    link to it), before anything is read: writing it would destroy the input. :class:`OptionError`."""
    for src in inputs:
        if src is not None and same_file(output, src):
            raise OptionError(flag, str(output), f"a file other than the input {src} (it would overwrite it)")


def ensure_folder(folder: Path, where: str) -> Path:
    """Create ``folder`` (and its parents) if missing, as every command does for its outputs.

    ``where`` starts the one-line error, e.g. ``"out/a.exr: the output directory"``: the error says
    ``<where> <folder> is not a directory`` when a file is in the way, or why it cannot be created.
    """
    folder = Path(folder) if str(folder) else Path(".")
    if folder.is_dir():
        return folder
    if folder.exists():
        raise InputError(f"{where} {folder} is not a directory")
    blocker = next((p for p in folder.parents if p.exists() and not p.is_dir()), None)
    if blocker is not None:
        raise InputError(f"{where} {folder} cannot be created: {blocker} is not a directory")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except (OSError, ValueError) as e:
        raise InputError(f"{where} {folder} cannot be created: {getattr(e, 'strerror', None) or e}") from None
    return folder


def default_output_folder(command: str, shot: str | Path) -> Path:
    """Where a command that writes a shot's frames puts them without ``-o``: ``<command>/<shot>``.

    ``shot render`` writes ``render/<shot>/``, ``trace`` writes ``trace/<shot>/`` (``<shot>`` is the
    shot file's name without its suffix), relative to the current directory.
    """
    return Path(command) / Path(shot).stem


# ------------------------------------------------------------------------------ --json

_COMMAND_STARTED = [time.perf_counter()]


def start_command_clock() -> None:
    """Note when the command began (the group calls it before parsing the arguments)."""
    _COMMAND_STARTED[0] = time.perf_counter()


def command_seconds() -> float:
    """Wall-clock seconds since the command began: parsing, imports, the work and the writes."""
    return time.perf_counter() - _COMMAND_STARTED[0]


def json_option(what: str = "the files written, the key values and the time taken"):
    """The ``--json`` flag of a command that produces a result."""
    return typer.Option(False, "--json", help=f"Print one JSON object on stdout: {what}.")


def quiet_option():
    """The ``-q/--quiet`` flag: print nothing but errors (``--json`` still prints its object)."""
    return typer.Option(False, "--quiet", "-q", help="Print nothing but errors.")


def print_result(as_json: bool, text: str, result: Mapping[str, Any], quiet: bool = False) -> None:
    """The command's result: ``text`` (the human line, the default; nothing with ``quiet``) or, with
    ``--json``, ``result`` as one JSON object on one line, with ``seconds`` (:func:`command_seconds`) added.

    ``result`` should name what was written under ``outputs`` (``{kind: path}``); paths and other
    values JSON does not know are written as strings, infinities as ``null``.
    """
    if not as_json:
        if not quiet:
            typer.echo(text)
        return
    data = {**result, "seconds": round(command_seconds(), 4)}
    typer.echo(json.dumps(_plain(data), default=str))


def _plain(v: Any) -> Any:
    """``v`` with tuples as lists, paths as strings and non-finite floats as None (strict JSON)."""
    if isinstance(v, Mapping):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, Path):
        return str(v)
    return v


# ------------------------------------------------------------------------------ --help metavars

#: The value each option takes, as ``--help`` shows it, by long flag. typer labels an option by
#: its Python annotation (``<str>``, ``<bool>``): cinelens declares numbers as ``str`` so that its
#: own parsers (:func:`parse_number`, ...) name the flag in a one-line error, which made every
#: number read ``<str>``. :func:`typed_metavar` gives each option the word below instead; options
#: not listed get the word of their annotation (:data:`TYPE_METAVARS`), flags get none.
OPTION_METAVARS: dict[str, str] = {
    # numbers cinelens parses itself
    **{
        flag: "FLOAT"
        for flag in (
            "--focal-length",
            "--f-stop",
            "--focus",
            "--depth",
            "--coc",
            "--wavelength",
            "--threshold",
            "--overscan",
            "--scale",
            "--rotation",
            "--strength",
            "--length",
            "--spacing",
            "--falloff",
            "--blade-rotation",
            "--curvature",
            "--pixel-um",
            "--k1",
            "--k2",
            "--k3",
            "--p1",
            "--p2",
            "--focal-px",
            "--gate-width",
            "--level",
            "--exposure",
            "--motion-scale",
        )
    },
    "--width-px": "INT",
    # lists and structured values
    "--centre": "X,Y",
    "--color": "R,G,B",
    "--rgb-channels": "CH,CH,CH",
    "--motion-channels": "CH,CH",
    "--depth-channel": "CH",
    "--resolution": "WIDTHxHEIGHT",
    "--gate": "WxH|W|PRESET",
    "--frame": "FRAME",
    "--frames": "FRAMES",
    "--camera": "PRIM",
    "--subject": "PRIM",
    "--max-memory": "SIZE",
    "--cache-max": "SIZE",
    "--older-than": "DAYS",
    "--scheduler": "tcp://HOST:PORT",
    "--output": "PATH",
    # choices (tests/test_cli_metavars.py checks each list against the domain's constants)
    "--device": "[cpu|cuda|cuda:N]",
    "--criterion": "[coc|paper]",
    "--units": "[mm|cm|m|in|ft]",
    "--depth-units": "[mm|cm|m|in|ft]",
    "--film": "[fixed-fov|paper]",
    "--mode": "[layered|paper]",
    "--compositing": "[layered|paper]",
    "--psf": "[lommel|disk|gaussian|polygon]",
    "--model": "[lommel|disk|gaussian|polygon]",
    "--format": "PRESET",
    "--filter": "[bicubic|bilinear|nearest]",
    "--supersample": "[auto|1-8]",
}

#: Where one command's option takes something else than :data:`OPTION_METAVARS` says, by
#: (command path, long flag); arguments by (command path, name).
COMMAND_METAVARS: dict[tuple[str, str], str] = {
    ("dof", "--focal-length"): "FLOAT[,FLOAT...]",
    ("dof", "--f-stop"): "FLOAT[,FLOAT...]",
    ("dof", "--focus"): "FLOAT[,FLOAT...]",
    ("filter dissolve", "--output"): "PATTERN",
    ("filter dissolve", "first"): "PATTERN",
    ("filter dissolve", "second"): "PATTERN",
    ("focus", "--output"): "PATH|PATTERN",
    ("focus", "input"): "PATH|PATTERN",
    ("focus", "--camera"): "USD[:PRIM]",
}

#: The word of an annotation (click's names for its types).
TYPE_METAVARS: dict[str, str] = {"str": "TEXT", "int": "INT", "float": "FLOAT", "Path": "PATH"}

#: Arguments that name files although declared ``str`` (a shot path is kept as the user typed it).
ARGUMENT_METAVARS: dict[str, str] = {"shot": "PATH", "input": "PATH"}


def typed_metavar(command: str, name: str, flags: Iterable[str], annotation: object, is_flag: bool) -> str:
    """The word ``--help`` shows for one option or argument of ``command`` (e.g. ``"filter star"``).

    ``""`` for a flag; else the first of :data:`COMMAND_METAVARS`, :data:`OPTION_METAVARS` (by
    the longest flag), :data:`ARGUMENT_METAVARS` (by name) and the annotation's word that applies.
    """
    if is_flag:
        return ""
    flags = list(flags)
    long_flag = max(flags, key=len) if flags else ""
    for key in ((command, long_flag), (command, name)):
        if key in COMMAND_METAVARS:
            return COMMAND_METAVARS[key]
    if long_flag.startswith("--") and long_flag in OPTION_METAVARS:
        return OPTION_METAVARS[long_flag]
    if not long_flag.startswith("-") and name in ARGUMENT_METAVARS:
        return ARGUMENT_METAVARS[name]
    type_name = getattr(annotation, "__name__", str(annotation))
    return TYPE_METAVARS.get(type_name, "TEXT")


def given_options(ctx, skip) -> list[str]:
    """The options given on the command line (or the environment) to the command of ``ctx``, as
    arguments to repeat it (``--flag``, ``--no-flag``, ``--option VALUE``), leaving out the names in
    ``skip`` (its inputs, outputs, frames...)."""
    args: list[str] = []
    for p in ctx.command.params:
        if p.name in skip or not p.opts:
            continue
        source = ctx.get_parameter_source(p.name)
        if source is None or source.name not in ("COMMANDLINE", "ENVIRONMENT"):
            continue
        value = ctx.params.get(p.name)
        flag = max(p.opts, key=len)
        if getattr(p, "secondary_opts", None):  # --flag/--no-flag
            args.append(p.opts[0] if value else p.secondary_opts[0])
        elif getattr(p, "is_flag", False):
            if value:
                args.append(flag)
        elif value is not None:
            args += [flag, str(value)]
    return args
