"""Running a sweep's samples: in process, on a local process pool, or on a Dask cluster.

:func:`run_sweep` is the driver. It expands the plan, skips what a resumed
directory already holds, cuts the rest into batches, hands them to an
executor and writes each finished batch as a Parquet part as soon as it
arrives (memory stays flat: only the batches in flight are held). At the
end it compacts the parts into ``results.parquet``.

Executors yield finished batches in any order; the final file is ordered by
sample index, and a row depends only on its sample, so results are the same
bit for bit whatever the executor, the number of workers or the batches.

- ``workers == 1``: in this process (debuggable, monkeypatchable).
- ``workers > 1``: a ``concurrent.futures.ProcessPoolExecutor``; the plan
  goes to each worker once (initializer). Workers are forked from a fork
  server that has imported what a worker needs (:data:`WORKER_PRELOAD`)
  once, instead of each spawned process importing it again; the server is
  started first thing, so its imports overlap the driver's set-up, and it
  stays up for the process's later sweeps. Where the platform has no fork
  server, workers are spawned. Workers ignore Ctrl-C; the parent stops them.
  If a worker process dies, the pool is rebuilt and the unfinished batches
  are submitted again (up to :data:`MAX_POOL_RESTARTS` times).
- ``scheduler``: an existing Dask distributed cluster at that address
  (``tcp://host:8786``); the plan is scattered to every worker once. Dask
  itself re-runs the tasks of a worker that died. The workers must have
  this version of cavlc installed.
"""

from __future__ import annotations

import functools
import math
import os
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, overload

import numpy as np
from numpy.typing import NDArray

from cavlc.core.loop import DEFAULT_WIDTH
from cavlc.errors import EXIT_MACHINE, terminate_as_interrupt
from cavlc.experiments.plan import SampleSpec, SweepError, SweepPlan
from cavlc.experiments.results import ResultsDir, missing
from cavlc.experiments.worker import Row, init_process, run_batch, run_batch_in_process

#: How many times a broken process pool is rebuilt before the sweep stops.
MAX_POOL_RESTARTS = 3
#: Batches in flight per worker (bounds memory and the work lost on interruption).
IN_FLIGHT_PER_WORKER = 2
#: What a pool worker imports before its first sample: the closed loop and PIQP, the default backend
#: (another backend is imported at its first batch). The fork server imports them once; spawned workers
#: each imported them again, the first batch paying for it.
WORKER_PRELOAD = ("cavlc.experiments.worker", "piqp")


class Progress(Protocol):
    """What the driver tells about its progress."""

    def start(self, total: int, done: int) -> None: ...

    def advance(self, rows: Sequence[Row]) -> None: ...

    def close(self) -> None: ...


class NullProgress:
    def start(self, total: int, done: int) -> None:
        return None

    def advance(self, rows: Sequence[Row]) -> None:
        return None

    def close(self) -> None:
        return None


@dataclass
class SweepRun:
    """What :func:`run_sweep` did."""

    out: Path
    total: int
    skipped: int  # already in the directory (resume)
    ran: int
    errors: int
    wall_time_s: float
    executor: str
    rows: int = 0  # in results.parquet
    dropped: tuple[str, ...] = ()  # parts a resume did not trust, with why (their samples ran again)

    @functools.cached_property
    def results(self) -> Any:
        """The compacted pyarrow Table, read from ``results.parquet`` when first asked for
        (the driver does not hold a sweep's rows: they stream to disk)."""
        import pyarrow.parquet as pq

        return pq.read_table(self.out / "results.parquet")


Executor = Callable[[SweepPlan, Sequence[list[SampleSpec]]], Iterator[list[Row]]]


