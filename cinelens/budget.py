"""Work budgets: what an input will cost, checked before anything is allocated.

Every stage estimates its large allocations (PSF tables, kernels, FFT grids, samples) from its inputs
and calls one of two checks before it builds anything:

* :func:`check_extent` — a hard cap, :data:`MAX_EXTENT_PX`, on anything two-dimensional measured in
  pixels (a CoC, a PSF table, a kernel, an FFT grid): a CoC 3e31 px across is never supported, on any
  machine.
* :func:`check_memory` — the memory budget for inputs that are legal but too big for this machine. The
  budget is :data:`DEFAULT_FRACTION` of the machine's memory (:func:`machine_memory`: the physical
  memory, or a container's lower cgroup limit) unless
  set otherwise: ``--max-memory`` on the commands (parsed by :func:`parse_memory`), or
  :func:`set_max_memory` / :func:`memory_limit` in a program.

Both raise :class:`BudgetError` (an :class:`~cinelens.errors.InputError`, exit code 2) with one line
that names the input, the estimate and the limit, e.g. ``psf bank: the CoC would be 3e31 px across; at
most 65 536 px is supported``. Library code names its parameters; the CLI re-words ``where`` with the
flags (:meth:`BudgetError.at`).
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Iterator
from contextlib import contextmanager

from cinelens.errors import InputError, OptionError

#: Largest extent (CoC, PSF table, kernel or FFT side) cinelens supports, px.
MAX_EXTENT_PX: int = 65536
#: The default memory budget: this fraction of the machine's physical memory.
DEFAULT_FRACTION: float = 0.5

_UNITS = {"": 1, "b": 1, "k": 2**10, "m": 2**20, "g": 2**30, "t": 2**40}


class BudgetError(InputError):
    """An input would cost more than cinelens supports or than the memory budget allows. Exit code 2.

    Attributes: ``where`` (the input, as the raiser knows it) and ``detail`` (the estimate and the limit),
    so that the CLI can name its flags instead: ``raise err.at("--f-stop 1e-30")``.
    """

    def __init__(self, where: str, detail: str):
        self.where, self.detail = where, detail
        super().__init__(f"{where}: {detail}")

    def at(self, where: str) -> BudgetError:
        """The same error located at ``where`` (e.g. the command-line flag that set the input)."""
        return BudgetError(where, self.detail)


def machine_memory() -> int:
    """Memory this process may use, bytes: the physical memory (``MemTotal`` of /proc/meminfo, else
    ``os.sysconf``), or the container's cgroup limit when that is lower."""
    total = None
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemTotal:"):
                    total = int(line.split()[1]) * 1024
                    break
    except (OSError, ValueError, IndexError):
        pass
    if total is None:
        try:
            total = int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
        except (AttributeError, ValueError, OSError):
            total = 8 * 2**30  # unknown: assume a small machine
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            with open(path, encoding="ascii") as f:
                limit = int(f.read().strip())  # "max" (no limit) is not a number
        except (OSError, ValueError):
            continue
        if 0 < limit < total:
            total = limit
    return total


def default_budget() -> int:
    """The default memory budget, bytes: :data:`DEFAULT_FRACTION` of :func:`machine_memory`."""
    return int(DEFAULT_FRACTION * machine_memory())


_DEFAULT = object()
_limit: object = _DEFAULT


def max_memory() -> int | None:
    """The memory budget in force, bytes; None when there is no limit (the hard caps still apply)."""
    return default_budget() if _limit is _DEFAULT else _limit  # type: ignore[return-value]


def set_max_memory(limit: int | None | object = _DEFAULT) -> None:
    """Set the process-wide memory budget: bytes, None for no limit, or nothing for the default."""
    global _limit
    if limit is not _DEFAULT and limit is not None:
        limit = int(limit)  # type: ignore[arg-type]
        if limit <= 0:
            raise OptionError("max_memory", limit, "a number of bytes > 0, or None for no limit")
    _limit = limit


@contextmanager
def memory_limit(limit: int | None) -> Iterator[None]:
    """The memory budget ``limit`` (bytes, None: none) inside the block; the previous one after it."""
    global _limit
    old = _limit
    set_max_memory(limit)
    try:
        yield
    finally:
        _limit = old


def parse_memory(text: str, option: str = "--max-memory") -> int | None:
    """``4G``, ``512M``, ``1.5GiB``, ``2e9`` (bytes), ``25%`` (of this machine's memory) -> bytes.

    ``K``, ``M``, ``G``, ``T`` are powers of 1024 (with or without ``iB``/``B``). ``0`` and ``none`` mean
    no memory limit (the hard caps still apply). Raises :class:`OptionError` naming ``option``.
    """
    t = str(text).strip().lower().replace(" ", "").replace("_", "")
    if t in ("0", "none", "off", "unlimited"):
        return None
    expected = "a size such as 4G, 512M, 2GiB or 25% (of this machine's memory), or 0/none for no limit"
    if t.endswith("%"):
        try:
            pct = float(t[:-1])
        except ValueError:
            raise OptionError(option, text, expected) from None
        if not (math.isfinite(pct) and 0 < pct <= 100):
            raise OptionError(option, text, "a percentage in (0, 100]")
        return max(1, int(machine_memory() * pct / 100.0))
    m = re.fullmatch(r"([0-9.]+(?:e[+-]?[0-9]+)?)([kmgt]?)(?:i?b)?", t)
    if m is None:
        raise OptionError(option, text, expected)
    try:
        value = float(m.group(1)) * _UNITS[m.group(2)]
    except ValueError:
        raise OptionError(option, text, expected) from None
    if not (math.isfinite(value) and value >= 1):
        raise OptionError(option, text, expected)
    return int(value)


