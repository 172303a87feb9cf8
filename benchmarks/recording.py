"""How much a Rerun recording adds to a run: the same run with and without it.

Plain script (no timing assertion anywhere in the tests)::

    python benchmarks/recording.py [SCENARIO ...] [--repeats N] [--json PATH]

For each scenario (default: the shipped ``single`` and ``bilane``; ``bilane``
stretched to a sequence of six lane changes on a seven-lane road, 60 steps;
and ``bilane`` in dense traffic, 0.3 s time gaps, so the TCAV waits) it
times, in one process and after a warm-up of each (so Rerun's import, about
half a second once per process, is not counted), ``run_scenario`` alone and
``run_scenario`` with a :class:`cavlc.outputs.recording.Recorder` plus
``Recorder.finish`` (the recording encoded in memory with its footer, then
written, fsynced and renamed: everything a user of ``cavlc run`` waits for),
alternating the two so that a
change of load (the machine may be shared) hits both alike, and prints the
medians and their ratio, and the time added in milliseconds. Targets: ratio
<= 1.5, and <= 1.3 on the long run (``six``, as users of long runs feel it).
Each is also timed in CPU time of the process (``time.process_time``,
every thread of it, Rerun's included): on a shared machine the wall clock
of a 10 ms run moves with the others' load, the CPU time much less.

It also prints the fixed cost of a recording for each run, what it pays
whatever the run's length: ``Recorder.finish`` of a recorder that saw no step
(stream, the blueprint, recording name and provenance, the document and the
legend, the road's markings, ``disconnect`` with the footer, the file's
write); ``(without + fixed) / without`` is the best ratio a recording could
reach. Of it, the blueprint (the same with ``send_blueprint`` a no-op) and
the file's write (``atomic_write_bytes`` a no-op: the write, its fsyncs and
the rename), each the difference of the medians, the three alternated.

It then times the same runs end to end, as users meet them: ``cavlc run
SCENARIO --out x.rrd`` against ``cavlc run SCENARIO --no-record``, each a
new process (``python -m cavlc``; the constructed scenarios are written to
YAML first), alternating, medians of ``--cli-repeats`` (default 5). That
ratio includes starting Python and importing cavlc, the solvers and, with a
recording, Rerun (about 0.25-0.5 s) once per process. ``--cli-repeats 0``
skips it.

``--json PATH`` writes ``{"recording_ratio": <worst in-process ratio of the
runs>, "recording_ratio_cli": <worst end-to-end ratio>, "runs": {name:
{...per-run figures..., "recording_ratio_cli": ...}}, "loadavg_before":
[...], "loadavg_after": [...]}``.
"""

from __future__ import annotations

import argparse
import json
import os

# Rerun's own log, errors only (it may warn about the benchmark's patched streams)
os.environ.setdefault("RUST_LOG", "error")
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from cavlc.core.config import LaneChange, Scenario
from cavlc.core.loop import run_scenario
from cavlc.outputs.recording import Recorder
from cavlc.scenario import load_scenario, to_document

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


def _timed(fn: Any, *args: Any) -> tuple[float, float]:
    """Wall-clock and CPU time (this process, all its threads) of ``fn(*args)`` [s]."""
    w0, c0 = time.perf_counter(), time.process_time()
    fn(*args)
    return time.perf_counter() - w0, time.process_time() - c0


def plain(scenario: Scenario) -> float:
    t0 = time.perf_counter()
    run_scenario(scenario)
    return time.perf_counter() - t0


def recorded(scenario: Scenario, out: Path) -> float:
    t0 = time.perf_counter()
    recorder = Recorder(scenario, out)
    recorder.finish(run_scenario(scenario, recorder))
    return time.perf_counter() - t0


