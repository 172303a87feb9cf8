"""Paired comparisons of a sweep's variants: the exact McNemar test, Newcombe's paired interval, the sweep
report's numbers against the rows, and the shared initial states that make the variants paired."""

from __future__ import annotations

import json
import math
from fractions import Fraction
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cavlc.core.traffic import draw_speeds, place_chdvs
from cavlc.experiments.executors import run_sweep
from cavlc.experiments.plan import plan_sweep, sample_scenario
from cavlc.experiments.report import (
    SweepSummary,
    _orderings_lines,
    paper_orderings,
    quick,
    summarize_sweep,
)
from cavlc.experiments.stats import (
    PAIRED_OUTCOMES,
    PairComparison,
    PairedSummary,
    mcnemar_exact_p,
    paired_comparisons,
    paired_difference,
    paired_difference_interval,
    wilson_interval,
)
from cavlc.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent
FIG7 = ROOT / "scenarios" / "fig7_feasibility.yaml"

# --------------------------------------------------------------------------- McNemar


def exact_two_sided(b: int, c: int) -> Fraction:
    """The exact McNemar p by hand: twice the smaller binomial tail of the discordant pairs at 1/2, at most 1."""
    n = b + c
    if n == 0:
        return Fraction(1)
    tail = Fraction(sum(math.comb(n, k) for k in range(min(b, c) + 1)), 2**n)
    return min(Fraction(1), 2 * tail)


@pytest.mark.parametrize(
    ("b", "c", "p"),
    [
        (0, 5, Fraction(2, 2**5)),  # 2 * 0.5^5 = 0.0625
        (5, 0, Fraction(1, 16)),
        (3, 3, Fraction(1)),  # b = c
        (0, 0, Fraction(1)),  # no discordant pair
        (1, 4, Fraction(2 * (1 + 5), 2**5)),  # 0.375
        (2, 8, Fraction(2 * (1 + 10 + 45), 2**10)),  # 0.109375
        (0, 1, Fraction(1)),
        (6, 10, Fraction(2 * 14893, 2**16)),  # 1 + 16 + 120 + 560 + 1820 + 4368 + 8008 = 14893
    ],
)
def test_mcnemar_exact_against_hand_computed_binomial_values(b: int, c: int, p: Fraction) -> None:
    assert exact_two_sided(b, c) == p
    assert mcnemar_exact_p(b, c) == pytest.approx(float(p), rel=1e-12, abs=1e-15)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 80), st.integers(0, 80))
def test_mcnemar_exact_is_symmetric_and_the_binomial_tail(b: int, c: int) -> None:
    p = mcnemar_exact_p(b, c)
    assert 0.0 < p <= 1.0 and p == mcnemar_exact_p(c, b)
    assert p == pytest.approx(float(exact_two_sided(b, c)), rel=1e-9, abs=1e-300)


def test_mcnemar_refuses_negative_counts() -> None:
    with pytest.raises(ValueError, match="counts"):
        mcnemar_exact_p(-1, 2)


# --------------------------------------------------------------------------- Newcombe's paired interval


def test_newcombe_published_example() -> None:
    """Cavo et al. (2012), complete response before and after consolidation, the paired 2x2 table 59, 6 / 16, 80
    (n = 161): difference -10/161 = -0.0621, Newcombe's square-and-add (hybrid score) interval -0.1186 to -0.0046,
    as in Fagerland, Lydersen & Laake (2017), ch. 8, and the tests of their R package contingencytables."""
    lo, hi = paired_difference_interval(59, 6, 16, 80)
    assert (lo, hi) == pytest.approx((-0.1186, -0.0046), abs=5e-5)
    assert paired_difference(59, 6, 16, 80).difference == pytest.approx(-0.0621, abs=5e-5)


def test_no_discordant_pairs_by_hand() -> None:
    """5 both, 5 neither: p1 = p2 = 0.5, the Wilson interval 0.2366-0.7634 (x = 0.5 - 0.2366 on either side);
    A = 25 > n/2 = 5, so phi = (25 - 5) / sqrt(5^4) = 0.8 and each half is sqrt(2 x^2 - 1.6 x^2) = x sqrt(0.4)."""
    lo, hi = paired_difference_interval(5, 0, 0, 5)
    w_lo, _ = wilson_interval(5, 10)
    x = 0.5 - w_lo
    assert (lo, hi) == pytest.approx((-x * math.sqrt(0.4), x * math.sqrt(0.4)), abs=1e-12)
    assert x == pytest.approx(0.2634, abs=5e-5)
    d = paired_difference(5, 0, 0, 5)
    assert d.difference == 0.0 and d.p_value == 1.0


