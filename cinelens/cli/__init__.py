"""The ``cinelens`` command line: a thin layer over the domain packages.

Each command lives in its own module and imports the heavy packages (torch, pxr, OpenImageIO)
inside its function, so ``cinelens --help`` stays fast.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import sys

from cinelens.cli import cache as _cache  # noqa: F401  (registers `cinelens cache ...`)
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

    With ``argv`` None (a process of its own, reading ``sys.argv``), the process ends as soon as the
    command has: the atexit handlers run and stdout and stderr are flushed, then :func:`os._exit`
    skips the interpreter's teardown, which with torch and OpenImageIO loaded takes about half a
    second of every command (its final garbage collections walk every object torch made). Every
    output is written and closed by then (atomically, :mod:`cinelens.image.atomic`). A caller that
    passes ``argv`` (tests, a server) gets the usual :class:`SystemExit`.
    """
    if argv is not None:
        app(args=argv)
        return
    try:
        app()
    except SystemExit as e:
        code = e.code
    else:  # pragma: no cover - click always exits
        code = 0
    if not isinstance(code, int):  # what the interpreter does with a SystemExit("message")
        if code is not None:
            print(code, file=sys.stderr)
        code = 0 if code is None else 1
    atexit._run_exitfuncs()  # what the interpreter runs at exit (logging, temporary folders, ...)
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(code)


__all__ = ["app", "main"]
