"""The surrogate safety measures per cell and variant (cavlc.experiments.stats.measure_stats), checked on a
hand-made table; and a sweep whose results predate the measures still reports."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq

from cavlc.experiments.stats import SAFETY_MEASURES, cell_stats, measure_stats, safety_measures_of, wilson_interval

MEASURE = {m.name: m for m in SAFETY_MEASURES}

TINY = """\
name: tiny_ssm
timing: {max_wait: 1 s, max_time: 8 s}
lane_changes:
  - target_lane: 1
sweep:
  samples: 2
  seed: 11
  grid:
    traffic.speed_mean: [55 mph, 75 mph]
    traffic.speed_std: [6 mph]
  variants:
    - name: "0%"
      set: {lane_changes.*.chdvs.*.cooperation: inactive}
    - name: "100%"
      set: {lane_changes.*.chdvs.*.cooperation: active}
"""

#: Six samples of one cell and variant; the last an error row (left out). Sample 2 never closed in (no TTC),
#: samples 2 and 3 never merged (no PET).
HAND: dict[str, list[Any]] = {
    "min_ttc_s": [1.0, 2.5, None, 4.0, 6.0, 0.1],
    "ttc_below_s": [0.6, 0.2, 0.0, 0.0, 0.0, 9.9],
    "min_thw_s": [0.2, 0.3, 0.4, 0.6, 0.9, 0.0],
    "thw_below_s": [4.0, 3.0, 1.0, 0.0, 0.0, 9.9],
    "max_drac_mps2": [3.5, 0.5, 0.0, 1.0, 0.2, 9.9],
    "drac_above_s": [0.4, 0.0, 0.0, 0.0, 0.0, 9.9],
    "min_pet_s": [0.3, 2.5, None, None, 1.5, 0.0],
    "pet_below": [1, 0, 0, 0, 2, 9],
    "error": [None, None, None, None, None, "boom"],
}


def cols(**extra: list[Any]) -> dict[str, list[Any]]:
    n = len(HAND["error"])
    base = {"cell": [[0, 0]] * n, "variant_index": [0] * n, "variant": ["v"] * n, "sample": list(range(n)),
            "a": [1.0] * n, "b": [2.0] * n, "feasible_first_try": [True] * n, "feasible_within_wait": [True] * n,
            "completed": [True] * n, "over_10s_or_failed": [False] * n, "total_time_s": [4.0] * n,
            "waiting_time_s": [0.0] * n, "min_center_distance_m": [9.0] * n, "max_abs_jerk_mps3": [1.0] * n,
            "solver_failures": [0] * n, "lc_duration_s": [[2.0]] * n, "safety_violations": [0] * n}  # fmt: skip
    return {**base, **HAND, **extra}


def test_the_minima_their_tails_and_the_shares_below_the_thresholds() -> None:
    c = cols()
    rows = list(range(6))
    ttc = measure_stats(MEASURE["ttc"], c, rows)
    assert ttc is not None
    # median and 5th percentile of the least TTCs the five samples without error have (one has none)
    assert ttc.n == 4 and ttc.median == np.percentile([1.0, 2.5, 4.0, 6.0], 50)
    assert ttc.tail == np.percentile([1.0, 2.5, 4.0, 6.0], 5) == 1.0 + 0.15 * 1.5
    # below 3 s: the two with time under it, of all five (the one that never closed in is not below)
    assert (ttc.past.successes, ttc.past.n) == (2, 5) and (ttc.past.lo, ttc.past.hi) == wilson_interval(2, 5)
    assert ttc.exposure.mean == 0.8 / 5 and ttc.exposure.n == 5
    thw = measure_stats(MEASURE["thw"], c, rows)
    assert thw is not None and (thw.past.successes, thw.past.n) == (3, 5) and thw.median == 0.4
    drac = measure_stats(MEASURE["drac"], c, rows)
    # a maximum's bad tail is its 95th percentile
    assert drac is not None and drac.tail == np.percentile([3.5, 0.5, 0.0, 1.0, 0.2], 95)
    assert (drac.past.successes, drac.past.n) == (1, 5)
    pet = measure_stats(MEASURE["pet"], c, rows)
    # PET: over the three samples with a merge; two of them had a lane change below 2 s
    assert pet is not None and pet.n == 3 and (pet.past.successes, pet.past.n) == (2, 3)
    assert pet.median == 1.5 and pet.exposure.mean == 1.0


def test_cells_carry_them_and_older_results_have_none() -> None:
    (cell,) = cell_stats(cols(), ["a", "b"], 8.0)
    assert cell.safety_measures is not None and set(cell.safety_measures) == {"ttc", "thw", "drac", "pet"}
    doc = cell.as_dict()["safety_measures"]
    assert doc["ttc"]["past"]["successes"] == 2 and doc["pet"]["n"] == 3
    old = {k: v for k, v in cols().items() if k not in HAND or k == "error"}
    (cell,) = cell_stats(old, ["a", "b"], 8.0)
    assert cell.safety_measures is None and cell.as_dict()["safety_measures"] is None
    assert safety_measures_of(old, [0, 1]) is None


def test_nan_and_null_are_no_value() -> None:
    c = cols(min_ttc_s=[math.nan, math.inf, 2.0, None, 1.0, None])
    ttc = measure_stats(MEASURE["ttc"], c, range(6))
    assert ttc is not None and ttc.n == 2 and ttc.median == 1.5


def test_a_sweep_without_the_columns_still_reports(tmp_path: Path) -> None:
    from cavlc.experiments.executors import run_sweep
    from cavlc.experiments.plan import plan_sweep
    from cavlc.experiments.report import summarize_sweep
    from cavlc.scenario import load_scenario

    path = tmp_path / "tiny.yaml"
    path.write_text(TINY)
    plan = plan_sweep(load_scenario(path))
    out = tmp_path / "out"
    run_sweep(plan, out, workers=1)
    summarize_sweep(out, plan, figures=False)
    doc = json.loads((out / "summary.json").read_text())
    assert doc["safety_measures"]["thresholds"]["ttc"] == {"value": 3.0, "unit": "s", "past": "<"}
    ttc = doc["variants"]["0%"]["safety_measures"]["ttc"]
    rows = [r for r in pq.read_table(out / "results.parquet").to_pylist() if r["variant"] == "0%"]
    assert ttc["past"]["successes"] == sum(1 for r in rows if r["ttc_below_s"] > 0)
    text = (out / "report.md").read_text()
    assert "Surrogate safety measures" in text and "| 0% | TTC | TTC < 3 s |" in text
    cells = json.loads((out / "cells.json").read_text())
    assert all(set(c["safety_measures"]) == {"ttc", "thw", "drac", "pet"} for c in cells)
    # the same results without the measures' columns (written before they existed)
    table = pq.read_table(out / "results.parquet")
    names = [m.extreme_column for m in SAFETY_MEASURES] + [m.exposure_column for m in SAFETY_MEASURES]
    pq.write_table(table.drop_columns(names), out / "results.parquet")
    summarize_sweep(out, plan, figures=True)
    doc = json.loads((out / "summary.json").read_text())
    assert doc["safety_measures"] is None and doc["variants"]["0%"]["safety_measures"] is None
    assert "Surrogate safety measures" not in (out / "report.md").read_text()
    assert not (out / "safety.png").exists() and (out / "headline.png").exists()
    assert all(c["safety_measures"] is None for c in json.loads((out / "cells.json").read_text()))
