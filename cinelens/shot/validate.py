"""``Shot.validate``: every problem the renderer would meet, one line each.

The camera is evaluated with a :class:`~cinelens.shot.problems.ProblemCollector`, so every camera
problem of a frame is found (not only the first); each prim and light is evaluated on its own, so
one bad prim does not hide the next. The same problem at several frames is one line listing the
frames; texture files are opened to check that they can be read.
"""

from __future__ import annotations

import OpenImageIO as oiio
from pxr import Usd, UsdGeom

from cinelens.camera import Shutter
from cinelens.errors import ShotError
from cinelens.image.io import oiio_error
from cinelens.shot.problems import ProblemCollector, ShotProblem, frame_list_text, short_path


class _Findings:
    """Problems grouped by (file, prim, attribute, kind) with the frames they occur at."""

    def __init__(self, file: str):
        self.file = file
        self.groups: dict[tuple, tuple[ShotProblem, list[float]]] = {}
        self.other: list[str] = []

    def note(self, e: BaseException, f: float) -> None:
        if isinstance(e, ShotProblem):
            key = (e.file, e.prim, e.attribute, e.kind)
            if key in self.groups:
                if f not in self.groups[key][1]:
                    self.groups[key][1].append(f)
            else:
                self.groups[key] = (e, [f])
        elif str(e) not in self.other:
            self.other.append(str(e))

    def attempt(self, fn, f: float, *args):
        """``fn(*args)``, or None with what it raised noted at frame ``f``."""
        try:
            return fn(*args)
        except ShotError as e:
            self.note(e, f)
        except Exception as e:  # noqa: BLE001 - the same boundary as shot._usd.guarded
            self.note(
                ShotError(f"{self.file}: cannot evaluate the shot at frame {f:g}: {type(e).__name__}: {e}"),
                f,
            )
        return None

    def lines(self) -> list[str]:
        out = []
        for e, fs in self.groups.values():
            out.append(e.format(frame_text=frame_list_text(fs)) if e.frame is not None else str(e))
        out.extend(self.other)
        return out


def validate_shot(shot, frames=None, *, check_textures: bool = True) -> list[str]:
    """Every problem of ``shot`` (a :class:`~cinelens.shot.Shot`) at ``frames`` (default: all).

    Beyond :data:`~cinelens.shot.frames.CHECK_FRAME_LIMIT` frames, at the frames
    :meth:`Shot.checked_frames` picks.
    """
    frames = shot.checked_frames(frames)
    found = _Findings(str(shot.path))
    textures: set[str] = set()
    for f in frames:
        collector = ProblemCollector()
        cs = found.attempt(shot.camera_eval.camera_at, f, f, f, None, collector)
        for e in collector.problems:
            found.note(e, f)
        sh = cs.camera.shutter if cs is not None else Shutter()
        t0, t1 = f + sh.open, f + sh.close
        caches = (
            UsdGeom.XformCache(Usd.TimeCode(f)),
            UsdGeom.XformCache(Usd.TimeCode(t0)),
            UsdGeom.XformCache(Usd.TimeCode(t1)),
        )
        for r in shot.inventory.shapes:
            p = found.attempt(shot.scene_eval.primitive, f, r, f, t0, t1, caches, f)
            if p is not None:
                textures.update(_texture_paths(p.material))
        for r in shot.inventory.lights:
            found.attempt(shot.scene_eval.light, f, r, f, caches[0], f)
    out = found.lines()
    if check_textures:
        out.extend(_unreadable_textures(sorted(textures)))
    if not shot.primitives:
        out.append(f"{shot.path}: the shot has no renderable prims")
    return out


def _texture_paths(m) -> list[str]:
    """The files of a material's textures."""
    inputs = (m.diffuse_color, m.specular_color, m.emissive_color, m.roughness, m.metallic, m.opacity)
    return [tex.path for tex in (*inputs, m.normal, m.bump) if tex is not None and hasattr(tex, "path")]


def _unreadable_textures(paths: list[str]) -> list[str]:
    out = []
    for p in paths:
        inp = oiio.ImageInput.open(p)
        if inp is None:
            out.append(f"{short_path(p)}: texture cannot be read: {oiio_error()}")
        else:
            inp.close()
    return out
