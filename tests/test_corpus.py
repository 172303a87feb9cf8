"""A corpus of bad scenario files, each with one deliberate mistake.

Every file under ``tests/corpus/bad/`` starts with its expectation::

    # expect: LINE[:COLUMN] PATH

``PATH`` is :attr:`Diagnostic.path` (``-`` for the document itself). An
optional second line ``# hint: TEXT`` asks that the same diagnostic's hint
contain ``TEXT``. Files that cannot carry a comment (an empty file) are
written by the tests themselves.
"""

from __future__ import annotations

import re
import resource
import subprocess
import sys
import time
import tracemalloc
from dataclasses import dataclass
from pathlib import Path

import pytest

from cavlc.errors import Diagnostic, ScenarioError
from cavlc.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
CORPUS = Path(__file__).resolve().parent / "corpus" / "bad"
SCENARIOS = sorted((ROOT / "scenarios").glob("*.yaml"))
BAD_FILES = sorted(CORPUS.glob("*.yaml"))

_EXPECT = re.compile(rb"^# expect: (?P<line>\d+)(?::(?P<column>\d+))? (?P<path>\S+)\s*$")
_HINT = re.compile(rb"^# hint: (?P<hint>.+?)\s*$")


@dataclass(frozen=True)
class Expectation:
    line: int
    column: int | None
    path: str
    hint: str | None


def expectation(path: Path) -> Expectation:
    # Read as bytes: some corpus files are deliberately not UTF-8.
    lines = path.read_bytes().split(b"\n")
    match = _EXPECT.match(lines[0])
    assert match, f"{path.name}: the first line must be '# expect: LINE[:COLUMN] PATH'"
    hint = _HINT.match(lines[1]) if len(lines) > 1 else None
    column = match.group("column")
    field_path = match.group("path").decode()
    return Expectation(
        line=int(match.group("line")),
        column=int(column) if column else None,
        path="" if field_path == "-" else field_path,
        hint=hint.group("hint").decode() if hint else None,
    )


def diagnostics_of(path: Path) -> tuple[Diagnostic, ...]:
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert info.value.diagnostics, "a ScenarioError without diagnostics"
    return info.value.diagnostics


def check_messages(path: Path, diagnostics: tuple[Diagnostic, ...]) -> None:
    for d in diagnostics:
        text = d.format()
        assert f"{path}:{d.line}:{d.column}" in text
        assert "expected" in text and "found" in text
        assert d.file == str(path)
        assert d.line >= 1 and d.column >= 1
    # One problem, one diagnostic: the same message twice is noise.
    assert len(set(diagnostics)) == len(diagnostics), [d.format() for d in diagnostics]


def test_corpus_is_large_enough() -> None:
    assert len(BAD_FILES) >= 30


@pytest.mark.parametrize("path", BAD_FILES, ids=[p.stem for p in BAD_FILES])
def test_bad_file_is_rejected_at_the_expected_place(path: Path) -> None:
    want = expectation(path)
    diagnostics = diagnostics_of(path)
    check_messages(path, diagnostics)
    found = [(d.line, d.column, d.path) for d in diagnostics]
    at = [d for d in diagnostics if d.line == want.line and d.path == want.path]
    assert at, f"no diagnostic at line {want.line} path {want.path!r}; got {found}"
    if want.column is not None:
        assert any(d.column == want.column for d in at), f"wanted column {want.column}; got {found}"
    if want.hint is not None:
        assert any(want.hint in d.hint for d in at), [d.hint for d in at]


def test_every_diagnostic_of_a_one_mistake_file_is_about_that_mistake() -> None:
    """Files with one mistake report nothing spurious elsewhere (e.g. a missing key that is present)."""
    for path in BAD_FILES:
        want = expectation(path)
        lines = {d.line for d in diagnostics_of(path)}
        assert lines == {want.line}, f"{path.name}: diagnostics on lines {sorted(lines)}"


def test_empty_file(tmp_path: Path) -> None:
    path = tmp_path / "empty.yaml"
    path.write_bytes(b"")
    (d,) = diagnostics_of(path)
    assert (d.line, d.column, d.path) == (1, 1, "")
    check_messages(path, (d,))


def test_whitespace_only_file(tmp_path: Path) -> None:
    path = tmp_path / "blank.yaml"
    path.write_bytes(b"\n   \n\n")
    (d,) = diagnostics_of(path)
    assert (d.line, d.path) == (1, "")


