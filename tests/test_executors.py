"""How the driver cuts a sweep into batches, and what a run hands back."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from hypothesis import given
from hypothesis import strategies as st

from cavlc.experiments.executors import SpecBatches, batch_size_for, run_sweep, tapered_sizes
from cavlc.experiments.plan import SweepPlan, plan_sweep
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


@given(n=st.integers(0, 3000), workers=st.integers(1, 16))
def test_tapered_sizes_cover_every_sample_and_shrink_towards_the_end(n: int, workers: int) -> None:
    size = batch_size_for(n, workers)
    sizes = tapered_sizes(n, size, workers)
    assert sum(sizes) == n
    assert all(1 <= s <= size for s in sizes)
    assert sizes == sorted(sizes, reverse=True)  # never grows again
    assert all(s >= max(1, size // 4) for s in sizes[:-1])  # no needless tiny batches but the remainder
    if size > 1 and n >= 4 * workers * size:  # much to do: full batches first, the taper only at the end
        assert sizes[0] == size and sizes[-1] < size


@given(data=st.data())
def test_spec_batches_are_the_plans_specs_of_their_indices(sweep_plan: SweepPlan, data: st.DataObject) -> None:
    indices = sorted(data.draw(st.sets(st.integers(0, sweep_plan.n_samples - 1))))
    sizes = tapered_sizes(len(indices), data.draw(st.integers(1, 9)), data.draw(st.integers(1, 4)))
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