def default_workers() -> int:
    """The number of CPUs this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def batch_sizes(n: int, workers: int) -> list[int]:
    """``n`` samples cut into equal batches (sizes differ by at most 1): 2 per worker, or more of
    them, still a multiple of ``workers``, where a batch would exceed ``DEFAULT_WIDTH`` (1024) samples.

    A batch's runs step together (:func:`cavlc.core.loop.run_batch`): besides its cost per sample it
    has a fixed cost (its steps' array work, stepped until its slowest run ends; about 50 ms for the
    quick fig7 batches here), which many small batches pay many times over, and equal batches, as many
    per worker, end together. Measured on the
    quick fig7 sweep (640 samples, 2 workers): 4 batches of 160 took 2.53 s, 13 batches shrinking
    from 80 to 15 towards the end (the taper used before) 3.02 s.
    """
    if n <= 0:
        return []
    k = min(n, workers * max(2, math.ceil(n / (workers * DEFAULT_WIDTH))))
    base, extra = divmod(n, k)
    return [base + 1] * extra + [base] * (k - extra)


class SpecBatches(Sequence[list[SampleSpec]]):
    """A sweep's batches, held as sample indices: a batch's specs are made when it is asked for.

    Only 8 bytes per sample stay in the driver for the whole sweep (a list of
    every :class:`SampleSpec` costs ~0.45 kB per sample).
    """

    def __init__(self, plan: SweepPlan, indices: NDArray[np.int64], sizes: Sequence[int]) -> None:
        self.plan = plan
        self.indices = indices
        self.ends = np.cumsum(np.asarray(sizes, dtype=np.int64))
        if len(self.ends) and self.ends[-1] != len(indices):
            raise ValueError(f"batch sizes add up to {self.ends[-1]}, expected {len(indices)}")

    def __len__(self) -> int:
        return len(self.ends)

    @overload
    def __getitem__(self, b: int) -> list[SampleSpec]: ...

    @overload
    def __getitem__(self, b: slice) -> list[list[SampleSpec]]: ...

    def __getitem__(self, b: int | slice) -> list[SampleSpec] | list[list[SampleSpec]]:
        if isinstance(b, slice):
            return [self[i] for i in range(*b.indices(len(self)))]
        if not -len(self) <= b < len(self):
            raise IndexError(b)
        b %= len(self)
        start = int(self.ends[b - 1]) if b else 0
        return [self.plan.spec(int(i)) for i in self.indices[start : int(self.ends[b])]]


def run_sweep(
    plan: SweepPlan,
    out: Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    resume: bool = False,
    progress: Progress | None = None,
    batch_size: int | None = None,
) -> SweepRun:
    """Run every sample of ``plan`` not yet in ``out`` and compact the results."""
    t0 = time.perf_counter()
    progress = progress or NullProgress()
    workers = default_workers() if workers is None else workers
    if workers < 1:
        raise SweepError(f"expected --workers >= 1, found {workers}")
    if batch_size is not None and batch_size < 1:
        raise SweepError(f"expected a batch size >= 1, found {batch_size}")
    pooled = scheduler is None and workers > 1
    context = _pool_context() if pooled else None  # the fork server starts now, its imports overlap the set-up
    results = ResultsDir(out, plan)
    done = results.open(resume=resume)
    todo = np.asarray(missing(plan, done), dtype=np.int64)
    skipped = plan.n_samples - len(todo)
    if batch_size is None:
        # a Dask cluster's worker count is not known before connecting: sized as for ``workers`` local ones
        sizes = batch_sizes(len(todo), workers)
    else:
        sizes = [min(batch_size, len(todo) - i) for i in range(0, len(todo), batch_size)]
    batches = SpecBatches(plan, todo, sizes)
    executor: Executor
    if scheduler is not None:
        executor, name = _dask_executor(scheduler), f"dask {scheduler}"
    elif context is None:
        executor, name = _in_process, "in process"
    else:
        executor, name = _pool_executor(workers, context), f"{workers} processes"
    errors = 0
    progress.start(plan.n_samples, skipped)
    terminate_as_interrupt()  # SIGTERM unwinds as Ctrl-C: the finished parts kept, the workers stopped
    try:
        for rows in executor(plan, batches):
            results.write_part(rows)
            errors += sum(1 for r in rows if r.get("error") is not None)
            progress.advance(rows)
    finally:
        progress.close()
    n_rows = results.compact()
    return SweepRun(
        out=out,
        total=plan.n_samples,
        skipped=skipped,
        ran=len(todo),
        errors=errors,
        wall_time_s=time.perf_counter() - t0,
        executor=name,
        rows=n_rows,
        dropped=tuple(results.dropped),
    )


# --------------------------------------------------------------------------- executors


def _in_process(plan: SweepPlan, batches: Sequence[list[SampleSpec]]) -> Iterator[list[Row]]:
    for batch in batches:
        yield run_batch(plan, batch)


def _pool_context() -> Any:
    """The multiprocessing context of pool workers: the fork server, preloaded and started; else spawn.

    ``set_forkserver_preload`` takes effect when the server starts: the
    first pool of a process starts it (in the background: its imports run
    while the caller goes on), later pools fork from the running server.
    """
    import multiprocessing

    if "forkserver" not in multiprocessing.get_all_start_methods():  # pragma: no cover - not on Linux
        return multiprocessing.get_context("spawn")
    from multiprocessing import forkserver

    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(list(WORKER_PRELOAD))
    forkserver.ensure_running()
    return context


def _pool_executor(workers: int, context: Any) -> Executor:
    def execute(plan: SweepPlan, batches: Sequence[list[SampleSpec]]) -> Iterator[list[Row]]:
        return _pool_run(plan, batches, workers, context)

    return execute


def _pool_run(plan: SweepPlan, batches: Sequence[list[SampleSpec]], workers: int, context: Any) -> Iterator[list[Row]]:
    from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    pending = list(range(len(batches)))  # batch numbers not yet finished, in order
    restarts = 0
    while pending:
        pool = ProcessPoolExecutor(workers, mp_context=context, initializer=init_worker, initargs=(plan, os.getpid()))
        queue = list(pending)
        running: dict[Future[list[Row]], int] = {}
        broken = False
        try:
            while queue or running:
                while queue and len(running) < workers * IN_FLIGHT_PER_WORKER:
                    b = queue.pop(0)
                    running[pool.submit(run_batch_in_process, batches[b])] = b
                finished, _ = wait(running, return_when=FIRST_COMPLETED)
                for fut in finished:
                    b = running.pop(fut)
                    try:
                        rows = fut.result()
                    except BrokenProcessPool:
                        broken = True
                        continue
                    pending.remove(b)
                    yield rows
                if broken:
                    break
        finally:
            _stop_pool(pool, kill=not broken and bool(running))
        if broken:
            restarts += 1
            if restarts > MAX_POOL_RESTARTS:
                raise SweepError(
                    f"worker processes died {restarts} times; the finished parts are kept: "
                    "run again with --resume to complete the sweep"
                )


#: How often a pool worker checks that the process that started the sweep is still there [s].
ORPHAN_CHECK_S = 1.0


def init_worker(plan: SweepPlan, parent_pid: int) -> None:
    """Pool initializer: :func:`cavlc.experiments.worker.init_process`, and a watch on the sweep's process.

    A worker is the fork server's child, not the sweep's: when the sweep's process is killed (SIGKILL,
    nothing runs its clean-up), its workers would go on with their batches, and the fork server and the
    resource tracker, which they keep open, with them. The watch ends the worker within
    :data:`ORPHAN_CHECK_S` of the sweep's process going; the fork server and the tracker then see their
    last users gone and end too.
    """
    import threading

    init_process(plan)

    def watch() -> None:
        while _alive(parent_pid):
            time.sleep(ORPHAN_CHECK_S)
        os._exit(1)

    threading.Thread(target=watch, name="cavlc-orphan-watch", daemon=True).start()


def _alive(pid: int) -> bool:
    """Whether process ``pid`` runs: not gone, and not a zombie (a killed process its own parent has not
    reaped yet still answers ``kill(pid, 0)``)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    except OSError:  # no /proc: ask the kernel
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:  # the pid was taken by another user's process: ours is gone
            return False
        return True
    return stat.rsplit(")", 1)[1].split()[0] not in ("Z", "X")


