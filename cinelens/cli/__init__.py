"""The ``cinelens`` command line: a thin layer over the domain packages.

Each command lives in its own module and imports the heavy packages (torch, pxr, OpenImageIO)
inside its function, so ``cinelens --help`` stays fast.
"""

from __future__ import annotations

from cinelens.cli import dof as _dof  # noqa: F401  (registers the command)
from cinelens.cli import filter as _filter  # noqa: F401  (registers `cinelens filter ...`)
from cinelens.cli import filter_distort as _filter_distort  # noqa: F401  (`filter distort`)
from cinelens.cli import filter_grade as _filter_grade  # noqa: F401  (`filter fade`, `dissolve`)
from cinelens.cli import focus as _focus  # noqa: F401  (registers `cinelens focus`)
from cinelens.cli import psf as _psf  # noqa: F401  (registers `cinelens psf`)
from cinelens.cli import render as _render  # noqa: F401  (registers `cinelens shot render`)
from cinelens.cli import shot as _shot  # noqa: F401  (registers `cinelens shot ...`)
from cinelens.cli import trace as _trace  # noqa: F401  (registers `cinelens trace`)
from cinelens.cli.app import app


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``cinelens`` console script and of ``python -m cinelens``."""
    app(args=argv)


__all__ = ["app", "main"]