def test_degenerate_tables() -> None:
    assert paired_difference_interval(0, 0, 0, 0) == (-1.0, 1.0)
    empty = paired_difference(0, 0, 0, 0)
    assert empty.n == 0 and empty.difference is None and empty.p_value == 1.0
    # every pair both: p1 = p2 = 1, no correlation estimable (phi = 0), each half the Wilson 10/10 half-width
    w_lo, _ = wilson_interval(10, 10)
    assert paired_difference_interval(10, 0, 0, 0) == pytest.approx((-(1 - w_lo), 1 - w_lo), abs=1e-12)
    assert paired_difference_interval(0, 0, 0, 10) == pytest.approx((-(1 - w_lo), 1 - w_lo), abs=1e-12)
    # every pair A only: the difference is 1, the interval reaches it
    lo, hi = paired_difference_interval(0, 7, 0, 0)
    assert hi == 1.0 and 0.0 < lo < 1.0
    with pytest.raises(ValueError, match="counts"):
        paired_difference_interval(1, -1, 0, 0)


tables = st.tuples(st.integers(0, 60), st.integers(0, 60), st.integers(0, 60), st.integers(0, 60)).filter(
    lambda t: sum(t) > 0
)


@settings(max_examples=300, deadline=None)
@given(tables)
def test_interval_contains_the_difference_inside_minus_one_one(t: tuple[int, int, int, int]) -> None:
    _, only_a, only_b, _ = t
    lo, hi = paired_difference_interval(*t)
    diff = (only_a - only_b) / sum(t)
    assert -1.0 <= lo <= diff <= hi <= 1.0
    assert lo < hi  # never degenerate, even at 0 discordant pairs


@settings(max_examples=300, deadline=None)
@given(tables)
def test_swapping_a_and_b_negates_the_interval(t: tuple[int, int, int, int]) -> None:
    both, only_a, only_b, neither = t
    lo, hi = paired_difference_interval(both, only_a, only_b, neither)
    assert paired_difference_interval(both, only_b, only_a, neither) == pytest.approx((-hi, -lo), abs=1e-12)
    d = paired_difference(*t)
    s = d.swapped()
    assert (s.only_a, s.only_b, s.lo, s.hi, s.p_value) == (only_b, only_a, -hi, -lo, d.p_value)


@settings(max_examples=300, deadline=None)
@given(tables, st.integers(2, 5))
def test_interval_narrows_as_n_grows_with_the_same_proportions(t: tuple[int, int, int, int], k: int) -> None:
    lo, hi = paired_difference_interval(*t)
    lo_k, hi_k = paired_difference_interval(*(k * x for x in t))
    assert hi_k - lo_k < hi - lo


# --------------------------------------------------------------------------- paired by construction


def test_variants_of_a_cell_share_initial_states() -> None:
    """The traffic seed depends on the cell and the sample, not on the variant (``sweep.paired_variants``, the
    default): ``c3-5.v0.s07`` ... ``c3-5.v3.s07`` have one seed, and so the same drawn speeds and CHDV
    placements (lane, position, speed; only their cooperation differs); other samples and cells have other
    seeds."""
    plan = plan_sweep(load_scenario(FIG7))
    assert plan.sweep.paired_variants and plan.n_variants == 4
    ids = [f"c3-5.v{v}.s07" for v in range(plan.n_variants)]
    specs = [plan.spec_by_id(i) for i in ids]
    assert len({s.seed for s in specs}) == 1 and len({s.variant for s in specs}) == 4
    assert plan.spec_by_id("c3-5.v0.s08").seed != specs[0].seed
    assert plan.spec_by_id("c3-4.v0.s07").seed != specs[0].seed
    # every (cell, sample) of the quick grid: one seed and one initial state across its variants
    qplan = plan_sweep(quick(load_scenario(FIG7)))
    by: dict[tuple[tuple[int, ...], int], list[Any]] = {}
    for spec in qplan.specs():
        s = sample_scenario(qplan, spec)
        speeds = draw_speeds(s)
        placed = {role: (c.lane, c.x_m, c.v_mps) for role, c in place_chdvs(s, 0, 0.0, speeds).items()}
        by.setdefault((spec.cell, spec.sample), []).append((spec.seed, speeds, placed))  # not the profiles
    assert len(by) == qplan.n_cells * qplan.sweep.samples
    assert all(len(states) == qplan.n_variants and all(x == states[0] for x in states) for states in by.values())
    assert len({states[0][0] for states in by.values()}) == len(by)


