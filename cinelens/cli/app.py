"""The typer application and its error handling.

Every command module under ``cinelens/cli`` adds itself to :data:`app`. The group class below is
the one boundary between cinelens and the terminal:

- every error a user can cause (a :class:`~cinelens.errors.CinelensError`, a usage error, an
  ``OSError`` such as a full disk or a read-only folder) is one ``cinelens: error: <where>: <what>``
  line on stderr and exit code 2;
- any other exception is a bug: its traceback goes to a log file (:mod:`cinelens.crashlog`) and the
  one line printed says where, exit code 1;
- every Python warning is one ``cinelens: warning: <text>`` line.

No traceback reaches the terminal.
"""

from __future__ import annotations

import contextlib
import inspect
import re
import sys
import warnings
from collections.abc import Iterator
from typing import Any

import typer
from typer.core import TyperGroup

try:  # typer >= 0.24 vendors click as typer._click; older typer uses click itself
    from typer._click import Context, echo
    from typer._click import exceptions as click_exceptions
except ImportError:  # pragma: no cover
    from click import Context, echo
    from click import exceptions as click_exceptions

from cinelens.crashlog import write_crash_log
from cinelens.errors import CinelensError

#: Exit code of a failure the user can fix (input, options, files, the disk).
EXIT_USER = 2
#: Exit code of an internal error (a bug; its traceback is in the crash log).
EXIT_INTERNAL = 1


def error_line(message: str) -> str:
    """The one line printed for an error: ``cinelens: error: <message>``, newlines folded."""
    return "cinelens: error: " + " ".join(str(message).split())


def failure_line(message: str) -> str:
    """A part of the work that failed while the command went on (a frame of a shot):
    ``cinelens: failed: <message>``. The command's own ``cinelens: error:`` line comes last."""
    return "cinelens: failed: " + " ".join(str(message).split())


def warning_line(message: object) -> str:
    """The one line printed for a warning: ``cinelens: warning: <message>``, newlines folded."""
    return "cinelens: warning: " + " ".join(str(message).split())


def os_error_message(e: OSError) -> str:
    """``<path>: <what>`` for an OSError (``<what>`` alone when it names no file)."""
    what = e.strerror or str(e) or type(e).__name__
    names = [str(n) for n in (e.filename, getattr(e, "filename2", None)) if n]
    return f"{' -> '.join(names)}: {what}" if names else what


@contextlib.contextmanager
def warnings_as_lines() -> Iterator[None]:
    """Show every Python warning raised inside as one ``cinelens: warning:`` line on stderr."""

    def show(message, category, filename, lineno, file=None, line=None):
        echo(warning_line(message), err=True)

    with warnings.catch_warnings():
        warnings.showwarning = show
        yield


_NoArgsIsHelp = getattr(click_exceptions, "NoArgsIsHelpError", ())


def type_help(command: Any, help_names: list[str], path: str = "") -> None:
    """Give every option and argument under ``command`` its typed word in ``--help``.

    typer labels each option by its Python annotation, so cinelens's numbers (declared ``str`` for
    its own located parse errors) read ``<str>`` and flags ``<bool>``; this sets each option's
    metavar from :func:`cinelens.cli._common.typed_metavar` (``FLOAT``, ``INT``, ``PATH``, a choice
    list, nothing for a flag) and shows an argument's in its type column. ``help_names``: the help
    option's names, whose own ``<bool>`` is dropped too.
    """
    from cinelens.cli._common import typed_metavar

    for name, sub in (getattr(command, "commands", None) or {}).items():
        type_help(sub, help_names, f"{path} {name}".strip())
    for p in command.params:
        desc = getattr(p, "type_descriptor", None)
        word = typed_metavar(
            path,
            p.name or "",
            p.opts,
            getattr(desc, "annotation", None),
            bool(getattr(p, "is_flag", False)),
        )
        if p.param_type_name == "option":
            if p.metavar is None:
                p.metavar = word
        elif hasattr(p, "display_type_rich"):  # typer's argument: its name stays, its type column
            p.display_type_rich = lambda ctx=None, _w=word: _w
    with contextlib.suppress(Exception):  # the help option is made lazily, per command: make it now
        opt = command.get_help_option(Context(command, info_name=path, help_option_names=help_names))
        if opt is not None:
            opt.metavar = ""


_KEEPS_ITS_LINE = re.compile(r"^(\s|[-*•] |\d+[.)] |\$ |\\b)")


