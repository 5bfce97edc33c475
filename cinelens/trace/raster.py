"""A frame at another raster size: the same gate, lens and scene, more or fewer pixels (a proxy)."""

from __future__ import annotations

from dataclasses import replace

from cinelens.scene.types import Frame


def resize_frame(frame: Frame, width_px: int, height_px: int) -> Frame:
    """The same frame with its cameras' rasters (at the frame time, shutter open and close) set to
    ``width_px x height_px``."""

    def resized(cam):
        return replace(cam, filmback=replace(cam.filmback, width_px=int(width_px), height_px=int(height_px)))

    return replace(
        frame,
        camera=resized(frame.camera),
        camera_open=resized(frame.camera_open),
        camera_close=resized(frame.camera_close),
    )


def scale_frame(frame: Frame, factor: float) -> Frame:
    """The same frame with the raster scaled by ``factor`` (rounded, at least 1 px a side)."""
    fb = frame.camera.filmback
    return resize_frame(frame, max(1, round(fb.width_px * factor)), max(1, round(fb.height_px * factor)))
