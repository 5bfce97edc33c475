"""``read_shot(path) -> Shot``: a USD shot's frame range, render camera and scene at any time.

Standard USD first: the render camera and resolution come from ``UsdRender.Settings``
(:mod:`~cinelens.shot.render_setup`), the lens from ``UsdGeom.Camera``, every attribute animatable
(:mod:`~cinelens.shot.camera_eval`), the scene from ``UsdGeom`` gprims, ``UsdShade``
``UsdPreviewSurface`` materials and ``UsdLux`` lights (:mod:`~cinelens.shot.scene_eval`).
cinelens adds ``cinelens:`` camera attributes only where USD has none
(:mod:`cinelens.scene.settings`). Units: :mod:`cinelens.shot.stage`.
"""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path

from pxr import Usd, UsdGeom

from cinelens.camera import Shutter
from cinelens.errors import ShotError
from cinelens.scene.settings import ShotSettings
from cinelens.scene.types import Frame, Scene
from cinelens.shot._usd import guarded, open_stage
from cinelens.shot.camera_eval import CameraEvaluator, CameraSample
from cinelens.shot.describe import describe_shot
from cinelens.shot.frames import CHECK_FRAME_LIMIT, FrameRange, checked_frames
from cinelens.shot.inventory import Inventory, take_inventory
from cinelens.shot.problems import ProblemBuilder
from cinelens.shot.render_setup import raster, render_camera, render_settings
from cinelens.shot.scene_eval import SceneReader
from cinelens.shot.stage import authored_times, check_frame_step, frame_range, mm_per_unit, read_stage_info
from cinelens.shot.validate import validate_shot
from cinelens.shot.values import AttributeReader


class ShotWarning(UserWarning):
    """Something in a shot that cinelens does not render (reported once per shot)."""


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
    disable_depth_of_field, disable_motion_blur : bool
        ``UsdRender.Settings`` switches (a pinhole; a closed shutter).
    conform_policy : str
        ``aspectRatioConformPolicy``.
    camera_eval : CameraEvaluator
        Evaluates the render camera (:meth:`camera_at`).
    scene_eval : SceneReader
        Evaluates the prims and lights of :attr:`inventory`.
    inventory : Inventory
        The renderable prims found at read time.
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
    camera_eval: CameraEvaluator | None = field(default=None, repr=False, compare=False)
    scene_eval: SceneReader | None = field(default=None, repr=False, compare=False)
    inventory: Inventory = field(default_factory=Inventory, repr=False, compare=False)

    @property
    def mm_per_unit(self) -> float:
        """Millimetres per scene unit."""
        return mm_per_unit(self.meters_per_unit)

    @property
    def frame_step(self) -> float:
        """Time codes between two frames (1 when time codes are frames)."""
        return self.time_codes_per_second / self.fps if self.fps > 0 else 1.0

    def frames(self) -> FrameRange:
        """Every frame time of the shot, start to end: a lazy, sized, indexable range."""
        return FrameRange.spanning(self.start, self.end, self.frame_step)

    def checked_frames(self, frames=None, limit: int = CHECK_FRAME_LIMIT) -> list[float]:
        """The frames ``shot info`` and ``shot validate`` evaluate among ``frames`` (default: all).

        Every frame up to ``limit``; beyond it the first, the last, the frame of every authored
        time sample, then evenly spaced frames, ``limit`` in all
        (:func:`~cinelens.shot.frames.checked_frames`).
        """
        frames = self.frames() if frames is None else frames
        if len(frames) <= limit:
            return list(frames)
        keys = guarded(str(self.path), authored_times, self.camera_eval.stage, self.start, self.end)
        return checked_frames(frames, keys, limit)

    def settings_at(self, t: float, frame: float | None = None) -> ShotSettings:
        """The camera's ``cinelens:`` settings at time t (defaults where not authored)."""
        return self.camera_eval.settings_at(t, frame)

    def camera_at(self, t: float, frame: float | None = None, shutter: Shutter | None = None) -> CameraSample:
        """The render camera at time code ``t``; see :meth:`CameraEvaluator.camera_at`."""
        return guarded(str(self.path), self.camera_eval.camera_at, t, frame, shutter)

    def frame(self, t: float) -> Frame:
        """The shot at time code ``t``: camera (also at shutter open / close), scene and settings.

        Raises
        ------
        ShotError
            Naming the file, prim, attribute and frame of the first problem found.
        """
        return guarded(str(self.path), self._frame, t)

    def _frame(self, t: float) -> Frame:
        t = float(t)
        if not math.isfinite(t):
            raise ShotError(f"{self.path}: invalid frame time {t!r}")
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
        reader = self.scene_eval
        scene = Scene(id_to_path=dict(self.id_to_path))
        for r in self.inventory.shapes:
            if reader.visible(r, t):
                scene.primitives.append(reader.primitive(r, t, t0, t1, caches, t))
        for r in self.inventory.lights:
            if reader.visible(r, t):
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

    def validate(self, frames=None, *, check_textures: bool = True) -> list[str]:
        """Every problem the renderer would meet, one line each (empty: the shot is fine).

        The same problem at several frames is reported once with the frames it occurs at.
        """
        return guarded(str(self.path), validate_shot, self, frames, check_textures=check_textures)

    def describe(self, frames=None) -> dict:
        """What ``cinelens shot info`` prints, as plain JSON-ready values."""
        return guarded(str(self.path), describe_shot, self, frames)


