"""``Shot.describe``: what ``cinelens shot info`` prints, as plain JSON-ready values."""

from __future__ import annotations

from cinelens.scene.settings import SETTINGS
from cinelens.shot.frames import TABLE_FRAME_LIMIT


def authored_settings(shot) -> list:
    """The :data:`~cinelens.scene.settings.SETTINGS` rows the shot's camera authors, in table order."""
    prim = shot.camera_eval.prim
    rows = []
    for s in SETTINGS:
        attr = prim.GetAttribute(s.usd_name)
        if attr and attr.HasAuthoredValue():
            rows.append(s)
    return rows


def _json_value(v):
    return list(v) if isinstance(v, tuple) else v


def describe_shot(shot, frames=None) -> dict:
    """The shot (a :class:`~cinelens.shot.Shot`) and its lens at ``frames`` (default: all).

    A range longer than :data:`~cinelens.shot.frames.TABLE_FRAME_LIMIT` is tabulated at the frames
    :meth:`Shot.checked_frames` picks (``frames_listed`` says of how many).

    Returns
    -------
    dict
        ``file``, ``doc``, ``frame_range``, ``fps``, ``time_codes_per_second``, ``resolution``,
        ``pixel_aspect``, ``camera``, ``render_settings``, ``meters_per_unit``, ``gate_mm``,
        ``prims``, ``lights``, ``warnings``, ``frame_count`` (frames in the shot), ``frames_listed``
        (frames asked for) and ``frames`` (one row per tabulated frame: focal length, f-stop, focus
        distance and its source, shutter, exposure, fade, and ``settings``: the ``cinelens:``
        attributes the camera authors, ``{usd name: value at that frame}``); ``settings`` lists
        those attributes' names.
    """
    authored = authored_settings(shot)
    frames = shot.frames() if frames is None else frames
    listed = len(frames)
    frames = shot.checked_frames(frames, TABLE_FRAME_LIMIT)
    rows = []
    for f in frames:
        cs = shot.camera_at(f)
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
                "fade_amount": round(cs.settings.fade_amount, 6),
                "fade_color": list(cs.settings.fade_color),
                "settings": {a.usd_name: _json_value(cs.settings[a.key]) for a in authored},
            }
        )
    cam = shot.camera_at(frames[0] if frames else shot.start).camera
    return {
        "file": str(shot.path),
        "doc": shot.doc,
        "frame_range": [shot.start, shot.end],
        "frame_count": len(shot.frames()),
        "frames_listed": listed,
        "fps": shot.fps,
        "time_codes_per_second": shot.time_codes_per_second,
        "resolution": list(shot.resolution),
        "pixel_aspect": shot.pixel_aspect,
        "camera": shot.camera_path,
        "render_settings": shot.settings_path,
        "meters_per_unit": shot.meters_per_unit,
        "gate_mm": [round(cam.filmback.width_mm, 6), round(cam.filmback.height_mm, 6)],
        "prims": [{"path": p, "kind": k, "surface_id": i} for p, k, i in shot.primitives],
        "lights": [{"path": p, "type": k, "surface_id": i} for p, k, i in shot.lights],
        "warnings": list(shot.warnings),
        "settings": [a.usd_name for a in authored],
        "frames": rows,
    }
