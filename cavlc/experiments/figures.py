"""Figures of a sweep, PNG and SVG, with matplotlib's Agg backend (imported here only).

Heatmaps need a two-axis grid. Speed axes are labelled in mph (the paper's
units); the data stay in SI. Every figure is written as ``NAME.png`` and
``NAME.svg`` (no creation date in the SVG, so re-running gives the same file).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from cavlc.experiments.stats import TIME_LIMIT_S, CellStats, VariantSummary
from cavlc.scenario.fields import FieldPathError, field_info
from cavlc.scenario.units import MPS_PER_MPH


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def axis_label_and_scale(path: str) -> tuple[str, float]:
    """``traffic.speed_mean`` -> ("mean of the initial speeds [mph]", 1 / 0.44704)."""
    names = {"traffic.speed_mean": "mean initial speed", "traffic.speed_std": "std of initial speeds"}
    try:
        kind = field_info(path).kind
    except FieldPathError:
        kind = None
    label = names.get(path, path)
    if kind == "speed":
        return f"{label} [mph]", 1.0 / MPS_PER_MPH
    return label, 1.0


def _save(fig: Any, out: Path, name: str) -> list[Path]:
    paths = [out / f"{name}.png", out / f"{name}.svg"]
    fig.savefig(paths[0], dpi=110, bbox_inches="tight", metadata={"Software": None})
    fig.savefig(paths[1], bbox_inches="tight", metadata={"Date": None})
    _pyplot().close(fig)
    return paths


def _grid(
    cells: Sequence[CellStats], variant: int, shape: tuple[int, ...], value: Any
) -> tuple[list[list[float]], list[list[CellStats | None]]]:
    """(rows = axis 1, columns = axis 0) matrix of ``value(cell)`` for one variant."""
    data = [[math.nan] * shape[0] for _ in range(shape[1])]
    which: list[list[CellStats | None]] = [[None] * shape[0] for _ in range(shape[1])]
    for c in cells:
        if c.variant_index == variant:
            v = value(c)
            data[c.cell[1]][c.cell[0]] = math.nan if v is None else float(v)
            which[c.cell[1]][c.cell[0]] = c
    return data, which


def _heatmap_panel(
    ax: Any,
    plt: Any,
    data: list[list[float]],
    axes: Sequence[str],
    values: Sequence[Sequence[float]],
    *,
    vmin: float,
    vmax: float,
    cmap: str,
    fmt: str,
) -> Any:
    im = ax.imshow(data, origin="lower", aspect="auto", vmin=vmin, vmax=vmax, cmap=cmap)
    (xl, xs), (yl, ys) = axis_label_and_scale(axes[0]), axis_label_and_scale(axes[1])
    ax.set_xticks(range(len(values[0])), [f"{v * xs:g}" for v in values[0]])
    ax.set_yticks(range(len(values[1])), [f"{v * ys:g}" for v in values[1]])
    ax.set_xlabel(xl)
    ax.set_ylabel(yl)
    if len(values[0]) * len(values[1]) <= 100:
        for r, row in enumerate(data):
            for col, v in enumerate(row):
                if not math.isnan(v):
                    red, green, blue, _ = im.cmap(im.norm(v))
                    light = 0.299 * red + 0.587 * green + 0.114 * blue > 0.5
                    ax.text(
                        col,
                        r,
                        format(v, fmt),
                        ha="center",
                        va="center",
                        fontsize=7,
                        color="black" if light else "white",
                    )
    return im


def feasibility_figure(
    out: Path,
    cells: Sequence[CellStats],
    axes: Sequence[str],
    values: Sequence[Sequence[float]],
    variants: Sequence[str],
) -> list[Path]:
    """Rows: feasible at first try, feasible within the wait; one column per variant."""
    plt = _pyplot()
    shape = (len(values[0]), len(values[1]))
    n = len(variants)
    fig, grid = plt.subplots(2, n, figsize=(3.4 * n + 1.0, 6.4), squeeze=False, constrained_layout=True)
    im = None
    for row, (key, title) in enumerate(
        (("feasible_first_try", "feasible at first try"), ("feasible_within_wait", "feasible within the wait"))
    ):
        for v, name in enumerate(variants):
            data, _ = _grid(cells, v, shape, lambda c, key=key: c.rates[key].rate)
            im = _heatmap_panel(grid[row][v], plt, data, axes, values, vmin=0.0, vmax=1.0, cmap="viridis", fmt=".2f")
            grid[row][v].set_title(f"{name}: {title}", fontsize=9)
    fig.colorbar(im, ax=grid, shrink=0.8, label="share of samples")
    return _save(fig, out, "feasibility")


def total_time_figure(
    out: Path,
    cells: Sequence[CellStats],
    axes: Sequence[str],
    values: Sequence[Sequence[float]],
    variants: Sequence[str],
    max_time_s: float,
) -> list[Path]:
    """Mean total time per cell (not completed = max_time); cells over 10 s outlined in red, all-failed marked x."""
    plt = _pyplot()
    shape = (len(values[0]), len(values[1]))
    n = len(variants)
    fig, grid = plt.subplots(1, n, figsize=(3.4 * n + 1.0, 3.4), squeeze=False, constrained_layout=True)
    im = None
    for v, name in enumerate(variants):
        ax = grid[0][v]
        data, which = _grid(cells, v, shape, lambda c: c.censored_mean_time_s)
        im = _heatmap_panel(
            ax, plt, data, axes, values, vmin=0.0, vmax=max(max_time_s, TIME_LIMIT_S), cmap="magma_r", fmt=".1f"
        )
        for r, row in enumerate(which):
            for col, c in enumerate(row):
                if c is None:
                    continue
                if c.over_limit:
                    ax.add_patch(plt.Rectangle((col - 0.5, r - 0.5), 1, 1, fill=False, edgecolor="red", lw=1.2))
                if c.rates["completed"].successes == 0:
                    ax.plot([col], [r], marker="x", color="red", ms=9)
        ax.set_title(f"{name}: mean total time [s]", fontsize=9)
    fig.colorbar(im, ax=grid, shrink=0.8, label=f"mean total time [s] (not completed = {max_time_s:g} s)")
    fig.suptitle(f"red outline: mean > {TIME_LIMIT_S:g} s; x: no sample completed", fontsize=9)
    return _save(fig, out, "total_time")


def comparison_figure(
    out: Path,
    cells: Sequence[CellStats],
    axes: Sequence[str],
    values: Sequence[Sequence[float]],
    variants: Sequence[str],
) -> list[Path]:
    """Two variants side by side: share of samples within 10 s, and their difference."""
    plt = _pyplot()
    shape = (len(values[0]), len(values[1]))
    fig, grid = plt.subplots(1, 3, figsize=(11.5, 3.6), squeeze=False, constrained_layout=True)

    def within(c: CellStats) -> float | None:
        r = c.rates["over_10s_or_failed"].rate
        return None if r is None else 1.0 - r

    a, _ = _grid(cells, 0, shape, within)
    b, _ = _grid(cells, 1, shape, within)
    im = None
    for k, (data, name) in enumerate(((a, variants[0]), (b, variants[1]))):
        im = _heatmap_panel(grid[0][k], plt, data, axes, values, vmin=0.0, vmax=1.0, cmap="viridis", fmt=".2f")
        grid[0][k].set_title(f"{name}: share within {TIME_LIMIT_S:g} s", fontsize=9)
    fig.colorbar(im, ax=grid[0][:2], shrink=0.8)
    diff = [[x - y for x, y in zip(ra, rb, strict=True)] for ra, rb in zip(a, b, strict=True)]
    im2 = _heatmap_panel(grid[0][2], plt, diff, axes, values, vmin=-1.0, vmax=1.0, cmap="RdBu", fmt="+.2f")
    grid[0][2].set_title(f"{variants[0]} - {variants[1]}", fontsize=9)
    fig.colorbar(im2, ax=grid[0][2], shrink=0.8)
    return _save(fig, out, "comparison")


def headline_figure(out: Path, summaries: Sequence[VariantSummary]) -> list[Path]:
    """Per variant: the headline rates with their Wilson 95% intervals."""
    plt = _pyplot()
    keys = (
        ("feasible_first_try", "feasible at first try"),
        ("feasible_within_wait", "feasible within the wait"),
        ("completed", "completed"),
        ("samples_over_10s_or_failed", "> 10 s or failed"),
    )
    fig, ax = plt.subplots(figsize=(1.6 * len(summaries) + 4.0, 3.4), constrained_layout=True)
    width = 0.8 / len(keys)
    for k, (key, label) in enumerate(keys):
        xs, ys, lo, hi = [], [], [], []
        for i, s in enumerate(summaries):
            r = getattr(s, key)
            if r.rate is None:
                continue
            xs.append(i + (k - (len(keys) - 1) / 2) * width)
            ys.append(r.rate)
            lo.append(r.rate - r.lo)
            hi.append(r.hi - r.rate)
        ax.bar(xs, ys, width, yerr=[lo, hi], capsize=2, label=label)
    ax.set_xticks(range(len(summaries)), [s.variant for s in summaries])
    ax.set_ylim(0, 1)
    ax.set_ylabel("share of samples (95% Wilson)")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    return _save(fig, out, "headline")


def sweep_figures(
    out: Path,
    cells: Sequence[CellStats],
    summaries: Sequence[VariantSummary],
    axes: Sequence[str],
    values: Sequence[Sequence[float]],
    max_time_s: float,
) -> list[Path]:
    """Every figure this sweep has data for; heatmaps only for a two-axis grid."""
    variants = [s.variant for s in summaries]
    paths = headline_figure(out, summaries)
    if len(axes) == 2:
        paths += feasibility_figure(out, cells, axes, values, variants)
        paths += total_time_figure(out, cells, axes, values, variants, max_time_s)
        if len(variants) == 2:
            paths += comparison_figure(out, cells, axes, values, variants)
    return paths


def sensitivity_figure(
    out: Path,
    labels: Sequence[str],
    panels: Sequence[tuple[str, Sequence[float | None], float | None, float | None]],
    *,
    title: str,
) -> list[Path]:
    """The sensitivity study: a panel per number ``(title, value per label, baseline, paper)``, every
    label's value a dot, the baseline a dashed grey line, the paper's value a red line."""
    plt = _pyplot()
    cols = 3
    nrows = (len(panels) + cols - 1) // cols
    height = nrows * max(1.9, 0.19 * len(labels) + 0.9) + 0.5  # [in]
    fig, grid = plt.subplots(nrows, cols, figsize=(13.0, height), squeeze=False, sharey=True, constrained_layout=True)
    ys = list(range(len(labels)))
    for k, (name, values, base, paper) in enumerate(panels):
        ax = grid[k // cols][k % cols]
        pts = [(x, y) for x, y in zip(values, ys, strict=True) if x is not None]
        ax.scatter([p[0] for p in pts], [p[1] for p in pts], s=14, color="#1f4e79", zorder=3, label="this reading")
        if base is not None:
            ax.axvline(base, color="0.35", linestyle="--", linewidth=1.0, label="baseline")
        if paper is not None:
            ax.axvline(paper, color="#c0392b", linewidth=1.6, label="paper")
        ax.set_xlim(-0.02, 1.02)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("share of samples", fontsize=8)
        ax.grid(axis="x", color="0.9")
        ax.tick_params(labelsize=7)
    grid[0][0].legend(fontsize=7, loc="lower right")
    for k in range(len(panels), nrows * cols):
        grid[k // cols][k % cols].set_visible(False)
    for r in range(nrows):
        grid[r][0].set_yticks(ys, labels, fontsize=7)
    grid[0][0].invert_yaxis()  # shared: the baseline on top in every panel
    fig.suptitle(title, fontsize=10)
    return _save(fig, out, "sensitivity")
