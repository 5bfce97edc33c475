"""``python -m tests.fuzz`` (``make fuzz``): run the fuzz generators for N minutes and write a report.

Usage: ``python -m tests.fuzz [--minutes 10] [--workers 2] [--timeout 60] [--budget-mb 2048]
[--only shots,exr,options,extremes] [--report docs/fuzz.md]``.

Every case runs in a child process with the memory budget (``RLIMIT_AS``) and the time limit (see
``_runner.py``), on ``--workers`` fork servers. The report (Markdown; docs/fuzz.md by default,
kept in git with the latest run) counts the cases per command and lists each kind of failure --
tracebacks, hangs, memory kills, bad exit codes and stderr, corrupt outputs -- grouped by their
last error line, each with a reproducer: the command line, how its input was made, and a copy of
its files under tests/_artifacts/fuzz/ (not in git).
"""

from __future__ import annotations

import argparse
import platform
import re
import shutil
import sys
import tempfile
import threading
import time
from collections import Counter, defaultdict
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from tests.fuzz import generators as gen
from tests.fuzz._runner import MEMORY_BUDGET, ROOT, Case, Result, problems_of, run_case

KINDS = {
    "traceback": "Tracebacks",
    "hang": "Hangs",
    "memory": "Memory kills (the case ran out of its budget)",
    "signal": "Killed by a signal",
    "exit-code": "Exit codes other than 0 or 2",
    "stderr": "stderr not one `cinelens: error:` line (plus warnings)",
    "nanobind": "nanobind leak messages",
    "forbidden": "Forbidden text in the output",
    "corrupt-output": "Corrupt outputs under a final name",
    "input-modified": "Inputs modified (a command wrote over what it read)",
}
FAMILIES = {
    "shots": lambda: gen.shot_cases(),
    "exr": lambda: gen.exr_cases(),
    "options": lambda: gen.option_cases(),
    "extremes": lambda: gen.extreme_cases(),
}


class _TimeUp(Exception):
    pass


class Tally:
    def __init__(self, artifacts: Path) -> None:
        self.lock = threading.Lock()
        self.cases: Counter[str] = Counter()
        self.ok: Counter[str] = Counter()
        self.seconds: Counter[str] = Counter()
        self.failures: dict[tuple[str, str, str], list[tuple[Case, Result, str]]] = defaultdict(list)
        self.artifacts = artifacts
        self.saved = 0

    def add(self, case: Case, r: Result) -> None:
        found = problems_of(r, case)
        with self.lock:
            self.cases[case.command] += 1
            self.seconds[case.command] += r.seconds
            if not found:
                self.ok[case.command] += 1
                shutil.rmtree(r.folder, ignore_errors=True)
                return
            kind, detail = found[0]
            key = (kind, case.command, _signature(detail, r))
            keep = ""
            if len(self.failures[key]) < 3:
                self.saved += 1
                keep_dir = self.artifacts / f"{self.saved:04d}-{kind}"
                shutil.copytree(r.folder, keep_dir, symlinks=True, dirs_exist_ok=True)
                (keep_dir / "command.txt").write_text(case.command_line(keep_dir) + "\n# " + case.note + "\n")
                keep = str(keep_dir.relative_to(ROOT)) if keep_dir.is_relative_to(ROOT) else str(keep_dir)
            self.failures[key].append((case, r, keep))
            shutil.rmtree(r.folder, ignore_errors=True)


def _signature(detail: str, r: Result) -> str:
    """What groups failures: the last error line, numbers and paths blurred."""
    text = detail
    if not text or text.startswith(("exit code", "still running")):
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        text = lines[-1] if lines else detail
    text = re.sub(r"/[^\s:'\"]+", "PATH", text)
    text = re.sub(r"\d+(\.\d+)?(e[-+]?\d+)?", "N", text)
    return text[:160] if "Error" in text.split(":")[0] else text[:64]  # a traceback's exception in full


def run(minutes: float, workers: int, timeout: float, budget: int, only: list[str], tally: Tally, root: Path):
    deadline = time.monotonic() + minutes * 60
    pool = ThreadPoolExecutor(max_workers=workers)
    slots = threading.local()
    counter = iter(range(10**9))
    free = threading.Semaphore(workers * 2)

    def work(case: Case, n: int) -> None:
        try:
            if not hasattr(slots, "slot"):
                slots.slot = next(counter) % workers
            r = run_case(
                case, root / f"case{n:06d}", timeout=timeout, budget=budget, finalize=True, slot=slots.slot
            )
            tally.add(case, r)
        except Exception as e:  # noqa: BLE001 - a runner problem must not stop the run
            print(f"fuzz: runner error on {case.command_line()}: {e}", file=sys.stderr)
        finally:
            free.release()

    numbers = iter(range(10**9))
    strategy = st.one_of(*(FAMILIES[f]() for f in only))

    @settings(
        max_examples=10**6,
        deadline=None,
        database=None,
        phases=[Phase.generate],
        suppress_health_check=list(HealthCheck),
    )
    @given(case=strategy)
    def loop(case: Case) -> None:
        if time.monotonic() > deadline:
            raise _TimeUp
        free.acquire()
        n = next(numbers)
        pool.submit(work, case, n)
        if n % 50 == 0:
            print(f"fuzz: {n} cases, {sum(len(v) for v in tally.failures.values())} failures", flush=True)

    while time.monotonic() < deadline:
        try:
            loop()
        except _TimeUp:
            break
    pool.shutdown(wait=True)


