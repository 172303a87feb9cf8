"""Rooms with one-way doors, checked from the imports (absolute and relative) of every module.

The package is in layers, each importing only its own and the ones below:

0. ``cavlc.core`` (the model; its configuration ``cavlc.core.config``), ``cavlc.errors``,
   ``cavlc._version`` and ``cavlc.provenance`` (what made an output: versions, commit, command line);
1. ``cavlc.scenario``: the scenario language (YAML, schema, units, field paths, semantic checks);
2. ``cavlc.outputs``: trace files, recordings, run summaries;
3. ``cavlc.experiments``: sweeps, results, statistics, figures, reports;
4. ``cavlc.api`` (the Python API), ``cavlc.cli`` built on it (and ``cavlc.__main__``), and the
   package's face ``cavlc`` (``__init__``), which re-exports the API.

The core also imports no third-party package that reads files' formats, draws or talks to a user.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "cavlc"

LAYERS = {
    "cavlc.core": 0,
    "cavlc.errors": 0,
    "cavlc": 4,  # the package's face (__init__: the API, re-exported)
    "cavlc._version": 0,
    "cavlc.scenario": 1,
    "cavlc.outputs": 2,
    "cavlc.experiments": 3,
    "cavlc.provenance": 0,
    "cavlc.api": 4,
    "cavlc.cli": 4,
    "cavlc.__main__": 4,
}

#: Third-party packages the model never imports.
CORE_FORBIDDEN = ("yaml", "jsonschema", "typer", "click", "rich", "rerun", "dask", "pyarrow", "matplotlib")
#: Of the scenario language, these must stay importable without YAML or JSON Schema (sweep workers use them).
LIGHT = ("cavlc/scenario/fields.py", "cavlc/scenario/units.py", "cavlc/core/config.py")


def module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imported_modules(path: Path) -> set[str]:
    """Absolute names of everything ``path`` imports; relative imports resolved against its package."""
    return imports_of(path.read_text(), module_name(path), path.name == "__init__.py")


def imports_of(source: str, name: str, is_package: bool) -> set[str]:
    tree = ast.parse(source)
    package = name if is_package else name.rpartition(".")[0]
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level == 0:
                base = node.module or ""
            else:
                parts = package.split(".")
                anchor = parts[: len(parts) - (node.level - 1)]
                base = ".".join([*anchor, *([node.module] if node.module else [])])
            names.add(base)
            if node.module is None or node.level > 0:  # `from . import x`: x may be a module
                names.update(f"{base}.{alias.name}" for alias in node.names)
    return names


def layer(module: str) -> int | None:
    """The layer of a cavlc module (``None`` for anything else)."""
    best: tuple[int, int] | None = None
    for prefix, rank in LAYERS.items():
        if (module == prefix or module.startswith(prefix + ".")) and (best is None or len(prefix) > best[0]):
            best = (len(prefix), rank)
    return None if best is None else best[1]


MODULES = sorted(PACKAGE.rglob("*.py"))


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_imports_go_downward_only(path: Path) -> None:
    me = layer(module_name(path))
    assert me is not None, path
    up = {m for m in imported_modules(path) if (lv := layer(m)) is not None and lv > me}
    assert not up, f"{module_name(path)} (layer {me}) imports {sorted(up)} from a higher layer"


@pytest.mark.parametrize("path", sorted((PACKAGE / "core").rglob("*.py")), ids=lambda p: p.name)
def test_the_core_imports_no_format_drawing_or_ui_package(path: Path) -> None:
    bad = {m for m in imported_modules(path) for f in CORE_FORBIDDEN if m == f or m.startswith(f + ".")}
    assert not bad, f"{path.name} imports {sorted(bad)}"


@pytest.mark.parametrize("rel", LIGHT)
def test_light_modules_need_no_yaml_or_schema(rel: str) -> None:
    bad = {m for m in imported_modules(PACKAGE.parent / rel) if m.split(".")[0] in ("yaml", "jsonschema")}
    bad |= {m for m in imported_modules(PACKAGE.parent / rel) if m.startswith("cavlc.scenario.loader")}
    assert not bad, f"{rel} imports {sorted(bad)}"


def test_relative_imports_are_resolved() -> None:
    """The check sees through ``from ..outputs import x`` as it does through absolute imports."""
    got = imports_of("from ..outputs import recording\nfrom . import loop\n", "cavlc.core.probe", False)
    assert {"cavlc.outputs", "cavlc.outputs.recording", "cavlc.core", "cavlc.core.loop"} <= got
    assert layer("cavlc.outputs.recording") == 2 > layer("cavlc.core.loop") == 0  # type: ignore[operator]