def test_unpaired_variants_are_not_compared() -> None:
    cols: dict[str, list[Any]] = {
        "cell": [[0], [0]],
        "variant_index": [0, 1],
        "variant": ["a", "b"],
        "sample": [0, 0],
        "seed": [1, 2],
        "error": [None, None],
        "feasible_within_wait": [True, False],
        "over_10s_or_failed": [False, True],
    }
    assert paired_comparisons(cols, ["a", "b"]) == PairedSummary(False, [])
    cols["seed"] = [3, 3]
    paired = paired_comparisons(cols, ["a", "b"])
    assert paired.same_initial_states and len(paired.comparisons) == len(PAIRED_OUTCOMES)
    got = paired.between("feasible_within_wait", "b", "a")
    assert got is not None and (got.only_a, got.only_b, got.difference) == (0, 1, -1.0)


# --------------------------------------------------------------------------- the sweep report, end to end

TINY = """\
name: tiny_paired
timing: {max_wait: 1 s, max_time: 8 s}
lane_changes:
  - target_lane: 1
sweep:
  samples: 6
  seed: 5
  grid:
    traffic.speed_mean: [55 mph, 75 mph]
    traffic.speed_std: [6 mph]
  variants:
    - name: "0%"
      set: {lane_changes.*.chdvs.*.cooperation: inactive}
    - name: PHDVs
      set:
        lane_changes.*.chdvs.PHDV?.cooperation: active
        lane_changes.*.chdvs.FHDV?.cooperation: inactive
    - name: "100%"
      set: {lane_changes.*.chdvs.*.cooperation: active}
"""


def direct(rows: list[dict[str, Any]], outcome: str, a: str, b: str) -> dict[str, dict[str, int]]:
    """The 2x2 counts straight from the rows, overall and per cell ("i-j"), error rows left out."""

    def value(r: dict[str, Any]) -> bool:
        return bool(r["feasible_within_wait"]) if outcome == "feasible_within_wait" else not r["over_10s_or_failed"]

    by = {(tuple(r["cell"]), r["sample"], r["variant"]): r for r in rows}
    out: dict[str, dict[str, int]] = {}
    for (cell, sample, variant), ra in by.items():
        rb = by.get((cell, sample, b))
        if variant != a or rb is None or ra["error"] is not None or rb["error"] is not None:
            continue
        key = {(True, True): "both", (True, False): "only_a", (False, True): "only_b", (False, False): "neither"}
        k = key[(value(ra), value(rb))]
        for where in ("all", "-".join(map(str, cell))):
            counts = out.setdefault(where, {"both": 0, "only_a": 0, "only_b": 0, "neither": 0})
            counts[k] += 1
    return out


def check_against_rows(out: Path) -> dict[str, Any]:
    doc = json.loads((out / "summary.json").read_text())["paired"]
    rows = pq.read_table(out / "results.parquet").to_pylist()
    assert doc["same_initial_states"] is True
    cells = ["-".join(map(str, c)) for c in doc["cells"]]
    assert cells == ["0-0", "1-0"]
    for outcome in PAIRED_OUTCOMES:
        pairs = doc["outcomes"][outcome]
        assert list(pairs) == ["0% vs PHDVs", "0% vs 100%", "PHDVs vs 100%"]
        for got in pairs.values():
            want = direct(rows, outcome, got["a"], got["b"])
            total = want["all"]
            n = sum(total.values())
            assert {k: got[k] for k in total} == total and got["n"] == n
            assert got["difference"] == pytest.approx((total["only_a"] - total["only_b"]) / n, abs=1e-15)
            assert got["mcnemar_p"] == pytest.approx(float(exact_two_sided(total["only_a"], total["only_b"])))
            assert got["ci"] == pytest.approx(list(paired_difference_interval(*total.values())), abs=1e-12)
            for j, cell in enumerate(cells):
                mine = want.get(cell, {"both": 0, "only_a": 0, "only_b": 0, "neither": 0})
                assert {k: got["cells"][k][j] for k in mine} == mine
                assert got["cells"]["n"][j] == sum(mine.values())
                p = float(exact_two_sided(mine["only_a"], mine["only_b"]))
                assert got["cells"]["mcnemar_p"][j] == pytest.approx(p, rel=1e-5)
            sig = [j for j in range(len(cells)) if got["cells"]["mcnemar_p"][j] < 0.05]
            assert sum(got["cells_significant"][k] for k in ("a_higher", "b_higher")) == len(sig)
    return doc


