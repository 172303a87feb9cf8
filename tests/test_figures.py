"""The figures, read back from matplotlib's objects rather than looked at: labelled numeric axes whose
ticks are the grid values, the 10 s level of the total-time colours, the samples per cell, identical
panels merged, the paper's markers; and the files written."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cavlc.experiments import figures
from cavlc.experiments.stats import TIME_LIMIT_S, CellStats, Mean, VariantSummary, rate_of
from cavlc.scenario.units import MPS_PER_MPH

MEANS_MPH = (50.0, 60.0, 70.0, 80.0)
STDS_MPH = (1.0, 3.0, 5.0, 8.0)  # unevenly spaced: drawn at 1, 3, 5, 8, not as four equal columns
AXES = ("traffic.speed_mean", "traffic.speed_std")
VALUES = (tuple(v * MPS_PER_MPH for v in MEANS_MPH), tuple(v * MPS_PER_MPH for v in STDS_MPH))
N = 10  # samples per cell


def cell(i: int, j: int, v: int, name: str, *, first: int, within: int, completed: int, time_s: float) -> CellStats:
    rates = {
        "feasible_first_try": rate_of(first, N),
        "feasible_within_wait": rate_of(within, N),
        "completed": rate_of(completed, N),
        "over_10s_or_failed": rate_of(N - completed, N),
    }
    return CellStats(
        cell=(i, j), axis_values=(VALUES[0][i], VALUES[1][j]), variant=name, variant_index=v, samples=N, errors=0,
        rates=rates, means={}, lane_change_duration=Mean(None, None, 0), censored_mean_time_s=time_s,
        safety_violations=0, solver_failures=0,
    )  # fmt: skip


def grid_cells(variants: tuple[str, ...] = ("0%", "100%")) -> list[CellStats]:
    """Variant 0 and 1 share their first-try feasibility cell by cell; their feasibility within the wait and
    their times differ. Variant 0's time is over 10 s exactly where j >= 2 (std 5 and 8 mph)."""
    out = []
    for v, name in enumerate(variants):
        for i in range(4):
            for j in range(4):
                time_s = (14.0 if j >= 2 else 6.0) if v == 0 else 3.0 + i
                out.append(cell(i, j, v, name, first=(i + j) % N, within=min(N, i + j + 2 * v + 3),
                                completed=N if time_s < 10 else 2 * i, time_s=time_s))  # fmt: skip
    return out


def summary(name: str, within: float) -> VariantSummary:
    r = rate_of(round(within * 160), 160)
    return VariantSummary(
        variant=name, samples=160, errors=0, feasible_first_try=r, feasible_within_wait=r, completed=r,
        samples_over_10s_or_failed=rate_of(160 - r.successes, 160), samples_within_10s=r, cells_over_10s=rate_of(0, 16),
        mean_total_time_s=Mean(None, None, 0), mean_waiting_time_s=Mean(None, None, 0), collisions=0,
        solver_failures=0,
    )  # fmt: skip


SUMMARIES = (summary("0%", 0.64), summary("100%", 0.97))
PAPER = {"feasible_within_wait": {"0%": 0.35, "100%": 0.94}}


def close(fig: Any) -> None:
    figures._pyplot().close(fig)


def maps(fig: Any) -> list[Any]:
    """The axes that hold a grid map."""
    return [ax for ax in fig.axes if ax.collections and ax.get_xlabel()]


def test_cell_edges_are_midpoints_with_half_steps_outside() -> None:
    assert figures.cell_edges([1.0, 3.0, 5.0, 8.0]) == [0.0, 2.0, 4.0, 6.5, 9.5]
    assert figures.cell_edges([45.0, 50.0]) == [42.5, 47.5, 52.5]
    assert figures.cell_edges([2.0]) == [1.5, 2.5]


def test_grid_axes_sort_the_values_and_keep_the_cells_in_place() -> None:
    grid = figures.GridAxes.of(("a", "b"), ((3.0, 1.0, 2.0), (10.0, 20.0)))
    assert grid.x == (1.0, 2.0, 3.0) and grid.rank[0] == (2, 0, 1) and grid.labels == ("a", "b")
    cells = [
        cell(i, j, 0, "v", first=0, within=0, completed=0, time_s=10.0 * i + j) for i in range(3) for j in range(2)
    ]
    data = grid.matrix(cells, 0, lambda c: c.censored_mean_time_s)
    assert data[0].tolist() == [10.0, 20.0, 0.0]  # x = 1, 2, 3 are grid indices 1, 2, 0


