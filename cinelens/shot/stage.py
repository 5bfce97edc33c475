"""A shot's stage metadata: units, frame rate, frame range and documentation.

Units. USD lens and filmback values are in *tenths of a scene unit* and ``focusDistance`` in scene
units; with ``metersPerUnit`` m per unit, one scene unit is ``1000 m`` millimetres
(:func:`mm_per_unit`), so::

    focal_length_mm = focalLength * 0.1 * metersPerUnit * 1000
    focus_distance_mm = focusDistance * metersPerUnit * 1000

(on a centimetre stage, USD's fallback, the tenths are millimetres).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pxr import Gf, UsdGeom

from cinelens.errors import ShotError
from cinelens.shot.problems import short_path


def mm_per_unit(meters_per_unit: float) -> float:
    """Millimetres per scene unit of a stage with ``metersPerUnit`` ``meters_per_unit``."""
    return meters_per_unit * 1000.0


@dataclass(frozen=True)
class StageInfo:
    """What the stage says about the whole shot.

    Attributes
    ----------
    meters_per_unit : float
        The root layer's ``metersPerUnit`` (> 0), used for every layer.
    fps : float
        ``framesPerSecond``.
    time_codes_per_second : float
    doc : str
        The root layer's ``doc`` string, whitespace collapsed.
    warnings : tuple of str
        Sublayers whose ``metersPerUnit`` differs (USD does not rescale them).
    """

    meters_per_unit: float
    fps: float
    time_codes_per_second: float
    doc: str
    warnings: tuple[str, ...] = ()

    @property
    def mm_per_unit(self) -> float:
        """Millimetres per scene unit."""
        return mm_per_unit(self.meters_per_unit)


def read_stage_info(stage, file: str) -> StageInfo:
    """Units, frame rate and doc of an open stage; :class:`ShotError` for invalid values."""
    root = stage.GetRootLayer()
    warns: list[str] = []
    mpu = float(UsdGeom.GetStageMetersPerUnit(stage))
    if not (math.isfinite(mpu) and mpu > 0):
        raise ShotError(f"{file}: invalid metersPerUnit {mpu!r}: expected a number > 0")
    for layer in stage.GetLayerStack(includeSessionLayers=False):
        spec = layer.pseudoRoot
        if layer is root or spec is None or not spec.HasInfo("metersPerUnit"):
            continue
        other = float(spec.GetInfo("metersPerUnit"))
        if abs(other - mpu) > 1e-12 * mpu:
            warns.append(
                f"{short_path(layer.realPath)}: metersPerUnit {other:g} differs from the shot's {mpu:g}; "
                "USD does not rescale sublayers, so the shot's value is used for all of them"
            )
    tcps = float(stage.GetTimeCodesPerSecond())
    fps = float(stage.GetFramesPerSecond())
    if not (math.isfinite(tcps) and tcps > 0 and math.isfinite(fps) and fps > 0):
        raise ShotError(
            f"{file}: invalid timeCodesPerSecond {tcps:g} / framesPerSecond {fps:g}: expected > 0"
        )
    doc = root.documentation or ""
    return StageInfo(mpu, fps, tcps, " ".join(doc.split()), tuple(warns))


def frame_range(stage, camera_prim, file: str) -> tuple[float, float]:
    """First and last frame: the stage's time code range, else the camera's time samples, else (1, 1)."""
    if stage.HasAuthoredTimeCodeRange():
        start, end = float(stage.GetStartTimeCode()), float(stage.GetEndTimeCode())
    else:
        times = sorted({float(x) for a in camera_prim.GetAttributes() for x in a.GetTimeSamples()})
        start, end = (times[0], times[-1]) if times else (1.0, 1.0)
    if not (math.isfinite(start) and math.isfinite(end)) or end < start:
        raise ShotError(f"{file}: invalid frame range {start:g}-{end:g}: expected start <= end")
    return start, end


def check_frame_step(start: float, end: float, fps: float, time_codes_per_second: float, file: str) -> float:
    """Time codes per frame; :class:`ShotError` when frames ``start``..``end`` could not be told apart.

    A frame is ``timeCodesPerSecond / framesPerSecond`` time codes long; it must be at least 16
    float steps at the range's largest time code, which also bounds a range to about 2**49 frames.
    """
    step = time_codes_per_second / fps
    scale = max(abs(start), abs(end), 1.0)
    least = 16 * math.ulp(scale)
    if not (math.isfinite(step) and step >= least):
        raise ShotError(
            f"{file}: timeCodesPerSecond {time_codes_per_second:g} / framesPerSecond {fps:g}: a frame "
            f"would be {step:.3g} time codes, too short to tell frames {start:g}-{end:g} apart; "
            f"expected timeCodesPerSecond / framesPerSecond >= {least:.3g}"
        )
    return step


#: Most distinct time samples :func:`authored_times` collects.
MAX_AUTHORED_TIMES = 100_000


def authored_times(stage, start: float, end: float, limit: int = MAX_AUTHORED_TIMES) -> list[float]:
    """The time codes in ``[start, end]`` at which any attribute of the stage has a time sample
    (at most ``limit`` of them, in order)."""
    interval = Gf.Interval(float(start), float(end))
    times: set[float] = set()
    for prim in stage.Traverse():
        for attr in prim.GetAttributes():
            times.update(float(t) for t in attr.GetTimeSamplesInInterval(interval))
            if len(times) >= limit:
                return sorted(times)[:limit]
    return sorted(times)
