"""The project's conventions: its licence and citation metadata agree with pyproject, and every
third-party import is declared.

An import in ``cavlc/`` is of a hard dependency, or of an optional one: a distribution that only an
extra brings in, imported where a ``try`` catches its ``ImportError`` and the handler says which extra
to install (``pip install "cavlc[cluster]"``), and imported by no module at import time. What the tests
and benchmarks import comes with the dependencies or the ``test`` extra, the one the README installs
before it runs the tests (the lint and type-check tools are in ``dev``).
"""

from __future__ import annotations

import ast
import importlib.metadata
import re
import subprocess
import sys
import tomllib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import pytest
import yaml

import cavlc

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "cavlc"
PYPROJECT: dict[str, Any] = tomllib.loads((ROOT / "pyproject.toml").read_text())
PROJECT: dict[str, Any] = PYPROJECT["project"]
EXTRAS: dict[str, list[str]] = PROJECT.get("optional-dependencies", {})

_REQUIREMENT = re.compile(r"\s*([A-Za-z0-9][A-Za-z0-9._-]*)\s*(?:\[([^\]]*)\])?")
_EXTRA_MARKER = re.compile(r"""extra\s*==\s*["']([^"']+)["']""")


def canonical(name: str) -> str:
    """A distribution's (or an extra's) name as PEP 503 / PEP 685 compare them."""
    return re.sub(r"[-_.]+", "-", name).lower()


def parse_requirement(text: str) -> tuple[str, set[str]]:
    """The name and extras of a requirement string (its version and marker apart)."""
    match = _REQUIREMENT.match(text.split(";", 1)[0])
    assert match is not None, f"expected a requirement, found {text!r}"
    extras = {canonical(e) for e in (match.group(2) or "").split(",") if e.strip()}
    return canonical(match.group(1)), extras


def extra_requirements(distribution: str, extra: str) -> list[str]:
    """What an extra of a distribution requires: cavlc's from pyproject, another's from its installed metadata."""
    if distribution == canonical(PROJECT["name"]):
        return next((reqs for name, reqs in EXTRAS.items() if canonical(name) == extra), [])
    try:
        requires = importlib.metadata.requires(distribution) or []
    except importlib.metadata.PackageNotFoundError:
        return []
    return [r for r in requires if ";" in r and extra in {canonical(e) for e in _EXTRA_MARKER.findall(r)}]


def declared(requirements: Iterable[str]) -> set[str]:
    """The distributions that requirements name, those their extras name included (``dask[distributed]``
    declares dask and distributed; ``cavlc[cluster]`` what the cluster extra declares)."""
    names: set[str] = set()
    done: set[tuple[str, str]] = set()
    todo = list(requirements)
    while todo:
        name, extras = parse_requirement(todo.pop())
        names.add(name)
        for extra in extras - {e for n, e in done if n == name}:
            done.add((name, extra))
            todo.extend(extra_requirements(name, extra))
    return names


@cache
def module_distributions() -> dict[str, set[str]]:
    """Top-level module -> the installed distributions that provide it."""
    return {m: {canonical(d) for d in ds} for m, ds in importlib.metadata.packages_distributions().items()}


@dataclass(frozen=True)
class Import:
    path: Path
    line: int
    module: str  # the top-level module
    at_import_time: bool  # at module level (not in a function body)
    guard_messages: tuple[str, ...]  # the strings of the ImportError handlers of the try blocks around it

    def where(self) -> str:
        return f"{self.path.relative_to(ROOT)}:{self.line}"


def _catches_import_error(handler: ast.ExceptHandler) -> bool:
    if handler.type is None:
        return True
    kinds = handler.type.elts if isinstance(handler.type, ast.Tuple) else [handler.type]
    return any(isinstance(k, ast.Name) and k.id in ("ImportError", "ModuleNotFoundError") for k in kinds)


def _strings(nodes: Iterable[ast.AST]) -> Iterator[str]:
    for node in nodes:
        for sub in ast.walk(node):
            if isinstance(sub, ast.Constant) and isinstance(sub.value, str):
                yield sub.value