def test_feasibility_maps_have_numeric_axes_in_mph_at_the_grid_values() -> None:
    fig = figures.build_feasibility(grid_cells(), AXES, VALUES, ("0%", "100%"), name="fig7", summaries=SUMMARIES,
                                    paper=PAPER)  # fmt: skip
    try:
        axs = maps(fig)
        assert len(axs) == 3  # 2 x 2 panels, the first try of 100% merged into 0%'s
        for ax in axs:
            assert ax.get_xlabel() == "mean initial speed [mph]" and ax.get_ylabel() == "std of initial speeds [mph]"
            assert np.allclose(ax.get_xticks(), MEANS_MPH) and np.allclose(ax.get_yticks(), STDS_MPH)
            assert [t.get_text() for t in ax.get_yticklabels()] == ["1", "3", "5", "8"]
            mesh = ax.collections[0]
            assert np.allclose(mesh.get_coordinates()[:, 0, 1], [0.0, 2.0, 4.0, 6.5, 9.5])  # cell edges, std axis
            assert ax.get_title()
        # the 5 mph cell sits at 5 mph: its annotation is drawn there
        texts = [t for t in axs[0].texts if t.get_position() == (50.0, 5.0)]
        assert len(texts) == 1
        title = fig.get_suptitle()
        assert "fig7" in title and "10 samples per cell and variant" in title and "4 x 4 cells" in title
        heads = [ax.get_title() for ax in axs]
        assert any("0% (= 100%): feasible at first try" in h for h in heads)
        assert any("(paper 0.35)" in h for h in heads) and any("(paper 0.94)" in h for h in heads)
        flagged = [t.get_text() for ax in fig.axes if not ax.axison for t in ax.texts]
        assert any("identical to 0%" in t and "every cell" in t for t in flagged)
    finally:
        close(fig)


def test_identical_to_compares_cell_by_cell_with_nan_equal() -> None:
    a = np.array([[1.0, np.nan]])
    assert figures.identical_to([a, a.copy(), np.array([[1.0, 2.0]]), a]) == [0, 0, 2, 0]


def test_total_time_colours_change_at_10_s_and_the_boundary_is_drawn() -> None:
    norm, cmap, levels = figures.time_scale(40.0)
    assert any(math.isclose(b, TIME_LIMIT_S) for b in norm.boundaries)
    assert levels[0] == 0.0 and levels[-1] == 40.0
    for a, b in ((6.5, 7.5), (7.5, 8.5), (8.5, 9.5), (9.5, 10.5), (10.5, 11.5), (11.5, 12.5)):  # 1 s bins around 10 s
        assert cmap(norm(a)) != cmap(norm(b))
    below, at, above = (cmap(norm(t)) for t in (9.9, 10.0, 10.1))
    assert below[2] > below[0] and at == below and above[0] > above[2]  # blue <= 10 s < red
    fig = figures.build_total_time(grid_cells(), AXES, VALUES, ("0%", "100%"), 40.0, name="fig9",
                                   summaries=SUMMARIES)  # fmt: skip
    try:
        ax = maps(fig)[0]
        assert np.allclose(ax.get_yticks(), STDS_MPH)
        lines = [c for c in ax.collections if type(c).__name__ == "LineCollection"]
        assert len(lines) == 1
        segments = lines[0].get_segments()
        # variant 0 is over 10 s at std 5 and 8 mph: the boundary runs along std = 4 mph across the grid
        assert len(segments) == 4 and all(np.allclose(s[:, 1], 4.0) for s in segments)
        assert "10 samples per cell and variant" in fig.get_suptitle()
        assert "×" in [t.get_text() for t in ax.texts]  # cells where no sample completed (i = 0, over 10 s)
    finally:
        close(fig)


