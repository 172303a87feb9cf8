"""How much a Rerun recording adds to a run: the same run with and without it.

Plain script (no timing assertion anywhere in the tests)::

    python benchmarks/recording.py [SCENARIO ...] [--repeats N]

For each scenario (default: the shipped ``single`` and ``bilane``, and
``bilane`` stretched to a sequence of six lane changes on a seven-lane road,
60 steps) it times,
in one process and after one warm-up of each (so Rerun's import, about half
a second once per process, is not counted), ``run_scenario`` alone and
``run_scenario`` with a :class:`cavlc.recording.Recorder` plus
``Recorder.finish`` (columns sent, file flushed, renamed), and prints the
medians and their ratio. Target: ratio <= 1.5.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from cavlc.config import LaneChange, Scenario
from cavlc.core.loop import run_scenario
from cavlc.recording import Recorder
from cavlc.scenario import load_scenario

ROOT = Path(__file__).resolve().parent.parent


def six_lane_changes() -> Scenario:
    """``bilane`` stretched: lanes 0 -> 1 -> ... -> 6, its two target lanes' CHDVs alternating."""
    base = load_scenario(ROOT / "scenarios" / "bilane.yaml")
    lcs = tuple(
        LaneChange(j + 1, tuple(replace(c, id=f"lc{j}.{c.role}") for c in base.lane_changes[j % 2].chdvs))
        for j in range(6)
    )
    return replace(
        base,
        name="six",
        road=replace(base.road, lanes=7),
        lane_changes=lcs,
        timing=replace(base.timing, max_time_s=120.0),
    )


def plain(scenario: Scenario) -> float:
    t0 = time.perf_counter()
    run_scenario(scenario)
    return time.perf_counter() - t0


def recorded(scenario: Scenario, out: Path) -> float:
    t0 = time.perf_counter()
    recorder = Recorder(scenario, out)
    recorder.finish(run_scenario(scenario, recorder))
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("scenarios", nargs="*", type=Path, help="scenario files (default: the shipped ones)")
    parser.add_argument("--repeats", type=int, default=9)
    args = parser.parse_args()
    cases = [load_scenario(p) for p in args.scenarios] or [
        load_scenario(ROOT / "scenarios" / "single.yaml"),
        load_scenario(ROOT / "scenarios" / "bilane.yaml"),
        six_lane_changes(),
    ]
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        recorded(cases[0], Path(tmp) / "warmup.rrd")  # imports rerun
        print(f"first recorded run (imports rerun): {time.perf_counter() - t0:.3f} s")
        for scenario in cases:
            out = Path(tmp) / f"{scenario.name}.rrd"
            plain(scenario)
            recorded(scenario, out)
            without = statistics.median(plain(scenario) for _ in range(args.repeats))
            with_ = statistics.median(recorded(scenario, out) for _ in range(args.repeats))
            steps = run_scenario(scenario).steps
            print(
                f"{scenario.name} ({steps} steps): without {without * 1e3:.1f} ms, with {with_ * 1e3:.1f} ms "
                f"(median of {args.repeats}), ratio {with_ / without:.2f}x, file {out.stat().st_size / 1024:.0f} KiB"
            )


if __name__ == "__main__":
    main()
