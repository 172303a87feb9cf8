"""How the driver cuts a sweep into batches, and what a run hands back."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from hypothesis import given
from hypothesis import strategies as st

from cavlc.core.loop import DEFAULT_WIDTH
from cavlc.experiments.executors import SpecBatches, batch_sizes, run_sweep
from cavlc.experiments.plan import SweepError, SweepPlan, plan_sweep
from cavlc.scenario import load_scenario

SWEEP = (
    "name: s\ntiming: {max_wait: 0.4 s, max_time: 1 s}\nlane_changes:\n  - target_lane: 1\n"
    "sweep:\n  samples: 6\n  grid:\n    traffic.speed_mean: [60 mph, 70 mph]\n"
    "  variants:\n    - name: a\n    - name: b\n"
)


@pytest.fixture(scope="module")
def sweep_plan(tmp_path_factory: pytest.TempPathFactory) -> SweepPlan:
    path = tmp_path_factory.mktemp("plan") / "s.yaml"
    path.write_text(SWEEP)
    return plan_sweep(load_scenario(path))


@given(n=st.integers(0, 20000), workers=st.integers(1, 16))
def test_batches_are_equal_few_and_a_multiple_of_the_workers(n: int, workers: int) -> None:
    sizes = batch_sizes(n, workers)
    assert sum(sizes) == n and all(s >= 1 for s in sizes)
    if n == 0:
        return
    assert max(sizes) - min(sizes) <= 1 and max(sizes) <= DEFAULT_WIDTH
    if n >= 2 * workers:
        assert len(sizes) % workers == 0 and len(sizes) >= 2 * workers
        fewer = len(sizes) - workers  # the next smaller multiple would need a batch over the width
        assert fewer < 2 * workers or math.ceil(n / fewer) > DEFAULT_WIDTH
    else:
        assert sizes == [1] * n


def test_a_batch_size_below_one_is_refused(sweep_plan: SweepPlan, tmp_path: Path) -> None:
    with pytest.raises(SweepError, match="batch size"):
        run_sweep(sweep_plan, tmp_path / "out", workers=1, batch_size=0)
    assert not (tmp_path / "out").exists()  # refused before anything is written


@given(data=st.data())
def test_spec_batches_are_the_plans_specs_of_their_indices(sweep_plan: SweepPlan, data: st.DataObject) -> None:
    indices = sorted(data.draw(st.sets(st.integers(0, sweep_plan.n_samples - 1))))
    sizes = batch_sizes(len(indices), data.draw(st.integers(1, 4)))
    batches = SpecBatches(sweep_plan, np.asarray(indices, dtype=np.int64), sizes)
    assert len(batches) == len(sizes)
    assert [len(b) for b in batches] == sizes
    assert [s for b in batches for s in b] == [sweep_plan.spec(i) for i in indices]
    if len(batches):
        assert batches[-1] == batches[len(batches) - 1] and batches[:] == list(batches)


def test_a_run_reads_its_results_from_the_file(sweep_plan: SweepPlan, tmp_path: Path) -> None:
    run = run_sweep(sweep_plan, tmp_path / "out", workers=2)
    assert run.rows == 24 == run.total == run.ran
    assert run.results.equals(pq.read_table(tmp_path / "out" / "results.parquet"))
    assert run.results.column("index").to_pylist() == list(range(24))
