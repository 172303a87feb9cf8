"""The ``cavlc`` command line.

Start-up is kept light: ``cavlc --help``, ``cavlc validate`` and
``cavlc schema`` import neither numpy nor the solvers nor Rerun; commands
that need them import them inside their bodies.

Exit codes: 0 success, 1 a finding (for example a safety violation), 2 bad
input (every problem printed as ``file:line:column: error: ...``).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from cavlc.errors import CavlcError, ScenarioError

app = typer.Typer(
    name="cavlc",
    help="Cooperative CAV lane change in mixed traffic (Du et al., TRB 2021): scenarios, closed-loop MPC, "
    "recordings and experiments.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)

EXIT_BAD_INPUT = 2


def _summary(path: str) -> str:
    from cavlc.scenario import load_scenario

    s = load_scenario(path)
    lanes = " -> ".join(str(x) for x in [s.cav.lane, *(lc.target_lane for lc in s.lane_changes)])
    active = sum(1 for lc in s.lane_changes for c in lc.chdvs if c.cooperation == "active")
    total = sum(len(lc.chdvs) for lc in s.lane_changes)
    text = (
        f"{path}: ok: scenario {s.name!r}, {len(s.lane_changes)} lane change(s) (lanes {lanes}), "
        f"{active}/{total} CHDVs active, tau {s.timing.step_s:g} s, Np {s.timing.prediction_horizon}, "
        f"Nc {s.timing.control_horizon}, solver {s.solver.backend}"
    )
    if s.sweep is not None:
        cells = 1
        for axis in s.sweep.axes:
            cells *= len(axis.values)
        shape = " x ".join(str(len(a.values)) for a in s.sweep.axes) or "1"
        runs = cells * len(s.sweep.variants) * s.sweep.samples
        text += (
            f"; sweep: grid {shape}, {len(s.sweep.variants)} variant(s), {s.sweep.samples} sample(s) per cell"
            f" = {runs} runs"
        )
    return text


@app.command()
def validate(
    files: Annotated[list[Path], typer.Argument(help="Scenario or sweep files (YAML).", show_default=False)],
) -> None:
    """Check scenario files against the schema and the semantic rules; report every error at once."""
    failed = False
    for path in files:
        try:
            typer.echo(_summary(str(path)))
        except ScenarioError as exc:
            failed = True
            for d in exc.diagnostics:
                typer.echo(d.format(), err=True)
    if failed:
        raise typer.Exit(EXIT_BAD_INPUT)


@app.command()
def schema() -> None:
    """Print the scenario JSON Schema (draft 2020-12)."""
    from cavlc.schema import schema_text

    sys.stdout.write(schema_text())


def main() -> None:
    """Entry point of the console script."""
    try:
        app()
    except CavlcError as exc:
        typer.echo(str(exc), err=True)
        raise SystemExit(EXIT_BAD_INPUT) from None
