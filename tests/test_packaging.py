"""The package metadata builds without setuptools' deprecation warnings (PEP 639 licence fields)."""

from __future__ import annotations

import tomllib
import warnings
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_licence_is_an_spdx_expression_with_its_file():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert project["license"] == "Apache-2.0"  # a string, not the deprecated {text = ...} table
    assert not any(c.startswith("License ::") for c in project.get("classifiers", []))
    for name in project["license-files"]:
        assert "Apache License" in (ROOT / name).read_text()[:200]


def test_setuptools_reads_the_metadata_without_deprecation_warnings(monkeypatch):
    config = pytest.importorskip("setuptools.config.pyprojecttoml")
    import setuptools
    from setuptools.dist import Distribution

    if tuple(int(p) for p in setuptools.__version__.split(".")[:2]) < (77, 0):
        pytest.skip("setuptools < 77 predates PEP 639 (the build itself requires >= 77)")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        monkeypatch.chdir(ROOT)  # the readme and licence files are named relative to the project
        config.apply_configuration(Distribution(), "pyproject.toml")
    assert not [w for w in caught if "licen" in str(w.message).lower()], [str(w.message) for w in caught]
