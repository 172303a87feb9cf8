"""The streamed compaction of a sweep's parts gives the file of the whole sorted table, byte for byte."""

from __future__ import annotations

import itertools
import os
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cavlc.experiments import results as results_mod
from cavlc.experiments.plan import plan_sweep
from cavlc.experiments.results import ResultsDir, write_table
from cavlc.scenario import load_scenario

SWEEP = """\
name: compact_sweep
lane_changes:
  - target_lane: 1
sweep:
  samples: 50
  grid:
    traffic.speed_mean: [55 mph, 75 mph]
"""


@pytest.fixture(scope="module")
def sweep_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("compact") / "sweep.yaml"
    path.write_text(SWEEP)
    return path


def row(i: int) -> dict[str, object]:
    """A row with values in every kind of column (the rest null); which copy of a sample it is does not show."""
    return {
        "index": i,
        "id": f"c{i % 2}.v0.s{i:02d}",
        "cell": [i % 2],
        "traffic.speed_mean": 20.0 + i / 7,
        "status": ("completed", "failed", "aborted")[i % 3],
        "completed": i % 3 == 0,
        "lane_changes": 1,
        "lc_status": ["completed"] if i % 3 == 0 else ["failed"],
        "lc_waited_s": [0.2 * (i % 5)],
        "lc_duration_s": [None] if i % 3 else [4.2],
        "min_center_distance_m": None if i % 11 == 0 else 6.0 + i / 13,
        "error": "ValueError: x" if i % 17 == 0 else None,
    }


def reference_file(directory: ResultsDir, path: Path) -> None:
    """What compaction wrote before it streamed: every part in memory, sorted, duplicates dropped, written whole."""
    tables = [pq.read_table(f, schema=directory.schema) for f in directory._part_files()]
    table = pa.concat_tables(tables) if tables else directory.schema.empty_table()
    table = table.sort_by("index")
    index = table.column("index").to_pylist()
    keep = [i for i, x in enumerate(index) if i == 0 or x != index[i - 1]]
    if len(keep) != len(index):
        table = table.take(keep)
    table = table.replace_schema_metadata(directory.schema.metadata)
    write_table(path, table)


def write_parts(out: Path, sweep_file: Path, parts: list[list[int]]) -> ResultsDir:
    directory = ResultsDir(out, plan_sweep(load_scenario(sweep_file)))
    directory.open(resume=False)
    for part in parts:
        directory.write_part([row(i) for i in part])
    return directory


def check_same_as_reference(directory: ResultsDir, tmp: Path) -> int:
    n = directory.compact()
    reference_file(directory, tmp / "reference.parquet")
    assert directory.results_file.read_bytes() == (tmp / "reference.parquet").read_bytes()
    table = pq.read_table(directory.results_file)
    index = table.column("index").to_pylist()
    assert index == sorted(set(index)) and len(index) == n
    return n


def test_parts_out_of_order_with_duplicates_across_row_groups(
    sweep_file: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(results_mod, "ROW_GROUP", 7)  # many row groups, parts straddling their boundaries
    parts = [list(range(40, 60)), list(range(0, 13)), list(range(13, 40)), [5, 6, 7], list(range(60, 100)), [99]]
    directory = write_parts(tmp_path / "out", sweep_file, parts)
    assert check_same_as_reference(directory, tmp_path) == 100
    assert pq.ParquetFile(directory.results_file).metadata.num_row_groups == 15
    assert not [p for p in os.listdir(tmp_path / "out") if p.endswith(".tmp")]


def test_no_parts_gives_an_empty_table_of_the_schema(sweep_file: Path, tmp_path: Path) -> None:
    directory = write_parts(tmp_path / "out", sweep_file, [])
    assert check_same_as_reference(directory, tmp_path) == 0
    assert pq.read_table(directory.results_file).schema.equals(directory.schema)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    order=st.permutations(list(range(30))),
    cuts=st.lists(st.integers(1, 29), max_size=8, unique=True),
    again=st.lists(st.integers(0, 29), max_size=6),
    row_group=st.integers(1, 12),
)
def test_any_split_order_and_reruns_give_the_sorted_table(
    sweep_file: Path,
    tmp_path_factory: pytest.TempPathFactory,
    order: list[int],
    cuts: list[int],
    again: list[int],
    row_group: int,
) -> None:
    bounds = [0, *sorted(cuts), 30]
    parts = [sorted(order[a:b]) for a, b in itertools.pairwise(bounds)]
    if again:
        parts.append(sorted(set(again)))  # samples run twice (a resumed batch): identical rows
    tmp = tmp_path_factory.mktemp("prop")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(results_mod, "ROW_GROUP", row_group)
        directory = write_parts(tmp / "out", sweep_file, parts)
        assert check_same_as_reference(directory, tmp) == 30
