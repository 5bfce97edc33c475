"""The fuzz tests' fixtures (their Hypothesis settings are ``generators.BOUNDED``)."""

from __future__ import annotations

import tempfile
from pathlib import Path

import pytest


@pytest.fixture
def case_dir(tmp_path):
    """A function that makes a new folder for each example (Hypothesis reuses the fixture)."""

    def make() -> Path:
        return Path(tempfile.mkdtemp(prefix="case-", dir=tmp_path))

    return make