def imports(path: Path) -> list[Import]:
    """Every absolute import of a file, with where it runs and what guards it."""
    found: list[Import] = []

    def visit(node: ast.AST, in_function: bool, guards: tuple[str, ...]) -> None:
        if isinstance(node, ast.Import | ast.ImportFrom):
            modules = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else ([node.module] if node.level == 0 and node.module else [])
            )
            for m in modules:
                found.append(Import(path, node.lineno, m.split(".")[0], not in_function, guards))
            return
        if isinstance(node, ast.Try | ast.TryStar):
            handlers = [h for h in node.handlers if _catches_import_error(h)]
            # the handlers' messages, adjacent string literals joined as Python joins them
            said = tuple(_strings(handlers))
            for child in node.body:
                visit(child, in_function, (*guards, " ".join(said)) if handlers else guards)
            for child in [*node.handlers, *node.orelse, *node.finalbody]:
                visit(child, in_function, guards)
            return
        function = isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda)
        for child in ast.iter_child_nodes(node):
            visit(child, in_function or function, guards)

    visit(ast.parse(path.read_text(), filename=str(path)), False, ())
    return found


def third_party(sites: Iterable[Import], local: Iterable[str] = ()) -> list[Import]:
    own = {canonical(PROJECT["name"]), *local}
    return [s for s in sites if s.module not in sys.stdlib_module_names and s.module not in own]


def package_imports() -> list[Import]:
    return third_party(site for path in sorted(PACKAGE.rglob("*.py")) for site in imports(path))


# -- licence and citation ---------------------------------------------------------------------------


def citation() -> dict[str, Any]:
    doc = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    assert isinstance(doc, dict)
    return doc


def test_citation_cff_is_cff_1_2_0_of_this_version() -> None:
    doc = citation()
    assert doc["cff-version"] == "1.2.0"
    assert doc["type"] == "software"
    assert doc["title"] == PROJECT["name"]
    assert str(doc["version"]) == cavlc.__version__ == importlib.metadata.version("cavlc")
    assert doc["license"] == "MIT"
    assert doc["message"]
    assert [a.get("name") for a in doc["authors"]] == [a["name"] for a in PROJECT["authors"]]


def test_citation_cff_cites_the_paper_cavlc_implements() -> None:
    """The paper of the README (its title, as the README gives it), its authors in the paper's order."""
    (paper,) = [r for r in citation()["references"] if r["type"] == "conference-paper"]
    assert paper["title"] in " ".join((ROOT / "README.md").read_text().split())
    assert [a["family-names"] for a in paper["authors"]] == ["Du", "Chen", "Li", "Dong", "Ha", "Labi"]
    assert paper["year"] == 2021
    assert "Transportation Research Board" in paper["conference"]["name"]
    for author in paper["authors"]:
        assert re.fullmatch(r"https://orcid\.org/\d{4}-\d{4}-\d{4}-\d{3}[\dX]", author["orcid"]), author


def test_the_licence_is_mit_everywhere() -> None:
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License\n")
    assert "Copyright (c) 2026 cavlc developers" in text
    assert "Permission is hereby granted, free of charge, to any person obtaining a copy" in text
    assert 'THE SOFTWARE IS PROVIDED "AS IS", WITHOUT WARRANTY OF ANY KIND' in text
    license_ = PROJECT["license"]
    assert (license_ if isinstance(license_, str) else license_.get("text")) == "MIT"
    assert citation()["license"] == "MIT"


# -- declared dependencies ----------------------------------------------------------------------------


