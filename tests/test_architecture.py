"""Rooms with one-way doors: the model knows nothing of YAML, schemas, files' formats or the CLI."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "cavlc"

#: Modules of the pure core and what they must never import.
PURE = [PACKAGE / "config.py", PACKAGE / "units.py", PACKAGE / "fields.py", *sorted((PACKAGE / "core").glob("*.py"))]
FORBIDDEN = (
    "yaml",
    "jsonschema",
    "typer",
    "click",
    "rich",
    "rerun",
    "dask",
    "pyarrow",
    "cavlc.scenario",
    "cavlc.yamlsource",
    "cavlc.schema",
    "cavlc.cli",
)


def imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


@pytest.mark.parametrize("path", PURE, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_pure_modules_import_downward_only(path: Path) -> None:
    bad = {m for m in imported_modules(path) for f in FORBIDDEN if m == f or m.startswith(f + ".")}
    assert not bad, f"{path.name} imports {sorted(bad)}"


def test_loader_does_not_import_the_cli() -> None:
    for name in ("scenario.py", "yamlsource.py", "schema.py", "fields.py", "units.py", "errors.py"):
        assert "cavlc.cli" not in imported_modules(PACKAGE / name), name
