"""The shot loop around :func:`~cinelens.render.frame.render_frame`: which frames to render, and the
shot's summary, contact sheet and animated preview once they are done.

Where the frames run (in process or on a dask cluster) is :mod:`cinelens.farm`'s business; the
CLI calls :func:`plan_frames`, hands the frames to the farm and gives the results to
:func:`finish_shot`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from cinelens.errors import CinelensError, InputError, ShotError
from cinelens.image.preview import animated_preview, contact_sheet
from cinelens.render.frame import load_shot
from cinelens.render.outputs import contact_label, frame_is_complete, frame_paths, render_key, shot_name
from cinelens.render.resume import split_frames
from cinelens.render.types import FrameResult, RenderOptions
from cinelens.shot import parse_frames
from cinelens.shot.frames import frame_text

#: Most frames one ``shot render`` plans (a longer shot renders in parts, with ``--frames``).
MAX_RENDER_FRAMES = 100_000


@dataclass
class ShotRender:
    """The outcome of a whole shot: every frame's result, the total time, the contact sheet and preview."""

    shot: str
    output_dir: str
    frames: list[FrameResult]
    seconds: float
    contact_sheet: str | None = None
    preview: str | None = None
    #: One line per shot-level file (contact sheet, preview) that could not be written.
    errors: list[str] = dataclasses.field(default_factory=list)

    @property
    def failed(self) -> list[FrameResult]:
        return [r for r in self.frames if r.status == "failed"]

    def stage_seconds(self) -> dict[str, float]:
        total: dict[str, float] = {}
        for r in self.frames:
            for k, v in r.seconds.items():
                total[k] = total.get(k, 0.0) + v
        return total

    def as_json(self) -> dict:
        return {
            "shot": self.shot,
            "output_dir": self.output_dir,
            "seconds": round(self.seconds, 3),
            "rendered": sum(r.status == "rendered" for r in self.frames),
            "skipped": sum(r.status == "skipped" for r in self.frames),
            "failed": [{"frame": r.frame, "path": r.paths.get("exr"), "error": r.error} for r in self.failed],
            "stage_seconds": {k: round(v, 3) for k, v in self.stage_seconds().items()},
            "contact_sheet": self.contact_sheet,
            "preview": self.preview,
            "errors": list(self.errors),
            "frames": [dataclasses.asdict(r) for r in self.frames],
        }


def plan_frames(
    shot_path: str, options: RenderOptions, frames_text: str | None, *, resume: bool, overwrite: bool
) -> tuple[list[float], list[float], str]:
    """Which frames to render and which to skip; raise InputError when existing files would be lost.

    Returns ``(to_render, skipped, key)``.
    """
    shot = load_shot(shot_path, options.camera)
    frames = parse_frames(frames_text, start=shot.start, end=shot.end) if frames_text else shot.frames()
    if len(frames) > MAX_RENDER_FRAMES:
        where = (
            f"--frames {frames_text}"
            if frames_text
            else f"{shot_path}: frames {frame_text(shot.start)}-{frame_text(shot.end)}"
        )
        raise InputError(
            f"{where}: {len(frames):,} frames to render; at most {MAX_RENDER_FRAMES:,} frames per render "
            "(render the shot in parts with --frames)"
        )
    key = render_key(shot_path, options)
    name = shot_name(shot_path)
    todo, skipped = split_frames(
        frames,
        lambda f: frame_paths(options.output_dir, name, f)["exr"],
        lambda f: frame_is_complete(frame_paths(options.output_dir, name, f), key),
        resume=resume,
        overwrite=overwrite,
        verb="render",
    )
    _check_some_camera_works(shot, todo)
    return todo, skipped, key


def _check_some_camera_works(shot, todo: list[float]) -> None:
    """One error before the first frame when the camera fails at every frame to render (an f-stop of -5.6
    on the whole shot), instead of a failure per frame. Costs one camera evaluation when the first works."""
    if not todo:
        return
    try:
        shot.camera_at(todo[0])
        return
    except CinelensError as e:
        first = e
    for f in todo[1:]:
        try:
            shot.camera_at(f)
            return  # some frames render: each failure is reported with its frame
        except CinelensError:
            continue
    raise ShotError(f"{' '.join(str(first).split())} (every frame to render fails so: none was rendered)")


def finish_shot(
    shot_path: str, options: RenderOptions, results: list[FrameResult], seconds: float
) -> ShotRender:
    """Write the contact sheet and the animated preview of every finished frame of the shot.

    A sheet or preview that cannot be written (a full disk) is one line in ``errors``; the
    frames stay as they are.
    """
    name = shot_name(shot_path)
    out = ShotRender(str(shot_path), options.output_dir, sorted(results, key=lambda r: r.frame), seconds)
    done = [r for r in out.frames if r.status != "failed"]
    pngs = [frame_paths(options.output_dir, name, r.frame)["png"] for r in done]
    pngs_ok = [(r, p) for r, p in zip(done, pngs, strict=True) if p.is_file()]
    if pngs_ok:
        labels = [contact_label(r) for r, _ in pngs_ok]
        sheet = Path(options.output_dir) / f"{name}.contact.png"
        gif = Path(options.output_dir) / f"{name}.preview.gif"
        fps = float(load_shot(shot_path, options.camera).fps or 24.0)
        frames = [p for _, p in pngs_ok]
        try:
            out.contact_sheet = str(contact_sheet(frames, labels, sheet, title=name))
        except CinelensError as e:
            out.errors.append(" ".join(str(e).split()))
        try:
            out.preview = str(animated_preview(frames, gif, fps=fps))
        except CinelensError as e:
            out.errors.append(" ".join(str(e).split()))
    return out