def test_threshold_segments_between_cells_only() -> None:
    over = np.array([[0.0, 1.0], [np.nan, 1.0]])
    segs = figures.threshold_segments(over, [0.0, 1.0, 2.0], [0.0, 1.0, 2.0])
    assert segs == [[(1.0, 0.0), (1.0, 1.0)]]  # no edge to the cell without a value, none between two overs


def test_headline_marks_the_papers_values_and_says_the_samples() -> None:
    fig = figures.build_headline(SUMMARIES, name="fig7", cells=grid_cells(), paper=PAPER)
    try:
        ax = fig.axes[0]
        assert ax.get_xlabel() and ax.get_ylabel() == "share of samples"
        assert "fig7" in ax.get_title() and "160 samples per variant" in ax.get_title()
        assert "10 samples per cell and variant" in ax.get_title()
        marks = [ln for ln in ax.lines if ln.get_marker() == "D"]
        assert sorted(float(ln.get_ydata()[1]) for ln in marks) == [0.35, 0.94]
        assert figures.PAPER_LABEL in [t.get_text() for t in ax.get_legend().get_texts()]
    finally:
        close(fig)


def test_headline_takes_the_papers_share_within_10_s_as_its_last_bar() -> None:
    fig = figures.build_headline(SUMMARIES, paper={"samples_within_10s": {"0%": 0.67}})
    try:
        labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
        assert "completed within 10 s" in labels and "> 10 s or failed" not in labels
    finally:
        close(fig)


def test_comparison_flags_identical_variants() -> None:
    cells = grid_cells()
    same = [c for c in cells if c.variant_index == 0]
    twin = [CellStats(**{**c.__dict__, "variant": "100%", "variant_index": 1}) for c in same]
    fig = figures.build_comparison(same + twin, AXES, VALUES, ("0%", "100%"))
    try:
        assert any("identical in every cell" in ax.get_title() for ax in fig.axes)
        assert all(np.allclose(ax.get_xticks(), MEANS_MPH) for ax in maps(fig))
    finally:
        close(fig)


def test_reproduction_marks_the_paper() -> None:
    doc = {
        "feasibility": {"0%": 0.6, "100%": 0.9},
        "bilane_share_over_10s": {"0/0": 0.5, "100/100": 0.02},
        "location_share_within_10s": {"near": 0.8, "far": 0.5},
        "intervals": {
            "feasibility": {"0%": [0.5, 0.7], "100%": [0.8, 0.95]},
            "bilane_share_over_10s": {"0/0": [0.4, 0.6], "100/100": [0.0, 0.05]},
            "location_share_within_10s": {"near": [0.7, 0.9], "far": [0.4, 0.6]},
        },
        "n": {"feasibility": {"0%": 160, "100%": 160}},
        "samples_per_cell": {"fig7": 10},
        "paper": {
            "feasibility": {"0%": 0.35, "100%": 0.94},
            "bilane_share_over_10s": {"0/0": 0.56, "100/100": None},
            "location_share_within_10s": {"near": 0.67, "far": 0.56},
        },
        "quick": True,
    }
    fig = figures.build_reproduction(doc, marks={("feasibility", "0%"): "calibrated"})
    try:
        paper = sorted(float(y) for ax in fig.axes for c in ax.collections if c.get_label() == figures.PAPER_LABEL
                       for y in c.get_offsets()[:, 1])  # fmt: skip
        assert paper == [0.35, 0.56, 0.56, 0.67, 0.94]
        assert all(ax.get_title() and ax.get_xlabel() for ax in fig.axes)
        assert "160 samples per number (10 per cell)" in fig.get_suptitle()
        ticks = [t.get_text() for ax in fig.axes for t in ax.get_xticklabels()]
        assert "0%\n(calibrated)" in ticks and any("paper: no" in t for t in ticks)
    finally:
        close(fig)


def test_sensitivity_has_its_caption_and_a_small_share_on_its_own_scale() -> None:
    panels = [("x", [0.5, 0.6], 0.5, 0.4), ("violations", [0.0, 0.01], 0.0, 0.0)]
    fig = figures.build_sensitivity(
        ["baseline", "a: b"], panels, title="T", caption="each number a share of 160 samples"
    )
    try:
        assert fig.get_suptitle() == "T\neach number a share of 160 samples"
        assert fig.axes[0].get_xlim()[1] > 1.0 and fig.axes[1].get_xlim()[1] == pytest.approx(0.05)
        assert fig.axes[0].get_ylabel() == "reading: choice"
    finally:
        close(fig)


