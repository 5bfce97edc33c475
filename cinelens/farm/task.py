"""One frame on a farm's worker: check the software and the shared files, then run the frame.

:func:`run_task` is what the client submits (dask ships it by reference, so cinelens must be installed on
every worker): it checks that the worker runs the client's versions (:func:`software_versions`) and sees the
client's files (:func:`~cinelens.farm.shared.check_shared`), sets the environment the client passes on
(the PSF cache folder and its bound), and calls the frame's function. It returns the worker's address with
the frame's result, so that the client can say which worker did what.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

from cinelens.errors import InputError
from cinelens.farm.shared import SharedFile, check_shared


class SoftwareMismatch(InputError):
    """A worker runs other versions of cinelens or of its engines than the client (one line)."""

    def __init__(self, message: str, worker: str = ""):
        super().__init__(message)
        self.worker = worker

    def __reduce__(self):
        return (type(self), (str(self), self.worker))


def software_versions() -> dict[str, str]:
    """The versions that decide a frame's pixels: cinelens, torch, OpenImageIO and usd-core."""
    import OpenImageIO as oiio
    import torch
    from pxr import Usd

    from cinelens import __version__

    return {
        "cinelens": __version__,
        "torch": torch.__version__,
        "OpenImageIO": oiio.__version__,
        "usd-core": ".".join(str(v) for v in Usd.GetVersion()),
    }


def version_difference(theirs: dict[str, str], ours: dict[str, str]) -> str | None:
    """``torch 2.12.0 there, 2.13.0 here; ...`` for each version that differs, or None."""
    diff = [f"{k} {theirs.get(k, 'missing')} there, {v} here" for k, v in ours.items() if theirs.get(k) != v]
    return "; ".join(diff) or None


def mismatch_line(worker: str, difference: str) -> str:
    """The one line for a worker whose software differs from the client's."""
    return (
        f"worker {worker} runs other software than this client ({difference}): install the same versions "
        "on every worker"
    )


@dataclass(frozen=True)
class TaskSpec:
    """What the client promises every task of a run (small and picklable).

    Attributes
    ----------
    versions : dict
        :func:`software_versions` on the client.
    files : tuple of SharedFile
        The files every frame reads (the shot and its layers and assets, a camera's shot).
    env : dict
        Environment variables set while the frame runs (the PSF cache folder and its bound, made absolute).
    """

    versions: dict[str, str]
    files: tuple[SharedFile, ...] = ()
    env: dict[str, str] = field(default_factory=dict)


def worker_address() -> str:
    """This worker's address (``tcp://host:port``), or ``this process`` outside a dask worker."""
    try:
        from dask.distributed import get_worker

        return str(get_worker().address)
    except (ImportError, ValueError):
        return "this process"


@contextmanager
def environment(env: dict[str, str]) -> Iterator[None]:
    """Set ``env`` for the duration (a worker serves other runs too: the values it had come back after)."""
    before = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        yield
    finally:
        for k, v in before.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def run_task(
    fn: Callable[..., Any], frame: float, spec: TaskSpec, frame_files: tuple[SharedFile, ...], *args: Any
) -> tuple[str, Any]:
    """On a worker: check the software and files, then ``fn(frame, *args)``; returns (worker address, result).

    Raises
    ------
    SoftwareMismatch
        The worker's versions are not the client's.
    SharedStorageError
        The worker does not see one of the files as the client does.
    """
    worker = worker_address()
    difference = version_difference(software_versions(), spec.versions)
    if difference:
        raise SoftwareMismatch(mismatch_line(worker, difference), worker)
    check_shared(spec.files + frame_files, worker)
    with environment(spec.env):
        return worker, fn(frame, *args)
