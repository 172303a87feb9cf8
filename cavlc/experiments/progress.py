"""Progress of a sweep: a bar with ETA on a terminal, plain lines otherwise.

Both write to standard error, so that standard output stays for results.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from typing import Any, TextIO

from cavlc.experiments.worker import Row


def progress_for(stream: TextIO | None = None, *, label: str = "sweep") -> BarProgress | LineProgress:
    """A rich progress bar if ``stream`` (default: stderr) is a terminal, else plain lines."""
    stream = stream or sys.stderr
    if stream.isatty():
        return BarProgress(label)
    return LineProgress(stream, label)


def _counts(rows: Sequence[Row]) -> tuple[int, int]:
    errors = sum(1 for r in rows if r.get("error") is not None)
    completed = sum(1 for r in rows if r.get("completed"))
    return errors, completed


class LineProgress:
    """``sweep: 120/640 samples (18.8%), 3.1 samples/s, ETA 2m48s, 0 errors`` every ``every_s`` seconds."""

    def __init__(self, stream: TextIO, label: str, every_s: float = 5.0) -> None:
        self.stream, self.label, self.every_s = stream, label, every_s
        self.total = self.done = self.new = self.errors = 0
        self.t0 = self.last = 0.0

    def start(self, total: int, done: int) -> None:
        self.total, self.done = total, done
        self.t0 = self.last = time.monotonic()
        skipped = f", {done} already done" if done else ""
        self._line(f"{self.label}: {total} samples{skipped}")

    def advance(self, rows: Sequence[Row]) -> None:
        self.done += len(rows)
        self.new += len(rows)
        self.errors += _counts(rows)[0]
        now = time.monotonic()
        if now - self.last >= self.every_s or self.done >= self.total:
            self.last = now
            self._line(self._status(now))

    def _status(self, now: float) -> str:
        elapsed = max(now - self.t0, 1e-9)
        rate = self.new / elapsed
        left = self.total - self.done
        eta = _duration(left / rate) if rate > 0 else "?"
        share = 100.0 * self.done / self.total if self.total else 100.0
        return (
            f"{self.label}: {self.done}/{self.total} samples ({share:.1f}%), {rate:.1f} samples/s, "
            f"ETA {eta}, {self.errors} error(s)"
        )

    def close(self) -> None:
        if self.done < self.total:
            self._line(f"{self.label}: stopped at {self.done}/{self.total} samples")

    def _line(self, text: str) -> None:
        print(text, file=self.stream, flush=True)


class BarProgress:
    """A rich progress bar with rate, ETA and error count."""

    def __init__(self, label: str) -> None:
        self.label = label
        self.bar: Any = None
        self.task: Any = None
        self.errors = 0

    def start(self, total: int, done: int) -> None:
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self.bar = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[errors]} error(s)"),
            TimeElapsedColumn(),
            TextColumn("ETA"),
            TimeRemainingColumn(),
            console=Console(stderr=True),
        )
        self.bar.start()
        self.task = self.bar.add_task(self.label, total=total, completed=done, errors=0)

    def advance(self, rows: Sequence[Row]) -> None:
        self.errors += _counts(rows)[0]
        self.bar.update(self.task, advance=len(rows), errors=self.errors)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()


def _duration(seconds: float) -> str:
    s = round(seconds)
    if s < 60:
        return f"{s}s"
    m, s = divmod(s, 60)
    if m < 60:
        return f"{m}m{s:02d}s"
    h, m = divmod(m, 60)
    return f"{h}h{m:02d}m"
