"""How much a Rerun recording adds to a run: the same run with and without it.

Plain script (no timing assertion anywhere in the tests)::

    python benchmarks/recording.py [SCENARIO ...] [--repeats N] [--json PATH]

For each scenario (default: the shipped ``single`` and ``bilane``; ``bilane``
stretched to a sequence of six lane changes on a seven-lane road, 60 steps;
and ``bilane`` in dense traffic, 0.3 s time gaps, so the TCAV waits) it
times, in one process and after a warm-up of each (so Rerun's import, about
half a second once per process, is not counted), ``run_scenario`` alone and
``run_scenario`` with a :class:`cavlc.recording.Recorder` plus
``Recorder.finish`` (columns sent, file flushed, footer written, renamed:
everything a user of ``cavlc run`` waits for), alternating the two so that a
change of load (the machine may be shared) hits both alike, and prints the
medians and their ratio. Target: ratio <= 1.5.

It also prints Rerun's fixed floor for each run: an empty recording of the
same blueprint (stream, ``save`` with the embedded blueprint, ``flush``,
``disconnect``), no data at all; ``(without + floor) / without`` is the best
ratio any recording with that blueprint could reach.

``--json PATH`` writes ``{"recording_ratio": <worst ratio of the runs>,
"runs": {name: {...per-run figures...}}}``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from cavlc.config import LaneChange, Scenario
from cavlc.core.loop import run_scenario
from cavlc.recording import APPLICATION_ID, Recorder, blueprint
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


def dense() -> Scenario:
    """``bilane`` in dense traffic (0.3 s time gaps) with a longer wait allowed: the TCAV waits for its gaps."""
    base = load_scenario(ROOT / "scenarios" / "bilane.yaml")
    headway = replace(base.traffic.headway, time_gap_s=0.3)
    return replace(
        base,
        name="dense",
        traffic=replace(base.traffic, headway=headway),
        timing=replace(base.timing, max_wait_s=12.0),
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


def floor(scenario: Scenario, out: Path) -> float:
    """Rerun's fixed cost with this run's blueprint: stream, save + blueprint, flush, close, rename; no data."""
    recorder = Recorder(scenario, out)
    result = run_scenario(scenario, recorder)
    bounds = recorder.bounds(recorder.frames(result))
    import rerun as rr

    tmp = out.with_suffix(".part")
    t0 = time.perf_counter()
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=recorder.recording_id)
    rec.set_log_time_enabled(False)
    rec.save(tmp, default_blueprint=blueprint(bounds))
    rec.flush()
    rec.disconnect()
    os.replace(tmp, out)
    return time.perf_counter() - t0


def measure(scenario: Scenario, tmp: Path, repeats: int) -> dict[str, Any]:
    out = tmp / f"{scenario.name}.rrd"
    plain(scenario)  # warm-up
    recorded(scenario, out)
    without, with_ = [], []
    for _ in range(repeats):  # alternating: a change of load hits both alike
        without.append(plain(scenario))
        with_.append(recorded(scenario, out))
    size = out.stat().st_size
    floors = [floor(scenario, tmp / "floor.rrd") for _ in range(repeats)]
    w, r, f = statistics.median(without), statistics.median(with_), statistics.median(floors)
    return {
        "steps": run_scenario(scenario).steps,
        "without_ms": w * 1e3,
        "with_ms": r * 1e3,
        "ratio": r / w,
        "added_ms": (r - w) * 1e3,
        "floor_ms": f * 1e3,
        "floor_ratio": (w + f) / w,
        "file_kib": size / 1024,
        "repeats": repeats,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("scenarios", nargs="*", type=Path, help="scenario files (default: the benchmark's runs)")
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--json", type=Path, default=None, metavar="PATH", help="write the figures as JSON")
    args = parser.parse_args()
    cases = [load_scenario(p) for p in args.scenarios] or [
        load_scenario(ROOT / "scenarios" / "single.yaml"),
        load_scenario(ROOT / "scenarios" / "bilane.yaml"),
        six_lane_changes(),
        dense(),
    ]
    runs: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        recorded(cases[0], Path(tmp) / "warmup.rrd")  # imports rerun
        print(f"first recorded run (imports rerun): {time.perf_counter() - t0:.3f} s")
        for scenario in cases:
            m = runs[scenario.name] = measure(scenario, Path(tmp), args.repeats)
            print(
                f"{scenario.name} ({m['steps']} steps): without {m['without_ms']:.1f} ms, with {m['with_ms']:.1f} ms "
                f"(medians of {args.repeats}), ratio {m['ratio']:.2f}x (+{m['added_ms']:.1f} ms); "
                f"Rerun's floor {m['floor_ms']:.1f} ms (empty recording with the blueprint: "
                f"best ratio {m['floor_ratio']:.2f}x); file {m['file_kib']:.0f} KiB"
            )
    worst = max(m["ratio"] for m in runs.values())
    print(f"worst ratio {worst:.2f}x (target <= 1.5x)")
    if args.json is not None:
        args.json.write_text(json.dumps({"recording_ratio": worst, "runs": runs}, indent=2) + "\n")


if __name__ == "__main__":
    main()
