"""The fuzz fork server: import the heavy packages once, then fork one limited child per case.

Reads one JSON request per line on stdin (``argv``, ``folder``, ``timeout``, ``budget``, ``fsize``,
``finalize``) and
answers one JSON line on stdout (what :func:`tests.fuzz._runner.spawn_and_wait` returns). The
child sets ``RLIMIT_AS``, runs ``cinelens <argv>`` in process as ``python -m cinelens`` would
(an uncaught exception prints its traceback and exits 1). With ``finalize`` it then finalises the
interpreter normally, so exit-time messages (nanobind's leak report) reach its stderr as they
would a user's; without, it leaves at once (a second faster a case).
"""

from __future__ import annotations

import json
import os
import sys
import traceback
from pathlib import Path

from tests.fuzz._runner import limit_memory, spawn_and_wait


def _preload() -> None:
    """What the commands import inside their functions (nothing is computed: forking stays safe)."""
    import numpy  # noqa: F401
    import OpenImageIO  # noqa: F401
    import torch  # noqa: F401

    import cinelens.cli  # noqa: F401
    import cinelens.filters  # noqa: F401
    import cinelens.focus  # noqa: F401
    import cinelens.image  # noqa: F401
    import cinelens.render  # noqa: F401
    import cinelens.shot  # noqa: F401
    import cinelens.trace  # noqa: F401


def _cli_child(argv: list[str], budget: int, fsize: int | None, finalize: bool):
    def child():
        limit_memory(budget, fsize=fsize)
        sys.argv = ["cinelens", *argv]
        code = 0
        try:
            from cinelens.cli import main

            main(argv)
        except SystemExit as e:
            if e.code is None or isinstance(e.code, int):
                code = e.code or 0
            else:
                print(e.code, file=sys.stderr)
                code = 1
        except BaseException:  # noqa: BLE001 - what the interpreter would print for an uncaught error
            traceback.print_exc()
            code = 1
        if not finalize:  # the interpreter's teardown (torch, OIIO) takes a second; skip it
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)
        raise SystemExit(code)  # out through the server's frames: a normal interpreter exit

    return child


def main() -> None:
    _preload()
    print("ready", flush=True)
    for line in sys.stdin:
        if not line.strip():
            continue
        req = json.loads(line)
        st = spawn_and_wait(
            _cli_child(req["argv"], req["budget"], req.get("fsize"), req.get("finalize", True)),
            Path(req["folder"]),
            req["timeout"],
            finalize=True,
        )
        st["folder"] = req["folder"]  # the client checks that answers and requests stay in step
        print(json.dumps(st), flush=True)


if __name__ == "__main__":
    main()
