"""A shot's focus chart: per frame, the focus distance, the near and far limits of the depth of field
and the depth of each subject — what a focus puller's chart shows (``cinelens shot info --plot``).

The limits are the depth-of-field calculator's (``cinelens dof``): :func:`cinelens.optics.depth_of_field`,
P&C 1981 eqs. (5)-(6) for the ``paper`` criterion, the exact thin-lens limits for ``coc``. A
subject's depth is that of its world bounding box's centre along the camera axis, as the focus
target's (:mod:`cinelens.shot.camera_eval`). Lengths in millimetres.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from pxr import Usd, UsdGeom

from cinelens.errors import ShotError, check_choice
from cinelens.optics import CRITERIA, DEFAULT_CRITERION, depth_of_field

#: Subjects charted when none are named: the focus target, then the shot's prims in order.
SUBJECT_LIMIT = 8
#: Frames charted at most; a longer range is sampled as ``shot info`` samples it (the first, the
#: last, every authored time sample, evenly spaced frames).
CHART_FRAME_LIMIT = 1000


@dataclass(frozen=True)
class ChartFrame:
    """The lens and the depths at one frame, mm (``far_mm`` is ``inf`` beyond infinity).

    A pinhole (f-stop 0) has everything in focus: ``near_mm`` 0, ``far_mm`` and ``hyperfocal_mm``
    ``inf`` / 0. ``subjects_mm`` maps each subject's prim path to its depth (``nan`` where it is
    invisible, has no bounds or surrounds the camera at that frame).
    """

    frame: float
    focal_length_mm: float
    f_stop: float
    focus_mm: float
    focus_source: str
    near_mm: float
    far_mm: float
    hyperfocal_mm: float
    subjects_mm: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class FocusChart:
    """The focus chart of a shot (:func:`focus_chart`)."""

    shot: str
    criterion: str
    coc_mm: float
    subjects: list[str]
    frames: list[ChartFrame]
    subjects_left_out: int = 0

    def as_json(self) -> dict:
        """Plain JSON values: infinities and NaNs as ``None``."""

        def num(x: float) -> float | None:
            return round(float(x), 6) if math.isfinite(x) else None

        return {
            "criterion": self.criterion,
            "coc_mm": self.coc_mm,
            "subjects": list(self.subjects),
            "subjects_left_out": self.subjects_left_out,
            "frames": [
                {
                    "frame": f.frame,
                    "focal_length_mm": num(f.focal_length_mm),
                    "f_stop": num(f.f_stop),
                    "focus_mm": num(f.focus_mm),
                    "focus_source": f.focus_source,
                    "near_mm": num(f.near_mm),
                    "far_mm": num(f.far_mm),
                    "hyperfocal_mm": num(f.hyperfocal_mm),
                    "subjects_mm": {p: num(d) for p, d in f.subjects_mm.items()},
                }
                for f in self.frames
            ],
        }


def focus_chart(
    shot,
    frames: Sequence[float] | None = None,
    *,
    criterion: str = DEFAULT_CRITERION,
    coc_mm: float = 0.030,
    subjects: Sequence[str] | None = None,
    limit: int = CHART_FRAME_LIMIT,
) -> FocusChart:
    """The focus chart of ``shot`` (a :class:`~cinelens.shot.Shot`) at ``frames`` (default: all).

    Parameters
    ----------
    criterion : {"coc", "paper"}
        The depth-of-field criterion (:func:`cinelens.optics.depth_of_field`).
    coc_mm : float
        Acceptable CoC diameter on the film, mm (criterion ``coc``).
    subjects : sequence of str, optional
        Prim paths whose depth is charted. Default: the camera's focus target (if it has one),
        then the shot's prims, :data:`SUBJECT_LIMIT` in all.
    limit : int
        Frames charted at most (:meth:`Shot.checked_frames` picks them from a longer range).

    Raises
    ------
    ShotError
        A subject that is not a prim of the shot; the first camera problem of a frame.
    """
    check_choice("criterion", criterion, CRITERIA)
    frames = shot.frames() if frames is None else frames
    frames = shot.checked_frames(frames, limit)
    stage = shot.camera_eval.stage
    if subjects is None:
        paths, left_out = _default_subjects(shot, frames)
    else:
        paths, left_out = list(dict.fromkeys(subjects)), 0
        for p in paths:
            prim = stage.GetPrimAtPath(p) if p.startswith("/") else None
            if prim is None or not prim.IsValid():
                raise ShotError(f"{shot.path}: subject {p!r} is not a prim of the shot")
    prims = [stage.GetPrimAtPath(p) for p in paths]
    rows = []
    for t in frames:
        cs = shot.camera_at(t)
        lens = cs.camera.lens
        F, n, U = lens.focal_length_mm, lens.f_number, lens.focus_distance_mm
        if n == 0:
            near, far, H = 0.0, math.inf, 0.0
        else:
            near, far, H = (float(v) for v in depth_of_field(U, F, n, criterion=criterion, coc=coc_mm))
        rows.append(
            ChartFrame(
                frame=float(t),
                focal_length_mm=F,
                f_stop=n,
                focus_mm=U,
                focus_source=cs.focus_source,
                near_mm=near,
                far_mm=far,
                hyperfocal_mm=H,
                subjects_mm=_subject_depths(prims, t, cs.camera.world_from_camera, shot.mm_per_unit),
            )
        )
    return FocusChart(str(shot.path), criterion, float(coc_mm), paths, rows, left_out)


def _default_subjects(shot, frames) -> tuple[list[str], int]:
    """The focus target of the first frame (if any) and the shot's prims, up to the limit."""
    paths = []
    if frames:
        source = shot.camera_at(frames[0]).focus_source
        if source.startswith("target:"):
            paths.append(source.removeprefix("target:"))
    for p, _kind, _id in shot.primitives:
        if p not in paths:
            paths.append(p)
    return paths[:SUBJECT_LIMIT], max(0, len(paths) - SUBJECT_LIMIT)


def _subject_depths(prims, t: float, world_from_camera: np.ndarray, mm_per_unit: float) -> dict[str, float]:
    """Depth along the camera axis (mm) of each prim's world bounding-box centre at time ``t``.

    ``nan`` for a prim that is invisible, has no bounds, or whose box holds the camera (a sky
    dome or a room has no one depth).
    """
    code = Usd.TimeCode(t)
    cache = UsdGeom.BBoxCache(code, [UsdGeom.Tokens.default_, UsdGeom.Tokens.render], useExtentsHint=False)
    camera_from_world = np.linalg.inv(world_from_camera)
    eye = np.asarray(world_from_camera, dtype=float)[:3, 3]
    out = {}
    for prim in prims:
        depth = math.nan
        img = UsdGeom.Imageable(prim)
        visible = not img or img.ComputeVisibility(code) != UsdGeom.Tokens.invisible
        if visible:
            box = cache.ComputeWorldBound(prim)
            rng = box.ComputeAlignedRange()
            lo = np.array(rng.GetMin(), dtype=float) * mm_per_unit
            hi = np.array(rng.GetMax(), dtype=float) * mm_per_unit
            around_camera = bool(np.all((lo <= eye) & (eye <= hi)))  # a sky dome, a room: no one depth
            if not rng.IsEmpty() and not around_camera:
                c = box.ComputeCentroid()
                p = np.array([c[0] * mm_per_unit, c[1] * mm_per_unit, c[2] * mm_per_unit, 1.0])
                d = float(-(camera_from_world @ p)[2])
                depth = d if math.isfinite(d) else math.nan
        out[str(prim.GetPath())] = depth
    return out