def test_every_third_party_import_of_the_package_is_declared() -> None:
    hard = declared(PROJECT["dependencies"])
    problems = []
    for site in package_imports():
        dists = module_distributions().get(site.module)
        if not dists:
            problems.append(f"{site.where()}: {site.module}: expected an installed distribution, found none")
        elif not dists & hard:
            extras = [e for e, reqs in EXTRAS.items() if dists & declared(reqs)]
            hint = [e for e in extras if any(f'pip install "cavlc[{e}]"' in said for said in site.guard_messages)]
            if not extras:
                problems.append(f"{site.where()}: {site.module}: declared neither in dependencies nor in an extra")
            elif site.at_import_time or not hint:
                problems.append(
                    f"{site.where()}: {site.module} (extra {'/'.join(extras)}): expected an import in a function, "
                    f'in a try whose ImportError handler says pip install "cavlc[EXTRA]"'
                )
    assert not problems, "\n".join(problems)


def test_no_module_imports_an_optional_dependency_at_import_time() -> None:
    """Importing every module of cavlc loads none of the optional distributions (``dask``, ``distributed``)."""
    hard = declared(PROJECT["dependencies"])
    optional: set[str] = set()
    for site in package_imports():
        dists = module_distributions().get(site.module, set())
        if dists and not dists & hard:
            for reqs in EXTRAS.values():
                if dists & declared(reqs):
                    optional |= declared(reqs) - hard - {canonical(PROJECT["name"])}
    assert optional, "expected an optional dependency (the cluster extra's dask)"
    forbidden = sorted(m for m, ds in module_distributions().items() if ds & optional)
    modules = sorted(
        ".".join(p.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
        for p in PACKAGE.rglob("*.py")
        if p.name != "__main__.py"
    )
    code = (
        "import importlib, sys\n"
        f"for m in {modules!r}:\n"
        "    importlib.import_module(m)\n"
        f"print(sorted({{m.split('.')[0] for m in sys.modules}} & set({forbidden!r})))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().splitlines()[-1] == "[]", f"importing cavlc's modules loaded {out.stdout}"


def test_the_test_extra_brings_what_the_tests_and_benchmarks_import() -> None:
    """``pip install -e ".[test]"`` (the README's) is enough to run the tests, the benchmark smoke test and
    the Dask executor's tests included; the lint and type-check tools are in ``dev``."""
    for_tests = declared(PROJECT["dependencies"]) | declared(EXTRAS["test"])
    assert {"dask", "distributed"} <= for_tests
    local = {p.stem for d in ("tests", "benchmarks") for p in (ROOT / d).rglob("*.py")} | {"tests", "benchmarks"}
    problems = []
    for directory in ("tests", "benchmarks"):
        for path in sorted((ROOT / directory).rglob("*.py")):
            for site in third_party(imports(path), local):
                dists = module_distributions().get(site.module, set())
                if not dists & for_tests:
                    problems.append(f"{site.where()}: {site.module} ({', '.join(sorted(dists)) or 'not installed'})")
    assert not problems, "expected in the dependencies or the test extra:\n" + "\n".join(problems)
    # CI lints and type-checks, so it installs dev beside test
    assert {"mypy", "ruff"} <= declared(EXTRAS["dev"])
    assert '-e ".[test,dev]"' in (ROOT / ".ci" / "run").read_text()


def test_the_readme_says_what_each_extra_is_for() -> None:
    readme = (ROOT / "README.md").read_text()
    missing = [e for e in EXTRAS if f"`{e}`" not in readme and f"[{e}]" not in readme]
    assert not missing, f"extras the README does not name: {missing}"
    assert 'pip install "cavlc[cluster]"' in readme


def test_without_the_cluster_extra_a_scheduler_says_how_to_get_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from cavlc.experiments.executors import run_sweep
    from cavlc.experiments.plan import SweepError, plan_sweep
    from cavlc.experiments.report import quick
    from cavlc.scenario import load_scenario

    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed: ImportError, as if not installed
    plan = plan_sweep(quick(load_scenario(ROOT / "scenarios" / "fig7_feasibility.yaml")))
    with pytest.raises(SweepError, match=re.escape('pip install "cavlc[cluster]"')):
        run_sweep(plan, tmp_path / "out", scheduler="tcp://127.0.0.1:1")
