"""Located shot errors: which file, prim, attribute and frame, in one line.

:class:`ProblemBuilder` is the one place that turns "this prim / attribute is wrong at this frame"
into a :class:`ShotProblem` naming the file that authored it; :class:`ProblemCollector` and
:data:`RAISE` are where the evaluators send what they find (collect everything for
``Shot.validate``, or stop at the first problem when rendering).
"""

from __future__ import annotations

import os

from cinelens.errors import ShotError
from cinelens.shot._usd import authored_layer, prim_layer


class ShotProblem(ShotError):
    """A :class:`ShotError` that knows where it is.

    The message reads ``<file>: <prim>[.<attribute>] [at frame <t>]: <detail>``.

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
    ):
        self.file, self.prim, self.attribute, self.frame = file, prim, attribute, frame
        self.detail, self.kind = detail, kind or detail
        super().__init__(self.format())

    def format(self, frame_text: str | None = None) -> str:
        where = []
        if self.file:
            where.append(self.file)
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


def short_path(path: str) -> str:
    """A path relative to the working directory when that is shorter."""
    try:
        rel = os.path.relpath(path)
    except ValueError:
        return path
    return rel if len(rel) < len(path) and not rel.startswith("../../") else path


class ProblemBuilder:
    """Builds the :class:`ShotProblem` for a prim or attribute of one shot.

    The file named is the layer holding the strongest opinion of the attribute, else the layer
    defining the prim, else the shot file itself.

    Parameters
    ----------
    root_file : str
        The shot file as the user named it.
    """

    def __init__(self, root_file: str):
        self.root_file = root_file

    def __call__(self, detail: str, prim=None, attr=None, frame=None, kind: str = "") -> ShotProblem:
        """The problem ``detail`` of ``prim`` (a ``Usd.Prim``) or its ``attr`` at ``frame``."""
        return ShotProblem(
            detail,
            file=self.file_of(prim, attr),
            prim=str(prim.GetPath()) if prim is not None else None,
            attribute=attr.GetName() if attr is not None else None,
            frame=frame,
            kind=kind,
        )

    def file_of(self, prim=None, attr=None) -> str:
        """The file to name for ``attr`` (a ``Usd.Property``) or ``prim``."""
        layer = authored_layer(attr) if attr is not None else None
        if layer is None and prim is not None:
            layer = prim_layer(prim)
        return short_path(layer) if layer else self.root_file


class RaiseFirst:
    """Problems stop the evaluation: :meth:`report` raises (rendering a frame)."""

    def report(self, problem: ShotProblem, fallback=None):
        raise problem


class ProblemCollector:
    """Problems are kept and the evaluation goes on with a fallback value (``Shot.validate``).

    Attributes
    ----------
    problems : list of ShotProblem
        In the order found.
    """

    def __init__(self) -> None:
        self.problems: list[ShotProblem] = []

    def report(self, problem: ShotProblem, fallback=None):
        """Keep ``problem``; return ``fallback`` for the evaluation to go on with."""
        self.problems.append(problem)
        return fallback


#: Where problems go unless a caller collects them.
RAISE = RaiseFirst()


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
