"""``--max-memory``: the one option every allocating command shares (focus, filter star / diffraction,
trace, shot render)."""

from __future__ import annotations

import typer

from cinelens.budget import DEFAULT_FRACTION, parse_memory, set_max_memory

MAX_MEMORY_HELP = (
    "Memory budget: refuse, before allocating, work estimated to need more (PSF tables, kernels, samples). "
    "A size (4G, 512M, 2GiB), a percentage of this machine's memory (25%), or 0/none for no limit "
    f"(hard caps still apply). Default: {DEFAULT_FRACTION:.0%} of this machine's memory."
)


def _apply(value: str | None) -> str | None:
    """Set the process's memory budget from the flag (its default when the flag is absent)."""
    if value is None:
        set_max_memory()
    else:
        set_max_memory(parse_memory(value, "--max-memory"))
    return value


def max_memory_option():
    """The ``--max-memory`` typer option; parsing it sets the budget (:mod:`cinelens.budget`)."""
    return typer.Option(None, "--max-memory", help=MAX_MEMORY_HELP, callback=_apply)
