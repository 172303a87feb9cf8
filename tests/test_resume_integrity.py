"""Nothing trusted that was not checked (issue 16, point 3): every part is sealed with its sweep's hash and
the SHA-256 of its rows, and ``--resume`` runs again the samples of a part that is damaged (flipped bits,
truncated, empty, garbage: what a crash or a disk can leave) or another sweep's, so that the result equals
an uninterrupted run; a ``sweep.json`` that is not an object, or parts without one, are errors."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pyarrow.parquet as pq
import pytest

import cavlc

ROOT = Path(__file__).resolve().parent.parent
TINY = """\
name: tiny_resume
timing: {max_wait: 1 s, max_time: 8 s}
lane_changes:
  - target_lane: 1
sweep:
  samples: 3
  seed: 9
  grid:
    traffic.speed_mean: [55 mph, 75 mph]
  variants:
    - name: "0%"
      set: {lane_changes.*.chdvs.*.cooperation: inactive}
    - name: "100%"
      set: {lane_changes.*.chdvs.*.cooperation: active}
"""


@pytest.fixture(scope="module")
def whole(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An uninterrupted sweep: 12 samples in parts of 3 (a small batch size)."""
    from cavlc.experiments.plan import plan_sweep
    from cavlc.experiments.session import sweep_and_report

    out = tmp_path_factory.mktemp("whole")
    plan = plan_sweep(cavlc.load_scenario(TINY))
    sweep_and_report(
        plan, out, workers=1, scheduler=None, resume=False, echo=lambda _: None, figures=False, batch_size=3
    )
    assert len(list((out / "parts").glob("part-*.parquet"))) == 4
    return out


def damaged_copy(whole: Path, tmp: Path, damage: Callable[[Path], None]) -> Path:
    out = tmp / "out"
    shutil.copytree(whole, out)
    (out / "results.parquet").unlink()  # as if the run stopped before compacting
    damage(out / "parts" / "part-00001.parquet")
    return out


def flip_bits(part: Path) -> None:
    data = bytearray(part.read_bytes())
    middle = len(data) // 2
    data[middle] ^= 0xFF
    part.write_bytes(bytes(data))


def truncate(part: Path) -> None:
    part.write_bytes(part.read_bytes()[: part.stat().st_size // 2])


@pytest.mark.parametrize(
    ("damage", "reason"),
    [
        (flip_bits, ""),  # a flipped byte: unreadable, or rows that differ from their seal
        (truncate, "unreadable"),
        (lambda p: p.write_bytes(b""), "unreadable"),
        (lambda p: p.write_bytes(b"PAR1 garbage PAR1"), "unreadable"),
    ],
    ids=["flipped", "truncated", "empty", "garbage"],
)
def test_resume_runs_a_damaged_part_again(
    whole: Path, tmp_path: Path, damage: Callable[[Path], None], reason: str
) -> None:
    out = damaged_copy(whole, tmp_path, damage)
    resumed = cli("sweep", str(tmp_path / "tiny.yaml"), "--out", str(out), "--resume", "-j", "1", text=TINY)
    assert resumed.returncode == 0, resumed.stderr
    assert "resume: not trusted, run again: part-00001.parquet" in resumed.stdout
    assert reason in resumed.stdout
    assert pq.read_table(out / "results.parquet").equals(pq.read_table(whole / "results.parquet"))


def test_a_part_of_another_sweep_is_not_mixed_in(whole: Path, tmp_path: Path) -> None:
    other_text = TINY.replace("seed: 9", "seed: 10")
    other = tmp_path / "other"
    from cavlc.experiments.plan import plan_sweep
    from cavlc.experiments.session import sweep_and_report

    sweep_and_report(
        plan_sweep(cavlc.load_scenario(other_text)), other, workers=1, scheduler=None, resume=False,
        echo=lambda _: None, figures=False, batch_size=3,
    )  # fmt: skip
    out = damaged_copy(whole, tmp_path, lambda p: shutil.copy(other / "parts" / "part-00001.parquet", p))
    resumed = cli("sweep", str(tmp_path / "tiny.yaml"), "--out", str(out), "--resume", "-j", "1", text=TINY)
    assert resumed.returncode == 0, resumed.stderr
    assert "part-00001.parquet: a part of another sweep" in resumed.stdout
    assert pq.read_table(out / "results.parquet").equals(pq.read_table(whole / "results.parquet"))


def test_stale_temporary_files_are_removed_on_resume(whole: Path, tmp_path: Path) -> None:
    out = damaged_copy(whole, tmp_path, lambda p: None)
    stale = [out / "parts" / ".part-00009.parquet.123.part", out / ".sweep.json.1.tmp", out / ".results.parquet.7.tmp"]
    for f in stale:
        f.write_bytes(b"half")
    resumed = cli("sweep", str(tmp_path / "tiny.yaml"), "--out", str(out), "--resume", "-j", "1", text=TINY)
    assert resumed.returncode == 0, resumed.stderr
    assert not any(f.exists() for f in stale)
    assert [p.name for p in out.rglob(".*")] == []


@pytest.mark.parametrize(
    ("prepare", "message"),
    [
        (
            lambda out: (out / "sweep.json").write_text("[1, 2]"),
            "expected a sweep identity (a JSON object), found list",
        ),
        (lambda out: (out / "sweep.json").unlink(), "found parts without sweep.json"),
    ],
    ids=["list", "deleted"],
)
def test_a_directory_that_cannot_be_trusted_is_bad_input(
    whole: Path, tmp_path: Path, prepare: Callable[[Path], None], message: str
) -> None:
    out = damaged_copy(whole, tmp_path, lambda p: None)
    prepare(out)
    done = cli("sweep", str(tmp_path / "tiny.yaml"), "--out", str(out), "-j", "1", text=TINY)
    assert done.returncode == 2, done.stderr
    assert "Traceback" not in done.stderr
    assert message in done.stderr


def cli(*args: str, text: str) -> subprocess.CompletedProcess[str]:
    Path(args[1]).write_text(text)
    return subprocess.run([sys.executable, "-m", "cavlc", *args], capture_output=True, text=True, cwd=ROOT, timeout=300)


def test_the_seal_is_of_the_rows() -> None:
    """Equal rows give equal seals whatever the metadata; one changed value another."""
    import pyarrow as pa

    from cavlc.experiments.results import part_seal

    t = pa.table({"index": [0, 1], "x": [1.0, float("nan")]})
    assert part_seal(t, "h") == part_seal(t.replace_schema_metadata({b"k": b"v"}), "h")
    assert part_seal(t, "h") != part_seal(pa.table({"index": [0, 1], "x": [1.0, 2.0]}), "h")
    assert json.dumps(part_seal(t, "h"))  # JSON, as the metadata holds it