def fixed(scenario: Scenario, out: Path, repeats: int) -> dict[str, float]:
    """The fixed cost of a recording: ``Recorder.finish`` of a recorder that saw no step, whole, without
    the blueprint (``send_blueprint`` a no-op) and without the file's write (``atomic_write_bytes``, the
    write, its fsyncs and the rename, a no-op) (alternated, medians of ``repeats``) [ms, wall clock and
    CPU]. The recording is encoded in memory, footer included, then written as every output is."""
    import rerun as rr

    import cavlc.outputs.recording as recording

    send_blueprint = rr.RecordingStream.send_blueprint
    write = recording.atomic_write_bytes

    def variant(how: str) -> tuple[float, float]:
        if how == "no_blueprint":
            rr.RecordingStream.send_blueprint = lambda self, *a, **k: None  # type: ignore[method-assign]
        if how == "no_write":
            recording.atomic_write_bytes = lambda path, data: None
        try:
            return _timed(Recorder(scenario, out).finish)
        finally:
            rr.RecordingStream.send_blueprint = send_blueprint  # type: ignore[method-assign]
            recording.atomic_write_bytes = write

    times: dict[str, list[tuple[float, float]]] = {"whole": [], "no_blueprint": [], "no_write": []}
    for _ in range(repeats):
        for how, ts in times.items():
            ts.append(variant(how))
    med = {how: (statistics.median(t[0] for t in ts), statistics.median(t[1] for t in ts)) for how, ts in times.items()}
    return {
        "fixed_ms": med["whole"][0] * 1e3,
        "fixed_cpu_ms": med["whole"][1] * 1e3,
        "blueprint_ms": (med["whole"][0] - med["no_blueprint"][0]) * 1e3,
        "write_ms": (med["whole"][0] - med["no_write"][0]) * 1e3,
    }


def measure(scenario: Scenario, tmp: Path, repeats: int) -> dict[str, Any]:
    out = tmp / f"{scenario.name}.rrd"
    plain(scenario)  # warm-up
    recorded(scenario, out)
    without, with_ = [], []
    for _ in range(repeats):  # alternating: a change of load hits both alike
        without.append(_timed(run_scenario, scenario))
        with_.append(_timed(recorded, scenario, out))
    size = out.stat().st_size
    cost = fixed(scenario, tmp / "fixed.rrd", repeats)

    def med(xs: list[tuple[float, float]], k: int) -> float:
        return statistics.median(x[k] for x in xs)

    w, r = med(without, 0), med(with_, 0)
    wc, rc = med(without, 1), med(with_, 1)
    steps = run_scenario(scenario).steps
    return {
        "steps": steps,
        "without_ms": w * 1e3,
        "with_ms": r * 1e3,
        "ratio": r / w,
        "added_ms": (r - w) * 1e3,
        **cost,
        "fixed_ratio": (w + cost["fixed_ms"] / 1e3) / w,
        # CPU time of this process: what the recording costs, less sensitive to other processes' load
        "without_cpu_ms": wc * 1e3,
        "with_cpu_ms": rc * 1e3,
        "cpu_ratio": rc / wc,
        "added_cpu_ms": (rc - wc) * 1e3,
        "file_kib": size / 1024,
        "repeats": repeats,
    }


