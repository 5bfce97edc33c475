"""The render camera at any time code: USD lens, filmback, shutter, clipping, exposure and focus.

Every value is converted to millimetres here (see :mod:`cinelens.shot.stage` for the units); the
gate is conformed to the raster as ``aspectRatioConformPolicy`` says; the focus comes from
``focusDistance`` or follows ``cinelens:focusTarget``. What is wrong is sent to a problem sink:
raised (``Shot.frame``) or collected, the evaluation going on with a fallback (``Shot.validate``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pxr import Usd, UsdGeom

from cinelens.camera import ApertureShape, Camera, Filmback, Lens, Shutter
from cinelens.errors import CinelensError
from cinelens.scene.settings import ShotSettings
from cinelens.shot._usd import usd_error_text
from cinelens.shot.attributes import FOCUS_TARGET, FOCUS_TARGET_POINT, read_settings
from cinelens.shot.problems import RAISE, ProblemBuilder, ProblemCollector, RaiseFirst
from cinelens.shot.render_setup import Raster
from cinelens.shot.transforms import rigid, world_mm
from cinelens.shot.values import AttributeReader, rounded_mm, tidy

#: Gate used when the authored one is unusable (a collector goes on with it), mm.
_FALLBACK_GATE_MM = (36.0, 24.0)
#: Focal length used when the authored one is unusable, mm.
_FALLBACK_FOCAL_LENGTH_MM = 50.0


@dataclass
class CameraSample:
    """The render camera at one time plus where its focus came from (``Shot.camera_at``)."""

    camera: Camera
    settings: ShotSettings
    focus_source: str


@dataclass(frozen=True)
class _At:
    """One evaluation: the time code, the frame named in problems, where problems go."""

    t: float
    frame: float
    problems: RaiseFirst | ProblemCollector


class CameraEvaluator:
    """Evaluates one shot's render camera.

    Parameters
    ----------
    stage : Usd.Stage
    camera_path : str
        The render camera's prim path.
    mm_per_unit : float
        Millimetres per scene unit.
    raster : Raster
        Resolution, pixel aspect, conform policy and the depth-of-field / motion-blur switches.
    problem : ProblemBuilder
    """

    def __init__(self, stage, camera_path: str, mm_per_unit: float, raster: Raster, problem: ProblemBuilder):
        self.stage = stage
        self.camera_path = camera_path
        self.mm_per_unit = mm_per_unit
        self.raster = raster
        self.problem = problem
        self.values = AttributeReader(problem)

    @property
    def prim(self):
        return self.stage.GetPrimAtPath(self.camera_path)

    def settings_at(
        self, t: float, frame: float | None = None, problems: RaiseFirst | ProblemCollector = RAISE
    ) -> ShotSettings:
        """The camera's ``cinelens:`` settings at time ``t`` (defaults where not authored)."""
        return read_settings(self.prim, t, t if frame is None else frame, self.problem, problems)

    def camera_at(
        self,
        t: float,
        frame: float | None = None,
        shutter: Shutter | None = None,
        problems: RaiseFirst | ProblemCollector = RAISE,
    ) -> CameraSample:
        """The render camera at time code ``t`` (sub-frame times too).

        Parameters
        ----------
        t : float
            USD time code.
        frame : float, optional
            The frame named in problems (``t`` by default; the frame a shutter time belongs to).
        shutter : Shutter, optional
            Use this shutter instead of the one authored at ``t`` (the frame's shutter at its
            open / close times).
        problems : RaiseFirst or ProblemCollector
            Where problems go (raised by default).
        """
        at = _At(t, t if frame is None else frame, problems)
        prim = self.prim
        cam = UsdGeom.Camera(prim)
        k = self.mm_per_unit
        tenth = 0.1 * k  # tenths of a scene unit -> mm
        proj = cam.GetProjectionAttr().Get(t)
        if proj != UsdGeom.Tokens.perspective:
            self._report(
                at,
                f"projection {proj!r} is not supported: expected perspective",
                cam.GetProjectionAttr(),
                "projection",
            )
        F = rounded_mm(self._num(at, cam.GetFocalLengthAttr()) * tenth)
        gw, gh = self._gate(at, cam, tenth)
        ox = rounded_mm(self._num(at, cam.GetHorizontalApertureOffsetAttr(), 0.0) * tenth)
        oy = rounded_mm(self._num(at, cam.GetVerticalApertureOffsetAttr(), 0.0) * tenth)
        n = self._num(at, cam.GetFStopAttr(), 0.0)
        if shutter is None:
            shutter = self._shutter(at, cam)
        near, far = self._clipping(at, cam)
        exposure = self._exposure(at, cam)
        w = self._world_from_camera(at, prim)
        settings = read_settings(prim, t, at.frame, self.problem, problems)
        U = rounded_mm(self._num(at, cam.GetFocusDistanceAttr(), 0.0) * k)
        source = "attribute"
        target = self._focus_target(at, prim)
        if target is not None:
            U = self._target_depth(at, target, w)
            source = f"target:{target}"
        lens = self._lens(at, cam, F, n, U, target, settings)
        w_px, h_px = self.raster.resolution
        gw, gh = self._conform(gw, gh)
        filmback = Filmback(gw, gh, w_px, h_px, ox, oy)
        camera = Camera(
            lens=lens,
            filmback=filmback,
            shutter=shutter,
            world_from_camera=w,
            exposure=exposure,
            clipping_range_mm=(near, far),
        )
        return CameraSample(camera, settings, source)

    # -- problems and values ------------------------------------------------------------------
    def _report(self, at: _At, detail: str, attr, kind: str, fallback=None):
        """Send the problem ``detail`` of the camera (or its ``attr``) to ``at.problems``."""
        problem = self.problem(detail, prim=self.prim, attr=attr, frame=at.frame, kind=kind)
        return at.problems.report(problem, fallback)

    def _num(self, at: _At, attr, default: float | None = None, *, positive: bool = False) -> float:
        return self.values.number(
            self.prim,
            attr,
            at.t,
            at.frame,
            default=default,
            positive=positive,
            tidy_float32=True,
            problems=at.problems,
        )

    # -- the parts of the camera --------------------------------------------------------------
    def _lens(self, at: _At, cam, F: float, n: float, U: float, target: str | None, settings) -> Lens:
        """The lens checks, all in one place: focal length > 0, f-stop >= 0, focus beyond the focal length.

        Each problem names the USD attribute (or the focus target) and the frame; a collector goes
        on with a 50 mm lens, a pinhole or both. ``disableDepthOfField`` makes a pinhole.
        """
        # A lens was asked for (an f-stop other than 0): its focus is checked even if the f-stop is wrong.
        lens_asked = n != 0 and not self.raster.disable_depth_of_field
        if not F > 0:
            F = self._report(
                at,
                f"invalid focal length {F:g} mm: expected a number > 0",
                cam.GetFocalLengthAttr(),
                "range",
                _FALLBACK_FOCAL_LENGTH_MM,
            )
        if n < 0:
            n = self._report(
                at,
                f"invalid f-stop {n:g}: expected a number > 0 (or 0 for a pinhole)",
                cam.GetFStopAttr(),
                "range",
                0.0,
            )
        if self.raster.disable_depth_of_field:
            n = 0.0
        if lens_asked and not U > F:
            n = 0.0
            if target is not None:
                detail = (
                    f"focus target <{target}> is {U:.6g} mm from the lens, at or inside the "
                    f"focal length {F:g} mm"
                )
                self._report(at, detail, self.prim.GetRelationship(FOCUS_TARGET), "focus")
            else:
                detail = (
                    f"focus distance {U:.6g} mm is at or inside the focal length {F:g} mm "
                    f"(expected more than {F:g} mm)"
                )
                self._report(at, detail, cam.GetFocusDistanceAttr(), "focus")
        try:
            aperture = ApertureShape(
                settings.aperture_blades, settings.aperture_rotation_deg, settings.aperture_curvature
            )
            return Lens(F, n, U, aperture)
        except CinelensError as e:
            self._report(at, str(e), None, "lens")
            return Lens(F, 0.0, U)

    def _gate(self, at: _At, cam, tenth: float) -> tuple[float, float]:
        """The authored gate (``horizontalAperture`` x ``verticalAperture``), mm."""
        ha, va = cam.GetHorizontalApertureAttr(), cam.GetVerticalApertureAttr()
        gw = rounded_mm(self._num(at, ha) * tenth)
        gh = rounded_mm(self._num(at, va) * tenth)
        for a, v in ((ha, gw), (va, gh)):
            if not v > 0:
                self._report(at, f"invalid aperture {v:g} mm: expected a number > 0", a, "range")
        return (gw, gh) if gw > 0 and gh > 0 else _FALLBACK_GATE_MM

    def _shutter(self, at: _At, cam) -> Shutter:
        """``shutter:open`` / ``shutter:close``: frames relative to the frame time, as USD says."""
        sc_attr = cam.GetShutterCloseAttr()
        s_open = self._num(at, cam.GetShutterOpenAttr(), 0.0)
        s_close = self._num(at, sc_attr, 0.0)
        if s_close < s_open:
            s_open = s_close = self._report(
                at, f"shutter:close {s_close:g} is before shutter:open {s_open:g}", sc_attr, "shutter", 0.0
            )
        if self.raster.disable_motion_blur:
            s_open = s_close = 0.0
        return Shutter(s_open, s_close)

    def _clipping(self, at: _At, cam) -> tuple[float, float]:
        """``clippingRange`` (scene units) in mm."""
        k = self.mm_per_unit
        cr_attr = cam.GetClippingRangeAttr()
        cr = cr_attr.Get(at.t)
        near, far = (
            (rounded_mm(tidy(float(cr[0]), cr_attr) * k), rounded_mm(tidy(float(cr[1]), cr_attr) * k))
            if cr is not None
            else (k, 1e6 * k)
        )
        if not (math.isfinite(near) and math.isfinite(far) and 0 < near < far):
            near, far = 1.0, 1e9
            self._report(
                at,
                f"invalid clipping range ({near:g}, {far:g}) mm: expected 0 < near < far",
                cr_attr,
                "range",
            )
        return near, far

    def _exposure(self, at: _At, cam) -> float:
        """Exposure in stops: log2 of USD's linear exposure scale (``exposure`` and ``exposure:*``)."""
        ev = self._num(at, cam.GetExposureAttr(), 0.0)
        if not hasattr(cam, "GetExposureIsoAttr"):
            return ev
        parts = {}
        for name, getter, dflt in (
            ("exposure:iso", cam.GetExposureIsoAttr, 100.0),
            ("exposure:time", cam.GetExposureTimeAttr, 1.0),
            ("exposure:fStop", cam.GetExposureFStopAttr, 1.0),
            ("exposure:responsivity", cam.GetExposureResponsivityAttr, 1.0),
        ):
            parts[name] = self._num(at, getter(), dflt, positive=True)
        scale = (
            parts["exposure:time"]
            * parts["exposure:iso"]
            / 100.0
            / parts["exposure:fStop"] ** 2
            * parts["exposure:responsivity"]
        )
        return ev + math.log2(scale)

    def _world_from_camera(self, at: _At, prim) -> np.ndarray:
        """Camera -> world in mm, scale removed; mirrored or degenerate transforms are problems."""
        xf = UsdGeom.XformCache(Usd.TimeCode(at.t))
        try:
            m = world_mm(xf, prim, self.mm_per_unit)
        except ValueError as e:
            self._report(at, str(e), None, "xform")
            m = np.eye(4)
        try:
            w, scales = rigid(m)
        except ValueError as e:
            self._report(at, str(e), None, "xform")
            w, scales = np.eye(4), np.ones(3)
        if np.linalg.det(w[:3, :3]) < 0 or np.any(scales < 1e-12):
            self._report(at, "transform is mirrored or degenerate (a negative or zero scale)", None, "xform")
            w = np.eye(4)
        return w

    def _conform(self, gw: float, gh: float) -> tuple[float, float]:
        """Fit the gate to the image aspect as UsdRender's ``aspectRatioConformPolicy`` says."""
        w_px, h_px = self.raster.resolution
        image_aspect = w_px * self.raster.pixel_aspect / h_px
        gate_aspect = gw / gh
        if abs(image_aspect - gate_aspect) <= 1e-6 * gate_aspect:
            return gw, gh
        p = self.raster.conform_policy
        if p == "expandAperture":
            return (gh * image_aspect, gh) if image_aspect > gate_aspect else (gw, gw / image_aspect)
        if p == "cropAperture":
            return (gw, gw / image_aspect) if image_aspect > gate_aspect else (gh * image_aspect, gh)
        if p == "adjustApertureWidth":
            return gh * image_aspect, gh
        if p == "adjustApertureHeight":
            return gw, gw / image_aspect
        return gw, gh  # adjustPixelAspectRatio: the pixels stretch instead (Filmback pitches)

    # -- focus tracking -------------------------------------------------------------------------
    def _focus_target(self, at: _At, cam_prim) -> str | None:
        """The prim ``cinelens:focusTarget`` names, or None."""
        rel = cam_prim.GetRelationship(FOCUS_TARGET)
        if not rel:
            return None
        targets = rel.GetForwardedTargets()
        if not targets:
            return None
        if len(targets) > 1:
            return self._report(at, f"has {len(targets)} targets: expected one prim", rel, "target")
        tp = targets[0]
        prim = self.stage.GetPrimAtPath(tp) if tp.IsPrimPath() else None
        if prim is None or not prim.IsValid():
            return self._report(at, f"target <{tp}> is not a prim", rel, "target")
        return str(tp)

    def _target_world(self, at: _At, xf, prim) -> np.ndarray:
        try:
            return world_mm(xf, prim, self.mm_per_unit)
        except ValueError as e:
            raise self._target_problem(at, f"focus target <{prim.GetPath()}>: {e}") from None

    def _target_problem(self, at: _At, detail: str, attr=None):
        return self.problem(detail, prim=self.prim, attr=attr, frame=at.frame, kind="target")

    def _target_depth(self, at: _At, target: str, world_from_camera: np.ndarray) -> float:
        """Depth (mm, along the camera axis) of the target's bounding-box centre or focus point."""
        t = at.t
        prim = self.stage.GetPrimAtPath(target)
        k = self.mm_per_unit
        pt_attr = self.prim.GetAttribute(FOCUS_TARGET_POINT)
        xf = UsdGeom.XformCache(Usd.TimeCode(t))
        if pt_attr and pt_attr.HasValue():
            v = pt_attr.Get(t)
            try:
                local = np.array([float(v[0]), float(v[1]), float(v[2]), 1.0])
            except (TypeError, ValueError, IndexError):
                local = None
            if local is None:
                problem = self.problem(
                    f"invalid value {v!r}: expected a point",
                    prim=self.prim,
                    attr=pt_attr,
                    frame=at.frame,
                    kind="type",
                )
                raise problem
            p_world = self._target_world(at, xf, prim) @ local
        else:
            purposes = [UsdGeom.Tokens.default_, UsdGeom.Tokens.render]
            try:
                box = UsdGeom.BBoxCache(Usd.TimeCode(t), purposes, useExtentsHint=False).ComputeWorldBound(
                    prim
                )
            except RuntimeError as e:
                box = None
                why = usd_error_text(e)[0]
            if box is None:
                raise self._target_problem(
                    at, f"focus target <{prim.GetPath()}>: cannot compute its bounds: {why}"
                )
            rng = box.ComputeAlignedRange()
            if rng.IsEmpty():  # a transform with no geometry under it: use its origin
                p_world = self._target_world(at, xf, prim) @ np.array([0, 0, 0, 1.0])
            else:
                c = box.ComputeCentroid()
                p_world = np.array([c[0] * k, c[1] * k, c[2] * k, 1.0])
        if not np.all(np.isfinite(p_world)):
            raise self._target_problem(at, f"focus target <{target}> has a NaN or infinite position")
        p_cam = np.linalg.inv(world_from_camera) @ p_world
        return float(-p_cam[2])
