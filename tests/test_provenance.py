"""Provenance in every output: versions, git commit, Python, the scenario's hash and the command line, in
``cavlc run --json``, traces (CSV, Parquet), recordings, sweep.json, summary.json, results.parquet and
report.md; resuming a sweep whatever its provenance; ``cavlc check`` reading old and new traces."""

from __future__ import annotations

import hashlib
import json
import platform
import shutil
import subprocess
import sys
from importlib import metadata
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

import cavlc
from cavlc import provenance as prov_mod
from cavlc.cli import app
from cavlc.experiments import session
from cavlc.experiments.plan import plan_sweep
from cavlc.experiments.results import ResultsDir, read_provenance, sweep_hash
from cavlc.outputs.summary import scenario_hash, trace_metadata
from cavlc.outputs.tracefile import read_trace, write_trace
from cavlc.provenance import PACKAGES, SOURCE_ROOT, document_hash, provenance, read_git_state
from cavlc.scenario import load_scenario, to_document

ROOT = Path(__file__).resolve().parent.parent
SINGLE = ROOT / "scenarios" / "single.yaml"
ARGV = ["cavlc", "provenance-test", "--flag", "a b"]

TINY = """\
name: tiny_provenance
timing: {max_wait: 1 s, max_time: 8 s}
lane_changes:
  - target_lane: 1
sweep:
  samples: 2
  seed: 5
  grid:
    traffic.speed_mean: [55 mph, 75 mph]
  variants:
    - name: "0%"
      set: {lane_changes.*.chdvs.*.cooperation: inactive}
    - name: "100%"
      set: {lane_changes.*.chdvs.*.cooperation: active}
"""


def git_head() -> str | None:
    """``git rev-parse HEAD`` of this checkout, or None (no git, not a checkout)."""
    if shutil.which("git") is None:
        return None
    proc = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True, check=False)
    return proc.stdout.strip() if proc.returncode == 0 else None


def check_provenance(prov: dict[str, Any], *, argv: list[str], hash_: object) -> None:
    """Every field, with what is installed and what ran."""
    assert set(prov) == {
        "cavlc_version",
        "git_commit",
        "git_dirty",
        "python",
        "packages",
        "scenario_hash",
        "command",
    }
    assert prov["cavlc_version"] == cavlc.__version__
    assert prov["python"] == platform.python_version()
    assert set(prov["packages"]) == set(PACKAGES) >= {"numpy", "piqp", "qpsolvers", "rerun-sdk", "pyarrow"}
    for name, version in prov["packages"].items():
        try:
            assert version == metadata.version(name), name
        except metadata.PackageNotFoundError:
            assert version is None, name
    head = git_head() if (SOURCE_ROOT / "pyproject.toml").is_file() else None
    if head is not None and Path(cavlc.__file__).resolve().parent.parent == ROOT:
        assert prov["git_commit"] == head
        assert isinstance(prov["git_dirty"], bool)
    assert prov["scenario_hash"] == hash_
    assert prov["command"] == argv


