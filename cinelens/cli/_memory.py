"""The options every allocating command shares: ``--max-memory`` (focus, filter star / diffraction, trace,
shot render) and ``--cache-max`` (focus, shot render)."""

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


CACHE_MAX_HELP = (
    "Disk cache of PSF tables: its size limit, the least recently used entries evicted to stay within it "
    "(2G, 500M; 0: no cache). Default: $CINELENS_CACHE_MAX, else the smaller of 2 GiB and a tenth of the "
    "disk's free space (cinelens cache info)."
)


def _apply_cache_max(value: str | None) -> str | None:
    """Set the process's cache limit from the flag (``$CINELENS_CACHE_MAX``, which worker processes
    started from this one inherit)."""
    if value is not None:
        import os

        from cinelens.cache_limit import CACHE_MAX_ENV, parse_size

        os.environ[CACHE_MAX_ENV] = str(parse_size(value, "--cache-max"))
    return value


def cache_max_option():
    """The ``--cache-max`` typer option; parsing it sets the disk cache's limit (:mod:`cinelens.cache_limit`
    ``$CINELENS_CACHE_MAX``)."""
    return typer.Option(None, "--cache-max", help=CACHE_MAX_HELP, callback=_apply_cache_max)
