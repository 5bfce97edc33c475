"""``read_shot(path) -> Shot``: a USD shot's frame range, render camera and scene at any time.

Standard USD first: the render camera and resolution come from ``UsdRender.Settings``, the lens
from ``UsdGeom.Camera`` (every attribute animatable), the scene from ``UsdGeom`` gprims,
``UsdShade`` ``UsdPreviewSurface`` materials and ``UsdLux`` lights. cinelens adds ``cinelens:``
camera attributes only where USD has none (see :mod:`cinelens.shot.attributes`).

Units. USD lens and filmback values are in *tenths of a scene unit* and ``focusDistance`` in scene
units; with ``metersPerUnit`` m per unit, one scene unit is ``1000 m`` millimetres, so::

    focal_length_mm = focalLength * 0.1 * metersPerUnit * 1000
    focus_distance_mm = focusDistance * metersPerUnit * 1000

(on a centimetre stage, USD's fallback, the tenths are millimetres).
"""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cinelens.camera import ApertureShape, Camera, Filmback, Lens, Shutter
from cinelens.errors import CinelensError, ShotError
from cinelens.scene.types import Frame, Scene
from cinelens.shot._usd import authored_layer, open_stage, prim_layer, usd_error_text
from cinelens.shot.attributes import (
    FOCUS_TARGET,
    FOCUS_TARGET_POINT,
    OTHER_NAMES,
    SETTINGS,
    SETTINGS_BY_NAME,
)
from cinelens.shot.ids import assign_ids
from cinelens.shot.problems import ShotProblem, frame_list_text
from cinelens.shot.scene_eval import (
    IGNORED_TYPES,
    LIGHT_TYPES,
    SHAPE_KINDS,
    Renderable,
    SceneReader,
    _short,
    rigid,
    world_mm,
)

#: Largest accepted resolution per side, pixels.
MAX_RESOLUTION = 16384
#: Raster width used when a shot has no ``UsdRender.Settings``; the height follows the gate.
DEFAULT_WIDTH_PX = 1024
#: USD ``aspectRatioConformPolicy`` values cinelens honours.
CONFORM_POLICIES = (
    "expandAperture",
    "cropAperture",
    "adjustApertureWidth",
    "adjustApertureHeight",
    "adjustPixelAspectRatio",
)


class ShotWarning(UserWarning):
    """Something in a shot that cinelens does not render (reported once per shot)."""


@dataclass
class CameraSample:
    """The render camera at one time plus where its focus came from (``Shot.camera_at``)."""

    camera: Camera
    settings: dict
    focus_source: str


