"""What ``shot render`` and a ``focus`` sequence send to a farm: paths made absolute, the files to check.

A worker runs in a folder of its own, often on another machine: every path a task carries is named
absolutely by the client (the shot, its output folder, the input and output patterns, a ``--camera`` shot,
the PSF cache folder), and the files every frame reads are listed for each worker to check
(:class:`cinelens.farm.FarmJob`). Run in this process, nothing changes.
"""

from __future__ import annotations

import dataclasses
import os

from cinelens import farm
from cinelens.cache_limit import CACHE_DIR_ENV, CACHE_MAX_ENV


def cache_env() -> dict[str, str]:
    """The PSF cache folder (absolute) and its bound as this client has them set, for every worker."""
    env = {}
    if os.environ.get(CACHE_DIR_ENV):
        env[CACHE_DIR_ENV] = farm.absolute(os.environ[CACHE_DIR_ENV])
    if os.environ.get(CACHE_MAX_ENV):
        env[CACHE_MAX_ENV] = os.environ[CACHE_MAX_ENV]
    return env


def shot_render_job(shot: str, options):
    """``(shot, options, FarmJob)`` for ``shot render`` on a farm: the shot and output folder absolute."""
    from cinelens.farm.shared import shot_files
    from cinelens.render import FrameResult, frame_paths, shot_name

    shot = farm.absolute(shot)
    options = dataclasses.replace(options, output_dir=farm.absolute(options.output_dir))
    name = shot_name(shot)

    def failed(frame: float, message: str, internal: bool) -> FrameResult:
        exr = str(frame_paths(options.output_dir, name, frame)["exr"])
        return FrameResult(frame, "failed", paths={"exr": exr}, error=message, internal=internal)

    return shot, options, farm.FarmJob(failed, files=shot_files(shot), env=cache_env())


def focus_sequence_job(patterns: tuple[str, str], job):
    """``(patterns, job, FarmJob)`` for a ``focus`` sequence on a farm: patterns, camera, cache absolute."""
    from cinelens.farm.shared import shot_files
    from cinelens.render.focus_job import FrameOutcome
    from cinelens.render.focus_sequence import FramePattern

    patterns = (farm.absolute(patterns[0]), farm.absolute(patterns[1]))
    changes = {}
    if job.camera:
        changes["camera"] = farm.absolute(job.camera)
    if job.cache_dir:
        changes["cache_dir"] = farm.absolute(job.cache_dir)
    job = dataclasses.replace(job, **changes)
    src, dst = FramePattern.parse(patterns[0]), FramePattern.parse(patterns[1])

    def failed(frame: float, message: str, internal: bool) -> FrameOutcome:
        return FrameOutcome(
            int(frame), "failed", {"exr": str(dst.path(int(frame)))}, message, internal=internal
        )

    files = shot_files(job.camera) if job.camera else []
    return (
        patterns,
        job,
        farm.FarmJob(failed, files=files, frame_files=lambda f: [str(src.path(int(f)))], env=cache_env()),
    )
