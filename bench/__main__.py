"""Run the benchmarks and keep the latest results in docs/benchmarks.md.

Usage: ``python -m bench [--only TOPIC[,TOPIC]] [--device cpu|cuda] [--quick]``.

Each module ``bench/bench_<topic>.py`` defines ``run(report)`` and calls
``report.add(name, value, unit, target=..., better="lower"|"higher", note=...)`` for every
figure. Each figure is printed beside its target; docs/benchmarks.md keeps one section per
topic, so running one topic leaves the others' latest results in place.
"""

from __future__ import annotations

import argparse
import importlib
import platform
import re
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "benchmarks.md"


@dataclass
class Figure:
    name: str
    value: float | str
    unit: str
    target: float | None = None
    better: str = "lower"
    note: str = ""

    @property
    def status(self) -> str:
        if self.target is None or isinstance(self.value, str):
            return ""
        ok = self.value <= self.target if self.better == "lower" else self.value >= self.target
        return "PASS" if ok else "MISS"

    def target_text(self) -> str:
        if self.target is None:
            return "—"
        return ("≤ " if self.better == "lower" else "≥ ") + _fmt(self.target) + " " + self.unit


@dataclass
class Report:
    topic: str
    device: str = "cpu"
    quick: bool = False
    figures: list[Figure] = field(default_factory=list)

    def add(
        self,
        name: str,
        value: float | str,
        unit: str = "",
        *,
        target: float | None = None,
        better: str = "lower",
        note: str = "",
    ) -> Figure:
        f = Figure(name, value, unit, target, better, note)
        self.figures.append(f)
        print(
            f"  {name:<58} {_fmt(value):>12} {unit:<10} target {f.target_text():<16} {f.status}"
            + (f"  ({note})" if note else ""),
            flush=True,
        )
        return f

    def markdown(self, seconds: float) -> str:
        lines = [
            f"## {self.topic}",
            "",
            f"Run {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} on {_machine()}, "
            f"device {self.device}, {seconds:.0f} s.",
            "",
            "| figure | value | target | status | note |",
            "| --- | --- | --- | --- | --- |",
        ]
        for f in self.figures:
            lines.append(
                f"| {f.name} | {_fmt(f.value)} {f.unit} | {f.target_text()} | {f.status} | {f.note} |"
            )
        return "\n".join(lines) + "\n"


def _fmt(v) -> str:
    if isinstance(v, str):
        return v
    if v == 0:
        return "0"
    a = abs(v)
    if a >= 1e5 or a < 1e-3:
        return f"{v:.3g}"
    return f"{v:.3f}".rstrip("0").rstrip(".") if a < 100 else f"{v:.1f}"


def _machine() -> str:
    import os

    return f"{platform.machine()} {os.cpu_count()} cores, Python {platform.python_version()}"


def topics() -> list[str]:
    return sorted(p.stem[len("bench_") :] for p in (ROOT / "bench").glob("bench_*.py"))


def _merge(sections: dict[str, str]) -> None:
    old = DOC.read_text() if DOC.exists() else ""
    existing: dict[str, str] = {}
    for m in re.finditer(r"^## (\S+)\n(.*?)(?=^## |\Z)", old, flags=re.S | re.M):
        existing[m.group(1)] = f"## {m.group(1)}\n{m.group(2)}"
    existing.update(sections)
    head = (
        "# Benchmarks\n\nLatest results of `make bench` (`python -m bench`); each section is rewritten when "
        "its topic runs. Targets come from the issues. Timings are wall-clock on the machine named.\n\n"
    )
    DOC.write_text(head + "\n".join(existing[k].rstrip() + "\n" for k in sorted(existing)))


def main() -> None:
    ap = argparse.ArgumentParser(prog="python -m bench", description=__doc__.splitlines()[0])
    ap.add_argument("--only", default="", help="comma-separated topics: " + ", ".join(topics()))
    ap.add_argument("--device", default="cpu", help="torch device for the benchmarks that use one")
    ap.add_argument("--quick", action="store_true", help="smaller inputs (a smoke run; not for the record)")
    args = ap.parse_args()
    chosen = [t for t in args.only.split(",") if t] or topics()
    unknown = set(chosen) - set(topics())
    if unknown:
        ap.error(f"unknown topic(s) {', '.join(sorted(unknown))}; choose from {', '.join(topics())}")
    sections = {}
    for topic in chosen:
        print(f"[{topic}]", flush=True)
        report = Report(topic, device=args.device, quick=args.quick)
        t0 = time.perf_counter()
        importlib.import_module(f"bench.bench_{topic}").run(report)
        sections[topic] = report.markdown(time.perf_counter() - t0)
    if not args.quick:
        _merge(sections)
        print(f"results written to {DOC.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
