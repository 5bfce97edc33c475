"""Where frames run: in this process (the default), or on a dask.distributed cluster.

Frames are independent, so the farm is a map: each task is one call of a picklable, importable
function (:func:`cinelens.render.render_frame`) that writes its own files into the shared output
folder and returns a small result. Results come back as they finish; the caller's ``on_result`` sees
each one (progress, summary). Dask is optional (``pip install cinelens[farm]``).

On a cluster the caller names what the frames read and write absolutely (:class:`FarmJob`); each task
checks on its worker that the software and the files are the client's (:mod:`.task`, :mod:`.shared`),
and a frame counts as done only when the client itself reads its files back. :class:`FarmReport` says
which workers rendered what, and which could not see the shared storage.
"""

from __future__ import annotations

import os
import time
import uuid
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from cinelens.errors import InputError
from cinelens.farm.cluster import (
    SCHEDULER_ENV,
    check_local_workers,
    dask_client,
    local_worker_limit,
    scheduler_address,
)
from cinelens.farm.shared import SharedFile, SharedStorageError, absolute, describe, frame_files_missing
from cinelens.farm.task import (
    SoftwareMismatch,
    TaskSpec,
    mismatch_line,
    run_task,
    software_versions,
    version_difference,
)

__all__ = [
    "SCHEDULER_ENV",
    "WAIT_ENV",
    "FarmJob",
    "FarmReport",
    "FarmRun",
    "SharedFile",
    "absolute",
    "check_local_workers",
    "dask_client",
    "local_worker_limit",
    "run_frames",
    "scheduler_address",
]

#: Seconds the client waits while no worker is connected before it fails the frames left (default 300).
WAIT_ENV = "CINELENS_FARM_WAIT"
DEFAULT_WAIT_S = 300.0


@dataclass(frozen=True)
class FarmJob:
    """What a run's frames read, for the client to check on every worker, and how a frame fails.

    Attributes
    ----------
    failed : callable
        ``failed(frame, message, internal)`` -> the caller's result for a frame that failed on the farm.
    files : list of str
        Absolute paths every frame reads (the shot, its layers and assets).
    frame_files : callable, optional
        ``frame_files(frame)`` -> absolute paths that frame alone reads (a sequence's input frame).
    env : dict
        Environment variables each task runs with (absolute paths: the PSF cache folder, its bound).
    """

    failed: Callable[[float, str, bool], Any]
    files: list[str] = field(default_factory=list)
    frame_files: Callable[[float], list[str]] | None = None
    env: dict[str, str] = field(default_factory=dict)


@dataclass
class FarmReport:
    """Which worker rendered which frames, and which workers could not see the shared storage."""

    frames_by_worker: dict[str, list[float]] = field(default_factory=dict)
    #: worker address -> the first path it could not see as the client does
    blind: dict[str, str] = field(default_factory=dict)

    def lines(self) -> list[str]:
        """The summary's farm lines (none when nothing ran on a cluster)."""
        out = []
        if self.frames_by_worker:
            each = ", ".join(f"{w}: {len(f)}" for w, f in sorted(self.frames_by_worker.items()))
            out.append(f"farm: frames by worker: {each}")
        if self.blind:
            each = "; ".join(f"{w} ({p})" for w, p in sorted(self.blind.items()))
            out.append(f"farm: workers that could not see the shared storage: {each}")
        return out

    def as_json(self) -> dict:
        return {"frames_by_worker": self.frames_by_worker, "could_not_see_shared_storage": self.blind}


@dataclass
class FarmRun:
    """Where frames run: on the scheduler ``address``, else on ``workers`` local processes, else here."""

    address: str | None
    workers: int
    job: FarmJob | None = None
    report: FarmReport | None = None

    @property
    def on_cluster(self) -> bool:
        return bool(self.address or self.workers > 0)

    def frames(self, fn: Callable[..., Any], frames: Iterable[float], *args: Any, **kw: Any) -> list[Any]:
        """:func:`run_frames` with this run's place, job and report."""
        return run_frames(
            fn,
            frames,
            *args,
            scheduler=self.address,
            workers=self.workers,
            job=self.job,
            report=self.report,
            **kw,
        )


