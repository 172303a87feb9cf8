"""Signals end cleanly (issue 16, point 4): SIGTERM or SIGINT during a sweep keeps the finished parts,
leaves nothing half-written and no process behind, exits 143 or 130, and ``--resume`` then gives the same
``results.parquet`` as an uninterrupted run; after a SIGKILL of the sweep's process, its workers, the fork
server and the resource tracker end by themselves."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

ROOT = Path(__file__).resolve().parent.parent
#: fig10 with 2 samples a cell: 256 runs, a few seconds on two workers, parts written as it goes.
SWEEP = ["sweep", "fig10_location", "-j", "2", "--set", "sweep.samples=2"]


def start(out: Path) -> subprocess.Popen[str]:
    """The sweep in a session of its own, so that every process it starts can be found."""
    return subprocess.Popen(
        [sys.executable, "-m", "cavlc", *SWEEP, "--out", str(out)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )  # fmt: skip


def session_processes(sid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[3]) == sid and fields[0] != "Z":  # field 6 of stat: the session id
            out.append(int(entry.name))
    return out


def wait_for_parts(out: Path, proc: subprocess.Popen[str], timeout: float = 60) -> None:
    t0 = time.monotonic()
    while not list((out / "parts").glob("part-*.parquet")):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < timeout
        time.sleep(0.05)


def gone_within(sid: int, seconds: float) -> list[int]:
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        left = session_processes(sid)
        if not left:
            return []
        time.sleep(0.1)
    return session_processes(sid)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("whole")
    done = subprocess.run(
        [sys.executable, "-m", "cavlc", *SWEEP, "--out", str(out)], cwd=ROOT, capture_output=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    return out / "results.parquet"


@pytest.mark.parametrize(("signum", "code"), [(signal.SIGTERM, 143), (signal.SIGINT, 130)], ids=["TERM", "INT"])
def test_a_signal_keeps_the_parts_and_resume_completes_them(
    tmp_path: Path, uninterrupted: Path, signum: int, code: int
) -> None:
    out = tmp_path / "sweep"
    proc = start(out)
    wait_for_parts(out, proc)
    os.kill(proc.pid, signum)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    assert "Traceback" not in err
    assert "the finished parts are kept" in err
    assert gone_within(proc.pid, 5) == []
    assert list(out.rglob("*.tmp")) == [] and list(out.rglob("*.part")) == []
    assert not (out / "results.parquet").exists()
    resumed = subprocess.run(
        [sys.executable, "-m", "cavlc", *SWEEP, "--out", str(out), "--resume"],
        cwd=ROOT,
        capture_output=True,
        timeout=300,
    )
    assert resumed.returncode == 0, resumed.stderr
    assert pq.read_table(out / "results.parquet").equals(pq.read_table(uninterrupted))


def test_after_a_sigkill_no_process_of_the_sweep_is_left(tmp_path: Path) -> None:
    proc = start(tmp_path / "sweep")
    wait_for_parts(tmp_path / "sweep", proc)
    assert len(session_processes(proc.pid)) >= 4  # the sweep, the tracker, the fork server, its workers
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=30)
    assert gone_within(proc.pid, 10) == []


def test_a_dask_cluster_that_dies_mid_sweep_is_one_line_and_the_parts_resume(tmp_path: Path) -> None:
    """The scheduler killed after the first part: exit 3 (the machine's failure), one line, the finished
    parts kept; a local --resume completes them (distributed's FutureCancelledError was a traceback)."""
    import socket

    pytest.importorskip("distributed")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    bin_dir = Path(sys.executable).parent
    address = f"tcp://127.0.0.1:{port}"
    scheduler = subprocess.Popen(
        [str(bin_dir / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )  # fmt: skip
    worker = subprocess.Popen(
        [str(bin_dir / "dask"), "worker", address, "--nthreads", "1", "--no-dashboard"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )  # fmt: skip
    out = tmp_path / "sweep"
    try:
        proc = subprocess.Popen(
            [sys.executable, "-m", "cavlc", "sweep", "fig10_location", "--set", "sweep.samples=2",
             "--scheduler", address, "--out", str(out)],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        wait_for_parts(out, proc, timeout=120)
        os.killpg(scheduler.pid, signal.SIGKILL)
        _, err = proc.communicate(timeout=120)
    finally:
        for p in (scheduler, worker):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGKILL)
            p.wait(timeout=30)
    assert proc.returncode == 3, err
    assert "Traceback" not in err
    assert f"the Dask cluster at {address} failed" in err and "run again with --resume" in err
    assert list((out / "parts").glob("part-*.parquet"))
    resumed = subprocess.run(
        [sys.executable, "-m", "cavlc", *SWEEP, "--out", str(out), "--resume"],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert resumed.returncode == 0, resumed.stderr
    assert pq.read_table(out / "results.parquet").num_rows == 256


@pytest.mark.slow
@pytest.mark.parametrize("delay_s", [0.7, 1.9, 3.1], ids=["early", "middle", "late"])
def test_a_signal_at_any_moment_then_resume_is_bit_identical(
    tmp_path: Path, uninterrupted: Path, delay_s: float
) -> None:
    """SIGTERM at several moments of the run (before, during and after parts are written)."""
    out = tmp_path / "sweep"
    proc = start(out)
    time.sleep(delay_s)
    os.kill(proc.pid, signal.SIGTERM)
    proc.communicate(timeout=60)
    assert proc.returncode in (0, 143)  # 0: it had finished
    assert gone_within(proc.pid, 5) == []
    resumed = subprocess.run(
        [sys.executable, "-m", "cavlc", *SWEEP, "--out", str(out), "--resume"],
        cwd=ROOT, capture_output=True, timeout=300,
    )  # fmt: skip
    assert resumed.returncode == 0, resumed.stderr
    assert pq.read_table(out / "results.parquet").equals(pq.read_table(uninterrupted))


@pytest.mark.parametrize(("signum", "code"), [(signal.SIGTERM, 143), (signal.SIGINT, 130)], ids=["TERM", "INT"])
def test_a_signal_during_a_recorded_run_leaves_nothing(tmp_path: Path, signum: int, code: int) -> None:
    """A run of 50 lane changes (about 2.5 s after the imports): the signal lands while it runs."""
    changes = "".join(f"  - target_lane: {(i + 1) % 2}\n" for i in range(50))
    scenario = tmp_path / "long.yaml"
    scenario.write_text(f"name: long\nroad: {{lanes: 2}}\ntiming: {{max_time: 400 s}}\nlane_changes:\n{changes}")
    out = tmp_path / "out"
    out.mkdir()
    proc = subprocess.Popen(
        [sys.executable, "-m", "cavlc", "run", str(scenario), "--out", str(out / "r.rrd"),
         "--trace", str(out / "t.csv")],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    time.sleep(2.0)
    os.kill(proc.pid, signum)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    assert "Traceback" not in err
    assert list(out.iterdir()) == []  # no recording, no trace, no temporary file
