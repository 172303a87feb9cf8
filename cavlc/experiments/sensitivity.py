"""The sensitivity study: each headline number of the reproduction against each reading's choices.

One reading moves at a time away from a baseline (a preset and any readings chosen on the command line);
only the sweeps the reading concerns run again, the others keep the baseline's results. What it writes:
``sensitivity.json`` (every number of every choice), ``sensitivity.md`` (the same as a table, with each
number's change from the baseline) and ``sensitivity.png``/``.svg`` (a panel per headline number: the
value of every choice, the baseline's as a dashed line, the paper's as a red one).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cavlc.experiments.report import PAPER

#: The headline numbers: (key, label, the paper's value, how to read it from a reproduction's summary.json).
Headline = tuple[str, str, float | None, Callable[[dict[str, Any]], float | None]]


def _get(section: str, name: str) -> Callable[[dict[str, Any]], float | None]:
    return lambda doc: doc[section][name]


HEADLINES: tuple[Headline, ...] = (
    *(
        (f"feasibility {n}", f"feasibility, {n}", PAPER["feasibility"][n], _get("feasibility", n))
        for n in PAPER["feasibility"]
    ),
    *(
        (
            f"bilane over 10 s {n}",
            f"bi-lane > 10 s or failed, {n}",
            PAPER["bilane_share_over_10s"][n],
            _get("bilane_share_over_10s", n),
        )
        for n in ("0/0", "50/50", "50/100")
    ),
    *(
        (
            f"location within 10 s {n}",
            f"within 10 s, {n} active",
            PAPER["location_share_within_10s"][n],
            _get("location_share_within_10s", n),
        )
        for n in PAPER["location_share_within_10s"]
    ),
    *(
        (f"first try {n}", f"feasible at first try, {n}", None, _get("feasibility_first_try", n))
        for n in ("0%", "100%")
    ),
    (
        "samples with violations",
        "samples with a violation (share)",
        0.0,
        lambda doc: (
            sum(v["samples"] for v in doc["samples_with_violations"].values())
            / max(1, sum(v["of"] for v in doc["samples_with_violations"].values()))
        ),
    ),
)


@dataclass(frozen=True)
class Row:
    """One reading's choice, with every headline number (``baseline``: the baseline's own row)."""

    reading: str
    choice: str
    baseline: bool
    numbers: dict[str, float | None]


def numbers_of(doc: dict[str, Any]) -> dict[str, float | None]:
    return {key: get(doc) for key, _, _, get in HEADLINES}


def document(rows: Sequence[Row], *, preset: str | None, chosen: dict[str, str], quick: bool) -> dict[str, Any]:
    return {
        "preset": preset,
        "baseline_readings": chosen,
        "quick": quick,
        "paper": {key: paper for key, _, paper, _ in HEADLINES},
        "rows": [{"reading": r.reading, "choice": r.choice, "baseline": r.baseline, **r.numbers} for r in rows],
    }


def _fmt(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.2f}"


def table(rows: Sequence[Row]) -> str:
    """Markdown: one line per choice, each number with its change from the baseline."""
    base = next(r for r in rows if r.baseline).numbers
    head = [label for _, label, _, _ in HEADLINES]
    lines = [
        "| reading | choice | " + " | ".join(head) + " |",
        "| --- | --- | " + " | ".join("---" for _ in head) + " |",
        "| paper | | " + " | ".join("—" if p is None else f"{p:.2f}" for _, _, p, _ in HEADLINES) + " |",
    ]
    for r in rows:
        cells = []
        for key, _, _, _ in HEADLINES:
            v, b = r.numbers[key], base[key]
            delta = "" if r.baseline or v is None or b is None else f" ({v - b:+.2f})"
            cells.append(_fmt(v) + delta)
        name = "**baseline**" if r.baseline else f"`{r.reading}`"
        lines.append(f"| {name} | {r.choice} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def samples_caption(doc: dict[str, Any]) -> str:
    """What each number of the study rests on, from the baseline reproduction's summary.json:
    ``"each number a share of 160 samples (10 per cell)"``."""
    ns = sorted({int(v) for per in doc.get("n", {}).values() for v in per.values()})
    per_cell = sorted(set(doc.get("samples_per_cell", {}).values()))
    if not ns:
        return ""
    n = f"{ns[0]}" if len(ns) == 1 else f"{ns[0]}-{ns[-1]}"
    cells = f" ({', '.join(str(k) for k in per_cell)} per cell)" if per_cell else ""
    return f"each number a share of {n} samples{cells}; baseline dashed, the paper's value red"


def figure(out: Path, rows: Sequence[Row], *, title: str, caption: str = "") -> list[Path]:
    """A panel per headline number but first-try feasibility (:func:`cavlc.experiments.figures.sensitivity_figure`);
    ``caption``: a line under the title (:func:`samples_caption`)."""
    from cavlc.experiments.figures import sensitivity_figure

    base = next(r for r in rows if r.baseline).numbers
    panels = [
        (label, [r.numbers[key] for r in rows], base[key], paper)
        for key, label, paper, _ in HEADLINES
        if not key.startswith("first try")
    ]
    labels = ["baseline" if r.baseline else f"{r.reading}: {r.choice}" for r in rows]
    return sensitivity_figure(out, labels, panels, title=title, caption=caption)
