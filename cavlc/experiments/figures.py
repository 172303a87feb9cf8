"""Figures of a sweep and of a reproduction, PNG and SVG, with matplotlib's Agg backend (imported here only).

What every figure has (``docs/experiments.md``, "Figures"):

- a title naming the sweep and what is shown, and a caption line with the number of samples per cell (or
  per number) it rests on;
- grid maps on *numeric* axes in the grid's units (speeds in mph, the paper's units; the data stay in SI):
  each cell is drawn at its real values, its edges at the midpoints between neighbouring grid values
  (``pcolormesh``), ticks at the grid values, so a grid of 1, 3, 5, 8 mph is not drawn evenly spaced;
- colour scales that resolve the thresholds that matter: the mean total time in one-second bins from 6 to
  14 s, blue at or below the paper's 10 s, red above, the 10 s boundary drawn between the cells;
- panels that are equal cell by cell merged: the first is drawn, its title names the others, and each
  other panel says which one it equals;
- the paper's number where the figure reproduces one (a red marker on the headline bars, and in the
  titles of the maps beside ours over the whole grid).

Each figure is written as ``NAME.png`` and ``NAME.svg``, each atomically (a temporary file and a rename);
the SVG has no creation date and fixed element ids, so re-running gives the same file. The ``build_*``
functions return the matplotlib figure (the tests read its axes); the ``*_figure`` functions write it.
"""

from __future__ import annotations

import io
import itertools
import math
import textwrap
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cavlc.experiments.stats import TIME_LIMIT_S, CellStats, PairedSummary, VariantSummary
from cavlc.scenario.fields import FieldPathError, field_info
from cavlc.scenario.units import MPS_PER_MPH

#: Who the paper's markers stand for, and their colours: black on the headline bars (whose colours include
#: red and orange), red on the sensitivity study's dots.
PAPER_LABEL = "paper (Du et al., TRB 2021)"
PAPER_COLOUR = "#c0392b"
PAPER_ON_BARS = "black"
#: The headline bars' colours (no red: "> 10 s" is not an alarm).
BAR_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd")
#: Boundaries of the mean-total-time colour bins [s]: one-second bins around the 10 s threshold.
TIME_LEVELS_BELOW_S = (0.0, 2.0, 4.0, 6.0, 7.0, 8.0, 9.0)
TIME_LEVELS_ABOVE_S = (11.0, 12.0, 13.0, 14.0, 16.0, 20.0, 30.0)
#: A grid map annotates each cell with its value up to this many cells.
ANNOTATE_CELLS = 100
#: Size of one grid map [in].
PANEL_W, PANEL_H = 3.3, 2.9


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def axis_label_and_scale(path: str) -> tuple[str, float]:
    """``traffic.speed_mean`` -> ("mean initial speed [mph]", 1 / 0.44704)."""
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
    """``out/name.png`` and ``out/name.svg``, each written atomically; the figure closed."""
    import matplotlib

    from cavlc.outputs.tracefile import atomic_write_bytes

    paths = [out / f"{name}.png", out / f"{name}.svg"]
    with matplotlib.rc_context({"svg.hashsalt": "cavlc"}):  # fixed ids: the same SVG every run
        for path, fmt, meta in ((paths[0], "png", {"Software": None}), (paths[1], "svg", {"Date": None})):
            buf = io.BytesIO()
            fig.savefig(buf, format=fmt, dpi=130, bbox_inches="tight", metadata=meta)
            atomic_write_bytes(path, buf.getvalue())
    _pyplot().close(fig)
    return paths


# --------------------------------------------------------------------------- the grid


def cell_edges(centres: Sequence[float]) -> list[float]:
    """Edges of cells centred at increasing ``centres``: the midpoints between neighbours, the outer edges
    half a neighbouring step out (one value: +-0.5)."""
    xs = [float(x) for x in centres]
    if len(xs) == 1:
        return [xs[0] - 0.5, xs[0] + 0.5]
    mids = [(a + b) / 2 for a, b in itertools.pairwise(xs)]
    return [xs[0] - (mids[0] - xs[0]), *mids, xs[-1] + (xs[-1] - mids[-1])]


@dataclass(frozen=True)
class GridAxes:
    """The two grid axes in display units (mph for speeds), their values sorted increasing; ``rank[k][i]``
    is the position of grid index ``i`` of axis ``k`` among the sorted values."""

    paths: tuple[str, str]
    labels: tuple[str, str]
    x: tuple[float, ...]
    y: tuple[float, ...]
    rank: tuple[tuple[int, ...], tuple[int, ...]]

    @staticmethod
    def of(axes: Sequence[str], values: Sequence[Sequence[float]]) -> GridAxes:
        shown, labels, ranks = [], [], []
        for path, vals in zip(axes[:2], values[:2], strict=True):
            label, scale = axis_label_and_scale(path)
            disp = [float(f"{float(v) * scale:.12g}") for v in vals]  # 50 mph, not 49.99999999999999
            order = sorted(range(len(disp)), key=lambda i: disp[i])
            rank = [0] * len(disp)
            for pos, i in enumerate(order):
                rank[i] = pos
            shown.append(tuple(disp[i] for i in order))
            labels.append(label)
            ranks.append(tuple(rank))
        return GridAxes((axes[0], axes[1]), (labels[0], labels[1]), shown[0], shown[1], (ranks[0], ranks[1]))

    def matrix(
        self, cells: Sequence[CellStats], variant: int, value: Callable[[CellStats], float | None]
    ) -> np.ndarray:
        """(rows: axis 1, columns: axis 0, both in increasing order) array of ``value(cell)``; NaN where
        the cell has no value."""
        data = np.full((len(self.y), len(self.x)), np.nan)
        for c in cells:
            if c.variant_index == variant:
                v = value(c)
                data[self.rank[1][c.cell[1]], self.rank[0][c.cell[0]]] = np.nan if v is None else float(v)
        return data

    def cells_of(self, cells: Sequence[CellStats], variant: int) -> dict[tuple[int, int], CellStats]:
        """(row, column) of the matrix -> the cell."""
        return {(self.rank[1][c.cell[1]], self.rank[0][c.cell[0]]): c for c in cells if c.variant_index == variant}


