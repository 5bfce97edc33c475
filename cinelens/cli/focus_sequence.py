"""``cinelens focus 'beauty.####.exr' -o 'out/beauty.####.exr'``: a whole sequence in one process.

The frames are planned (:func:`~cinelens.render.focus_sequence.plan_sequence`: ``--frames`` or every file on
disk, ``--resume`` skipping frames done with the same settings), run through
:func:`cinelens.farm.run_frames` (in process, or ``--workers`` / ``--scheduler`` on dask) with
``shot render``'s progress bar, and summed up: the steady-state time per frame beside the first.
"""

from __future__ import annotations

import shlex
import sys
import time

import typer

from cinelens import farm
from cinelens.cli._common import given_options, print_result
from cinelens.cli.app import failure_line
from cinelens.cli.render import FramesFailed, check_output_folder, with_progress
from cinelens.errors import OptionError


def _frame_numbers(text: str) -> list[int]:
    from cinelens.shot.frames import parse_frames

    listed = parse_frames(text)
    if not all(float(f).is_integer() for f in listed):
        raise OptionError("--frames", text, "whole frame numbers (the numbers in the file names)")
    return [int(f) for f in listed]


def run_sequence(
    ctx,
    in_pattern,
    out_pattern,
    job,
    frames_text,
    resume,
    overwrite,
    workers,
    scheduler,
    quiet,
    as_json=False,
):
    """Plan, run and sum up a sequence; :class:`FramesFailed` (exit 2, 1 for a bug) if frames failed."""
    from pathlib import Path

    from cinelens.render.focus_sequence import focus_frame, plan_sequence
    from cinelens.shot.frames import format_frames

    if resume and overwrite:
        raise OptionError("--resume", "with --overwrite", "one of --resume or --overwrite, not both")
    farm.check_local_workers(workers)
    frames = _frame_numbers(frames_text) if frames_text is not None else None
    out_dir = Path(out_pattern.head).parent
    check_output_folder(out_dir, "-o/--output")
    plan = plan_sequence(in_pattern, out_pattern, job, frames, resume=resume, overwrite=overwrite)
    address = farm.scheduler_address(scheduler)
    patterns = (in_pattern.text, out_pattern.text)
    results = []
    lines: list[str] = []

    def report(r) -> None:
        results.append(r)
        if r.line and r.line not in lines:
            lines.append(r.line)
        if r.status == "failed":
            where = r.paths.get("exr") or f"frame {r.frame:g}"
            what = r.error.removeprefix(f"{where}: ")
            typer.echo(failure_line(f"{where} (frame {r.frame:g}): {what}"), err=True)

    run = farm.FarmRun(address, workers, report=farm.FarmReport())
    task_patterns, task_job = patterns, job
    if run.on_cluster:  # workers run in folders of their own: every path they get is absolute
        from cinelens.cli._farm import focus_sequence_job

        task_patterns, task_job, run.job = focus_sequence_job(patterns, job)
    t0 = time.perf_counter()
    if quiet or as_json or not sys.stderr.isatty():
        run.frames(focus_frame, plan.todo, task_patterns, task_job, plan.key, on_result=report)
    else:
        with_progress(focus_frame, plan.todo, (task_patterns, task_job, plan.key), run, report)
    seconds = time.perf_counter() - t0
    done = sorted((r for r in results if r.status == "done"), key=lambda r: r.frame)
    failed = sorted(r.frame for r in results if r.status == "failed")
    text = _summary(in_pattern.text, out_pattern.text, done, plan.skipped, failed, seconds, workers)
    if not (quiet or as_json):
        for line in lines:
            typer.echo(f"cinelens: {line}")
    if as_json or not quiet:
        result = _result(in_pattern.text, out_pattern.text, done, plan.skipped, failed, lines)
        if run.on_cluster:
            result["farm"] = run.report.as_json()
        print_result(as_json, "\n".join([text, *run.report.lines()]), result)
    if failed:
        again = shlex.join(
            [
                *_command(ctx),
                in_pattern.text,
                "-o",
                out_pattern.text,
                "--frames",
                format_frames(failed),
                "--resume",
            ]
        )
        raise FramesFailed(
            f"{len(failed)} of {len(plan.todo) + len(plan.skipped)} frames failed: {format_frames(failed)}; "
            f"to process them again: {again}",
            internal=any(r.internal for r in results if r.status == "failed"),
        )


def _summary(src, dst, done, skipped, failed, seconds, workers) -> str:
    """``focus: 10 frames of a.####.exr (10 done, 0 skipped, 0 failed) in 4.1 s; ... -> out``."""
    text = (
        f"focus: {len(done) + len(skipped) + len(failed)} frames of {src} ({len(done)} done, "
        f"{len(skipped)} skipped, {len(failed)} failed) in {seconds:.2f} s"
    )
    if done:
        per = [r.summary["seconds"] for r in done]
        text += f"; per frame: first {per[0]:.2f} s"
        if len(per) > 1:
            steady = sum(per[1:]) / (len(per) - 1)
            text += f", then {steady:.2f} s"
        if workers == 0:
            reused = sum(bool(r.summary.get("bank_reused")) for r in done)
            text += f"; PSF banks reused for {reused} of {len(done)} frames"
    return text + f" -> {dst}"


def _result(src, dst, done, skipped, failed, lines) -> dict:
    """What ``--json`` prints for a sequence: the patterns, each frame's outputs, lens and seconds."""
    per = [r.summary["seconds"] for r in done]
    return {
        "command": "focus",
        "input": src,
        "outputs": {"frames": dst},
        "done": [r.frame for r in done],
        "skipped": list(skipped),
        "failed": list(failed),
        "chosen": lines,
        "first_frame_seconds": per[0] if per else None,
        "steady_frame_seconds": round(sum(per[1:]) / (len(per) - 1), 4) if len(per) > 1 else None,
        "frames": [
            {
                "frame": r.frame,
                "outputs": r.paths,
                "focal_length_mm": r.summary["focal_length_mm"],
                "f_stop": r.summary["f_number"],
                "focus_distance_mm": r.summary["focus_distance_mm"],
                "psf_tables": r.summary["psf_tables"],
                "bank_reused": r.summary["bank_reused"],
                "seconds": r.summary["seconds"],
            }
            for r in done
        ],
    }


def _command(ctx) -> list[str]:
    """``cinelens focus`` and the options given on the command line (not the input, output, frames)."""
    skip = {"input", "output", "frames", "resume", "overwrite", "quiet", "as_json"}
    return ["cinelens", "focus", *given_options(ctx, skip)]
