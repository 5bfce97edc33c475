"""The lens and gate of a file ``cinelens focus`` refocuses: value by value from the options, else a USD
camera at the frame's time, else the file's own cinelens header (``shot render`` and ``trace`` frames
carry it); every missing lens value is named in one error.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import TYPE_CHECKING, Any

from cinelens.camera import FILM_FORMATS, Lens
from cinelens.errors import InputError, OptionError

if TYPE_CHECKING:
    from cinelens.render.focus_job import FocusJob

#: The default gate width, mm (full-frame 35 mm still); the height follows the image's aspect.
DEFAULT_GATE_WIDTH_MM = 36.0
#: USD shots kept in one process (:func:`usd_camera`).
SHOT_CACHE_SIZE = 4

_SHOTS: dict[tuple, Any] = {}
_NAME_FRAME = re.compile(r"(?:^|[._-])(-?\d+)\.[A-Za-z]+\Z")


def usd_camera(path: str, prim: str | None):
    """The shot (read once per process) whose render camera (or ``prim``) gives the lens."""
    from cinelens.shot import read_shot  # pxr: only a command with --camera pays for it

    st = Path(path).stat()
    key = (str(path), prim, st.st_size, st.st_mtime_ns)  # an edited file is read again
    if key not in _SHOTS:
        if len(_SHOTS) >= SHOT_CACHE_SIZE:
            _SHOTS.pop(next(iter(_SHOTS)))
        _SHOTS[key] = read_shot(path, prim, scene=False)  # the camera only: no word on its scene
    return _SHOTS[key]


def split_camera(text: str) -> tuple[str, str | None]:
    """``shot.usda:/World/Camera`` -> ``("shot.usda", "/World/Camera")``; ``shot.usda`` -> ``(…, None)``."""
    s = str(text)
    at = s.rfind(":/")
    if at > 0 and not Path(s).is_file():
        return s[:at], s[at + 1 :]
    return s, None


def frame_in_name(path: str | Path) -> int | None:
    """The frame number a file name ends with: ``beauty.1005.exr`` -> 1005 (``_1005``, ``-1005`` too)."""
    m = _NAME_FRAME.search(Path(path).name)
    return int(m.group(1)) if m else None


def camera_time(shot, frame: float | None, meta: dict, path: str) -> float:
    """The USD time code a file's lens is read at: ``frame`` (a sequence's number), else the file's
    ``cinelens:frame``, else the number its name ends with, else the shot's first frame."""
    t = frame
    if t is None and isinstance(meta.get("frame"), int | float):
        t = meta["frame"]
    if t is None:
        t = frame_in_name(path)
    if t is None:
        t = shot.start
    return float(t)


def parse_gate(text: str, width_px: int, height_px: int) -> tuple[float, float]:
    """``36x24`` (mm), ``36`` (width; height from the image's aspect) or a film-format preset name."""
    t = str(text).strip().lower()
    if t in FILM_FORMATS:
        f = FILM_FORMATS[t]
        w_mm, h_mm = f.width_mm, f.height_mm
    else:
        parts = t.split("x")
        if len(parts) not in (1, 2) or any(p.strip() == "" for p in parts):
            raise OptionError(
                "--gate",
                text,
                "WIDTHxHEIGHT in mm (e.g. 36x24), a width, or a preset: " + ", ".join(FILM_FORMATS),
            )
        w_mm = _number("--gate", parts[0])
        if len(parts) == 1:
            return w_mm, w_mm * height_px / width_px
        h_mm = _number("--gate", parts[1])
    if abs((w_mm / h_mm) / (width_px / height_px) - 1) > 0.01:
        raise OptionError(
            "--gate",
            text,
            f"a gate with the image's aspect ratio {width_px}x{height_px} "
            f"({width_px / height_px:.4g}); give only the width (e.g. --gate {w_mm:g}) to fit it",
        )
    return w_mm, h_mm


def _number(option: str, text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise OptionError(option, text, "a number > 0") from None
    if not (math.isfinite(v) and v > 0):
        raise OptionError(option, text, "a number > 0")
    return v


def lens_from(job: FocusJob, meta: dict, camera, source: str) -> tuple[Lens, dict]:
    """The lens: each value from the job, else the USD camera, else the file; every missing one at once.

    Returns the lens and where each value came from (``{"f_number": "option", ...}``: option, camera, file).
    """
    lens_meta = meta.get("lens") if isinstance(meta.get("lens"), dict) else {}
    given = {
        "focal_length_mm": job.focal_length_mm,
        "f_number": job.f_number,
        "focus_distance_mm": job.focus_distance_mm,
    }
    flags = {"focal_length_mm": "--focal-length", "f_number": "--f-stop", "focus_distance_mm": "--focus"}
    values, sources, missing = {}, {}, []
    for k, v in given.items():
        if v is not None:
            values[k], sources[k] = float(v), "option"
        elif camera is not None:
            values[k], sources[k] = float(getattr(camera.lens, k)), "camera"
        elif isinstance(lens_meta.get(k, meta.get(k)), int | float):
            values[k], sources[k] = float(lens_meta.get(k, meta.get(k))), "file"
        else:
            missing.append(flags[k])
    if missing:
        raise InputError(
            f"{source}: no lens values in the file's header for {', '.join(missing)}: give "
            f"{'them' if len(missing) > 1 else 'it'}, or --camera SHOT.usda[:/path/to/Camera]"
        )
    F, n, U = values["focal_length_mm"], values["f_number"], values["focus_distance_mm"]
    lens = Lens(F, n, U, camera.lens.aperture) if camera is not None else Lens(F, n, U)
    return lens, sources


def gate_from(job: FocusJob, meta: dict, camera, width: int, height: int):
    """(gate width, height, offsets mm, where it came from): --gate, the camera, the file, else 36 mm wide.

    The camera's gate is used whole where its aspect is the image's (within 1%), else its width
    with the height from the image's aspect; the file's (a cinelens frame's) only where it fits.
    """
    if job.gate is not None:
        gw, gh = parse_gate(job.gate, width, height)
        return gw, gh, (0.0, 0.0), "option"
    if camera is not None:
        fb = camera.filmback
        gw = float(fb.width_mm)
        fits = abs((fb.width_mm / fb.height_mm) / (width / height) - 1) <= 0.01
        return gw, float(fb.height_mm) if fits else gw * height / width, (0.0, 0.0), "camera"
    cam_meta = meta.get("camera") if isinstance(meta.get("camera"), dict) else {}
    for gate, off in ((cam_meta.get("filmback_mm"), cam_meta.get("offset_mm")), (meta.get("gate_mm"), None)):
        if isinstance(gate, list) and len(gate) == 2:
            gw, gh = (float(v) for v in gate)
            if gw > 0 and gh > 0 and abs((gw / gh) / (width / height) - 1) <= 0.01:
                return gw, gh, tuple(float(v) for v in (off or (0.0, 0.0))), "file"
    return DEFAULT_GATE_WIDTH_MM, DEFAULT_GATE_WIDTH_MM * height / width, (0.0, 0.0), "default"