@dataclass
class Shot:
    """A USD shot opened for rendering. Build it with :func:`read_shot`.

    Attributes
    ----------
    path : pathlib.Path
        The shot file as given.
    doc : str
        The root layer's ``doc`` string.
    start, end : float
        First and last frame (USD time codes).
    fps : float
        Frames per second (``framesPerSecond``).
    time_codes_per_second : float
    resolution : tuple[int, int]
        Raster (width, height), pixels.
    pixel_aspect : float
        Pixel width / height.
    camera_path : str
        The render camera's prim path.
    settings_path : str or None
        The ``UsdRender.Settings`` prim used, if any.
    meters_per_unit : float
    id_to_path, path_to_id : dict
        Stable surface id <-> prim path, for every renderable prim and light.
    primitives : list of (path, kind, surface_id)
    lights : list of (path, type name, surface_id)
    warnings : list of str
        What is in the shot but not rendered (unsupported prim types, ...).
    """

    path: Path
    doc: str
    start: float
    end: float
    fps: float
    time_codes_per_second: float
    resolution: tuple[int, int]
    pixel_aspect: float
    camera_path: str
    settings_path: str | None
    meters_per_unit: float
    id_to_path: dict[int, str]
    path_to_id: dict[str, int]
    primitives: list[tuple[str, str, int]]
    lights: list[tuple[str, str, int]]
    warnings: list[str] = field(default_factory=list)
    disable_depth_of_field: bool = False
    disable_motion_blur: bool = False
    conform_policy: str = "expandAperture"
    # private
    _stage: Any = None
    _reader: SceneReader | None = None
    _renderables: list[Renderable] = field(default_factory=list)
    _light_list: list[Renderable] = field(default_factory=list)
    _file: str = ""
    _collect: list | None = None

    # ------------------------------------------------------------------------------------
    @property
    def mm_per_unit(self) -> float:
        """Millimetres per scene unit."""
        return self.meters_per_unit * 1000.0

    @property
    def frame_step(self) -> float:
        """Time codes between two frames (1 when time codes are frames)."""
        return self.time_codes_per_second / self.fps if self.fps > 0 else 1.0

    def frames(self) -> list[float]:
        """Every frame time of the shot, start to end."""
        n = int(math.floor((self.end - self.start) / self.frame_step + 1e-9)) + 1
        return [self.start + k * self.frame_step for k in range(max(n, 1))]

    # ------------------------------------------------------------------------------------
    def _problem(self, detail, attr=None, frame=None, kind="", prim_path=None):
        prim_path = prim_path or self.camera_path
        file = None
        if attr is not None:
            f = authored_layer(attr)
            file = _short(f) if f else None
        if file is None:
            prim = self._stage.GetPrimAtPath(prim_path)
            f = prim_layer(prim) if prim else None
            file = _short(f) if f else self._file
        return ShotProblem(
            detail,
            file=file,
            prim=prim_path,
            attribute=(attr.GetName() if attr is not None else None),
            frame=frame,
            kind=kind,
        )

    def _fail(self, problem: ShotProblem, fallback=None):
        """Raise ``problem``, or (while :meth:`validate` collects) record it and go on with ``fallback``."""
        if self._collect is None:
            raise problem
        self._collect.append(problem)
        return fallback

    def _num(self, attr, t, frame, default=None):
        fb = 1.0 if default is None else float(default)
        v = attr.Get(t) if attr else None
        if v is None:
            if default is not None:
                return float(default)
            return self._fail(self._problem("has no value", attr, frame, "missing"), fb)
        try:
            x = float(v)
        except (TypeError, ValueError):
            return self._fail(
                self._problem(f"invalid value {v!r}: expected a number", attr, frame, "type"), fb
            )
        if not math.isfinite(x):
            return self._fail(
                self._problem(f"invalid value {x!r}: expected a finite number", attr, frame, "nonfinite"), fb
            )
        return _tidy(x, attr)

    def settings_at(self, t: float, frame: float | None = None) -> dict:
        """The camera's ``cinelens:`` settings at time t (defaults where not authored)."""
        from pxr import Sdf

        frame = t if frame is None else frame
        prim = self._stage.GetPrimAtPath(self.camera_path)
        out: dict[str, Any] = {}
        for s in SETTINGS:
            attr = prim.GetAttribute(s.usd_name)
            if not attr or not attr.HasValue():
                out[s.key] = s.default
                continue
            expected = Sdf.ValueTypeNames.Find(s.sdf_type)
            tn = attr.GetTypeName()
            ok = (
                tn == expected
                or (s.sdf_type == "float" and tn in (Sdf.ValueTypeNames.Double, Sdf.ValueTypeNames.Half))
                or (s.sdf_type == "color3f" and str(tn) in ("float3", "double3", "color3d", "vector3f"))
                or (s.sdf_type == "token" and tn == Sdf.ValueTypeNames.String)
            )
            if not ok:
                out[s.key] = self._fail(
                    self._problem(f"has type {tn}; expected {s.sdf_type}", attr, frame, "type"), s.default
                )
                continue
            v = attr.Get(t)
            if v is None:
                out[s.key] = s.default
                continue
            if s.sdf_type == "color3f":
                v = tuple(_tidy(float(c), attr) if str(tn) == "color3f" else float(c) for c in v)
            elif s.sdf_type == "float":
                v = _tidy(float(v), attr)
            elif s.sdf_type == "int":
                v = int(v)
            elif s.sdf_type == "bool":
                v = bool(v)
            else:
                v = str(v)
            why = s.check(v)
            if why:
                v = self._fail(self._problem(why, attr, frame, "range"), s.default)
            out[s.key] = v
        return out

    def camera_at(self, t: float, frame: float | None = None, shutter: Shutter | None = None) -> CameraSample:
        return _guarded(self._file, self._camera_at, t, frame, shutter)

    def _camera_at(
        self, t: float, frame: float | None = None, shutter: Shutter | None = None
    ) -> CameraSample:
        """The render camera at time code ``t`` (sub-frame times too).

        Parameters
        ----------
        t : float
            USD time code.
        frame : float, optional
            The frame named in error messages (``t`` by default; the frame a shutter time belongs to).
        shutter : Shutter, optional
            Use this shutter instead of the one authored at ``t`` (the frame's shutter at its
            open / close times).
        """
        from pxr import Usd, UsdGeom

        frame = t if frame is None else frame
        prim = self._stage.GetPrimAtPath(self.camera_path)
        cam = UsdGeom.Camera(prim)
        k = self.mm_per_unit
        tenth = 0.1 * k  # tenths of a scene unit -> mm
        proj = cam.GetProjectionAttr().Get(t)
        if proj != UsdGeom.Tokens.perspective:
            self._fail(
                self._problem(
                    f"projection {proj!r} is not supported: expected perspective",
                    cam.GetProjectionAttr(),
                    frame,
                    "projection",
                )
            )
        fl_attr = cam.GetFocalLengthAttr()
        F = _mm(self._num(fl_attr, t, frame) * tenth)
        if not F > 0:
            F = self._fail(
                self._problem(
                    f"invalid focal length {F:g} mm: expected a number > 0", fl_attr, frame, "range"
                ),
                50.0,
            )
        ha, va = cam.GetHorizontalApertureAttr(), cam.GetVerticalApertureAttr()
        gw = _mm(self._num(ha, t, frame) * tenth)
        gh = _mm(self._num(va, t, frame) * tenth)
        for a, v in ((ha, gw), (va, gh)):
            if not v > 0:
                self._fail(
                    self._problem(f"invalid aperture {v:g} mm: expected a number > 0", a, frame, "range")
                )
        gw, gh = (gw, gh) if gw > 0 and gh > 0 else (36.0, 24.0)
        ox = _mm(self._num(cam.GetHorizontalApertureOffsetAttr(), t, frame, 0.0) * tenth)
        oy = _mm(self._num(cam.GetVerticalApertureOffsetAttr(), t, frame, 0.0) * tenth)
        fs_attr = cam.GetFStopAttr()
        n = self._num(fs_attr, t, frame, 0.0)
        if n < 0:
            n = self._fail(
                self._problem(
                    f"invalid f-stop {n:g}: expected a number > 0 (or 0 for a pinhole)",
                    fs_attr,
                    frame,
                    "range",
                ),
                0.0,
            )
        if self.disable_depth_of_field:
            n = 0.0
        # Shutter (frames relative to the frame time, as USD says).
        if shutter is None:
            so_attr, sc_attr = cam.GetShutterOpenAttr(), cam.GetShutterCloseAttr()
            s_open = self._num(so_attr, t, frame, 0.0)
            s_close = self._num(sc_attr, t, frame, 0.0)
            if s_close < s_open:
                s_open = s_close = self._fail(
                    self._problem(
                        f"shutter:close {s_close:g} is before shutter:open {s_open:g}",
                        sc_attr,
                        frame,
                        "shutter",
                    ),
                    0.0,
                )
            if self.disable_motion_blur:
                s_open = s_close = 0.0
            shutter = Shutter(s_open, s_close)
        # Clipping range: scene units.
        cr_attr = cam.GetClippingRangeAttr()
        cr = cr_attr.Get(t)
        near, far = (
            (_mm(_tidy(float(cr[0]), cr_attr) * k), _mm(_tidy(float(cr[1]), cr_attr) * k))
            if cr is not None
            else (k, 1e6 * k)
        )
        if not (math.isfinite(near) and math.isfinite(far) and 0 < near < far):
            near, far = 1.0, 1e9
            self._fail(
                self._problem(
                    f"invalid clipping range ({near:g}, {far:g}) mm: expected 0 < near < far",
                    cr_attr,
                    frame,
                    "range",
                )
            )
        exposure = self._exposure(cam, t, frame)
        # Transform: camera -> world in mm, scale removed.
        xf = UsdGeom.XformCache(Usd.TimeCode(t))
        try:
            m = world_mm(xf, prim, k)
        except ValueError as e:
            self._fail(self._problem(str(e), None, frame, "xform"))
            m = np.eye(4)
        try:
            w, scales = rigid(m)
        except ValueError as e:
            self._fail(self._problem(str(e), None, frame, "xform"))
            w, scales = np.eye(4), np.ones(3)
        if np.linalg.det(w[:3, :3]) < 0 or np.any(scales < 1e-12):
            self._fail(
                self._problem(
                    "transform is mirrored or degenerate (a negative or zero scale)", None, frame, "xform"
                )
            )
            w = np.eye(4)
        settings = self.settings_at(t, frame)
        # Focus: attribute, or the depth of the focus target.
        fd_attr = cam.GetFocusDistanceAttr()
        U = _mm(self._num(fd_attr, t, frame, 0.0) * k)
        source = "attribute"
        target = self._focus_target(prim, frame)
        if target is not None:
            U = self._target_depth(target, w, t, frame)
            source = f"target:{target}"
            if n > 0 and not U > F:
                n = 0.0
                self._fail(
                    self._problem(
                        f"focus target <{target}> is {U:.6g} mm from the lens, at or inside the "
                        f"focal length {F:g} mm",
                        prim.GetRelationship(FOCUS_TARGET),
                        frame,
                        "focus",
                    )
                )
        elif n > 0 and not U > F:
            n = 0.0
            self._fail(
                self._problem(
                    f"focus distance {U:.6g} mm is at or inside the focal length {F:g} mm "
                    f"(expected more than {F:g} mm)",
                    fd_attr,
                    frame,
                    "focus",
                )
            )
        try:
            aperture = ApertureShape(
                settings["aperture_blades"], settings["aperture_rotation_deg"], settings["aperture_curvature"]
            )
            lens = Lens(F, n, U, aperture)
        except CinelensError as e:
            self._fail(self._problem(str(e), None, frame, "lens"))
            lens = Lens(F, 0.0, U)
        w_px, h_px = self.resolution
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

    def _conform(self, gw: float, gh: float) -> tuple[float, float]:
        """Fit the gate to the image aspect as UsdRender's ``aspectRatioConformPolicy`` says."""
        w_px, h_px = self.resolution
        image_aspect = w_px * self.pixel_aspect / h_px
        gate_aspect = gw / gh
        if abs(image_aspect - gate_aspect) <= 1e-6 * gate_aspect:
            return gw, gh
        p = self.conform_policy
        if p == "expandAperture":
            return (gh * image_aspect, gh) if image_aspect > gate_aspect else (gw, gw / image_aspect)
        if p == "cropAperture":
            return (gw, gw / image_aspect) if image_aspect > gate_aspect else (gh * image_aspect, gh)
        if p == "adjustApertureWidth":
            return gh * image_aspect, gh
        if p == "adjustApertureHeight":
            return gw, gw / image_aspect
        return gw, gh  # adjustPixelAspectRatio: the pixels stretch instead (Filmback pitches)

    def _exposure(self, cam, t, frame) -> float:
        """Exposure in stops: log2 of USD's linear exposure scale (``exposure`` and ``exposure:*``)."""
        ev = self._num(cam.GetExposureAttr(), t, frame, 0.0)
        if not hasattr(cam, "GetExposureIsoAttr"):
            return ev
        parts = {}
        for name, getter, dflt in (
            ("exposure:iso", cam.GetExposureIsoAttr, 100.0),
            ("exposure:time", cam.GetExposureTimeAttr, 1.0),
            ("exposure:fStop", cam.GetExposureFStopAttr, 1.0),
            ("exposure:responsivity", cam.GetExposureResponsivityAttr, 1.0),
        ):
            a = getter()
            v = self._num(a, t, frame, dflt)
            if not v > 0:
                v = self._fail(
                    self._problem(f"invalid value {v:g}: expected a number > 0", a, frame, "range"), dflt
                )
            parts[name] = v
        scale = (
            parts["exposure:time"]
            * parts["exposure:iso"]
            / 100.0
            / parts["exposure:fStop"] ** 2
            * parts["exposure:responsivity"]
        )
        return ev + math.log2(scale)

    def _focus_target(self, cam_prim, frame) -> str | None:
        rel = cam_prim.GetRelationship(FOCUS_TARGET)
        if not rel:
            return None
        targets = rel.GetForwardedTargets()
        if not targets:
            return None
        if len(targets) > 1:
            return self._fail(
                self._problem(f"has {len(targets)} targets: expected one prim", rel, frame, "target")
            )
        tp = targets[0]
        prim = self._stage.GetPrimAtPath(tp) if tp.IsPrimPath() else None
        if prim is None or not prim.IsValid():
            return self._fail(self._problem(f"target <{tp}> is not a prim", rel, frame, "target"))
        return str(tp)

    def _target_world(self, xf, prim, frame) -> np.ndarray:
        try:
            return world_mm(xf, prim, self.mm_per_unit)
        except ValueError as e:
            raise self._problem(f"focus target <{prim.GetPath()}>: {e}", None, frame, "target") from None

    def _target_depth(self, target: str, world_from_camera: np.ndarray, t, frame) -> float:
        """Depth (mm, along the camera axis) of the target's bounding-box centre or focus point."""
        from pxr import Usd, UsdGeom

        prim = self._stage.GetPrimAtPath(target)
        cam_prim = self._stage.GetPrimAtPath(self.camera_path)
        k = self.mm_per_unit
        pt_attr = cam_prim.GetAttribute(FOCUS_TARGET_POINT)
        xf = UsdGeom.XformCache(Usd.TimeCode(t))
        if pt_attr and pt_attr.HasValue():
            v = pt_attr.Get(t)
            try:
                local = np.array([float(v[0]), float(v[1]), float(v[2]), 1.0])
            except (TypeError, ValueError, IndexError):
                raise self._problem(
                    f"invalid value {v!r}: expected a point", pt_attr, frame, "type"
                ) from None
            p_world = self._target_world(xf, prim, frame) @ local
        else:
            purposes = [UsdGeom.Tokens.default_, UsdGeom.Tokens.render]
            try:
                box = UsdGeom.BBoxCache(Usd.TimeCode(t), purposes, useExtentsHint=False).ComputeWorldBound(
                    prim
                )
            except RuntimeError as e:
                raise self._problem(
                    f"focus target <{prim.GetPath()}>: cannot compute its bounds: {usd_error_text(e)[0]}",
                    None,
                    frame,
                    "target",
                ) from None
            rng = box.ComputeAlignedRange()
            if rng.IsEmpty():  # a transform with no geometry under it: use its origin
                p_world = self._target_world(xf, prim, frame) @ np.array([0, 0, 0, 1.0])
            else:
                c = box.ComputeCentroid()
                p_world = np.array([c[0] * k, c[1] * k, c[2] * k, 1.0])
        if not np.all(np.isfinite(p_world)):
            raise self._problem(
                f"focus target <{target}> has a NaN or infinite position", None, frame, "target"
            )
        p_cam = np.linalg.inv(world_from_camera) @ p_world
        return float(-p_cam[2])

    # ------------------------------------------------------------------------------------
    def frame(self, t: float) -> Frame:
        """The shot at time code ``t``: camera (also at shutter open / close), scene and settings.

        Raises
        ------
        ShotError
            Naming the file, prim, attribute and frame of the first problem found.
        """
        return _guarded(self._file, self._frame, t)

    def _frame(self, t: float) -> Frame:
        from pxr import Usd, UsdGeom

        t = float(t)
        if not math.isfinite(t):
            raise ShotError(f"{self._file}: invalid frame time {t!r}")
        cs = self.camera_at(t)
        sh = cs.camera.shutter
        t0, t1 = t + sh.open, t + sh.close
        cam0 = self.camera_at(t0, frame=t, shutter=sh).camera if sh.open != 0 else cs.camera
        cam1 = self.camera_at(t1, frame=t, shutter=sh).camera if sh.close != 0 else cs.camera
        caches = (
            UsdGeom.XformCache(Usd.TimeCode(t)),
            UsdGeom.XformCache(Usd.TimeCode(t0)),
            UsdGeom.XformCache(Usd.TimeCode(t1)),
        )
        reader = self._reader
        scene = Scene(id_to_path=dict(self.id_to_path))
        for r in self._renderables:
            prim = self._stage.GetPrimAtPath(r.path)
            if not reader.visible(prim, t):
                continue
            scene.primitives.append(reader.primitive(r, t, t0, t1, caches, t))
        for r in self._light_list:
            prim = self._stage.GetPrimAtPath(r.path)
            if not reader.visible(prim, t):
                continue
            scene.lights.append(reader.light(r, t, caches[0], t))
        return Frame(
            time=t,
            camera=cs.camera,
            scene=scene,
            camera_open=cam0,
            camera_close=cam1,
            settings=cs.settings,
            focus_source=cs.focus_source,
        )

    # ------------------------------------------------------------------------------------
    def validate(self, frames: list[float] | None = None, *, check_textures: bool = True) -> list[str]:
        """Every problem the renderer would meet, one line each (empty: the shot is fine).

        The same problem at several frames is reported once with the frames it occurs at.
        """
        return _guarded(self._file, self._validate, frames, check_textures)

    def _validate(self, frames, check_textures) -> list[str]:
        from pxr import Usd, UsdGeom

        frames = self.frames() if frames is None else frames
        groups: dict[tuple, tuple[ShotProblem, list[float]]] = {}
        other: list[str] = []
        textures: set[str] = set()

        def note(e: BaseException, f: float) -> None:
            if isinstance(e, ShotProblem):
                key = (e.file, e.prim, e.attribute, e.kind)
                if key in groups:
                    if f not in groups[key][1]:
                        groups[key][1].append(f)
                else:
                    groups[key] = (e, [f])
            elif str(e) not in other:
                other.append(str(e))

        def attempt(fn, f, *args):
            try:
                return fn(*args)
            except ShotError as e:
                note(e, f)
            except Exception as e:  # noqa: BLE001 - same boundary as _guarded
                note(
                    ShotError(
                        f"{self._file}: cannot evaluate the shot at frame {f:g}: {type(e).__name__}: {e}"
                    ),
                    f,
                )
            return None

        for f in frames:
            # The camera: collect every problem instead of stopping at the first.
            self._collect = []
            try:
                cs = attempt(self._camera_at, f, f)
                found = self._collect
            finally:
                self._collect = None
            for e in found:
                note(e, f)
            sh = cs.camera.shutter if cs is not None else Shutter()
            t0, t1 = f + sh.open, f + sh.close
            caches = (
                UsdGeom.XformCache(Usd.TimeCode(f)),
                UsdGeom.XformCache(Usd.TimeCode(t0)),
                UsdGeom.XformCache(Usd.TimeCode(t1)),
            )
            for r in self._renderables:
                p = attempt(self._reader.primitive, f, r, f, t0, t1, caches, f)
                if p is None:
                    continue
                m = p.material
                for tex in (
                    m.diffuse_color,
                    m.specular_color,
                    m.emissive_color,
                    m.roughness,
                    m.metallic,
                    m.opacity,
                    m.normal,
                    m.bump,
                ):
                    if tex is not None and hasattr(tex, "path"):
                        textures.add(tex.path)
            for r in self._light_list:
                attempt(self._reader.light, f, r, f, caches[0], f)
        out = []
        for e, fs in groups.values():
            text = e.format(frame_text=frame_list_text(fs)) if e.frame is not None else str(e)
            out.append(text)
        out.extend(other)
        if check_textures:
            out.extend(_check_textures(sorted(textures)))
        if not self.primitives:
            out.append(f"{self._file}: the shot has no renderable prims")
        return out

    def describe(self, frames: list[float] | None = None) -> dict:
        """What ``cinelens shot info`` prints, as plain JSON-ready values."""
        return _guarded(self._file, self._describe, frames)

    def _describe(self, frames) -> dict:
        frames = self.frames() if frames is None else frames
        rows = []
        for f in frames:
            cs = self.camera_at(f)
            lens, shutter = cs.camera.lens, cs.camera.shutter
            rows.append(
                {
                    "frame": f,
                    "focal_length_mm": round(lens.focal_length_mm, 6),
                    "f_stop": round(lens.f_number, 6),
                    "focus_distance_mm": round(lens.focus_distance_mm, 6),
                    "focus_source": cs.focus_source,
                    "shutter_open": shutter.open,
                    "shutter_close": shutter.close,
                    "shutter_angle_deg": round(shutter.angle_deg, 6),
                    "exposure": round(cs.camera.exposure, 6),
                    "fade_amount": round(cs.settings["fade_amount"], 6),
                    "fade_color": list(cs.settings["fade_color"]),
                }
            )
        cam = self.camera_at(frames[0] if frames else self.start).camera
        return {
            "file": str(self.path),
            "doc": self.doc,
            "frame_range": [self.start, self.end],
            "fps": self.fps,
            "time_codes_per_second": self.time_codes_per_second,
            "resolution": list(self.resolution),
            "pixel_aspect": self.pixel_aspect,
            "camera": self.camera_path,
            "render_settings": self.settings_path,
            "meters_per_unit": self.meters_per_unit,
            "gate_mm": [round(cam.filmback.width_mm, 6), round(cam.filmback.height_mm, 6)],
            "prims": [{"path": p, "kind": k, "surface_id": i} for p, k, i in self.primitives],
            "lights": [{"path": p, "type": k, "surface_id": i} for p, k, i in self.lights],
            "warnings": list(self.warnings),
            "frames": rows,
        }