def read_shot(path: str | os.PathLike, camera: str | None = None, *, scene: bool = True) -> Shot:
    """Open a USD shot.

    Parameters
    ----------
    path : str or os.PathLike
        A ``.usda`` / ``.usdc`` / ``.usd`` file.
    camera : str, optional
        Prim path of the camera to render, overriding ``UsdRender.Settings`` (``--camera``).
    scene : bool
        False for a reader of the camera alone (``focus --camera``): the prims and lights are not
        inventoried (the shot has none), so nothing is said about ones that would not render.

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
    return guarded(str(path), _read_shot, path, camera, scene)


def _read_shot(path, camera, scene: bool = True) -> Shot:
    p = Path(path)
    stage = open_stage(p)
    file = str(p)
    problem = ProblemBuilder(file)
    info = read_stage_info(stage, file)
    settings = render_settings(stage, file)
    cam_path = render_camera(stage, settings, camera, problem)
    cam_prim = stage.GetPrimAtPath(cam_path)
    start, end = frame_range(stage, cam_prim, file)
    check_frame_step(start, end, info.fps, info.time_codes_per_second, file)
    ras = raster(settings, UsdGeom.Camera(cam_prim), start, problem)
    inventory = take_inventory(stage, cam_prim, ras.purposes, file) if scene else Inventory()
    warns = [*info.warnings, *inventory.warnings]
    ids = inventory.path_to_id
    shot = Shot(
        path=p,
        doc=info.doc,
        start=start,
        end=end,
        fps=info.fps,
        time_codes_per_second=info.time_codes_per_second,
        resolution=ras.resolution,
        pixel_aspect=ras.pixel_aspect,
        camera_path=cam_path,
        settings_path=str(settings.GetPath()) if settings is not None else None,
        meters_per_unit=info.meters_per_unit,
        id_to_path={i: pth for pth, i in ids.items()},
        path_to_id=dict(ids),
        primitives=[(r.path, r.kind, r.surface_id) for r in inventory.shapes],
        lights=[(r.path, r.type_name, r.surface_id) for r in inventory.lights],
        warnings=warns,
        disable_depth_of_field=ras.disable_depth_of_field,
        disable_motion_blur=ras.disable_motion_blur,
        conform_policy=ras.conform_policy,
        camera_eval=CameraEvaluator(stage, cam_path, info.mm_per_unit, ras, problem),
        scene_eval=SceneReader(stage, AttributeReader(problem), info.mm_per_unit, info.time_codes_per_second),
        inventory=inventory,
    )
    if warns:
        warnings.warn(ShotWarning(" | ".join(warns)), stacklevel=4)
    return shot