def test_invalid_utf8_written_by_the_test(tmp_path: Path) -> None:
    path = tmp_path / "latin1.yaml"
    path.write_bytes(b"name: x\ndescription: Stra\xdfe\nlane_changes: [{target_lane: 1}]\n")
    (d,) = diagnostics_of(path)
    assert (d.line, d.column, d.path) == (2, 18, "")
    assert "0xdf" in d.found


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "nope.yaml"
    (d,) = diagnostics_of(path)
    assert (d.line, d.path) == (1, "")


def test_unknown_key_hints_only_for_near_misses(tmp_path: Path) -> None:
    path = tmp_path / "far.yaml"
    path.write_text("lane_changes: [{target_lane: 1}]\nzzzz: 1\n")
    (d,) = diagnostics_of(path)
    assert d.path == "zzzz" and d.hint == ""


def test_python_tag_is_never_executed(tmp_path: Path) -> None:
    marker = tmp_path / "executed"
    path = tmp_path / "evil.yaml"
    path.write_text(
        f'lane_changes: [{{target_lane: 1}}]\ndescription: !!python/object/apply:os.system ["touch {marker}"]\n'
    )
    (d,) = diagnostics_of(path)
    assert d.path == "description" and "tag" in d.expected
    assert not marker.exists()


def test_alias_bomb_fails_fast_and_small() -> None:
    path = CORPUS / "alias_bomb.yaml"
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    tracemalloc.start()
    start = time.perf_counter()
    try:
        diagnostics = diagnostics_of(path)
        elapsed = time.perf_counter() - start
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    assert any("alias bomb" in d.hint for d in diagnostics)
    assert elapsed < 5.0  # generous: the expansion would be 10^9 strings
    assert peak < 200 * 1024 * 1024  # bytes
    assert after - before < 400 * 1024  # ru_maxrss is in KiB on Linux


# --------------------------------------------------------------------------- CLI


def run_cli(*files: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "cavlc", "validate", *map(str, files)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )


CLI_FILES = ["wrong_unit_duration", "missing_lane_changes", "not_utf8", "alias_bomb", "duplicate_key"]


def test_cli_rejects_bad_files_with_positions() -> None:
    paths = [CORPUS / f"{name}.yaml" for name in CLI_FILES]
    result = run_cli(*paths)
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stdout + result.stderr
    for path in paths:
        want = expectation(path)
        pattern = rf"^{re.escape(str(path))}:{want.line}:\d+: error: "
        assert re.search(pattern, result.stderr, re.MULTILINE), (path.name, result.stderr)
    for line in result.stderr.splitlines():
        assert re.match(r"^.+:\d+:\d+: error: .*expected .*found ", line), line


def test_cli_mixed_good_and_bad_exits_2_but_reports_the_good_one() -> None:
    good, bad = SCENARIOS[0], CORPUS / "enum_typo_backend.yaml"
    result = run_cli(good, bad)
    assert result.returncode == 2
    assert result.stdout.startswith(f"{good}: ok: ")
    assert f"{bad}:4:12: error: solver.backend" in result.stderr
    assert "Traceback" not in result.stdout + result.stderr


def test_cli_accepts_every_shipped_scenario() -> None:
    result = run_cli(*SCENARIOS)
    assert result.returncode == 0, result.stderr
    assert result.stderr == ""
    lines = result.stdout.splitlines()
    assert len(lines) == len(SCENARIOS)
    for path, line in zip(SCENARIOS, lines, strict=True):
        assert line.startswith(f"{path}: ok: scenario "), line


# --------------------------------------------------------------------------- shipped scenarios

_SCHEMA_LINE = re.compile(r"^# yaml-language-server: \$schema=(?P<ref>\S+)$")


def test_scenarios_are_shipped() -> None:
    assert len(SCENARIOS) >= 5
    assert any("sweep:" in p.read_text() for p in SCENARIOS)


@pytest.mark.parametrize("path", SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_shipped_scenario_validates(path: Path) -> None:
    scenario = load_scenario(path)
    assert scenario.name == path.stem
    assert scenario.lane_changes


@pytest.mark.parametrize("path", SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_shipped_scenario_names_the_schema(path: Path) -> None:
    first = path.read_text(encoding="utf-8").splitlines()[0]
    match = _SCHEMA_LINE.match(first)
    assert match, f"{path.name}: first line {first!r}"
    target = (path.parent / match.group("ref")).resolve()
    assert target == (ROOT / "schemas" / "scenario.schema.json").resolve()
    assert target.is_file()