def _stop_pool(pool: Any, *, kill: bool) -> None:
    """Shut a pool down; with ``kill``, end its workers now (work in flight is lost)."""
    processes = list(getattr(pool, "_processes", {}).values()) if kill else []
    pool.shutdown(wait=not kill, cancel_futures=True)
    for p in processes:
        if p.is_alive():
            p.terminate()
    for p in processes:
        p.join(timeout=5)


def _dask_executor(address: str) -> Executor:
    def execute(plan: SweepPlan, batches: Sequence[list[SampleSpec]]) -> Iterator[list[Row]]:
        return _dask_run(plan, batches, address)

    return execute


def _dask_run(plan: SweepPlan, batches: Sequence[list[SampleSpec]], address: str) -> Iterator[list[Row]]:
    try:
        import distributed
        from distributed.scheduler import KilledWorker
    except ImportError:  # pragma: no cover - the cluster extra, not installed
        raise SweepError(
            'expected dask[distributed] to be installed for --scheduler, found it missing: pip install "cavlc[cluster]"'
        ) from None
    import logging

    # distributed logs a lost scheduler as an ERROR with its traceback, beside the exception cavlc turns
    # into one line: its own messages are left to the exception
    for name in ["distributed", *(n for n in logging.root.manager.loggerDict if n.startswith("distributed."))]:
        logging.getLogger(name).setLevel(logging.CRITICAL)
    try:
        dd: Any = distributed  # untyped library
        client = dd.Client(address, timeout=10, set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise SweepError(f"expected a Dask scheduler at {address}, found none: {exc}") from None
    try:
        n_workers = max(1, sum(w.get("nthreads", 1) for w in client.scheduler_info()["workers"].values()))
        remote_plan = client.scatter(plan, broadcast=True)
        queue = list(range(len(batches)))
        n_first = min(len(queue), n_workers * IN_FLIGHT_PER_WORKER)
        first = [client.submit(run_batch, remote_plan, batches[b], pure=False) for b in queue[:n_first]]
        del queue[:n_first]
        if not first:
            return
        with client.as_current():  # as_completed looks the client up
            futures = dd.as_completed(first)
        for fut in futures:
            try:
                rows: list[Row] = fut.result()
            except KilledWorker as exc:
                raise SweepError(
                    f"Dask workers died running a batch ({exc}); the finished parts are kept: "
                    "run again with --resume to complete the sweep"
                ) from None
            except Exception as exc:  # the cluster, not a sample (run_batch turns a sample's error into a row)
                said = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
                failure = SweepError(
                    f"the Dask cluster at {address} failed ({type(exc).__name__}: {said}); the finished parts "
                    "are kept: run again with --resume to complete the sweep"
                )
                failure.exit_code = EXIT_MACHINE  # the machine's failure, not the input's
                raise failure from None
            fut.release()
            if queue:
                futures.add(client.submit(run_batch, remote_plan, batches[queue.pop(0)], pure=False))
            yield rows
    finally:
        client.close()