def _tidy(x: float, attr=None) -> float:
    """Undo float32 storage noise (5.599999904632568 -> 5.6) for 32-bit USD attributes."""
    try:
        if attr is not None and str(attr.GetTypeName()) in ("float", "half"):
            return float(str(np.float32(x)))
    except (TypeError, ValueError, OverflowError):
        pass
    return x


def _mm(x: float) -> float:
    """A length after unit conversion, rounded to 12 significant digits (55.00000000000001 -> 55)."""
    return float(f"{x:.12g}") if math.isfinite(x) else x


def _check_textures(paths: list[str]) -> list[str]:
    out = []
    try:
        import OpenImageIO as oiio
    except ImportError:  # pragma: no cover - a dependency
        return out
    for p in paths:
        inp = oiio.ImageInput.open(p)
        if inp is None:
            out.append(f"{_short(p)}: texture cannot be read: {' '.join(oiio.geterror().split())}")
        else:
            inp.close()
    return out


# ----------------------------------------------------------------------------------------
def _guarded(file, fn, *args, **kwargs):
    """Call ``fn``; turn anything USD or numpy throws that is not a cinelens error into a ShotError.

    Malformed shots reach corners of ``pxr`` that raise ``RuntimeError``, ``Boost.Python``
    argument errors, ``TypeError`` ...; the user must see one line naming the file, never a
    traceback.
    """
    try:
        return fn(*args, **kwargs)
    except CinelensError:
        raise
    except (Exception, ArithmeticError) as e:  # noqa: BLE001 - the boundary of the USD layer
        from cinelens.shot._usd import usd_error_text

        msg, loc = usd_error_text(e)
        where = f"{file}:{loc}" if loc else str(file)
        raise ShotError(f"{where}: cannot evaluate the shot: {type(e).__name__}: {msg}") from e


