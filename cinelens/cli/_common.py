"""Parsing helpers shared by the commands: comma lists, positive numbers, choices, units, devices."""

from __future__ import annotations

import math
import re
from collections.abc import Iterable
from pathlib import Path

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
    """A ``--plot`` file must end in one of :data:`PLOT_FORMATS` (checked before anything is plotted)."""
    if Path(path).suffix.lower().lstrip(".") not in PLOT_FORMATS:
        raise OptionError(
            option, str(path), "a file name ending in " + ", ".join("." + f for f in PLOT_FORMATS)
        )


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


def check_output(output: Path) -> None:
    """An output EXR given to ``-o``: a file name ending in .exr, in a folder that exists."""
    if output.suffix.lower() != ".exr":
        raise OptionError("-o/--output", str(output), "a path ending in .exr")
    if not output.parent.is_dir():
        what = "is not a directory" if output.parent.exists() else "does not exist"
        raise InputError(f"{output}: the output directory {output.parent} {what}")
