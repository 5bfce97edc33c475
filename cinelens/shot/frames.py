"""Frame lists such as ``1-48``, ``12``, ``1-48x2`` or ``1,5,9-12`` (no ``pxr`` here)."""

from __future__ import annotations

import math
import re

from cinelens.errors import OptionError

_PART = re.compile(r"^\s*(-?\d+(?:\.\d+)?)\s*(?:-\s*(-?\d+(?:\.\d+)?)\s*(?:x\s*(\d+(?:\.\d+)?))?)?\s*$")
_EXPECTED = "frames such as 12, 1-48, 1-48x2 or 1,5,9-12"


def parse_frames(
    text: str, option: str = "--frames", *, start: float | None = None, end: float | None = None
) -> list[float]:
    """Parse a frame list; check it lies inside ``[start, end]`` when given.

    Parameters
    ----------
    text : str
        ``N``, ``A-B``, ``A-BxS`` (every S-th frame) or a comma-separated list of these.
    option : str
        Name used in error messages.
    start, end : float, optional
        The shot's frame range.

    Returns
    -------
    list of float
        Frame times in the order given, duplicates removed.
    """
    frames: list[float] = []
    parts = str(text).split(",")
    for part in parts:
        m = _PART.match(part)
        if not m:
            raise OptionError(option, text, _EXPECTED)
        a = float(m.group(1))
        b = float(m.group(2)) if m.group(2) is not None else a
        step = float(m.group(3)) if m.group(3) is not None else 1.0
        if b < a or step <= 0 or not all(math.isfinite(v) for v in (a, b, step)):
            raise OptionError(option, text, _EXPECTED + " (first <= last, step > 0)")
        n = int(math.floor((b - a) / step + 1e-9)) + 1
        if n > 1_000_000:
            raise OptionError(option, text, "at most 1000000 frames")
        frames.extend(a + k * step for k in range(n))
    seen: set[float] = set()
    out = [f for f in frames if not (f in seen or seen.add(f))]
    if start is not None and end is not None:
        bad = [f for f in out if f < start or f > end]
        if bad:
            raise OptionError(
                option,
                text,
                f"frames inside the shot's range {start:g}-{end:g} (frame {bad[0]:g} is outside)",
            )
    return out
