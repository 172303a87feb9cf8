"""The project's own exceptions and the diagnostics they carry.

A user error is never a traceback: it is a :class:`CavlcError`, and the CLI
prints its message and exits with code 2. A :class:`ScenarioError` carries
every problem found in a file at once, each pointing at ``file:line:column``.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Diagnostic:
    """One problem in a user's file.

    ``line`` and ``column`` are 1-based; ``path`` is the field's path in the
    document (``timing.step``, ``lane_changes[0].chdvs.FHDV1``), empty for the
    document itself.
    """

    file: str
    line: int
    column: int
    path: str
    expected: str
    found: str
    hint: str = ""

    def format(self) -> str:
        where = f"{self.file}:{self.line}:{self.column}"
        field = self.path or "(document)"
        text = f"{where}: error: {field}: expected {self.expected}, found {self.found}"
        if self.hint:
            text += f" ({self.hint})"
        return text


#: Exit code of bad input: a file, an option, a path that is not valid.
EXIT_BAD_INPUT = 2
#: Exit code of a failure of the machine, not of the input: a disk full, a file-size limit, an I/O error.
EXIT_MACHINE = 3


class CavlcError(Exception):
    """Base of the errors cavlc reports to its users: one line, exit code ``exit_code`` (2, bad input)."""

    exit_code = EXIT_BAD_INPUT


class OutputError(CavlcError):
    """An output file that could not be written; nothing was left under its name. ``exit_code`` is 2 for a
    path that cannot be written (no such directory, a directory, read-only, no permission, a name too
    long) and 3 (:data:`EXIT_MACHINE`) for the machine's failure (no space left, a quota or file-size
    limit, an I/O error)."""

    def __init__(self, message: str, exit_code: int = EXIT_BAD_INPUT) -> None:
        super().__init__(message)
        self.exit_code = exit_code


#: ``errno`` names of a machine's failures (the rest of the OS errors on writing are a bad path).
MACHINE_ERRNOS = frozenset({"ENOSPC", "EDQUOT", "EFBIG", "EIO"})


def output_error(path: object, exc: OSError) -> OutputError:
    """The :class:`OutputError` of an :class:`OSError` met writing ``path``: one line naming the path and
    the cause, with the exit code of its kind."""
    import errno

    name = errno.errorcode.get(exc.errno or 0, "")
    code = EXIT_MACHINE if name in MACHINE_ERRNOS else EXIT_BAD_INPUT
    kind = "the machine failed" if code == EXIT_MACHINE else "cannot write there"
    return OutputError(f"{path}: error: {kind}: {exc.strerror or exc}", code)


class ScenarioError(CavlcError):
    """A scenario file is not valid; ``diagnostics`` lists every problem, in the order of the file's lines
    (file by file, in the order they first appear; problems of the command line's overrides, line 0, first)."""

    def __init__(self, diagnostics: list[Diagnostic] | tuple[Diagnostic, ...]) -> None:
        files = {d.file: i for i, d in reversed(list(enumerate(diagnostics)))}
        self.diagnostics = tuple(sorted(diagnostics, key=lambda d: (files[d.file], d.line, d.column)))
        super().__init__("\n".join(d.format() for d in self.diagnostics))


class ScenarioWarning(UserWarning):
    """Something in a valid scenario file that may not mean what its author meant (a bare number in a
    speed field, read in m/s). Its message is ``file:line:column: warning: field: ...``; the command line
    prints it on stderr, a script sees it through :mod:`warnings`."""


class Terminated(SystemExit):
    """SIGTERM, raised in the main thread where cavlc asked for it (:func:`terminate_as_interrupt`), so that
    it unwinds as Ctrl-C does (every ``finally`` runs: finished work kept, temporary files removed,
    workers stopped) and the process exits 143. A :class:`SystemExit`, so that the command line's
    framework passes it through with its code (it turns a KeyboardInterrupt into 130 whatever it was)."""

    exit_code = 143

    def __init__(self) -> None:
        super().__init__(self.exit_code)


def terminate_as_interrupt() -> None:
    """From now on SIGTERM raises :class:`Terminated` in the main thread (a no-op elsewhere)."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return

    def handler(signum: int, frame: object) -> None:
        raise Terminated()

    signal.signal(signal.SIGTERM, handler)
