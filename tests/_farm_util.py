"""A dask farm of real processes for the tests and the benchmark: a scheduler and workers started in a folder
of their own (not the client's), on the loopback, each in its own process group, killed at the end."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

DASK = Path(sys.executable).with_name("dask")
START_S = 90  # a process's start (imports torch and pxr) is bounded by this


class Farm:
    """A scheduler and its workers, each a subprocess in ``folder``, killed as a group at the end."""

    def __init__(self, folder: Path):
        self.folder = folder
        self.file = folder / "scheduler.json"
        self.procs: list[subprocess.Popen] = []
        self.logs: list = []
        self.address = ""

    def _start(self, *args: str) -> subprocess.Popen:
        log = open(self.folder / f"proc{len(self.procs)}.log", "w")  # noqa: SIM115 (closed by close())
        self.logs.append(log)
        p = subprocess.Popen(
            [str(DASK), *args],
            cwd=self.folder,
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        self.procs.append(p)
        return p

    def scheduler(self) -> Farm:
        self._start(
            "scheduler",
            "--host",
            "127.0.0.1",
            "--port",
            "0",
            "--no-dashboard",
            "--scheduler-file",
            str(self.file),
        )
        deadline = time.monotonic() + START_S
        while not self.address:
            assert time.monotonic() < deadline, "the scheduler did not start"
            time.sleep(0.2)
            try:
                self.address = json.loads(self.file.read_text())["address"]
            except (OSError, ValueError, KeyError):  # not written yet, or half written
                pass
        return self

    def worker(self, *extra: str) -> subprocess.Popen:
        return self._start(
            "worker", self.address, "--nthreads", "1", "--no-dashboard", "--host", "127.0.0.1",
            "--local-directory", str(self.folder / "scratch"), *extra,
        )  # fmt: skip

    @contextmanager
    def client(self) -> Iterator[Any]:
        """A dask client of the test's own on this farm's scheduler (to watch it, not to render)."""
        from dask.distributed import Client

        c = Client(self.address, timeout="20s")
        try:
            yield c
        finally:
            c.close()

    def wait_for_workers(self, n: int) -> None:
        with self.client() as c:
            c.wait_for_workers(n, timeout=START_S)

    def close(self) -> None:
        for p in self.procs:  # the whole group: a worker's nanny and the worker it started
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        for p in self.procs:
            p.wait(timeout=30)
        for log in self.logs:
            log.close()
