"""The package map of docs/architecture.md, checked: no import circle, no upward arrow.

Every module's imports of other cinelens modules (module level and inside functions) are read
with :mod:`ast`; each package has a layer, and a module may import only from lower layers or its
own package. Siblings on one layer (``shot``/``trace``, ``focus``/``filters``) do not import each
other.
"""

from __future__ import annotations

import ast
import functools
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "cinelens"

#: Layer of each top-level part of the package, lowest first (docs/architecture.md, "Package map").
LAYERS: dict[str, int] = {
    "errors": 0,
    "threads": 0,
    "crashlog": 0,
    "native_stderr": 0,
    "_heap": 0,
    "__init__": -1,  # the package root: __version__ only, importable from every layer
    "budget": 1,
    "optics": 2,
    "camera": 3,
    "scene": 4,
    "image": 5,
    "samples": 6,
    "shot": 7,
    "trace": 7,
    "focus": 8,
    "filters": 8,
    "render": 9,
    "farm": 10,
    "cli": 11,
    "__main__": 12,
}


def _part(module: str) -> str:
    """``cinelens.focus.splat`` -> ``focus``; ``cinelens`` -> ``__init__``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


@functools.cache
def _module_paths() -> dict[str, Path]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        name = ".".join(rel.parts)
        out[name.removesuffix(".__init__")] = path
    return out


def _imports(name: str, path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.startswith("cinelens"))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                target = f"{base}.{node.module}" if node.module else base
            else:
                target = node.module or ""
            if target.startswith("cinelens"):
                # ``from cinelens.focus import splat`` imports the module cinelens.focus.splat
                subs = {f"{target}.{a.name}" for a in node.names} & set(_module_paths())
                found.update(subs or {target})
    return found


MODULES = _module_paths()


def test_every_part_has_a_layer():
    assert {_part(m) for m in MODULES} <= set(LAYERS), sorted({_part(m) for m in MODULES} - set(LAYERS))


@pytest.mark.parametrize("name", sorted(MODULES))
def test_no_upward_or_sideways_import(name):
    own = _part(name)
    bad = [
        target
        for target in sorted(_imports(name, MODULES[name]))
        if _part(target) != own and LAYERS.get(_part(target), 99) >= LAYERS[own]
    ]
    assert not bad, f"{name} (layer {LAYERS[own]}) imports {bad}"


def test_no_import_circle_between_modules():
    graph = {m: {t for t in _imports(m, p) if t in MODULES and t != m} for m, p in MODULES.items()}
    state: dict[str, int] = {}

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        for t in graph[m]:
            if state.get(t) == 1:
                cycle = stack[stack.index(t) :] + [t] if t in stack else [m, t]
                raise AssertionError("import circle: " + " -> ".join(cycle))
            if t not in state:
                visit(t, [*stack, t])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
