"""Package names imported on first use (PEP 562), so that importing a package does not pay for its
heavy modules (torch, scipy, pxr) until one of their names is used."""

from __future__ import annotations

import importlib
from collections.abc import Callable


def lazy_exports(package: str, where: dict[str, str]) -> tuple[Callable, Callable]:
    """A package's ``__getattr__`` and ``__dir__`` for the names of ``where`` (name -> the submodule of
    ``package`` that defines it): each name is imported when first asked for, then kept in the package."""
    namespace = importlib.import_module(package).__dict__

    def __getattr__(name: str):
        module = where.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f"{package}.{module}"), name)
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted(list(namespace) + list(where))

    return __getattr__, __dir__