def run_frames(
    fn: Callable[..., Any],
    frames: Iterable[float],
    *args: Any,
    scheduler: str | None = None,
    workers: int = 0,
    on_result: Callable[[Any], None] | None = None,
    on_start: Callable[[float], None] | None = None,
    job: FarmJob | None = None,
    report: FarmReport | None = None,
) -> list[Any]:
    """Call ``fn(frame, *args)`` for every frame; return the results in frame order.

    Parameters
    ----------
    fn : callable
        Module-level function (dask ships it by reference); it returns a result with ``frame``, ``status``
        and ``paths`` (the files written) and never raises for a bad frame.
    frames : iterable of float
    scheduler : str, optional
        Address of an existing dask scheduler (``tcp://host:port``).
    workers : int
        With no scheduler: 0 runs in this process; N > 0 starts a local cluster of N processes.
    on_result : callable, optional
        Called with each result as it arrives (in completion order).
    on_start : callable, optional
        Called with a frame just before it starts (in-process only).
    job : FarmJob
        Needed on a cluster: the files to check on each worker and how a frame fails there.
    report : FarmReport, optional
        Filled in on a cluster.
    """
    frames = list(frames)
    results: dict[float, Any] = {}
    if not scheduler and workers <= 0:
        for f in frames:
            if on_start:
                on_start(f)
            results[f] = fn(f, *args)
            if on_result:
                on_result(results[f])
        return [results[f] for f in frames]
    if job is None:
        raise TypeError("run_frames on a cluster needs a FarmJob")
    report = report if report is not None else FarmReport()
    spec = TaskSpec(software_versions(), describe(job.files), dict(job.env))
    per_frame = {f: describe(job.frame_files(f)) if job.frame_files else () for f in frames}

    def land(frame: float, result: Any) -> None:
        results[frame] = result
        if on_result:
            on_result(result)

    run = uuid.uuid4().hex[:12]  # the tasks' keys: unique to this run, on a scheduler many clients share
    with dask_client(scheduler, workers) as client:
        _check_workers_software(client, spec.versions)
        futures = {
            client.submit(
                run_task,
                fn,
                f,
                spec,
                per_frame[f],
                *args,
                pure=False,
                key=f"cinelens-frame-{f:g}-{run}",
            ): f
            for f in frames
        }
        _collect(client, futures, job, report, land)
    return [results[f] for f in frames]


def _check_workers_software(client: Any, versions: dict[str, str]) -> None:
    """InputError (one line, naming the worker) when a connected worker's versions are not the client's."""
    theirs = client.run(software_versions, on_error="return")
    for worker, v in sorted(theirs.items()):
        if isinstance(v, BaseException):
            raise InputError(f"worker {worker} cannot run cinelens: {type(v).__name__}: {v}")
        difference = version_difference(v, versions)
        if difference:
            raise SoftwareMismatch(mismatch_line(worker, difference), worker)


def _wait_limit() -> float:
    text = os.environ.get(WAIT_ENV, "")
    try:
        return max(1.0, float(text)) if text else DEFAULT_WAIT_S
    except ValueError:
        raise InputError(f"${WAIT_ENV}={text!r}: expected seconds, e.g. 300") from None


def _collect(client: Any, futures: dict, job: FarmJob, report: FarmReport, land: Callable) -> None:
    """Land each future's result as it finishes; fail what cannot land (see :func:`_outcome`).

    While no worker is connected the frames wait ($CINELENS_FARM_WAIT seconds, then fail with the resume
    command the caller prints): a worker that joins late gets them.
    """
    from dask.distributed import wait

    pending = set(futures)
    limit, idle_since = _wait_limit(), None
    while pending:
        try:
            done, pending = wait(pending, timeout=1.0, return_when="FIRST_COMPLETED")
        except TimeoutError:
            done = set()
        for fut in done:
            frame = futures[fut]
            land(frame, _outcome(fut, frame, job, report))
        if done or not pending:
            idle_since = None
            continue
        if _connected_workers(client):
            idle_since = None
        elif idle_since is None:
            idle_since = time.monotonic()
        elif time.monotonic() - idle_since > limit:
            why = f"no dask worker was connected to the scheduler for {limit:g} s (${WAIT_ENV})"
            for fut in sorted(pending, key=futures.get):
                fut.cancel()
                land(futures[fut], job.failed(futures[fut], why, False))
            return


def _connected_workers(client: Any) -> int:
    """How many workers the scheduler has now (dask >= 2025 lists 5 unless asked for all)."""
    try:
        info = client.scheduler_info(n_workers=-1)
    except TypeError:  # an older dask: every worker, always
        info = client.scheduler_info()
    return len(info.get("workers", {}))


def _outcome(fut: Any, frame: float, job: FarmJob, report: FarmReport) -> Any:
    """The frame's result, or its failure: the worker could not see the files or run the software, its
    worker died (dask ran it again elsewhere until its limit), or its files are not where the client looks."""
    from dask.distributed import KilledWorker

    if fut.status == "finished":
        worker, result = fut.result()
        report.frames_by_worker.setdefault(worker, []).append(frame)
        if result.status in ("failed", "skipped"):
            return result
        missing = frame_files_missing(result.paths)
        if missing:
            return job.failed(
                frame, f"{missing} (worker {worker} wrote it where this client does not see)", False
            )
        return result
    if fut.status == "cancelled":
        return job.failed(frame, "cancelled on the farm (the scheduler went away?)", False)
    exc = fut.exception()
    if isinstance(exc, SharedStorageError):
        report.blind.setdefault(exc.worker, exc.path)
        return job.failed(frame, str(exc), False)
    if isinstance(exc, SoftwareMismatch):
        return job.failed(frame, str(exc), False)
    if isinstance(exc, KilledWorker):
        return job.failed(
            frame,
            "the workers that ran it died (killed, or out of memory) as many times as dask allows",
            False,
        )
    detail = " ".join(str(exc).split()) or "no message"
    return job.failed(frame, f"on the farm: {type(exc).__name__}: {detail}", True)
