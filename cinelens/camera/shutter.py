"""The shutter interval, in frames relative to the frame time (as USD ``shutter:open/close``)."""

from __future__ import annotations

from dataclasses import dataclass

from cinelens.errors import LensError


@dataclass(frozen=True)
class Shutter:
    """Shutter open and close, frames relative to the frame's time code.

    ``Shutter(-0.25, 0.25)`` is a centred 180-degree shutter; ``Shutter(0, 0)`` (USD's
    fallback) means no motion blur.
    """

    open: float = 0.0
    close: float = 0.0

    def __post_init__(self) -> None:
        if self.close < self.open:
            raise LensError(f"shutter: close {self.close} is before open {self.open}")

    @property
    def duration(self) -> float:
        """Open interval, frames."""
        return self.close - self.open

    @property
    def angle_deg(self) -> float:
        """The equivalent rotary-shutter angle, degrees (360 x duration)."""
        return 360.0 * self.duration