def _ticks(ax: Any, grid: GridAxes) -> None:
    """Ticks at the grid values (labels thinned to at most 10 per axis, the first and the last kept)."""
    for values, set_ticks in ((grid.x, ax.set_xticks), (grid.y, ax.set_yticks)):
        step = max(1, math.ceil(len(values) / 10))
        labels = [f"{v:g}" if (i % step == 0 or i == len(values) - 1) else "" for i, v in enumerate(values)]
        set_ticks(list(values), labels)
    ax.tick_params(labelsize=8)


def _luminous(rgba: Sequence[float]) -> bool:
    red, green, blue = rgba[:3]
    return 0.299 * red + 0.587 * green + 0.114 * blue > 0.5


def heatmap_panel(
    ax: Any,
    grid: GridAxes,
    data: np.ndarray,
    *,
    norm: Any,
    cmap: Any,
    fmt: str,
    texts: Mapping[tuple[int, int], str] | None = None,
) -> Any:
    """One grid map: ``data`` drawn at the cells' real values, each cell annotated with its value (or
    ``texts[(row, column)]``) when the grid is small enough; cells without a value are left grey."""
    xe, ye = cell_edges(grid.x), cell_edges(grid.y)
    im = ax.pcolormesh(xe, ye, np.ma.masked_invalid(data), norm=norm, cmap=cmap, shading="flat")
    ax.set_facecolor("0.85")
    ax.set_xlim(xe[0], xe[-1])
    ax.set_ylim(ye[0], ye[-1])
    _ticks(ax, grid)
    ax.set_xlabel(grid.labels[0], fontsize=8)
    ax.set_ylabel(grid.labels[1], fontsize=8)
    if data.size <= ANNOTATE_CELLS:
        size = 6.5 if data.shape[1] <= 6 else 5.5  # [pt]: "+0.50*" fits a cell of an 8 x 8 grid
        for r in range(data.shape[0]):
            for col in range(data.shape[1]):
                v = data[r, col]
                text = (texts or {}).get((r, col))
                if text is None and math.isnan(v):
                    continue
                colour = "black" if math.isnan(v) or _luminous(im.cmap(im.norm(v))) else "white"
                ax.text(grid.x[col], grid.y[r], text if text is not None else format(v, fmt),
                        ha="center", va="center", fontsize=size, color=colour)  # fmt: skip
    return im


def identical_to(panels: Sequence[np.ndarray]) -> list[int]:
    """For each panel, the index of the first panel equal to it cell by cell (NaN equal to NaN)."""
    out: list[int] = []
    for k, p in enumerate(panels):
        out.append(next(j for j in range(k + 1) if np.array_equal(panels[j], p, equal_nan=True)))
    return out


def _flag_duplicate(ax: Any, name: str, first: str, what: str) -> None:
    """A panel equal to an earlier one: no map, a note of which."""
    ax.set_axis_off()
    ax.text(0.5, 0.5, f"{name}: {what}\nidentical to {first}\nin every cell", ha="center", va="center",
            fontsize=8, color="0.25", transform=ax.transAxes, wrap=True)  # fmt: skip


def samples_text(cells: Sequence[CellStats]) -> str:
    """``"10 samples per cell and variant"`` (a range, with the error rows, where they differ)."""
    ran = [c.samples - c.errors for c in cells]
    errors = sum(c.errors for c in cells)
    if not ran:
        return "no samples"
    lo, hi = min(ran), max(ran)
    n = f"{lo}" if lo == hi else f"{lo}-{hi}"
    tail = f" ({errors} error row(s) left out)" if errors else ""
    return f"{n} sample{'s' if hi != 1 else ''} per cell and variant{tail}"


def _grid_caption(cells: Sequence[CellStats], grid: GridAxes) -> str:
    return f"{len(grid.x)} x {len(grid.y)} cells, {samples_text(cells)}"


def _title(name: str | None, what: str) -> str:
    return f"{name}: {what}" if name else what


def _overall(value: float | None, paper: float | None) -> str:
    """``"all cells 0.64 (paper 0.35)"``."""
    ours = "n/a" if value is None else f"{value:.2f}"
    return f"all cells {ours}" + ("" if paper is None else f" (paper {paper:.2f})")


def _layout(n: int) -> tuple[int, int]:
    """(rows, columns) of ``n`` panels: one row up to three, two rows of four, then rows of three."""
    if n <= 3:
        return 1, n
    if n == 4:
        return 2, 2
    return math.ceil(n / 3), 3


