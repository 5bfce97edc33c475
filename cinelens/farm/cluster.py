"""The dask client: on an existing scheduler (a farm) or on a local cluster of worker processes."""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from cinelens.budget import format_bytes, machine_memory
from cinelens.errors import InputError, OptionError

#: Environment variable naming an existing scheduler (dask's own convention).
SCHEDULER_ENV = "DASK_SCHEDULER_ADDRESS"

#: How long the client tries to reach a scheduler before it says it cannot.
CONNECT_TIMEOUT_S = 5


#: Memory a local worker process needs at the least (torch, usd-core and OpenImageIO loaded, one small frame).
WORKER_MEMORY = 1 << 30


def local_worker_limit() -> int:
    """How many local worker processes this machine holds: one per core, each with :data:`WORKER_MEMORY`
    (two on any machine: a second process is never what takes one down)."""
    return max(2, min(os.cpu_count() or 1, machine_memory() // WORKER_MEMORY))


def check_local_workers(workers: int) -> None:
    """OptionError (one line) unless ``workers`` is 0 (in process) up to :func:`local_worker_limit`."""
    limit = local_worker_limit()
    if not 0 <= workers <= limit:
        raise OptionError(
            "--workers",
            workers,
            f"0 (in this process) to {limit}: this machine has {os.cpu_count() or 1} cores and "
            f"{format_bytes(machine_memory())} of memory, {format_bytes(WORKER_MEMORY)} a worker at the "
            "least (more workers: a farm's, through --scheduler)",
        )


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
                client = Client(address, timeout=f"{CONNECT_TIMEOUT_S}s")
            except (OSError, TimeoutError) as e:
                detail = " ".join(str(e).split())
                raise InputError(f"--scheduler {address}: cannot connect: {detail}") from None
            except (ValueError, TypeError) as e:  # not an address dask can parse
                detail = " ".join(str(e).split()) or "not an address"
                raise InputError(f"--scheduler {address}: {detail}: expected tcp://HOST:PORT") from None
        else:
            cluster = LocalCluster(  # dask's own log lines (a worker pausing, ...) stay out of the terminal
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                silence_logs=logging.ERROR,
            )
            client = Client(cluster)
        try:
            yield client
        finally:
            client.close()
    finally:
        if cluster is not None:
            cluster.close()
