"""Shared test fixtures."""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

import pytest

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
    """Keep every on-disk cache (PSF tables, kernels) inside the test session's temp dir, for the whole
    session (module- and session-scoped fixtures render too: a function-scoped setting came after them,
    so they wrote to, and read from, the user's own cache)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("CINELENS_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "cinelens-cache"))
        yield
