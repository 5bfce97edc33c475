"""The typer application and its error handling.

Every command module under ``cinelens/cli`` adds itself to :data:`app`. The group class below
turns every error a user can cause into one line on stderr and an exit code: 2 for bad input
(options, files, shots), 1 for other failures. No traceback reaches the user.
"""

from __future__ import annotations

import sys
from typing import Any

import typer
from typer.core import TyperGroup

try:  # typer >= 0.24 vendors click as typer._click; older typer uses click itself
    from typer._click import echo
    from typer._click import exceptions as click_exceptions
except ImportError:  # pragma: no cover
    from click import echo
    from click import exceptions as click_exceptions

from cinelens.errors import CinelensError


def error_line(message: str) -> str:
    """The one line printed for an error: ``cinelens: error: <message>``, newlines folded."""
    return "cinelens: error: " + " ".join(str(message).split())


_NoArgsIsHelp = getattr(click_exceptions, "NoArgsIsHelpError", ())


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
        try:
            rv = super().main(
                args=args,
                prog_name=prog_name or "cinelens",
                complete_var=complete_var,
                standalone_mode=False,
                **extra,
            )
        except _NoArgsIsHelp as e:
            echo(e.ctx.get_help() if getattr(e, "ctx", None) else str(e))
            sys.exit(2)
        except click_exceptions.ClickException as e:
            echo(error_line(e.format_message()), err=True)
            sys.exit(e.exit_code)
        except typer.Abort:
            echo(error_line("aborted"), err=True)
            sys.exit(130)
        except CinelensError as e:
            echo(error_line(str(e)), err=True)
            sys.exit(e.exit_code)
        except KeyboardInterrupt:
            echo(error_line("interrupted"), err=True)
            sys.exit(130)
        except OSError as e:
            # Disk full, permission denied, ... outside the library's own checks.
            where = f" ({e.filename})" if getattr(e, "filename", None) else ""
            echo(error_line(f"{e.strerror or e}{where}"), err=True)
            sys.exit(1)
        if isinstance(rv, int) and rv != 0:
            if rv == 130:  # typer turns Ctrl-C into Exit(130) before it reaches the handler above
                echo(error_line("interrupted"), err=True)
            sys.exit(rv)
        sys.exit(0)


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
