"""Located shot errors: which file, prim, attribute and frame, in one line (no ``pxr`` here)."""

from __future__ import annotations

from cinelens.errors import ShotError


class ShotProblem(ShotError):
    """A :class:`ShotError` that knows where it is.

    The message reads ``<file>[:line:col]: <prim>[.<attribute>] [at frame <t>]: <detail>``.

    Attributes
    ----------
    file, prim, attribute : str or None
    frame : float or None
    detail : str
    kind : str
        A short code used to group the same problem at several frames (``shot validate``).
    """

    def __init__(
        self,
        detail: str,
        *,
        file: str | None = None,
        prim: str | None = None,
        attribute: str | None = None,
        frame: float | None = None,
        kind: str = "",
        location: str | None = None,
    ):
        self.file, self.prim, self.attribute, self.frame = file, prim, attribute, frame
        self.detail, self.kind, self.location = detail, kind or detail, location
        super().__init__(self.format())

    def format(self, frame_text: str | None = None) -> str:
        where = []
        if self.file:
            where.append(f"{self.file}:{self.location}" if self.location else self.file)
        subject = ""
        if self.prim:
            subject = f"<{self.prim}.{self.attribute}>" if self.attribute else f"<{self.prim}>"
        elif self.attribute:
            subject = self.attribute
        if frame_text is None and self.frame is not None:
            frame_text = f"frame {self.frame:g}"
        if frame_text:
            subject = (subject + " " if subject else "") + f"at {frame_text}"
        if subject:
            where.append(subject)
        return ": ".join([*where, " ".join(self.detail.split())])


def frame_list_text(frames: list[float]) -> str:
    """``[1, 2, 3, 7]`` -> ``"frames 1-3, 7"``; one frame -> ``"frame 1"``."""
    fs = sorted(set(frames))
    if len(fs) == 1:
        return f"frame {fs[0]:g}"
    runs: list[tuple[float, float]] = []
    for f in fs:
        if runs and abs(f - runs[-1][1] - 1) < 1e-9:
            runs[-1] = (runs[-1][0], f)
        else:
            runs.append((f, f))
    return "frames " + ", ".join(f"{a:g}" if a == b else f"{a:g}-{b:g}" for a, b in runs)
