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
    "_lazy": 0,
    "__init__": -1,  # the package root: __version__ only, importable from every layer
    "budget": 1,
    "optics": 2,
    "camera": 3,
    "scene": 4,
    "image": 5,
    "samples": 6,
    "cache_limit": 5,  # the disk caches' bound (size limit, eviction, inventory): no torch
    "cache": 6,  # the disk caches' storage (PSF banks, filter kernels)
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


def _from_target(node: ast.ImportFrom, package: str) -> str:
    """The module a ``from ... import`` statement in ``package`` imports from (relative ones resolved)."""
    if not node.level:
        return node.module or ""
    base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
    return f"{base}.{node.module}" if node.module else base


def _imports(name: str, path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.startswith("cinelens"))
        elif isinstance(node, ast.ImportFrom):
            target = _from_target(node, package)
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


def _private_imports(name: str, path: Path) -> list[str]:
    """``module.name`` for each underscore name that ``name`` imports from another cinelens module."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            target = _from_target(node, package)
            if target.startswith("cinelens") and target != name:
                found += [
                    f"{target}.{a.name}"
                    for a in node.names
                    if a.name.startswith("_") and a.name != "__version__"
                ]
        elif isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__"):
            # ``module._name`` through an imported module (``from cinelens.focus import splat as _s``)
            if isinstance(node.value, ast.Name) and node.value.id in _module_aliases(tree):
                found.append(f"{_module_aliases(tree)[node.value.id]}.{node.attr}")
    return found


@functools.cache
def _aliases_of(tree_id: int, tree: ast.AST) -> dict[str, str]:
    out = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update({(a.asname or a.name): a.name for a in node.names if a.name.startswith("cinelens")})
        elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("cinelens"):
            for a in node.names:
                if f"{node.module}.{a.name}" in MODULES:
                    out[a.asname or a.name] = f"{node.module}.{a.name}"
    return out


def _module_aliases(tree: ast.AST) -> dict[str, str]:
    return _aliases_of(id(tree), tree)


@pytest.mark.parametrize("name", sorted(MODULES))
def test_no_private_name_imported_from_another_module(name):
    """A module uses another through its public names only (an underscore name is the module's own)."""
    assert not _private_imports(name, MODULES[name]), _private_imports(name, MODULES[name])


#: What file I/O is done with: a focus/ module imports none of these (it is compute only: samples and a
#: camera in, an image out; the PSF cache's files are :mod:`cinelens.cache`'s).
FILE_IO = ("os", "io", "pathlib", "shutil", "tempfile", "glob", "OpenImageIO", "pxr", "cinelens.image")


@pytest.mark.parametrize("name", sorted(m for m in MODULES if _part(m) == "focus"))
def test_focus_holds_no_file_io(name):
    tree = ast.parse(MODULES[name].read_text())
    bad = []
    for node in ast.walk(tree):
        mods = []
        if isinstance(node, ast.Import):
            mods = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and not node.level:
            mods = [node.module or ""]
        bad += [m for m in mods if any(m == io or m.startswith(io + ".") for io in FILE_IO)]
        if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "open":
            bad.append("open()")
        if (
            isinstance(node, ast.Attribute)
            and node.attr in ("save", "load")
            and getattr(node.value, "id", "") == "torch"
        ):
            bad.append(f"torch.{node.attr}")
    assert not bad, f"{name} does file I/O: {bad}"