def format_bytes(n: float) -> str:
    """``62_914_560_000`` -> ``58.6 GiB``."""
    n = float(n)
    if not math.isfinite(n):
        return "an unbounded amount of memory"
    for unit, size in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= size:
            v = n / size
            return f"{v:.3g} {unit}" if v < 1000 else f"{format_number(round(v))} {unit}"
    return f"{int(n)} B"


def format_number(x: float) -> str:
    """``65536`` -> ``65 536``, ``3.2e31`` -> ``3.2e31``, ``0.07`` -> ``0.07`` (for one-line messages)."""
    x = float(x)
    if not math.isfinite(x):
        return str(x)
    if abs(x) < 1e7 and (x == int(x) or abs(x) >= 1000):
        return f"{round(x):,}".replace(",", " ")
    if 1e-3 <= abs(x) < 1000:
        return f"{x:.3g}"
    return f"{x:.3g}".replace("e+", "e").replace("e0", "e").replace("e-0", "e-")


def _as_float(x) -> float:
    """``x`` as a float; inf for an integer too large for one (an extent grown from ``1e308`` px)."""
    try:
        return float(x)
    except OverflowError:
        return math.inf


def check_extent(where: str, what: str, px: float, limit: int = MAX_EXTENT_PX) -> None:
    """Raise :class:`BudgetError` unless ``px`` (``what``'s extent, px) is finite and at most ``limit``.

    ``check_extent("f_number 1e-30", "the CoC", 3e31)`` -> ``f_number 1e-30: the CoC would be 3e31 px
    across; at most 65 536 px is supported``.
    """
    px = _as_float(px)
    if not (math.isfinite(px) and px <= limit):
        raise BudgetError(
            where,
            f"{what} would be {format_number(px)} px across; at most {format_number(limit)} px is supported",
        )


def check_count(where: str, what: str, count: float, limit: float) -> None:
    """Raise :class:`BudgetError` unless ``count`` (of ``what``, e.g. "the orders") is at most ``limit``."""
    count = _as_float(count)
    if not (math.isfinite(count) and count <= limit):
        raise BudgetError(
            where, f"{what} would number {format_number(count)}; at most {format_number(limit)} are supported"
        )


def check_memory(where: str, what: str, nbytes: float, limit: int | None | object = _DEFAULT) -> None:
    """Raise :class:`BudgetError` when ``what`` would need more than the memory budget.

    ``limit`` is bytes, None for no limit, or (default) the budget in force (:func:`max_memory`).
    Non-finite estimates always fail.
    """
    budget = max_memory() if limit is _DEFAULT else limit
    nbytes = _as_float(nbytes)
    if not math.isfinite(nbytes) or (budget is not None and nbytes > budget):  # type: ignore[operator]
        if budget is None or not math.isfinite(nbytes):
            limit_text = "that cannot be allocated"
        else:
            limit_text = f"the memory budget is {format_bytes(budget)} (--max-memory)"  # type: ignore[arg-type]
            machine = machine_memory()
            if nbytes < machine:
                limit_text += f": --max-memory {memory_option(nbytes)} would allow it"
            else:
                limit_text += f", and this machine has {format_bytes(machine)} of memory"
        raise BudgetError(where, f"{what} would need {format_bytes(nbytes)}; {limit_text}")


def memory_option(nbytes: float) -> str:
    """The smallest ``--max-memory`` value of two significant figures at least ``nbytes``: ``5.31 GiB`` ->
    ``5.4G``, ``812.3 MiB`` -> ``820M``, ``13.2 GiB`` -> ``14G``."""
    for unit, size in (("T", 2**40), ("G", 2**30), ("M", 2**20), ("K", 2**10)):
        if nbytes >= size or unit == "K":
            v = max(float(nbytes) / size, 1e-9)
            step = 10.0 ** (math.floor(math.log10(v)) - 1)
            up = math.ceil(round(v / step, 9)) * step
            return f"{up:.{max(0, -int(math.floor(math.log10(step))))}f}{unit}"
    raise AssertionError("unreachable")


#: What torch (CPU and CUDA) and numpy say when an allocation fails.
_ALLOCATION_FAILED = ("can't allocate memory", "out of memory", "DefaultCPUAllocator", "Unable to allocate")


def allocation_failure(err: BaseException) -> str | None:
    """The one line for an allocation that failed although the work was estimated within the budget (the
    machine gave less than the budget assumed: a ``ulimit``, a cgroup, other processes), or None when
    ``err`` is not an allocation failure."""
    text = " ".join(str(err).split())
    failed = isinstance(err, MemoryError) or type(err).__name__ == "OutOfMemoryError"
    if not failed and not (isinstance(err, RuntimeError) and any(t in text for t in _ALLOCATION_FAILED)):
        return None
    m = re.search(r"allocate (\d+) bytes", text) or re.search(r"allocate ([\d.]+ [KMGTPE]i?B)", text)
    size = ""
    if m:
        size = f" of {format_bytes(int(m.group(1)))}" if m.group(1).isdigit() else f" of {m.group(1)}"
    limit = max_memory()
    advice = "lower the resolution, --subpixel or the blur"
    if not limit:
        return f"out of memory: an allocation{size} failed, no work budget set: set --max-memory, or {advice}"
    return (
        f"out of memory: an allocation{size} failed though the work was estimated within the work budget of "
        f"{format_bytes(limit)}: the machine gives less (a ulimit, a container, other processes): set "
        f"--max-memory below what it can give, or {advice}"
    )
