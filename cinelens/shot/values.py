"""Attribute values at a time code, checked: the one reader of USD numbers and arrays in ``shot/``.

Every value that is missing, of the wrong type, NaN / infinite or out of range becomes a located
:class:`~cinelens.shot.problems.ShotProblem`, sent where the caller says (raised by default).
"""

from __future__ import annotations

import math

import numpy as np

from cinelens.shot.problems import RAISE, ProblemBuilder, ProblemCollector, RaiseFirst, ShotProblem


def tidy(x: float, attr=None) -> float:
    """Undo float32 storage noise (5.599999904632568 -> 5.6) for 32-bit USD attributes."""
    try:
        if attr is not None and str(attr.GetTypeName()) in ("float", "half"):
            return float(str(np.float32(x)))
    except (TypeError, ValueError, OverflowError):
        pass
    return x


def rounded_mm(x: float) -> float:
    """A length after unit conversion, rounded to 12 significant digits (55.00000000000001 -> 55)."""
    return float(f"{x:.12g}") if math.isfinite(x) else x


def flattened(primvar, t):
    """A primvar's values at time t with its indices applied; ValueError for bad indices."""
    values = primvar.Get(t)
    if values is None:
        return None
    indices = primvar.GetIndices(t) if primvar.IsIndexed() else None
    if indices is None or len(indices) == 0:
        return values
    idx = np.asarray(indices, dtype=np.int64)
    if idx.min() < 0 or idx.max() >= len(values):
        bad = int(idx[(idx < 0) | (idx >= len(values))][0])
        raise ValueError(f"index {bad} out of range for {len(values)} values")
    return np.asarray(values)[idx]


class AttributeReader:
    """Reads attribute values of one shot's prims, reporting problems through ``problem``.

    Parameters
    ----------
    problem : ProblemBuilder
        Locates the problems found.
    """

    def __init__(self, problem: ProblemBuilder):
        self.problem = problem

    def number(
        self,
        prim,
        attr,
        t: float,
        frame: float,
        *,
        default: float | None = None,
        positive: bool = False,
        nonnegative: bool = False,
        tidy_float32: bool = False,
        problems: RaiseFirst | ProblemCollector = RAISE,
    ) -> float:
        """A scalar attribute of ``prim`` at time code ``t``, as a finite float.

        Parameters
        ----------
        prim : Usd.Prim
            The prim named in problems.
        attr : Usd.Attribute
        t : float
            USD time code.
        frame : float
            The frame named in problems.
        default : float, optional
            The value when ``attr`` has none; without it a missing value is a problem.
        positive, nonnegative : bool
            Require ``> 0`` / ``>= 0``.
        tidy_float32 : bool
            Undo float32 storage noise (see :func:`tidy`).
        problems : RaiseFirst or ProblemCollector
            Where problems go; a collector gets ``default`` (1 without one) back as the value.
        """
        fallback = 1.0 if default is None else float(default)
        v = attr.Get(t) if attr else None
        if v is None:
            if default is not None:
                return float(default)
            return problems.report(self._at(prim, attr, frame, "has no value", "missing"), fallback)
        try:
            x = float(v)
        except (TypeError, ValueError):
            x = None
        if x is None:
            detail = f"invalid value {v!r}: expected a number"
            return problems.report(self._at(prim, attr, frame, detail, "type"), fallback)
        if not math.isfinite(x):
            detail = f"invalid value {x!r}: expected a finite number"
            return problems.report(self._at(prim, attr, frame, detail, "nonfinite"), fallback)
        if tidy_float32:
            x = tidy(x, attr)
        if positive and not x > 0:
            detail = f"invalid value {x:g}: expected a number > 0"
            return problems.report(self._at(prim, attr, frame, detail, "range"), fallback)
        if nonnegative and x < 0:
            detail = f"invalid value {x:g}: expected a number >= 0"
            return problems.report(self._at(prim, attr, frame, detail, "range"), fallback)
        return x

    def array(
        self, prim, attr, t: float, frame: float, dtype=np.float64, width: int | None = None, required=True
    ) -> np.ndarray | None:
        """An array attribute at time t as numpy, shape (N,) or (N, width); None when absent."""
        v = attr.Get(t) if attr else None
        if v is None:
            if required:
                raise self._at(prim, attr, frame, "is not authored (a value is required)", "missing")
            return None
        try:
            a = np.asarray(v, dtype=dtype)
        except (TypeError, ValueError):
            a = None
        if a is None:
            raise self._at(prim, attr, frame, f"has values of the wrong type ({attr.GetTypeName()})", "type")
        if width is not None:
            if a.size == 0:
                a = a.reshape(0, width)
            if a.ndim != 2 or a.shape[1] != width:
                raise self._at(prim, attr, frame, f"expected {width}-component values", "type")
        if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            raise self._at(prim, attr, frame, "holds NaN or infinite values", "nonfinite")
        return a

    def primvar(self, prim, primvar, t: float, frame: float):
        """A primvar's values at time t with its indices applied (see :func:`flattened`)."""
        try:
            return flattened(primvar, t)
        except ValueError as e:
            raise self._at(prim, primvar.GetAttr(), frame, str(e), "indices") from None

    def _at(self, prim, attr, frame, detail: str, kind: str) -> ShotProblem:
        return self.problem(detail, prim=prim, attr=attr, frame=frame, kind=kind)
