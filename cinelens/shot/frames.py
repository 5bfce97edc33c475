"""Frame ranges and frame lists such as ``1-48``, ``12``, ``1-48x2`` or ``1,5,9-12`` (no ``pxr`` here).

A shot's frames are a :class:`FrameRange`: a sized, indexable value that computes each frame
time when asked, so a shot of a billion frames costs nothing until something iterates it.
:func:`checked_frames` is the bounded rule ``shot info`` and ``shot validate`` use to pick which
frames of a long range to evaluate.
"""

from __future__ import annotations

import bisect
import math
import re
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass

from cinelens.errors import OptionError

_PART = re.compile(r"^\s*(-?\d+(?:\.\d+)?)\s*(?:-\s*(-?\d+(?:\.\d+)?)\s*(?:x\s*(\d+(?:\.\d+)?))?)?\s*$")
_EXPECTED = "frames such as 12, 1-48, 1-48x2 or 1,5,9-12"

#: Most frames one ``--frames`` list may name.
MAX_LISTED_FRAMES = 1_000_000

#: ``shot info`` and ``shot validate`` evaluate every frame of a range up to this many frames;
#: beyond it, the frames :func:`checked_frames` picks.
CHECK_FRAME_LIMIT = 1000

#: ``shot info`` tabulates every frame of a range up to this many, else the frames
#: :func:`checked_frames` picks (a longer table is read by no one).
TABLE_FRAME_LIMIT = 100


@dataclass(frozen=True)
class FrameRange(Sequence):
    """The frames ``start + k * step`` for ``k`` in ``indices``, computed on demand.

    Attributes
    ----------
    start : float
        Time code of index 0.
    step : float
        Time codes between two frames (> 0).
    indices : range
        The frame indices held (a slice of the range is another range).
    """

    start: float
    step: float
    indices: range

    @classmethod
    def spanning(cls, start: float, end: float, step: float) -> FrameRange:
        """Every frame from ``start`` to ``end`` (inclusive, within 1e-9 of a step), at least one."""
        n = int(math.floor((end - start) / step + 1e-9)) + 1
        return cls(float(start), float(step), range(max(n, 1)))

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, key):
        if isinstance(key, slice):
            return FrameRange(self.start, self.step, self.indices[key])
        return self.start + self.indices[key] * self.step

    def __iter__(self) -> Iterator[float]:
        start, step = self.start, self.step
        return (start + k * step for k in self.indices)

    def __contains__(self, t: object) -> bool:
        return isinstance(t, int | float) and self.index(float(t), strict=True) is not None

    def __repr__(self) -> str:
        return (
            f"FrameRange({self.first:g}..{self.last:g}, {len(self)} frames)" if len(self) else "FrameRange()"
        )

    @property
    def first(self) -> float:
        return self[0]

    @property
    def last(self) -> float:
        return self[-1]

    def index(self, t: float, *, strict: bool = False) -> int | None:  # type: ignore[override]
        """The position of the frame nearest time code ``t`` (None outside the range; with
        ``strict``, also None unless ``t`` is that frame's time)."""
        if not self.indices or not math.isfinite(t):
            return None
        k = round((t - self.start) / self.step)
        if k not in self.indices:
            return None
        if strict and self.start + k * self.step != t:
            return None
        return self.indices.index(k)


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
        Frame times in the order given, duplicates removed (at most :data:`MAX_LISTED_FRAMES`).
    """
    frames: list[float] = []
    parts = str(text).split(",")
    total = 0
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
        total += n
        if total > MAX_LISTED_FRAMES:
            raise OptionError(option, text, f"at most {MAX_LISTED_FRAMES} frames")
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


def frame_text(t: float) -> str:
    """A frame time as ``--frames`` reads it back exactly: ``12``, ``12.5`` (never ``1e+06``)."""
    t = float(t)
    return str(int(t)) if t.is_integer() else repr(t)


def format_frames(frames: Iterable[float]) -> str:
    """Frames as a ``--frames`` list: ``[1, 2, 3, 7, 9.5]`` -> ``"1-3,7,9.5"``."""
    runs: list[list[float]] = []
    for f in sorted(set(float(x) for x in frames)):
        if runs and f.is_integer() and runs[-1][1].is_integer() and f == runs[-1][1] + 1:
            runs[-1][1] = f
        else:
            runs.append([f, f])
    return ",".join(frame_text(a) if a == b else f"{frame_text(a)}-{frame_text(b)}" for a, b in runs)


def checked_frames(
    frames: Sequence[float], key_times: Iterable[float] = (), limit: int = CHECK_FRAME_LIMIT
) -> list[float]:
    """Which of ``frames`` to evaluate: all of them up to ``limit``, else a bounded choice.

    Beyond ``limit`` frames: the first and the last, the frame nearest each of ``key_times``
    (the shot's authored time samples: between two samples USD interpolates, so a value valid at
    both is valid between them), then evenly spaced frames up to ``limit`` in all. Returned in
    the order of ``frames``.
    """
    n = len(frames)
    if n <= limit:
        return list(frames)
    chosen: set[int] = {0, n - 1}
    if isinstance(frames, FrameRange):

        def nearest(t: float) -> int | None:
            return frames.index(t)

    else:
        order = sorted(range(n), key=frames.__getitem__)
        times = [frames[i] for i in order]

        def nearest(t: float) -> int | None:
            j = bisect.bisect_left(times, t)
            if j == n or (j > 0 and t - times[j - 1] < times[j] - t):
                j -= 1
            return order[j] if times[0] <= t <= times[-1] else None

    keyed = sorted({i for i in map(nearest, key_times) if i is not None} - chosen)
    room = limit - len(chosen)
    if len(keyed) > room:
        keyed = [keyed[round(j * (len(keyed) - 1) / max(room - 1, 1))] for j in range(room)]
    chosen.update(keyed)
    room = limit - len(chosen)
    if room > 0:
        chosen.update(round(j * (n - 1) / (room + 1)) for j in range(1, room + 1))
    return [frames[i] for i in sorted(chosen)]
