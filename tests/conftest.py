"""Shared test fixtures."""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

import pytest
import torch
from hypothesis import settings

os.environ.setdefault("COLOUR_SCIENCE__FILTER_USAGE_WARNINGS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session")
def cinelens_exe() -> list[str]:
    """The real console-script entry point (falls back to ``python -m cinelens``)."""
    exe = Path(sys.executable).with_name("cinelens")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("cinelens")
    return [found] if found else [sys.executable, "-m", "cinelens"]


@pytest.fixture(autouse=True, scope="session")
def _isolated_cache(tmp_path_factory):
    """Keep every on-disk cache (PSF tables, kernels) and crash log inside the test session's temp dir, for
    the whole session (module- and session-scoped fixtures render too: a function-scoped setting came
    after them, so they wrote to, and read from, the user's own cache)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("CINELENS_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "cinelens-cache"))
        # internal-error logs too: a test that injects a bug on purpose writes one
        mp.setenv("XDG_STATE_HOME", str(tmp_path_factory.getbasetemp() / "state"))
        # dask's scratch folders (local clusters, farm workers) too
        mp.setenv("DASK_TEMPORARY_DIRECTORY", str(tmp_path_factory.getbasetemp() / "dask"))
        yield


#: The torch devices the device-parametrised focus tests run on: the CPU always, CUDA when there is one.
DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


@pytest.fixture(params=DEVICES)
def device(request) -> torch.device:
    """Each torch device present, in turn (a test that takes it runs once per device)."""
    return torch.device(request.param)


# Property tests: CI draws the same examples every run (a failure there is a regression, reproducible from
# the log); a developer's run explores new ones (HYPOTHESIS_PROFILE=explore, the default outside CI).
settings.register_profile("ci", derandomize=True, print_blob=True)
settings.register_profile("explore", print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "explore"))