def read_shot(path: str | os.PathLike, camera: str | None = None) -> Shot:
    """Open a USD shot.

    Parameters
    ----------
    path : str or os.PathLike
        A ``.usda`` / ``.usdc`` / ``.usd`` file.
    camera : str, optional
        Prim path of the camera to render, overriding ``UsdRender.Settings`` (``--camera``).

    Returns
    -------
    Shot

    Raises
    ------
    ShotError
        A missing or malformed file or layer, no camera or an ambiguous one, a bad resolution, ...
        in one line naming the file (and ``line:col`` where USD gives them), the prim and the
        attribute. Per-frame problems (lens values, textures) are raised by :meth:`Shot.frame`
        and listed all at once by :meth:`Shot.validate`.
    """
    return _guarded(str(path), _read_shot, path, camera)


def _read_shot(path, camera) -> Shot:
    from pxr import Usd, UsdGeom, UsdRender

    p = Path(path)
    stage = open_stage(p)
    file = str(p)
    root = stage.GetRootLayer()
    warns: list[str] = []

    def problem(detail, prim=None, attr=None, kind=""):
        return ShotProblem(
            detail,
            file=file,
            prim=str(prim.GetPath()) if prim is not None else None,
            attribute=attr.GetName() if attr is not None else None,
            kind=kind,
        )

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
                f"{_short(layer.realPath)}: metersPerUnit {other:g} differs from the shot's {mpu:g}; "
                "USD does not rescale sublayers, so the shot's value is used for all of them"
            )
    tcps = float(stage.GetTimeCodesPerSecond())
    fps = float(stage.GetFramesPerSecond())
    if not (math.isfinite(tcps) and tcps > 0 and math.isfinite(fps) and fps > 0):
        raise ShotError(
            f"{file}: invalid timeCodesPerSecond {tcps:g} / framesPerSecond {fps:g}: expected > 0"
        )

    # -- render settings and camera ------------------------------------------------------------
    settings_prims = [q for q in stage.Traverse() if q.IsA(UsdRender.Settings)]
    settings = None
    sp = stage.GetMetadata("renderSettingsPrimPath") if stage.HasMetadata("renderSettingsPrimPath") else ""
    if sp:
        q = stage.GetPrimAtPath(sp)
        if not q or not q.IsA(UsdRender.Settings):
            raise ShotError(f"{file}: renderSettingsPrimPath <{sp}> is not a RenderSettings prim")
        settings = UsdRender.Settings(q)
    elif len(settings_prims) == 1:
        settings = UsdRender.Settings(settings_prims[0])
    elif len(settings_prims) > 1:
        names = ", ".join(f"<{q.GetPath()}>" for q in settings_prims)
        raise ShotError(
            f"{file}: several RenderSettings prims ({names}) and no renderSettingsPrimPath "
            "stage metadata saying which to use"
        )
    cameras = [q for q in stage.Traverse() if q.IsA(UsdGeom.Camera)]
    cam_path = None
    if camera:
        cq = stage.GetPrimAtPath(camera) if _is_prim_path(camera) else None
        if not cq or not cq.IsA(UsdGeom.Camera):
            listed = ", ".join(str(q.GetPath()) for q in cameras) or "none"
            raise ShotError(f"{file}: --camera {camera}: not a Camera prim (cameras in the shot: {listed})")
        cam_path = str(cq.GetPath())
    elif settings is not None:
        rel = settings.GetCameraRel()
        targets = rel.GetForwardedTargets() if rel else []
        if targets:
            cq = stage.GetPrimAtPath(targets[0])
            if not cq or not cq.IsA(UsdGeom.Camera):
                raise problem(
                    f"camera <{targets[0]}> is not a Camera prim", settings.GetPrim(), rel, "camera"
                )
            cam_path = str(cq.GetPath())
    if cam_path is None:
        if not cameras:
            raise ShotError(f"{file}: no camera: the shot has no UsdGeom.Camera prim")
        if len(cameras) > 1:
            listed = ", ".join(str(q.GetPath()) for q in cameras)
            raise ShotError(
                f"{file}: ambiguous camera: {len(cameras)} cameras ({listed}) and no RenderSettings "
                "camera; pick one with --camera"
            )
        cam_path = str(cameras[0].GetPath())

    # -- frame range --------------------------------------------------------------------------
    cam_prim = stage.GetPrimAtPath(cam_path)
    if stage.HasAuthoredTimeCodeRange():
        start, end = float(stage.GetStartTimeCode()), float(stage.GetEndTimeCode())
    else:
        times = sorted({float(x) for a in cam_prim.GetAttributes() for x in a.GetTimeSamples()})
        start, end = (times[0], times[-1]) if times else (1.0, 1.0)
    if not (math.isfinite(start) and math.isfinite(end)) or end < start:
        raise ShotError(f"{file}: invalid frame range {start:g}-{end:g}: expected start <= end")

    # -- resolution -------------------------------------------------------------------------
    pixel_aspect = 1.0
    policy = "expandAperture"
    dof_off = mb_off = False
    purposes = ("default", "render")
    cam = UsdGeom.Camera(cam_prim)
    if settings is not None:
        ra = settings.GetResolutionAttr()
        res = ra.Get()
        try:
            w_px, h_px = int(res[0]), int(res[1])
        except (TypeError, ValueError, IndexError):
            raise problem(f"invalid resolution {res!r}", settings.GetPrim(), ra, "resolution") from None
        pa = settings.GetPixelAspectRatioAttr()
        pixel_aspect = float(pa.Get()) if pa.Get() is not None else 1.0
        if not (math.isfinite(pixel_aspect) and pixel_aspect > 0):
            raise problem(
                f"invalid pixelAspectRatio {pixel_aspect!r}: expected a number > 0", settings.GetPrim(), pa
            )
        pol = settings.GetAspectRatioConformPolicyAttr().Get()
        policy = str(pol) if pol else policy
        if policy not in CONFORM_POLICIES:
            raise problem(
                f"invalid aspectRatioConformPolicy {policy!r}: expected one of "
                + ", ".join(CONFORM_POLICIES),
                settings.GetPrim(),
                settings.GetAspectRatioConformPolicyAttr(),
            )
        dof_off = (
            bool(settings.GetDisableDepthOfFieldAttr().Get())
            if hasattr(settings, "GetDisableDepthOfFieldAttr")
            else False
        )
        mb_off = bool(settings.GetDisableMotionBlurAttr().Get()) or (
            bool(settings.GetInstantaneousShutterAttr().Get())
            if hasattr(settings, "GetInstantaneousShutterAttr")
            else False
        )
        ip = settings.GetIncludedPurposesAttr().Get()
        if ip:
            purposes = tuple(str(x) for x in ip)
        where = (settings.GetPrim(), ra)
    else:
        hap = cam.GetHorizontalApertureAttr().Get(start)
        vap = cam.GetVerticalApertureAttr().Get(start)
        try:
            aspect = float(hap) / float(vap)
            w_px, h_px = DEFAULT_WIDTH_PX, max(1, round(DEFAULT_WIDTH_PX / aspect))
        except (TypeError, ValueError, ZeroDivisionError, OverflowError):
            w_px, h_px = DEFAULT_WIDTH_PX, DEFAULT_WIDTH_PX
        where = (None, None)
    for side, v in (("width", w_px), ("height", h_px)):
        if not 1 <= v <= MAX_RESOLUTION:
            raise problem(
                f"resolution {w_px}x{h_px}: {side} {v} px is outside 1..{MAX_RESOLUTION}",
                *where,
                kind="resolution",
            )

    # -- what is in the scene -----------------------------------------------------------------
    unsupported: dict[str, list[str]] = {}
    shapes: list[tuple[str, str, str]] = []
    lights: list[tuple[str, str]] = []
    cage_meshes: list[str] = []
    trimmed: list[str] = []
    odd_materials: set[str] = set()
    pred = Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)
    it = iter(Usd.PrimRange(stage.GetPseudoRoot(), pred))
    next(it)  # the pseudo-root
    for q in it:
        tn = str(q.GetTypeName())
        if tn in (
            "Material",
            "Shader",
            "NodeGraph",
            "PointInstancer",
            "RenderSettings",
            "RenderProduct",
            "RenderVar",
        ):
            if tn == "PointInstancer":
                unsupported.setdefault(tn, []).append(str(q.GetPath()))
            it.PruneChildren()
            continue
        if tn in IGNORED_TYPES:
            continue
        if tn in SHAPE_KINDS:
            img = UsdGeom.Imageable(q)
            if str(img.ComputePurpose()) not in purposes:
                continue
            shapes.append((str(q.GetPath()), tn, SHAPE_KINDS[tn]))
            if tn == "Mesh" and UsdGeom.Mesh(q).GetSubdivisionSchemeAttr().Get() != UsdGeom.Tokens.none:
                cage_meshes.append(str(q.GetPath()))
            if tn == "NurbsPatch" and UsdGeom.NurbsPatch(q).GetTrimCurveCountsAttr().HasAuthoredValue():
                trimmed.append(str(q.GetPath()))
            _note_material(q, odd_materials)
        elif tn in LIGHT_TYPES:
            if str(UsdGeom.Imageable(q).ComputePurpose()) not in purposes:
                continue
            lights.append((str(q.GetPath()), tn))
        else:
            unsupported.setdefault(tn or "(untyped)", []).append(str(q.GetPath()))
    if unsupported:
        parts = [
            f"{tn} ({len(ps)}: {', '.join(ps[:3])}{', ...' if len(ps) > 3 else ''})"
            for tn, ps in sorted(unsupported.items())
        ]
        warns.append(f"{file}: unsupported prim types are not rendered: " + "; ".join(parts))
    if cage_meshes:
        warns.append(
            f"{file}: subdivision meshes are rendered as their polygon cage (author "
            f'subdivisionScheme = "none" to silence this): {", ".join(cage_meshes[:5])}'
            + (", ..." if len(cage_meshes) > 5 else "")
        )
    if trimmed:
        warns.append(f"{file}: NurbsPatch trim curves are ignored: {', '.join(trimmed[:5])}")
    if odd_materials:
        warns.append(
            f"{file}: materials without a UsdPreviewSurface surface render as default grey: "
            + ", ".join(sorted(odd_materials))
        )
    unknown = [
        a.GetName()
        for a in cam_prim.GetPropertiesInNamespace("cinelens")
        if a.GetName() not in SETTINGS_BY_NAME and a.GetName() not in OTHER_NAMES
    ]
    if unknown:
        warns.append(
            f"{file}: <{cam_path}>: unknown cinelens attributes ignored: {', '.join(unknown)} "
            f"(known: {', '.join(s.usd_name for s in SETTINGS)}, {', '.join(OTHER_NAMES)})"
        )

    ids = assign_ids([s[0] for s in shapes] + [lg[0] for lg in lights])
    renderables = [Renderable(pth, tn, kind, ids[pth]) for pth, tn, kind in shapes]
    light_list = [Renderable(pth, tn, "light", ids[pth]) for pth, tn in lights]
    doc = root.documentation or ""
    shot = Shot(
        path=p,
        doc=" ".join(doc.split()),
        start=start,
        end=end,
        fps=fps,
        time_codes_per_second=tcps,
        resolution=(w_px, h_px),
        pixel_aspect=pixel_aspect,
        camera_path=cam_path,
        settings_path=str(settings.GetPath()) if settings is not None else None,
        meters_per_unit=mpu,
        id_to_path={i: pth for pth, i in ids.items()},
        path_to_id=dict(ids),
        primitives=[(r.path, r.kind, r.surface_id) for r in renderables],
        lights=[(r.path, r.type_name, r.surface_id) for r in light_list],
        warnings=warns,
        disable_depth_of_field=dof_off,
        disable_motion_blur=mb_off,
        conform_policy=policy,
    )
    shot._stage = stage
    shot._file = file
    shot._renderables = renderables
    shot._light_list = light_list
    shot._reader = SceneReader(stage, file, mpu * 1000.0, tcps, purposes)
    if policy == "adjustPixelAspectRatio":
        hap = cam.GetHorizontalApertureAttr().Get(start) or 1.0
        vap = cam.GetVerticalApertureAttr().Get(start) or 1.0
        shot.pixel_aspect = float(hap) / float(vap) * h_px / w_px
    if warns:
        warnings.warn(ShotWarning(" | ".join(warns)), stacklevel=4)
    return shot


def _is_prim_path(text: str) -> bool:
    from pxr import Sdf

    return (
        bool(text)
        and Sdf.Path.IsValidPathString(text)
        and Sdf.Path(text).IsAbsolutePath()
        and Sdf.Path(text).IsPrimPath()
    )


def _note_material(prim, odd: set[str]) -> None:
    from pxr import UsdShade

    mat, _ = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()
    if not mat:
        return
    src = mat.ComputeSurfaceSource()
    shader = src[0] if src else None
    if not shader or shader.GetIdAttr().Get() != "UsdPreviewSurface":
        odd.add(str(mat.GetPath()))
