"""A frame's seconds per stage: one stopwatch for ``shot render``'s frames and ``cinelens focus``'s files."""

from __future__ import annotations

import time
from collections.abc import Callable


class Stopwatch:
    """Seconds per stage of one frame, in the order the stages ran (``{"read": 0.12, "focus": 1.5}``).

    :meth:`start` ends the running stage and begins the next: the new stage is entered at 0.0 s (a
    frame that fails in it shows where it stopped) and named to ``progress``. :meth:`stop` ends the
    running stage. Times are wall-clock seconds, rounded to 0.1 ms.

    Parameters
    ----------
    seconds : dict, optional
        The dict to fill (a result's own ``seconds``); default a new one.
    progress : callable, optional
        ``progress(stage)`` as each stage starts.
    """

    def __init__(
        self, seconds: dict[str, float] | None = None, progress: Callable[[str], None] | None = None
    ):
        self.seconds = {} if seconds is None else seconds
        self.progress = progress
        self.began = time.perf_counter()
        self._clock = self.began
        self._stage: str | None = None

    def start(self, stage: str) -> None:
        """End the running stage and begin ``stage``."""
        self.stop()
        self.seconds[stage] = 0.0
        self._stage = stage
        if self.progress:
            self.progress(stage)

    def stop(self) -> None:
        """End the running stage (if any): its seconds are final."""
        now = time.perf_counter()
        if self._stage is not None:
            self.seconds[self._stage] = round(now - self._clock, 4)
        self._stage, self._clock = None, now

    def elapsed(self) -> float:
        """Seconds since the stopwatch was made."""
        return time.perf_counter() - self.began