def reflow_paragraphs(text: str) -> str:
    """``text`` with each paragraph's hard line breaks made spaces, so the terminal wraps it.

    Docstrings are wrapped for the source (~100 columns); a terminal of 80 would show them as ragged
    half-lines. A line that starts a list item, an indented or ``$`` example, or a click ``\\b``
    block keeps its break.
    """
    out = []
    for para in inspect.cleandoc(text).split("\n\n"):
        lines = para.split("\n")
        if lines[0].startswith("\b"):
            out.append(para)
            continue
        joined = [lines[0]]
        for line in lines[1:]:
            if _KEEPS_ITS_LINE.match(line):
                joined.append(line)
            else:
                joined[-1] = f"{joined[-1].rstrip()} {line.strip()}"
        out.append("\n".join(joined))
    return "\n\n".join(out)


def reflow_help(command: Any) -> None:
    """Reflow the help text of ``command`` and of every command under it (:func:`reflow_paragraphs`)."""
    for sub in (getattr(command, "commands", None) or {}).values():
        reflow_help(sub)
    if getattr(command, "help", None):
        command.help = reflow_paragraphs(command.help)


class CinelensGroup(TyperGroup):
    """A click group whose ``main`` maps every error to one line and an exit code."""

    def main(
        self,
        args: Any = None,
        prog_name: Any = None,
        complete_var: Any = None,
        standalone_mode: bool = True,
        **extra: Any,
    ) -> Any:
        from cinelens.cli._common import start_command_clock

        start_command_clock()
        argv = list(sys.argv[1:] if args is None else args)
        type_help(self, list(self.context_settings.get("help_option_names", ["--help"])))
        reflow_help(self)
        with warnings_as_lines():
            code, line = self._run(argv, prog_name, complete_var, **extra)
        # Printed and exited outside the handlers: no exception (nor the frames and OpenImageIO
        # objects its traceback holds) stays alive as the SystemExit's context.
        if line:
            echo(line, err=True)
        sys.exit(code)

    def _run(self, argv: list[str], prog_name: Any, complete_var: Any, **extra: Any) -> tuple[int, str]:
        """Run the command; return (exit code, the one stderr line or "")."""
        try:
            rv = super().main(
                args=argv,
                prog_name=prog_name or "cinelens",
                complete_var=complete_var,
                standalone_mode=False,
                **extra,
            )
        except _NoArgsIsHelp as e:
            echo(e.ctx.get_help() if getattr(e, "ctx", None) else str(e))
            return EXIT_USER, ""
        except click_exceptions.ClickException as e:  # usage errors, unreadable option files
            return EXIT_USER, error_line(e.format_message())
        except typer.Abort:
            return 130, error_line("aborted")
        except CinelensError as e:
            return e.exit_code, error_line(str(e))
        except KeyboardInterrupt:
            return 130, error_line("interrupted")
        except OSError as e:
            # Disk full, permission denied, ... outside the library's own checks.
            return EXIT_USER, error_line(os_error_message(e))
        except Exception as e:
            from cinelens.budget import allocation_failure

            if line := allocation_failure(e):  # the budget's one line, not a crash log
                return EXIT_USER, error_line(line)
            log = write_crash_log(e, argv)
            where = f"the traceback is in {log}" if log else "no log could be written"
            return EXIT_INTERNAL, error_line(
                f"internal error ({type(e).__name__}: {e}); {where}; please report it"
            )
        if isinstance(rv, int) and rv != 0:
            # typer turns Ctrl-C into Exit(130) before it reaches the handler above
            return rv, error_line("interrupted") if rv == 130 else ""
        return 0, ""


app = typer.Typer(
    cls=CinelensGroup,
    name="cinelens",
    help="A lens-and-aperture camera toolkit for animated shots (Potmesil & Chakravarty 1981).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


@app.callback(invoke_without_command=True)
def _root(
    ctx: typer.Context,
    version: bool = typer.Option(False, "--version", help="Print the version and exit.", is_eager=True),
) -> None:
    """cinelens renders what a real lens and aperture do to a synthetic scene."""
    if version:
        from cinelens import __version__

        typer.echo(f"cinelens {__version__}")
        raise typer.Exit(0)
    if ctx.invoked_subcommand is None:
        typer.echo(ctx.get_help())
        raise typer.Exit(2)
