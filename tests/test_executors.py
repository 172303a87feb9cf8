"""How the driver cuts a sweep into batches, and what a run hands back."""

from __future__ import annotations

from pathlib import Path

import pyarrow.parquet as pq
from hypothesis import given
from hypothesis import strategies as st

from cavlc.experiments.executors import batch_size_for, run_sweep, tapered_batches
from cavlc.experiments.plan import plan_sweep
from cavlc.scenario import load_scenario


@given(n=st.integers(0, 3000), workers=st.integers(1, 16))
def test_tapered_batches_keep_every_sample_in_order_and_shrink_towards_the_end(n: int, workers: int) -> None:
    size = batch_size_for(n, workers)
    batches = tapered_batches(list(range(n)), size, workers)
    assert [i for b in batches for i in b] == list(range(n))
    sizes = [len(b) for b in batches]
    assert all(1 <= s <= size for s in sizes)
    assert sizes == sorted(sizes, reverse=True)  # never grows again
    assert all(s >= max(1, size // 8) for s in sizes[:-1])  # no needless tiny batches but the remainder
    if size > 1 and n >= 4 * workers * size:  # much to do: full batches first, the taper only at the end
        assert sizes[0] == size and sizes[-1] < size


def test_a_run_reads_its_results_from_the_file(tmp_path: Path) -> None:
    sweep = tmp_path / "s.yaml"
    sweep.write_text(
        "name: s\ntiming: {max_wait: 0.4 s, max_time: 1 s}\nlane_changes:\n  - target_lane: 1\n"
        "sweep:\n  samples: 6\n  grid:\n    traffic.speed_mean: [60 mph]\n"
    )
    run = run_sweep(plan_sweep(load_scenario(sweep)), tmp_path / "out", workers=2)
    assert run.rows == 6 == run.total == run.ran
    assert run.results.equals(pq.read_table(tmp_path / "out" / "results.parquet"))
    assert run.results.column("index").to_pylist() == list(range(6))
