"""The pipeline for one frame and for a whole shot: trace -> focus -> filters -> write.

This is the one place that wires the stages together. ``types`` holds what a render is asked
for and what a frame gives back, ``frame`` the per-frame pipeline (:func:`render_frame`),
``shot`` the shot loop (:func:`plan_frames`, :func:`finish_shot`) and ``outputs`` the files:
frame names and paths, the render key ``--resume`` checks, contact-sheet labels. Where frames
run is :mod:`cinelens.farm`.
"""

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

__all__ = [
    "MAX_OVERSCAN_FRACTION",
    "MAX_RENDER_FRAMES",
    "FrameResult",
    "RenderOptions",
    "ShotRender",
    "contact_label",
    "finish_shot",
    "frame_is_complete",
    "frame_label",
    "frame_paths",
    "load_shot",
    "overscan_px",
    "plan_frames",
    "render_frame",
    "render_key",
    "shot_name",
]