def test_summarize_sweep_reports_the_paired_numbers_of_the_rows(tmp_path: Path) -> None:
    path = tmp_path / "tiny.yaml"
    path.write_text(TINY)
    plan = plan_sweep(load_scenario(path))
    out = tmp_path / "out"
    run_sweep(plan, out, workers=1)
    summary = summarize_sweep(out, plan, figures=False)
    doc = check_against_rows(out)
    # without error rows the paired shares are the headline shares
    for v in summary.variants:
        for c in doc["outcomes"]["feasible_within_wait"].values():
            if c["a"] == v.variant:
                assert (c["both"] + c["only_a"]) / c["n"] == pytest.approx(v.feasible_within_wait.rate)
            if c["b"] == v.variant:
                assert (c["both"] + c["only_b"]) / c["n"] == pytest.approx(v.feasible_within_wait.rate)
    text = (out / "report.md").read_text()
    table = [line for line in text.splitlines() if line.startswith("| feasible within the wait |")]
    table += [line for line in text.splitlines() if line.startswith("| completed within 10 s |")]
    assert len(table) == 2 * 3  # the overall row of each pair and outcome, no per-cell rows
    assert "| feasible within the wait | 0% | 100% | 12 |" in text

    # an error row leaves its pairs out (of the overall and of its cell), as the rates leave it out
    t = pq.read_table(out / "results.parquet")
    broken = next(i for i, r in enumerate(t.to_pylist()) if r["id"] == "c1-0.v2.s03")
    error = pa.array([("boom" if i == broken else e) for i, e in enumerate(t.column("error").to_pylist())], pa.string())
    t = t.set_column(t.column_names.index("error"), "error", error)
    pq.write_table(t, out / "results.parquet")
    summarize_sweep(out, plan, figures=False)
    doc = check_against_rows(out)
    feas = doc["outcomes"]["feasible_within_wait"]
    assert feas["0% vs 100%"]["n"] == 11 and feas["0% vs 100%"]["cells"]["n"] == [6, 5]
    assert feas["0% vs PHDVs"]["n"] == 12


def test_the_papers_orderings_verdicts(tmp_path: Path) -> None:
    """``holds`` (p < 0.05), ``holds, not significant``, ``reversed`` and ``not checked``, read in either order
    of the sweep file."""
    path = tmp_path / "tiny.yaml"
    path.write_text(TINY)
    plan = plan_sweep(load_scenario(path))

    def summary(comparisons: list[PairComparison]) -> SweepSummary:
        return SweepSummary(plan, [], [], 0, 0, [], paired=PairedSummary(True, comparisons))

    def cmp(a: str, b: str, both: int, only_a: int, only_b: int, neither: int) -> PairComparison:
        d = paired_difference(both, only_a, only_b, neither)
        return PairComparison("feasible_within_wait", a, b, d, {(0,): d})

    fig7 = summary(
        [
            cmp("0%", "50% FHDV", 10, 1, 3, 6),  # 50% FHDV > 0%: holds, not significant
            cmp("50% FHDV", "50% PHDV", 10, 0, 9, 1),  # 50% PHDV > 50% FHDV: holds, p = 2 / 2^9
            cmp("50% PHDV", "100%", 10, 4, 1, 5),  # 100% > 50% PHDV: reversed
        ]
    )
    got = paper_orderings({"fig7": fig7})
    fig7_lines = [o for o in got if o["figure"] == "Figure 7"]
    assert [(o["higher"], o["lower"], o["verdict"]) for o in fig7_lines] == [
        ("100%", "50% PHDV", "reversed"),
        ("50% PHDV", "50% FHDV", "holds"),
        ("50% FHDV", "0%", "holds, not significant"),
    ]
    assert fig7_lines[1]["mcnemar_p"] == pytest.approx(2 / 2**9) and fig7_lines[1]["difference"] == 0.45
    assert fig7_lines[0]["difference"] == pytest.approx(-3 / 20) and fig7_lines[0]["significant"] is False
    lo, hi = paired_difference_interval(10, 4, 1, 5)
    assert fig7_lines[0]["ci"] == pytest.approx([-hi, -lo])
    assert all(o["verdict"] == "not checked" for o in got if o["figure"] != "Figure 7")
    text = "\n".join(_orderings_lines(got))
    assert "- Figure 7, feasibility, 50% PHDV > 50% FHDV: holds (p = 0.00391);" in text
    assert "- Figure 7, feasibility, 50% FHDV > 0%: holds, not significant (p = 0.625);" in text
    assert "- Figure 7, feasibility, 100% > 50% PHDV: reversed (not significant, p = 0.375);" in text
    assert "- Figure 10, completion within 10 s, near > far: not checked" in text