def report(tally: Tally, args, seconds: float) -> str:
    total = sum(tally.cases.values())
    failed = sum(len(v) for v in tally.failures.values())
    by_kind: dict[str, Counter[str]] = defaultdict(Counter)
    for (kind, command, _), items in tally.failures.items():
        by_kind[command][kind] += len(items)
    lines = [
        "# Fuzz report",
        "",
        "The latest `make fuzz` run (`python -m tests.fuzz`; see tests/fuzz/). Every case ran in a child "
        f"process limited to {args.budget_mb} MiB of allocation beyond its interpreter (RLIMIT_AS) and "
        f"{args.timeout:g} s; it must end with exit 0 or 2, at most one `cinelens: error:` line as the last "
        "line of stderr (plus `cinelens: warning:` lines), no traceback, no nanobind line, and every image "
        "it left under a final name must read back with OpenImageIO; every input must be left as it was "
        "written. Reproducers name the case folder "
        "CASE; a copy of each one's files is under tests/_artifacts/fuzz/ (not kept in git).",
        "",
        f"Run {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} on {platform.machine()} "
        f"({platform.python_implementation()} {platform.python_version()}), {seconds / 60:.1f} min, "
        f"{args.workers} worker(s), generators: {', '.join(args.only)}: **{total} cases, {failed} failed**.",
        "",
        "## Cases per command",
        "",
        "| command | cases | ok | mean s | " + " | ".join(KINDS) + " |",
        "| --- | ---: | ---: | ---: | " + " | ".join("---:" for _ in KINDS) + " |",
    ]
    for command in sorted(tally.cases):
        n = tally.cases[command]
        lines.append(
            f"| `{command}` | {n} | {tally.ok[command]} | {tally.seconds[command] / n:.2f} | "
            + " | ".join(str(by_kind[command][k] or "") for k in KINDS)
            + " |"
        )
    for kind, title in KINDS.items():
        groups = [(key, v) for key, v in tally.failures.items() if key[0] == kind]
        if not groups:
            continue
        lines += ["", f"## {title}", ""]
        for (_, command, sig), items in sorted(groups, key=lambda g: (g[0][1], -len(g[1]))):
            case, r, keep = items[0]
            lines += [
                f"- **`{command}`** × {len(items)}: `{sig}`",
                f"  - reproducer: `{case.command_line()}` ({case.note})"
                + (f"; files in `{keep}`" if keep else ""),
                f"  - exit {r.rc}, signal {r.signal}, {r.seconds:.1f} s, {r.max_rss_mb:.0f} MB RSS",
            ]
    if not failed:
        lines += ["", "No failures."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tests.fuzz", description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--workers", type=int, default=2, choices=(1, 2))
    ap.add_argument("--timeout", type=float, default=60.0, help="seconds per case (a hang after that)")
    ap.add_argument("--budget-mb", type=int, default=MEMORY_BUDGET >> 20)
    ap.add_argument("--only", default="shots,exr,options,extremes")
    ap.add_argument("--report", type=Path, default=ROOT / "docs" / "fuzz.md")
    ap.add_argument("--artifacts", type=Path, default=ROOT / "tests" / "_artifacts" / "fuzz")
    args = ap.parse_args(argv)
    args.only = [f.strip() for f in args.only.split(",") if f.strip()]
    unknown = [f for f in args.only if f not in FAMILIES]
    if unknown:
        ap.error(f"--only: unknown generator {unknown[0]!r}; expected some of {', '.join(FAMILIES)}")
    shutil.rmtree(args.artifacts, ignore_errors=True)
    args.artifacts.mkdir(parents=True)
    tally = Tally(args.artifacts)
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="cinelens-fuzz-") as root:
        run(args.minutes, args.workers, args.timeout, args.budget_mb << 20, args.only, tally, Path(root))
    text = report(tally, args, time.monotonic() - t0)
    args.report.write_text(text)
    total, failed = sum(tally.cases.values()), sum(len(v) for v in tally.failures.values())
    print(f"fuzz: {total} cases, {failed} failed; report: {args.report}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
