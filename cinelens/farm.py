"""Where frames run: in this process (the default), or on a dask.distributed cluster.

Frames are independent, so the farm is a map: each task is one call of a picklable, importable
function (:func:`cinelens.render.render_frame`) that writes its own files into the shared output
folder and returns a small result. Results come back as they finish; the caller's
``on_result`` sees each one (progress, summary). Dask is optional (``pip install cinelens[farm]``).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from typing import Any

from cinelens.errors import InputError

#: Environment variable naming an existing scheduler (dask's own convention).
SCHEDULER_ENV = "DASK_SCHEDULER_ADDRESS"


def scheduler_address(option: str | None) -> str | None:
    """The scheduler to use: the ``--scheduler`` option, else ``$DASK_SCHEDULER_ADDRESS``, else None."""
    return option or os.environ.get(SCHEDULER_ENV) or None


@contextmanager
def dask_client(address: str | None, workers: int) -> Iterator[Any]:
    """A dask client on an existing scheduler (``address``) or on a local cluster of ``workers``."""
    try:  # dask is optional (the `farm` extra): imported only when a cluster is asked for
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise InputError("the frame farm needs dask.distributed: pip install 'cinelens[farm]'") from None
    cluster = None
    try:
        if address:
            try:
                client = Client(address, timeout="10s")
            except (OSError, TimeoutError) as e:
                raise InputError(f"--scheduler {address}: cannot connect: {e}") from None
            except (ValueError, TypeError) as e:  # not an address dask can parse
                detail = " ".join(str(e).split()) or "not an address"
                raise InputError(f"--scheduler {address}: {detail}: expected tcp://HOST:PORT") from None
        else:
            cluster = LocalCluster(
                n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None
            )
            client = Client(cluster)
        try:
            yield client
        finally:
            client.close()
    finally:
        if cluster is not None:
            cluster.close()


def run_frames(
    fn: Callable[..., Any],
    frames: Iterable[float],
    *args: Any,
    scheduler: str | None = None,
    workers: int = 0,
    on_result: Callable[[Any], None] | None = None,
    on_start: Callable[[float], None] | None = None,
) -> list[Any]:
    """Call ``fn(frame, *args)`` for every frame; return the results in frame order.

    Parameters
    ----------
    fn : callable
        Module-level function (dask ships it by reference).
    frames : iterable of float
    scheduler : str, optional
        Address of an existing dask scheduler (``tcp://host:port``).
    workers : int
        With no scheduler: 0 runs in this process; N > 0 starts a local cluster of N processes.
    on_result : callable, optional
        Called with each result as it arrives (in completion order).
    on_start : callable, optional
        Called with a frame just before it starts (in-process only).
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
    with dask_client(scheduler, workers) as client:
        from dask.distributed import as_completed  # optional; dask_client has said if it is missing

        futures = {
            client.submit(fn, f, *args, pure=False, key=f"cinelens-frame-{f:g}-{os.getpid()}"): f
            for f in frames
        }
        for fut in as_completed(futures):
            results[futures[fut]] = r = fut.result()
            if on_result:
                on_result(r)
    return [results[f] for f in frames]
