"""``cinelens cache info|clear``: what the disk cache holds, and emptying it."""

from __future__ import annotations

import time

import typer

from cinelens.cli._common import json_option, print_result
from cinelens.cli.app import app

cache_app = typer.Typer(
    name="cache",
    help="The disk cache of PSF tables and filter kernels: what it holds (info), emptying it (clear).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
app.add_typer(cache_app, name="cache")

_KINDS = {
    "psf": "PSF banks",
    "kernel": "filter kernels",
    "old": "older cache versions",
    "partial": "partial writes",
}


def _folder():
    from cinelens.cache_limit import default_cache_dir  # (not cinelens.cache: these commands need no torch)

    return default_cache_dir()


def _version() -> str:
    from cinelens.cache_limit import PSF_VERSION_TAG

    return PSF_VERSION_TAG


def _size(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} TiB"  # pragma: no cover


def _entries(n: int) -> str:
    return f"{n} {'entry' if n == 1 else 'entries'}"


def _age(seconds: float) -> str:
    days = seconds / 86400.0
    return f"{days:.1f} days" if days >= 1 else f"{seconds / 3600.0:.1f} hours"


@cache_app.command("info")
def info(as_json: bool = json_option("the folder, its size, its limit and its entries by kind")) -> None:
    """Where the cache is, how large it is and may grow, and what it holds (by kind and age).

    The folder is $CINELENS_CACHE_DIR, else $XDG_CACHE_HOME/cinelens/psf, else ~/.cache/cinelens/psf;
    the limit $CINELENS_CACHE_MAX (e.g. 2G; 0: no cache), else the smaller of 2 GiB and a tenth of the
    disk's free space. The least recently used entries are evicted to stay within it.
    """
    from cinelens.cache_limit import cache_limit, inventory

    folder = _folder()
    entries = inventory(folder, _version())
    now = time.time()
    kinds = {}
    for e in entries:
        k = kinds.setdefault(e.kind, {"entries": 0, "bytes": 0, "oldest_use_s": 0.0, "newest_use_s": None})
        k["entries"] += 1
        k["bytes"] += e.size
        k["oldest_use_s"] = max(k["oldest_use_s"], now - e.used)
        k["newest_use_s"] = (
            now - e.used if k["newest_use_s"] is None else min(k["newest_use_s"], now - e.used)
        )
    total = sum(e.size for e in entries)
    limit = cache_limit(folder)
    cap = _size(limit) if limit else "0 (no cache)"
    lines = [
        f"folder:  {folder}{'' if folder.is_dir() else ' (not made yet)'}",
        f"size:    {_size(total)} in {_entries(len(entries))}; limit {cap}",
    ]
    for kind, k in kinds.items():
        lines.append(
            f"  {_KINDS.get(kind, kind)}: {k['entries']}, {_size(k['bytes'])}, last used "
            f"{_age(k['newest_use_s'])} to {_age(k['oldest_use_s'])} ago"
        )
    result = {
        "folder": str(folder),
        "bytes": total,
        "limit_bytes": limit,
        "entries": len(entries),
        "kinds": kinds,
    }
    print_result(as_json, "\n".join(lines), result)


@cache_app.command("clear")
def clear(
    older_than: str = typer.Option(
        None, "--older-than", help="Only the entries unused for more than DAYS days."
    ),
    as_json: bool = json_option("the folder, the entries and bytes removed"),
) -> None:
    """Remove the cache's entries (all, or those unused for more than --older-than DAYS days).

    Safe while renders run: a process that has an entry open keeps reading it, and one that looks for a
    removed entry rebuilds it.
    """
    from cinelens.cache_limit import clear as clear_entries
    from cinelens.cli._common import parse_number

    days = None if older_than is None else parse_number("--older-than", older_than, allow_zero=True)
    folder = _folder()
    gone = clear_entries(folder, days, _version())
    freed = sum(e.size for e in gone)
    text = (
        f"cache: removed {len(gone)} {'entry' if len(gone) == 1 else 'entries'}, {_size(freed)} from {folder}"
    )
    print_result(as_json, text, {"folder": str(folder), "removed": len(gone), "bytes": freed})