@pytest.fixture
def argv(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """The command line every provenance records (``sys.argv``)."""
    monkeypatch.setattr(sys, "argv", list(ARGV))
    return list(ARGV)


# --------------------------------------------------------------------------- the provenance itself


def test_provenance_has_the_installed_versions_and_the_command_line(argv: list[str]) -> None:
    check_provenance(provenance("abc"), argv=argv, hash_="abc")
    check_provenance(provenance({"x": "1"}, argv=["other"]), argv=["other"], hash_={"x": "1"})
    json.dumps(provenance())  # JSON-ready


def test_the_commit_is_git_rev_parse_head_in_this_checkout() -> None:
    head = git_head()
    if head is None:
        pytest.skip("git is missing, or this is not a git checkout")
    if Path(cavlc.__file__).resolve().parent.parent != ROOT:
        pytest.skip("cavlc is not imported from this checkout")
    commit, dirty = read_git_state(ROOT)
    assert commit == head and isinstance(dirty, bool)
    assert provenance()["git_commit"] == head


def test_no_checkout_or_no_git_gives_null(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    assert read_git_state(tmp_path) == (None, None)  # as installed from a wheel: site-packages, no pyproject.toml
    (tmp_path / "pyproject.toml").write_text("[project]\nname = 'x'\n")
    if shutil.which("git") is not None:
        assert read_git_state(tmp_path) == (None, None)  # not a git work tree (tmp is in none)
        inner = tmp_path / "repo" / "site-packages"
        inner.mkdir(parents=True)
        (inner / "pyproject.toml").write_text("")
        subprocess.run(["git", "init", "-q", str(tmp_path / "repo")], check=True, capture_output=True)
        assert read_git_state(inner) == (None, None)  # inside another repository, not the top of its own
    monkeypatch.setattr(prov_mod.shutil, "which", lambda name: None)  # git absent
    assert read_git_state(ROOT) == (None, None)
    monkeypatch.setattr(prov_mod, "git_state", lambda: (None, None))
    p = provenance("h")
    assert p["git_commit"] is None and p["git_dirty"] is None
    assert "no git commit" in prov_mod.markdown_line(p)


def test_one_scenario_hash_the_one_sweep_json_always_had() -> None:
    s = load_scenario(SINGLE)
    text = json.dumps(to_document(s), sort_keys=True, separators=(",", ":"), allow_nan=True)
    assert (
        scenario_hash(s) == sweep_hash(s) == document_hash(to_document(s)) == hashlib.sha256(text.encode()).hexdigest()
    )
    assert sweep_hash is scenario_hash


def test_the_markdown_line_goes_under_the_title(argv: list[str]) -> None:
    p = provenance({"fig7": "a" * 64})
    text = prov_mod.with_markdown_line("# Title\n\nBody.\n", p)
    title, blank, line, blank2, body = text.splitlines()[:5]
    assert (title, blank, blank2, body) == ("# Title", "", "", "Body.")
    assert line.startswith("*Provenance*: cavlc ") and "fig7 `aaaaaaaaaaaa`" in line
    assert "command `cavlc provenance-test --flag 'a b'`" in line
    assert prov_mod.with_markdown_line("no title", p).endswith("\n\nno title")


# --------------------------------------------------------------------------- cavlc run: summary, traces, check


def test_run_json_summary_records_the_provenance(argv: list[str]) -> None:
    result = CliRunner().invoke(app, ["run", str(SINGLE), "--json", "--no-record"])
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    check_provenance(summary["provenance"], argv=argv, hash_=scenario_hash(load_scenario(SINGLE)))


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_traces_record_the_provenance_and_check_reads_old_and_new(tmp_path: Path, argv: list[str], suffix: str) -> None:
    trace = tmp_path / f"t{suffix}"
    result = CliRunner().invoke(app, ["run", str(SINGLE), "--no-record", "--trace", str(trace)])
    assert result.exit_code == 0, result.output
    columns, meta = read_trace(trace)
    check_provenance(meta["provenance"], argv=argv, hash_=scenario_hash(load_scenario(SINGLE)))
    assert CliRunner().invoke(app, ["check", str(trace)]).exit_code == 0
    # a trace written before provenance: the same metadata without it
    old = tmp_path / f"old{suffix}"
    write_trace(old, columns, {k: v for k, v in meta.items() if k != "provenance"})
    assert "provenance" not in read_trace(old)[1]
    assert CliRunner().invoke(app, ["check", str(old)]).exit_code == 0
    assert set(trace_metadata(load_scenario(SINGLE))) == set(meta)


# --------------------------------------------------------------------------- the recording


def test_the_recording_holds_the_provenance(tmp_path: Path, argv: list[str]) -> None:
    rrd = pytest.importorskip("rerun.chunk")
    from cavlc.core.loop import run_scenario
    from cavlc.outputs.recording import PROVENANCE_PROPERTY, RUN_DOCUMENT, Recorder

    scenario = load_scenario(SINGLE)
    path = tmp_path / "x.rrd"
    recorder = Recorder(scenario, path)
    recorder.finish(run_scenario(scenario, recorder))
    reader = rrd.RrdReader(path)
    props: dict[str, Any] = {}
    for chunk in reader.stream().filter(content=f"/__properties/{PROVENANCE_PROPERTY}", is_static=True).to_chunks():
        props.update({k: v[0] for k, v in chunk.to_record_batch().to_pydict().items() if ":" not in k and "." not in k})
    want = provenance(scenario_hash(scenario))
    assert props["cavlc_version"] == [want["cavlc_version"]] and props["python"] == [want["python"]]
    assert props["scenario_hash"] == [want["scenario_hash"]] and props["command"] == argv
    for name, version in want["packages"].items():
        assert props.get(name) == ([version] if version is not None else None), name
    if want["git_commit"] is not None:
        assert props["git_commit"] == [want["git_commit"]] and props["git_dirty"] == [want["git_dirty"]]
    docs = reader.stream().filter(content=RUN_DOCUMENT, is_static=True).to_chunks()
    text = " ".join(str(v) for c in docs for v in c.to_record_batch().to_pydict().get("TextDocument:text", []))
    assert f"| scenario hash | `{want['scenario_hash']}` |" in text
    assert "| command | `cavlc provenance-test --flag 'a b'` |" in text
    assert f"| numpy | {metadata.version('numpy')} |" in text
    if want["git_commit"] is not None:
        assert f"`{want['git_commit']}`" in text


# --------------------------------------------------------------------------- sweeps: files, resume


def sweep_files(out: Path) -> dict[str, Any]:
    return {
        "sweep.json": json.loads((out / "sweep.json").read_text()),
        "summary.json": json.loads((out / "summary.json").read_text()),
        "results.parquet": read_provenance(out / "results.parquet"),
        "report.md": (out / "report.md").read_text(),
    }


def test_a_sweep_records_the_provenance_and_resumes_whatever_it_is(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, argv: list[str]
) -> None:
    path = tmp_path / "tiny.yaml"
    path.write_text(TINY)
    plan = plan_sweep(load_scenario(path))
    h = sweep_hash(plan.base)
    out = tmp_path / "out"
    quiet: session.Echo = lambda _: None  # noqa: E731
    session.sweep_and_report(plan, out, workers=1, scheduler=None, resume=False, echo=quiet, figures=False)
    first = sweep_files(out)
    for name in ("sweep.json", "summary.json"):
        check_provenance(first[name]["provenance"], argv=argv, hash_=h)
    check_provenance(first["results.parquet"], argv=argv, hash_=h)
    assert first["sweep.json"]["sweep_hash"] == h and "earlier_provenance" not in first["sweep.json"]
    for part in (out / "parts").glob("part-*.parquet"):
        assert read_provenance(part) == first["results.parquet"]
    title, _, line = first["report.md"].splitlines()[:3]
    assert title == f"# Sweep `{plan.base.name}`" and line.startswith("*Provenance*: cavlc ")
    assert "command `cavlc provenance-test --flag 'a b'`" in line and f"`{h[:12]}`" in line
    table = pq.read_table(out / "results.parquet")

    # resumed by another command line: the identity holds, the provenance is the new run's
    resumed = ["cavlc", "sweep", str(path), "--resume"]
    monkeypatch.setattr(sys, "argv", resumed)
    session.sweep_and_report(plan, out, workers=1, scheduler=None, resume=True, echo=quiet, figures=False)
    again = sweep_files(out)
    check_provenance(again["sweep.json"]["provenance"], argv=resumed, hash_=h)
    check_provenance(again["summary.json"]["provenance"], argv=resumed, hash_=h)
    assert again["sweep.json"]["earlier_provenance"] == [first["sweep.json"]["provenance"]]
    assert {k: v for k, v in again["sweep.json"].items() if "provenance" not in k} == {
        k: v for k, v in first["sweep.json"].items() if "provenance" not in k
    }
    assert pq.read_table(out / "results.parquet").equals(table)


def test_resuming_parts_written_under_another_provenance(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, argv: list[str]
) -> None:
    """Parts of a run with another provenance (or none in sweep.json, from before it) are resumed and
    compacted; a part without a seal (written before parts were sealed) is not trusted: its samples run
    again (tests/test_resume_integrity.py)."""
    path = tmp_path / "tiny.yaml"
    path.write_text(TINY)
    plan = plan_sweep(load_scenario(path))
    out = tmp_path / "out"
    rows = [{"index": i, "id": plan.spec(i).id, "status": "completed"} for i in range(plan.n_samples)]
    first = ResultsDir(out, plan)
    first.open(resume=False)
    first.write_part(rows[:3])
    old = out / "sweep.json"  # as written before provenance: no provenance in sweep.json nor in a part
    old.write_text(json.dumps({k: v for k, v in json.loads(old.read_text()).items() if k != "provenance"}))
    from cavlc.experiments.results import results_schema, rows_to_table

    monkeypatch.setattr(sys, "argv", ["cavlc", "sweep", "an", "earlier", "run"])
    other = ResultsDir(out, plan)  # another provenance, sealed as every part is
    other._next_part = 1
    other.write_part(rows[3:5])
    unsealed = out / "parts" / "part-00002.parquet"  # as written before parts were sealed
    pq.write_table(rows_to_table(rows[5:6], results_schema(plan.axis_fields)), unsealed)
    monkeypatch.setattr(sys, "argv", ["cavlc", "sweep", "--resume", "elsewhere"])
    second = ResultsDir(out, plan)
    assert second.open(resume=True) == set(range(5))
    assert second.dropped == ["part-00002.parquet: not sealed (written before parts were)"]
    assert not unsealed.exists()
    second.write_part(rows[5:])
    assert second.compact() == plan.n_samples
    assert read_provenance(second.results_file) == second.provenance
    assert second.provenance["command"] == ["cavlc", "sweep", "--resume", "elsewhere"]
    assert pq.read_table(second.results_file).column("index").to_pylist() == list(range(plan.n_samples))
    assert "earlier_provenance" not in json.loads(old.read_text())  # the earlier run recorded none


# --------------------------------------------------------------------------- a reproduction


def test_a_reproduction_records_the_provenance_of_its_sweeps(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, argv: list[str]
) -> None:
    from cavlc.experiments import report

    monkeypatch.setattr(report, "QUICK_MEANS_MPH", (65.0,))
    monkeypatch.setattr(report, "QUICK_STDS_MPH", (3.0,))
    monkeypatch.setattr(report, "QUICK_SAMPLES", 1)

    def no_figures(self: session.Execution, plan: Any, out: Path, *, figures: bool = True) -> Any:
        return session.sweep_and_report(
            plan, out, workers=1, scheduler=None, resume=False, echo=self.echo, figures=False
        )

    monkeypatch.setattr(session.Execution, "sweep", no_figures)
    run = session.Execution(workers=1, scheduler=None, resume=False, echo=lambda _: None)
    doc, sweeps = session.reproduce(tmp_path, ROOT / "scenarios", run, quick_run=True)
    hashes = {name: sweep_hash(s.plan.base) for name, s in sweeps.items()}
    assert set(hashes) == {"fig7", "fig9", "fig10"}
    written = json.loads((tmp_path / "summary.json").read_text())["provenance"]
    check_provenance(written, argv=argv, hash_=hashes)
    assert doc["provenance"] == written
    title, _, line = (tmp_path / "report.md").read_text().splitlines()[:3]
    assert title.startswith("# Reproduction") and line.startswith("*Provenance*: cavlc ")
    assert all(f"{name} `{h[:12]}`" in line for name, h in hashes.items())
    for name, h in hashes.items():
        check_provenance(json.loads((tmp_path / name / "sweep.json").read_text())["provenance"], argv=argv, hash_=h)
        assert (tmp_path / name / "report.md").read_text().splitlines()[2].startswith("*Provenance*: ")
