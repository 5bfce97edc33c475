"""``cinelens focus`` on a frame sequence in one process: patterns, the plan, ``--resume`` keys, one frame.

The input and output are patterns (``beauty.####.exr``, ``beauty.%04d.exr``: :class:`FramePattern`); a
frame number is the USD time code its lens is read at (as ``shot render`` names its frames).
:func:`plan_sequence` says which frames to process (``--resume`` skipping those done with the same
settings, :mod:`.resume`, as ``shot render`` does) and :func:`focus_frame` runs one of them, through
:func:`cinelens.farm.run_frames`, reporting a failure as ``shot render``'s frames do (:mod:`.failure`).
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from cinelens import __version__
from cinelens.errors import ImageReadError, InputError, OptionError
from cinelens.render.failure import frame_error
from cinelens.render.focus_files import focus_file
from cinelens.render.focus_job import FocusJob, FrameOutcome
from cinelens.render.focus_lens import usd_camera
from cinelens.render.resume import finished_exr, key_digest, split_frames

_HASHES = re.compile(r"#+")
_PRINTF = re.compile(r"%(0?)(\d*)d")


@dataclass(frozen=True)
class FramePattern:
    """A frame-numbered path: ``beauty.####.exr`` or ``beauty.%04d.exr`` (``#`` / width = zero padding).

    Attributes
    ----------
    text : str
        The pattern as given.
    head, tail : str
        The path before and after the frame number.
    width : int
        Zero-padded width of the number (numbers with more digits are written as they are).
    """

    text: str
    head: str
    tail: str
    width: int

    @staticmethod
    def parse(text: str) -> FramePattern | None:
        """The pattern in ``text`` (the last ``#`` run or ``%0Nd`` in the file name), or None."""
        s = str(text)
        name_at = len(s) - len(Path(s).name)
        found = [m for m in _HASHES.finditer(s) if m.start() >= name_at]
        found += [m for m in _PRINTF.finditer(s) if m.start() >= name_at]
        if not found:
            return None
        m = max(found, key=lambda m: m.start())
        width = len(m.group(0)) if m.group(0).startswith("#") else int(m.group(2) or 1)
        return FramePattern(s, s[: m.start()], s[m.end() :], width)

    def path(self, frame: int) -> Path:
        """The file of ``frame``: ``beauty.0012.exr``."""
        sign = "-" if frame < 0 else ""
        return Path(f"{self.head}{sign}{abs(int(frame)):0{self.width}d}{self.tail}")

    def existing(self) -> list[int]:
        """The frame numbers of the files on disk that match, in order."""
        folder = Path(self.head).parent
        head = Path(self.head).name
        rx = re.compile(re.escape(head) + r"(-?\d+)" + re.escape(self.tail) + r"\Z")
        if not folder.is_dir():
            return []
        frames = []
        for p in folder.iterdir():
            m = rx.match(p.name)
            if m and len(m.group(1).lstrip("-")) >= self.width and p.is_file():
                frames.append(int(m.group(1)))
        return sorted(set(frames))

    def with_suffix(self, suffix: str) -> FramePattern:
        """The same pattern with another extension (previews: ``.png``)."""
        return FramePattern(
            self.text, self.head, str(Path("x" + self.tail).with_suffix(suffix))[1:], self.width
        )


def sequence_key(job: FocusJob) -> str:
    """A digest of cinelens's version, every pixel-changing option and the camera's USD layers."""
    parts = [__version__, json.dumps(job.pixel_key(), sort_keys=True, default=str)]
    if job.camera:
        from cinelens.shot.digest import shot_digest  # pxr: only a sequence with --camera pays for it

        parts.append(shot_digest(job.camera))
    return key_digest(*parts)


def frame_key(key: str, input_file: Path, frame: int) -> str:
    """The sequence key with this frame's number and its input file's size and modification time."""
    st = input_file.stat()
    return key_digest(f"{key}|{frame}|{st.st_size}|{st.st_mtime_ns}")


def frame_is_done(output: Path, key: str, preview: bool) -> bool:
    """True when ``output`` reads back whole, finite, with this frame's key (and its PNG exists)."""
    if preview and not output.with_suffix(".png").is_file():
        return False
    return finished_exr(output, "focus_key", key) is not None


@dataclass(frozen=True)
class SequencePlan:
    """The frames of a sequence: those to process and those ``--resume`` skips (their keys agree)."""

    todo: list[int]
    skipped: list[int]
    key: str


def plan_sequence(
    input_pattern: FramePattern,
    output_pattern: FramePattern,
    job: FocusJob,
    frames: list[int] | None,
    *,
    resume: bool,
    overwrite: bool,
) -> SequencePlan:
    """Which frames to process: ``frames`` (``--frames``) or every input file on disk.

    Raises
    ------
    InputError
        No input frame; a named frame whose file is missing; output files that exist without
        ``--resume`` / ``--overwrite``; a ``--camera`` shot that cannot be read (ShotError).
    """
    if frames is None:
        frames = input_pattern.existing()
        if not frames:
            raise InputError(f"{input_pattern.text}: no file matches the pattern")
    else:
        missing = [f for f in frames if not input_pattern.path(f).is_file()]
        if missing:
            more = f" and {len(missing) - 1} other frame(s)" if len(missing) > 1 else ""
            raise ImageReadError(f"{input_pattern.path(missing[0])}: no such file (--frames){more}")
    if input_pattern.head == output_pattern.head and input_pattern.tail == output_pattern.tail:
        raise OptionError("-o/--output", output_pattern.text, "a pattern other than the input's")
    if job.camera:  # a shot that cannot be read is one line now, not one failure per frame
        usd_camera(job.camera, job.camera_prim)
    key = sequence_key(job)
    todo, skipped = split_frames(
        frames,
        output_pattern.path,
        lambda f: frame_is_done(
            output_pattern.path(f), frame_key(key, input_pattern.path(f), f), job.preview
        ),
        resume=resume,
        overwrite=overwrite,
        verb="process",
    )
    return SequencePlan(todo, skipped, key)


def focus_frame(
    frame: int,
    patterns: tuple[str, str],
    job: FocusJob,
    key: str,
    progress: Callable[[float, str], None] | None = None,
) -> FrameOutcome:
    """One frame of a sequence (``farm.run_frames``'s function); never raises for a bad frame.

    Parameters
    ----------
    frame : int
        The frame number: in the file names, and the USD time code of the camera's lens.
    patterns : (str, str)
        The input and output patterns.
    job : FocusJob
    key : str
        :func:`sequence_key`; the frame's own key (:func:`frame_key`) goes into its metadata.
    progress : callable, optional
        ``progress(frame, stage)`` as each stage starts.

    Returns
    -------
    FrameOutcome
        "done", or "failed" with a one-line error (KeyboardInterrupt still propagates; no partial
        file is left, the writes being atomic).
    """
    src = FramePattern.parse(patterns[0]).path(frame)
    dst = FramePattern.parse(patterns[1]).path(frame)
    try:
        out = focus_file(
            src,
            dst,
            job,
            frame=frame,
            extra_metadata={"focus_key": frame_key(key, src, frame), "complete": 1},
            progress=(lambda s: progress(frame, s)) if progress else None,
        )
        out.frame = frame
        return out
    except Exception as e:  # one line, and on with the other frames (KeyboardInterrupt propagates)
        error, internal = frame_error(e, f"{src}, frame {frame}")
        return FrameOutcome(frame, "failed", {"exr": str(dst)}, error, internal=internal)