def cli(scenario: Scenario, tmp: Path, repeats: int) -> dict[str, Any]:
    """``cavlc run`` end to end, each run a new process: with a recording (``--out``) against
    ``--no-record``, alternating; medians of ``repeats`` [s] and their ratio."""
    import yaml

    path = tmp / f"cli-{scenario.name}.yaml"
    path.write_text(yaml.safe_dump(to_document(scenario), sort_keys=False, allow_unicode=True))
    if load_scenario(path) != scenario:
        raise RuntimeError(f"{scenario.name}: the scenario does not survive its YAML")
    base = [sys.executable, "-m", "cavlc", "run", str(path)]
    env = {k: v for k, v in os.environ.items() if k != "RERUN"}  # RERUN=off would disable the recording

    def timed(args: list[str]) -> float:
        t0 = time.perf_counter()
        subprocess.run(base + args, check=True, stdout=subprocess.DEVNULL, env=env, cwd=tmp)
        return time.perf_counter() - t0

    out = tmp / f"cli-{scenario.name}.rrd"
    timed(["--no-record"])  # warm-up: the page cache, the bytecode
    timed(["--out", str(out)])
    without, with_ = [], []
    for _ in range(repeats):
        without.append(timed(["--no-record"]))
        with_.append(timed(["--out", str(out)]))
    w, r = statistics.median(without), statistics.median(with_)
    return {"cli_without_s": w, "cli_with_s": r, "recording_ratio_cli": r / w, "cli_repeats": repeats}


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("scenarios", nargs="*", type=Path, help="scenario files (default: the benchmark's runs)")
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--cli-repeats", type=int, default=5, help="end-to-end runs of cavlc run (0: none)")
    parser.add_argument("--json", type=Path, default=None, metavar="PATH", help="write the figures as JSON")
    args = parser.parse_args()
    cases = [load_scenario(p) for p in args.scenarios] or [
        load_scenario(ROOT / "scenarios" / "single.yaml"),
        load_scenario(ROOT / "scenarios" / "bilane.yaml"),
        six_lane_changes(),
        dense(),
    ]
    runs: dict[str, dict[str, Any]] = {}
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        recorded(cases[0], Path(tmp) / "warmup.rrd")  # imports rerun
        print(f"first recorded run (imports rerun): {time.perf_counter() - t0:.3f} s")
        for scenario in cases:
            m = runs[scenario.name] = measure(scenario, Path(tmp), args.repeats)
            print(
                f"{scenario.name} ({m['steps']} steps): without {m['without_ms']:.1f} ms, with {m['with_ms']:.1f} ms "
                f"(medians of {args.repeats}), ratio {m['ratio']:.2f}x (+{m['added_ms']:.1f} ms); "
                f"CPU {m['without_cpu_ms']:.1f} / {m['with_cpu_ms']:.1f} ms, {m['cpu_ratio']:.2f}x "
                f"(+{m['added_cpu_ms']:.1f} ms); fixed cost {m['fixed_ms']:.1f} ms, CPU {m['fixed_cpu_ms']:.1f} ms "
                f"(blueprint {m['blueprint_ms']:.1f} ms, file write {m['write_ms']:.1f} ms; best ratio "
                f"{m['fixed_ratio']:.2f}x); "
                f"file {m['file_kib']:.0f} KiB"
            )
        if args.cli_repeats > 0:
            for scenario in cases:
                m = runs[scenario.name]
                m.update(cli(scenario, Path(tmp), args.cli_repeats))
                print(
                    f"{scenario.name}: cavlc run end to end, without {m['cli_without_s']:.3f} s, with "
                    f"{m['cli_with_s']:.3f} s (medians of {args.cli_repeats}), ratio {m['recording_ratio_cli']:.2f}x "
                    f"(+{(m['cli_with_s'] - m['cli_without_s']) * 1e3:.0f} ms)"
                )
    worst = max(m["ratio"] for m in runs.values())
    load = os.getloadavg()
    print(f"worst ratio {worst:.2f}x (target <= 1.5x); load average {load[0]:.2f} (before: {load_before[0]:.2f})")
    if "six" in runs:
        print(f"six lane changes: {runs['six']['ratio']:.2f}x (target <= 1.3x)")
    doc: dict[str, Any] = {"recording_ratio": worst}
    if args.cli_repeats > 0:
        doc["recording_ratio_cli"] = max(m["recording_ratio_cli"] for m in runs.values())
        print(f"worst end-to-end ratio {doc['recording_ratio_cli']:.2f}x (cavlc run, Rerun's import included)")
    if args.json is not None:
        doc.update(runs=runs, loadavg_before=load_before, loadavg_after=load)
        args.json.write_text(json.dumps(doc, indent=2) + "\n")


if __name__ == "__main__":
    main()