def _panel_grid(plt: Any, n: int, extra_w: float = 1.1) -> tuple[Any, list[Any]]:
    rows, cols = _layout(n)
    fig, grid = plt.subplots(
        rows, cols, figsize=(PANEL_W * cols + extra_w, PANEL_H * rows + 0.8), squeeze=False, constrained_layout=True
    )
    axs = [grid[k // cols][k % cols] for k in range(rows * cols)]
    for ax in axs[n:]:
        ax.set_visible(False)
    return fig, axs[:n]


# --------------------------------------------------------------------------- feasibility


def build_feasibility(
    cells: Sequence[CellStats],
    axes: Sequence[str],
    values: Sequence[Sequence[float]],
    variants: Sequence[str],
    *,
    name: str | None = None,
    summaries: Sequence[VariantSummary] = (),
    paper: Mapping[str, Mapping[str, float | None]] | None = None,
) -> Any:
    """Rows: feasible at first try, feasible within the wait; one column per variant; panels equal to an
    earlier one of their row merged into it."""
    plt = _pyplot()
    grid = GridAxes.of(axes, values)
    n = len(variants)
    fig, rows = plt.subplots(
        2, n, figsize=(PANEL_W * n + 1.1, 2 * PANEL_H + 0.9), squeeze=False, constrained_layout=True
    )
    im = None
    overall = {s.variant: s for s in summaries}
    for row, (key, what) in enumerate(
        (("feasible_first_try", "feasible at first try"), ("feasible_within_wait", "feasible within the wait"))
    ):

        def share(c: CellStats, key: str = key) -> float | None:
            return c.rates[key].rate

        datas = [grid.matrix(cells, v, share) for v in range(n)]
        same = identical_to(datas)
        for v, variant in enumerate(variants):
            ax = rows[row][v]
            if same[v] != v:
                _flag_duplicate(ax, variant, variants[same[v]], what)
                continue
            im = heatmap_panel(ax, grid, datas[v], norm=_norm(0.0, 1.0), cmap="viridis", fmt=".2f")
            merged = [variants[j] for j in range(n) if same[j] == v and j != v]
            head = variant + (f" (= {', '.join(merged)})" if merged else "")
            s = overall.get(variant)
            p = (paper or {}).get(key, {}).get(variant)
            sub = _overall(getattr(s, key).rate if s is not None else None, p) if s is not None or p is not None else ""
            ax.set_title(f"{head}: {what}" + (f"\n{sub}" if sub else ""), fontsize=8.5)
    fig.colorbar(im, ax=rows, shrink=0.7, label="share of samples")
    fig.suptitle(
        _title(name, "feasibility of the lane change per cell") + f"\n{_grid_caption(cells, grid)}", fontsize=10
    )
    return fig


def _norm(vmin: float, vmax: float) -> Any:
    from matplotlib.colors import Normalize

    return Normalize(vmin=vmin, vmax=vmax)


def feasibility_figure(
    out: Path,
    cells: Sequence[CellStats],
    axes: Sequence[str],
    values: Sequence[Sequence[float]],
    variants: Sequence[str],
    **kw: Any,
) -> list[Path]:
    return _save(build_feasibility(cells, axes, values, variants, **kw), out, "feasibility")


# --------------------------------------------------------------------------- total time


def binned_scale(
    below: Sequence[float], boundary: float, above: Sequence[float], *, bad: str = "above"
) -> tuple[Any, Any, list[float]]:
    """(norm, colour map, bin boundaries) of bins ``[*below, boundary, *above]`` on two sides of a threshold
    at ``boundary``: blue on the good side, red on the bad one (``bad``: ``"above"`` or ``"below"``), light
    next to the threshold and darker away from it, so a value just past it is told from one just short of it.
    A bin holds ``[lower, upper)``; values past the last boundary take the last bin's colour."""
    from matplotlib import colormaps
    from matplotlib.colors import BoundaryNorm, ListedColormap

    levels = [*below, boundary, *above]
    ramp = colormaps["RdBu_r"]  # 0 dark blue, 0.5 white, 1 dark red
    low = np.linspace(0.02, 0.42, len(below))  # dark far below, light near the threshold
    high = np.linspace(0.58, 0.98, len(above))  # light near the threshold, dark far above
    if bad == "below":
        low, high = 1.0 - low, 1.0 - high  # red below, blue above
    colours = [ramp(x) for x in (*low, *high)]
    cmap = ListedColormap(colours).with_extremes(over=colours[-1], under=colours[0])
    return BoundaryNorm(levels, cmap.N), cmap, levels


def time_scale(max_time_s: float) -> tuple[Any, Any, list[float]]:
    """:func:`binned_scale` of the mean total time: bins of one second from 6 to 14 s, wider ones beyond, up
    to ``max_time_s``; blue bins at or below :data:`TIME_LIMIT_S`, red ones above (a mean of exactly 10 s
    is blue: "over 10 s" is ``> 10``)."""
    top = max(max_time_s, TIME_LIMIT_S + 1.0)
    above = [x for x in TIME_LEVELS_ABOVE_S if x < top] + [top]
    return binned_scale(TIME_LEVELS_BELOW_S, float(np.nextafter(TIME_LIMIT_S, math.inf)), above)


def threshold_scale(threshold: float, *, bad: str) -> tuple[Any, Any, list[float]]:
    """:func:`binned_scale` around a surrogate safety measure's threshold ``t``: bins of ``t/6`` up to it,
    then ``7t/6, 4t/3, 5t/3, 2t, 10t/3``; a value exactly at ``t`` is not past it (SUMO compares
    strictly)."""
    t = threshold
    below = [t * k / 6 for k in range(6)]
    above = [t * x for x in (7 / 6, 4 / 3, 5 / 3, 2.0, 10 / 3)]
    if bad == "above":  # past: > t, so t itself is on the good side, below
        return binned_scale(below, float(np.nextafter(t, math.inf)), above, bad="above")
    return binned_scale(below, t, above, bad="below")


def threshold_segments(over: np.ndarray, xe: Sequence[float], ye: Sequence[float]) -> list[list[tuple[float, float]]]:
    """Cell edges between a cell over the threshold (``over`` true) and a neighbour not over it (cells
    without a value, ``over`` NaN, draw no edge): the threshold's contour on the grid, cell by cell."""
    segs: list[list[tuple[float, float]]] = []
    rows, cols = over.shape
    for r in range(rows):
        for c in range(cols):
            a = over[r, c]
            if math.isnan(a):
                continue
            if c + 1 < cols and not math.isnan(over[r, c + 1]) and bool(a) != bool(over[r, c + 1]):
                segs.append([(xe[c + 1], ye[r]), (xe[c + 1], ye[r + 1])])
            if r + 1 < rows and not math.isnan(over[r + 1, c]) and bool(a) != bool(over[r + 1, c]):
                segs.append([(xe[c], ye[r + 1]), (xe[c + 1], ye[r + 1])])
    return segs


def build_total_time(
    cells: Sequence[CellStats],
    axes: Sequence[str],
    values: Sequence[Sequence[float]],
    variants: Sequence[str],
    max_time_s: float,
    *,
    name: str | None = None,
    summaries: Sequence[VariantSummary] = (),
    paper: Mapping[str, Mapping[str, float | None]] | None = None,
) -> Any:
    """Mean total time per cell (not completed = ``max_time_s``) on :func:`time_scale`; the 10 s boundary
    drawn; a cell where no sample completed marked x."""
    from matplotlib.collections import LineCollection

    plt = _pyplot()
    grid = GridAxes.of(axes, values)
    n = len(variants)
    fig, axs = _panel_grid(plt, n)
    norm, cmap, levels = time_scale(max_time_s)
    xe, ye = cell_edges(grid.x), cell_edges(grid.y)
    datas = [grid.matrix(cells, v, lambda c: c.censored_mean_time_s) for v in range(n)]
    same = identical_to(datas)
    overall = {s.variant: s for s in summaries}
    im = None
    for v, variant in enumerate(variants):
        ax = axs[v]
        if same[v] != v:
            _flag_duplicate(ax, variant, variants[same[v]], "mean total time")
            continue
        which = grid.cells_of(cells, v)
        # "10.0" on either side of the boundary would not say which: two decimals there
        texts = {(r, col): f"{t:.2f}" for (r, col), t in np.ndenumerate(datas[v]) if round(t, 1) == TIME_LIMIT_S}
        texts.update({rc: "×" for rc, c in which.items() if c.rates["completed"].successes == 0})
        im = heatmap_panel(ax, grid, datas[v], norm=norm, cmap=cmap, fmt=".1f", texts=texts)
        over = np.where(np.isnan(datas[v]), np.nan, datas[v] > TIME_LIMIT_S)
        segs = threshold_segments(over, xe, ye)
        if segs:
            ax.add_collection(LineCollection(segs, colors="black", linewidths=1.8))
        merged = [variants[j] for j in range(n) if same[j] == v and j != v]
        head = variant + (f" (= {', '.join(merged)})" if merged else "")
        s = overall.get(variant)
        share = s.samples_over_10s_or_failed.rate if s is not None else None
        p = (paper or {}).get("samples_over_10s_or_failed", {}).get(variant)
        within_p = (paper or {}).get("samples_within_10s", {}).get(variant)
        if within_p is not None:
            p = 1.0 - within_p
        sub = (
            ""
            if s is None
            else f"samples > {TIME_LIMIT_S:g} s or failed: " + _overall(share, p).replace("all cells ", "")
        )
        ax.set_title(head + (f"\n{sub}" if sub else ""), fontsize=8.5)
    cb = fig.colorbar(im, ax=axs, shrink=0.8, spacing="uniform", ticks=levels)
    cb.ax.set_yticklabels([f"{round(t, 6):g}" for t in levels], fontsize=7)
    cb.set_label(f"mean total time [s] (not completed = {max_time_s:g} s)", fontsize=8)
    fig.suptitle(
        _title(name, "mean total time per cell")
        + f"\nblue: <= {TIME_LIMIT_S:g} s, red: > {TIME_LIMIT_S:g} s, black line: the {TIME_LIMIT_S:g} s boundary, "
        f"×: no sample completed; {_grid_caption(cells, grid)}",
        fontsize=10,
    )
    return fig


def total_time_figure(
    out: Path,
    cells: Sequence[CellStats],
    axes: Sequence[str],
    values: Sequence[Sequence[float]],
    variants: Sequence[str],
    max_time_s: float,
    **kw: Any,
) -> list[Path]:
    return _save(build_total_time(cells, axes, values, variants, max_time_s, **kw), out, "total_time")


# --------------------------------------------------------------------------- two variants compared


def build_comparison(
    cells: Sequence[CellStats],
    axes: Sequence[str],
    values: Sequence[Sequence[float]],
    variants: Sequence[str],
    *,
    name: str | None = None,
    summaries: Sequence[VariantSummary] = (),
    paper: Mapping[str, Mapping[str, float | None]] | None = None,
    paired: PairedSummary | None = None,
) -> Any:
    """Two variants side by side: the share of samples within 10 s, and their difference (a star where the
    cell's paired McNemar test differs at 0.05)."""
    plt = _pyplot()
    grid = GridAxes.of(axes, values)
    fig, grid_axs = plt.subplots(1, 3, figsize=(3 * PANEL_W + 1.6, PANEL_H + 0.9), squeeze=False,
                                 constrained_layout=True)  # fmt: skip
    axs = grid_axs[0]

    def within(c: CellStats) -> float | None:
        r = c.rates["over_10s_or_failed"].rate
        return None if r is None else 1.0 - r

    a, b = grid.matrix(cells, 0, within), grid.matrix(cells, 1, within)
    overall = {s.variant: s for s in summaries}
    im = None
    for k, data in enumerate((a, b)):
        variant = variants[k]
        im = heatmap_panel(axs[k], grid, data, norm=_norm(0.0, 1.0), cmap="viridis", fmt=".2f")
        s = overall.get(variant)
        p = (paper or {}).get("samples_within_10s", {}).get(variant)
        sub = "" if s is None else "\n" + _overall(s.samples_within_10s.rate, p)
        axs[k].set_title(f"{variant}: share within {TIME_LIMIT_S:g} s{sub}", fontsize=8.5)
    fig.colorbar(im, ax=list(axs[:2]), shrink=0.8, label="share of samples")
    diff = a - b
    stars: dict[tuple[int, int], str] = {}
    comparison = None
    if paired is not None:
        comparison = next(
            (c for c in paired.comparisons if c.outcome == "completed_within_10s" and (c.a, c.b) == tuple(variants)),
            None,
        )
    if comparison is not None:
        for (r, col), c in grid.cells_of(cells, 0).items():
            d = comparison.cells.get(tuple(c.cell))
            if d is not None and d.significant() and not math.isnan(diff[r, col]):
                stars[(r, col)] = f"{diff[r, col]:+.2f}*"
    im2 = heatmap_panel(axs[2], grid, diff, norm=_norm(-1.0, 1.0), cmap="RdBu", fmt="+.2f", texts=stars)
    same = np.array_equal(a, b, equal_nan=True)
    note = "identical in every cell" if same else ("*: paired McNemar p < 0.05 in the cell" if stars else "")
    axs[2].set_title(f"{variants[0]} - {variants[1]}" + (f"\n{note}" if note else ""), fontsize=8.5)
    fig.colorbar(im2, ax=axs[2], shrink=0.8, label="difference of the shares")
    fig.suptitle(
        _title(name, f"completed within {TIME_LIMIT_S:g} s, {variants[0]} against {variants[1]} (paired samples)")
        + f"\n{_grid_caption(cells, grid)}",
        fontsize=10,
    )
    return fig


def comparison_figure(
    out: Path,
    cells: Sequence[CellStats],
    axes: Sequence[str],
    values: Sequence[Sequence[float]],
    variants: Sequence[str],
    **kw: Any,
) -> list[Path]:
    return _save(build_comparison(cells, axes, values, variants, **kw), out, "comparison")


# --------------------------------------------------------------------------- headline


#: The headline bars: (attribute of VariantSummary, label).
HEADLINE_BARS: tuple[tuple[str, str], ...] = (
    ("feasible_first_try", "feasible at first try"),
    ("feasible_within_wait", "feasible within the wait"),
    ("completed", "completed"),
    ("samples_over_10s_or_failed", f"> {TIME_LIMIT_S:g} s or failed"),
)


def build_headline(
    summaries: Sequence[VariantSummary],
    *,
    name: str | None = None,
    cells: Sequence[CellStats] = (),
    paper: Mapping[str, Mapping[str, float | None]] | None = None,
) -> Any:
    """Per variant: the headline rates with their Wilson 95% intervals; the paper's value of a bar a red
    marker on it. Where the paper gives the share within 10 s (``paper["samples_within_10s"]``), that is
    the last bar instead of the share over 10 s."""
    from matplotlib import patheffects

    plt = _pyplot()
    paper = paper or {}
    bars = list(HEADLINE_BARS)
    if "samples_within_10s" in paper:
        bars[-1] = ("samples_within_10s", f"completed within {TIME_LIMIT_S:g} s")
    fig, ax = plt.subplots(figsize=(1.5 * len(summaries) + 4.6, 3.6), constrained_layout=True)
    width = 0.8 / len(bars)
    marked = False
    for k, (key, label) in enumerate(bars):
        xs, ys, lo, hi = [], [], [], []
        for i, s in enumerate(summaries):
            r = getattr(s, key)
            x = i + (k - (len(bars) - 1) / 2) * width
            p = paper.get(key, {}).get(s.variant)
            if p is not None:
                halo = [patheffects.withStroke(linewidth=4.0, foreground="white")]
                ax.plot([x - width / 2, x, x + width / 2], [p, p, p], color=PAPER_ON_BARS, linewidth=2.0, zorder=4,
                        marker="D", markevery=[1], ms=4.5, path_effects=halo,
                        label=None if marked else PAPER_LABEL)  # fmt: skip
                marked = True
            if r.rate is None:
                continue
            xs.append(x)
            ys.append(r.rate)
            lo.append(r.rate - r.lo)
            hi.append(r.hi - r.rate)
        ax.bar(xs, ys, width, yerr=[lo, hi], capsize=2, label=label, color=BAR_COLOURS[k % len(BAR_COLOURS)],
               error_kw={"linewidth": 0.9, "ecolor": "0.2"})  # fmt: skip
    ax.set_xticks(range(len(summaries)), [s.variant for s in summaries])
    ax.set_xlim(-0.5, len(summaries) - 0.5)
    ax.set_ylim(0, 1)
    ax.set_xlabel("variant (cooperation pattern)")
    ax.set_ylabel("share of samples")
    ax.grid(axis="y", color="0.9")
    ax.set_axisbelow(True)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    per_variant = {s.samples - s.errors for s in summaries}
    n = f"{min(per_variant)}" if len(per_variant) == 1 else f"{min(per_variant)}-{max(per_variant)}"
    cells_of = {tuple(c.cell) for c in cells}
    caption = (
        f"{n} samples per variant"
        + (f" ({len(cells_of)} cells, {samples_text(cells)})" if cells_of else "")
        + "; bars: Wilson 95% intervals"
    )
    ax.set_title(_title(name, "headline rates per variant") + f"\n{caption}", fontsize=9)
    return fig


def headline_figure(out: Path, summaries: Sequence[VariantSummary], **kw: Any) -> list[Path]:
    """Per variant: the headline rates with their Wilson 95% intervals (:func:`build_headline`)."""
    return _save(build_headline(summaries, **kw), out, "headline")


# --------------------------------------------------------------------------- surrogate safety measures


def build_safety(
    cells: Sequence[CellStats],
    axes: Sequence[str],
    values: Sequence[Sequence[float]],
    variants: Sequence[str],
    *,
    measure: str = "ttc",
    thresholds: Mapping[str, float | None] | None = None,
    name: str | None = None,
    summaries: Sequence[VariantSummary] = (),
) -> Any:
    """A surrogate safety measure per cell (:data:`cavlc.experiments.stats.SAFETY_MEASURES`; the TTC by
    default): per variant (columns) the share of samples past its threshold (first row, 0 to 1) and the
    median of each sample's extreme (second row, red on the threshold's bad side, blue on the other, the
    threshold drawn between the cells); panels equal to an earlier one of their row merged."""
    from matplotlib.collections import LineCollection

    from cavlc.experiments.stats import SAFETY_MEASURES

    plt = _pyplot()
    m = next(x for x in SAFETY_MEASURES if x.name == measure)
    t = (thresholds or {}).get(measure)
    bound = f"{m.label} {m.relation} {t:g} {m.unit}" if t is not None else f"{m.label} past its threshold"
    grid = GridAxes.of(axes, values)
    n = len(variants)
    fig, rows = plt.subplots(2, n, figsize=(PANEL_W * n + 1.3, 2 * PANEL_H + 0.9), squeeze=False,
                             constrained_layout=True)  # fmt: skip
    xe, ye = cell_edges(grid.x), cell_edges(grid.y)
    overall = {s.variant: s for s in summaries}

    def past(c: CellStats) -> float | None:
        st = (c.safety_measures or {}).get(measure)
        return None if st is None else st.past.rate

    def median(c: CellStats) -> float | None:
        st = (c.safety_measures or {}).get(measure)
        return None if st is None else st.median

    share_norm = _norm(0.0, 1.0)
    levels: list[float] = []
    if t is not None and t > 0:  # red where a minimum is low, a maximum high
        value_norm, value_cmap, levels = threshold_scale(t, bad="below" if m.relation == "<" else "above")
    else:
        finite = [x for c in cells if (x := median(c)) is not None]
        value_norm, value_cmap = _norm(0.0, max(finite, default=1.0)), "viridis"
    what_share = f"samples with {bound}" + (" (of those with a merge)" if m.over_samples_with_value else "")
    what_value = f"median of each sample's {m.kind} {m.label} [{m.unit}]"
    ims: list[Any] = [None, None]
    for row, (value, norm, cmap, fmt, what) in enumerate(
        ((past, share_norm, "Reds", ".2f", what_share), (median, value_norm, value_cmap, ".2f", what_value))
    ):
        datas = [grid.matrix(cells, v, value) for v in range(n)]
        same = identical_to(datas)
        for v, variant in enumerate(variants):
            ax = rows[row][v]
            if same[v] != v:
                _flag_duplicate(ax, variant, variants[same[v]], what)
                continue
            ims[row] = heatmap_panel(ax, grid, datas[v], norm=norm, cmap=cmap, fmt=fmt)
            if row == 1 and t is not None:
                bad = datas[v] < t if m.kind == "min" else datas[v] > t
                segs = threshold_segments(np.where(np.isnan(datas[v]), np.nan, bad), xe, ye)
                if segs:
                    ax.add_collection(LineCollection(segs, colors="black", linewidths=1.8))
            merged = [variants[j] for j in range(n) if same[j] == v and j != v]
            head = variant + (f" (= {', '.join(merged)})" if merged else "")
            st = (overall[variant].safety_measures or {}).get(measure) if variant in overall else None
            sub = ""
            if st is not None:
                sub = _overall(st.past.rate, None) if row == 0 else f"all samples: median {_fmt(st.median)} {m.unit}"
            ax.set_title(head + (f"\n{sub}" if sub else ""), fontsize=8.5)
    if ims[0] is not None:
        fig.colorbar(ims[0], ax=list(rows[0]), shrink=0.8, label="share of samples")
    if ims[1] is not None:
        cb = fig.colorbar(ims[1], ax=list(rows[1]), shrink=0.8, label=f"{m.kind} {m.label} [{m.unit}]",
                          **({"spacing": "uniform", "ticks": levels} if levels else {}))  # fmt: skip
        if levels:
            cb.ax.set_yticklabels([f"{round(x, 6):g}" for x in levels], fontsize=7)
    fig.suptitle(
        _title(name, f"surrogate safety: {what_share} (top), {what_value} (bottom)")
        + f"\nblack line: the {t:g} {m.unit} threshold; " * (t is not None)
        + ("\n" if t is None else "")
        + _grid_caption(cells, grid),
        fontsize=10,
    )
    return fig


def _fmt(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.2f}"


def safety_figure(
    out: Path,
    cells: Sequence[CellStats],
    axes: Sequence[str],
    values: Sequence[Sequence[float]],
    variants: Sequence[str],
    **kw: Any,
) -> list[Path]:
    """:func:`build_safety` as ``out/safety.png``/``.svg``."""
    return _save(build_safety(cells, axes, values, variants, **kw), out, "safety")


# --------------------------------------------------------------------------- a sweep's figures


def sweep_figures(
    out: Path,
    cells: Sequence[CellStats],
    summaries: Sequence[VariantSummary],
    axes: Sequence[str],
    values: Sequence[Sequence[float]],
    max_time_s: float,
    *,
    name: str | None = None,
    paper: Mapping[str, Mapping[str, float | None]] | None = None,
    paired: PairedSummary | None = None,
    thresholds: Mapping[str, float | None] | None = None,
) -> list[Path]:
    """Every figure this sweep has data for; grid maps only for a two-axis grid. ``name``: the sweep's, in
    the titles; ``paper``: the paper's numbers this sweep reproduces, by headline (an attribute of
    :class:`VariantSummary`) and variant; ``paired``: the paired comparisons (stars on the comparison);
    ``thresholds``: of the surrogate safety measures, by name (the ``safety`` figure, drawn when the results
    have the measures)."""
    variants = [s.variant for s in summaries]
    kw: dict[str, Any] = {"name": name, "summaries": summaries, "paper": paper}
    paths = headline_figure(out, summaries, name=name, cells=cells, paper=paper)
    if len(axes) == 2:
        paths += feasibility_figure(out, cells, axes, values, variants, **kw)
        paths += total_time_figure(out, cells, axes, values, variants, max_time_s, **kw)
        if len(variants) == 2:
            paths += comparison_figure(out, cells, axes, values, variants, paired=paired, **kw)
        if any("ttc" in (c.safety_measures or {}) for c in cells):
            paths += safety_figure(out, cells, axes, values, variants, thresholds=thresholds, name=name,
                                   summaries=summaries)  # fmt: skip
    return paths


# --------------------------------------------------------------------------- sensitivity


def build_sensitivity(
    labels: Sequence[str],
    panels: Sequence[tuple[str, Sequence[float | None], float | None, float | None]],
    *,
    title: str,
    caption: str = "",
) -> Any:
    """A panel per number ``(title, value per label, baseline, paper)``, every label's value a dot, the
    baseline a dashed grey line, the paper's value a red line."""
    plt = _pyplot()
    cols = 3
    nrows = (len(panels) + cols - 1) // cols
    height = nrows * max(1.9, 0.19 * len(labels) + 0.9) + 0.7  # [in]
    fig, grid = plt.subplots(nrows, cols, figsize=(13.0, height), squeeze=False, sharey=True, constrained_layout=True)
    ys = list(range(len(labels)))
    for k, (name, values, base, paper) in enumerate(panels):
        ax = grid[k // cols][k % cols]
        pts = [(x, y) for x, y in zip(values, ys, strict=True) if x is not None]
        ax.scatter([p[0] for p in pts], [p[1] for p in pts], s=14, color="#1f4e79", zorder=3, label="this reading")
        if base is not None:
            ax.axvline(base, color="0.35", linestyle="--", linewidth=1.0, label="baseline")
        if paper is not None:
            ax.axvline(paper, color=PAPER_COLOUR, linewidth=1.6, label=PAPER_LABEL)
        known = [x for x in (*[p[0] for p in pts], base, paper) if x is not None]
        top = max(known, default=0.0)
        # a small share (the samples with a violation) on its own scale: 0 to 1 would flatten it
        ax.set_xlim(*((-0.02, 1.02) if top > 0.1 else (-0.002, max(0.05, 1.15 * top))))
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("share of samples", fontsize=8)
        ax.grid(axis="x", color="0.9")
        ax.tick_params(labelsize=7)
    handles, names = grid[0][0].get_legend_handles_labels()
    for k in range(len(panels), nrows * cols):
        grid[k // cols][k % cols].set_axis_off()
    if len(panels) < nrows * cols:  # the legend in the first empty slot
        spare = grid[len(panels) // cols][len(panels) % cols]
        spare.legend(handles, names, loc="center", fontsize=9, frameon=False)
    else:
        grid[0][0].legend(fontsize=7, loc="lower right")
    for r in range(nrows):
        grid[r][0].set_yticks(ys, labels, fontsize=7)
        grid[r][0].set_ylabel("reading: choice", fontsize=8)
    grid[0][0].invert_yaxis()  # shared: the baseline on top in every panel
    fig.suptitle(title + (f"\n{caption}" if caption else ""), fontsize=10)
    return fig


def sensitivity_figure(
    out: Path,
    labels: Sequence[str],
    panels: Sequence[tuple[str, Sequence[float | None], float | None, float | None]],
    *,
    title: str,
    caption: str = "",
) -> list[Path]:
    """The sensitivity study (:func:`build_sensitivity`), as ``sensitivity.png``/``.svg``."""
    return _save(build_sensitivity(labels, panels, title=title, caption=caption), out, "sensitivity")


# --------------------------------------------------------------------------- the reproduction

#: The reproduction's panels: (key of its summary.json, title).
REPRODUCTION_PANELS: tuple[tuple[str, str], ...] = (
    ("feasibility", "Figure 7: feasible within the wait"),
    ("bilane_share_over_10s", f"Figure 9: bi-lane > {TIME_LIMIT_S:g} s or failed"),
    ("location_share_within_10s", f"Figure 10: completed within {TIME_LIMIT_S:g} s"),
)


def build_reproduction(doc: Mapping[str, Any], *, marks: Mapping[tuple[str, str], str] | None = None) -> Any:
    """The reproduction's headline numbers (``doc``: its summary.json): per figure of the paper a panel, per
    pattern our share with its Wilson 95% interval and the paper's value (a black diamond); ``marks``
    (key, pattern) -> a note under the pattern's name ("calibrated", "reading chosen by fit")."""
    plt = _pyplot()
    marks = marks or {}
    widths = [len(doc[key]) + 0.6 for key, _ in REPRODUCTION_PANELS]
    fig, axs = plt.subplots(1, len(REPRODUCTION_PANELS), figsize=(12.0, 3.9), sharey=True, squeeze=False,
                            constrained_layout=True, gridspec_kw={"width_ratios": widths})  # fmt: skip
    paper_all = doc.get("paper", {})
    for ax, (key, title) in zip(axs[0], REPRODUCTION_PANELS, strict=True):
        names = list(doc[key])
        xs = list(range(len(names)))
        ours = [doc[key][n] for n in names]
        ci = [doc["intervals"][key][n] for n in names]
        pts = [(x - 0.12, y, c) for x, y, c in zip(xs, ours, ci, strict=True) if y is not None]
        ax.errorbar([p[0] for p in pts], [p[1] for p in pts],
                    yerr=[[p[1] - p[2][0] for p in pts], [p[2][1] - p[1] for p in pts]],
                    fmt="o", color=BAR_COLOURS[0], ms=6, capsize=3, label="ours (Wilson 95%)", zorder=3)  # fmt: skip
        given = paper_all.get(key, {})
        paper = [(x + 0.12, given[n]) for x, n in zip(xs, names, strict=True) if given.get(n) is not None]
        ax.scatter([p[0] for p in paper], [p[1] for p in paper], marker="D", s=40, color=PAPER_ON_BARS,
                   zorder=4, label=PAPER_LABEL)  # fmt: skip
        notes = [[marks[(key, n)]] if (key, n) in marks else [] for n in names]
        for note, n in zip(notes, names, strict=True):
            if given.get(n) is None:
                note.append("paper: no number")
        labels = [
            n + "".join("\n" + textwrap.fill(f"({m})", 16) for m in note) for n, note in zip(names, notes, strict=True)
        ]
        ax.set_xticks(xs, labels, fontsize=7.5)
        ax.set_xlim(-0.6, len(names) - 0.4)
        ax.set_ylim(0, 1.02)
        ax.grid(axis="y", color="0.9")
        ax.set_axisbelow(True)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("cooperation pattern", fontsize=8)
    axs[0][0].set_ylabel("share of samples")
    axs[0][0].legend(fontsize=7, loc="lower left")
    ns = sorted({int(v) for per in doc.get("n", {}).values() for v in per.values()})
    n = "n/a" if not ns else (f"{ns[0]}" if len(ns) == 1 else f"{ns[0]}-{ns[-1]}")
    per_cell = sorted(set(doc.get("samples_per_cell", {}).values()))
    cell_text = f" ({', '.join(str(k) for k in per_cell)} per cell)" if per_cell else ""
    kind = "quick run, reduced grid" if doc.get("quick") else "shipped grids"
    fig.suptitle(
        "Reproduction of Du et al. (TRB 2021): our shares beside the paper's"
        f"\n{kind}; {n} samples per number{cell_text}",
        fontsize=10,
    )
    return fig


def reproduction_figure(out: Path, doc: Mapping[str, Any], **kw: Any) -> list[Path]:
    """:func:`build_reproduction` as ``out/reproduction.png``/``.svg``."""
    return _save(build_reproduction(doc, **kw), out, "reproduction")
