"""The pipelines for a frame and for a whole shot (trace -> focus -> filters -> write), and ``cinelens
focus``'s pipeline for files (read -> samples -> focus -> write).

This is the one place that wires the stages together. ``types`` holds what a render is asked
for and what a frame gives back, ``frame`` the per-frame pipeline (:func:`render_frame`),
``shot`` the shot loop (:func:`plan_frames`, :func:`finish_shot`) and ``outputs`` the files:
frame names and paths, the render key ``--resume`` checks, contact-sheet labels. ``focus_files``
refocuses one file (:func:`focus_file`) and ``focus_sequence`` a frame sequence
(:func:`plan_sequence`, :func:`focus_frame`). Both loops share ``stopwatch`` (seconds per stage),
``failure`` (a failed frame's one line) and ``resume`` (keys, finished frames, what to skip).
Where frames run is :mod:`cinelens.farm`.
"""

from typing import TYPE_CHECKING

from cinelens._lazy import lazy_exports

#: Where each public name lives. They are imported on first use (PEP 562): ``cinelens focus`` imports
#: the file pipeline without the tracer, the filters and pxr that the shot loop needs.
_NAMES = {
    "MAX_OVERSCAN_FRACTION": "frame",
    "load_shot": "frame",
    "overscan_px": "frame",
    "render_frame": "frame",
    "contact_label": "outputs",
    "frame_is_complete": "outputs",
    "frame_label": "outputs",
    "frame_paths": "outputs",
    "render_key": "outputs",
    "shot_name": "outputs",
    "MAX_RENDER_FRAMES": "shot",
    "ShotRender": "shot",
    "finish_shot": "shot",
    "plan_frames": "shot",
    "FrameResult": "types",
    "RenderOptions": "types",
    "focus_file": "focus_files",
    "FocusJob": "focus_job",
    "FrameOutcome": "focus_job",
    "FramePattern": "focus_sequence",
    "focus_frame": "focus_sequence",
    "plan_sequence": "focus_sequence",
}

if TYPE_CHECKING:
    from cinelens.render.focus_files import focus_file
    from cinelens.render.focus_job import FocusJob, FrameOutcome
    from cinelens.render.focus_sequence import FramePattern, focus_frame, plan_sequence
    from cinelens.render.frame import MAX_OVERSCAN_FRACTION, load_shot, overscan_px, render_frame
    from cinelens.render.outputs import (
        contact_label,
        frame_is_complete,
        frame_label,
        frame_paths,
        render_key,
        shot_name,
    )
    from cinelens.render.shot import MAX_RENDER_FRAMES, ShotRender, finish_shot, plan_frames
    from cinelens.render.types import FrameResult, RenderOptions


__getattr__, __dir__ = lazy_exports(__name__, _NAMES)


__all__ = [
    "MAX_OVERSCAN_FRACTION",
    "MAX_RENDER_FRAMES",
    "FocusJob",
    "FramePattern",
    "FrameOutcome",
    "FrameResult",
    "RenderOptions",
    "ShotRender",
    "contact_label",
    "finish_shot",
    "focus_file",
    "focus_frame",
    "frame_is_complete",
    "frame_label",
    "frame_paths",
    "load_shot",
    "overscan_px",
    "plan_frames",
    "plan_sequence",
    "render_frame",
    "render_key",
    "shot_name",
]
