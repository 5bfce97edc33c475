"""The ``cinelens`` command line: a thin layer over the domain packages.

Each command lives in its own module and imports the heavy packages (torch, pxr, OpenImageIO)
inside its function, so ``cinelens --help`` stays fast.
"""

from __future__ import annotations

import gc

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
    """Entry point of the ``cinelens`` console script and of ``python -m cinelens``.

    With ``argv`` None (a process of its own, reading ``sys.argv``), the objects alive at the end are
    frozen out of the garbage collector (:func:`gc.freeze`) before the interpreter exits: its final
    collections would otherwise walk every object torch made at import, about half a second per
    command. Nothing is left to finalise then: outputs are written and closed, atexit handlers
    still run. A caller that passes ``argv`` (tests, a server) keeps its collector as it was.
    """
    if argv is not None:
        app(args=argv)
        return
    try:
        app()
    finally:
        gc.freeze()


__all__ = ["app", "main"]