def test_files_are_written_and_the_svg_is_the_same_every_time(tmp_path: Path) -> None:
    cells = grid_cells()
    paths = figures.sweep_figures(tmp_path, cells, SUMMARIES, AXES, VALUES, 40.0, name="fig10", paper=PAPER)
    assert sorted(p.name for p in paths) == sorted(
        f"{n}.{ext}" for n in ("headline", "feasibility", "total_time", "comparison") for ext in ("png", "svg")
    )
    first = (tmp_path / "total_time.svg").read_bytes()
    figures.sweep_figures(tmp_path, cells, SUMMARIES, AXES, VALUES, 40.0, name="fig10", paper=PAPER)
    assert (tmp_path / "total_time.svg").read_bytes() == first
    assert not list(tmp_path.glob(".*.part"))  # no temporary file left behind


def test_samples_text() -> None:
    cells = grid_cells()
    assert figures.samples_text(cells) == "10 samples per cell and variant"
    odd = [CellStats(**{**cells[0].__dict__, "errors": 2}), *cells[1:]]
    assert figures.samples_text(odd) == "8-10 samples per cell and variant (2 error row(s) left out)"


def test_the_shipped_sweeps_name_the_papers_numbers_they_reproduce() -> None:
    from cavlc.experiments.report import PAPER as PAPERS
    from cavlc.experiments.report import paper_of_sweep

    assert paper_of_sweep("fig7_feasibility") == {"feasible_within_wait": PAPERS["feasibility"]}
    assert paper_of_sweep("fig9_bilane") == {"samples_over_10s_or_failed": {"0/0": 0.56, "50/50": 0.42, "50/100": 0.33}}
    assert paper_of_sweep("fig10_location") == {"samples_within_10s": {"near": 0.67, "far": 0.56}}
    assert paper_of_sweep("tiny") == {}


def test_the_sensitivity_caption_says_the_samples() -> None:
    from cavlc.experiments.sensitivity import samples_caption

    doc = {"n": {"feasibility": {"0%": 160}, "location_share_within_10s": {"near": 160}}, "samples_per_cell": {"a": 10}}
    assert samples_caption(doc).startswith("each number a share of 160 samples (10 per cell)")
    assert samples_caption({}) == ""


def test_the_safety_figure_shows_the_ttc_share_and_its_threshold() -> None:
    from cavlc.experiments.stats import MeasureStats

    def with_ttc(c: CellStats) -> CellStats:
        i, j = c.cell
        st = MeasureStats(median=1.0 + i + j, tail=0.5, n=N, past=rate_of(N - 2 * i, N), exposure=Mean(0.3, 0.1, N))
        return CellStats(**{**c.__dict__, "safety_measures": {"ttc": st}})

    cells = [with_ttc(c) for c in grid_cells()]
    fig = figures.build_safety(cells, AXES, VALUES, ("0%", "100%"), thresholds={"ttc": 3.0}, name="fig10")
    try:
        axs = maps(fig)
        assert len(axs) == 2  # the two variants' cells are equal: each row's second panel merged into its first
        assert all(np.allclose(ax.get_yticks(), STDS_MPH) for ax in axs)
        share, value = axs
        assert share.collections[0].norm.vmin == 0.0 and share.collections[0].norm.vmax == 1.0
        assert 3.0 in value.collections[0].norm.boundaries  # the threshold is a bin edge
        cmap, norm = value.collections[0].cmap, value.collections[0].norm
        assert cmap(norm(2.9))[0] > cmap(norm(2.9))[2] and cmap(norm(3.0))[2] > cmap(norm(3.0))[0]  # red below
        title = fig.get_suptitle()
        assert "samples with TTC < 3 s" in title and "10 samples per cell and variant" in title
        # the boundary runs where the median crosses 3 s: 1 + i + j < 3 for i + j < 2
        lines = [c for c in value.collections if type(c).__name__ == "LineCollection"]
        assert len(lines) == 1 and len(lines[0].get_segments()) == 4
    finally:
        close(fig)
