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


class CavlcError(Exception):
    """Base of the errors cavlc reports to its users (exit code 2)."""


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
