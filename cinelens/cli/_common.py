"""Parsing helpers shared by the commands: comma lists, positive numbers, choices, units."""

from __future__ import annotations

import math
from collections.abc import Iterable

from cinelens.errors import OptionError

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


def _expected(positive: bool, allow_zero: bool) -> str:
    if not positive:
        return "a number"
    return "a number >= 0" if allow_zero else "a number > 0"
