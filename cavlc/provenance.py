"""Provenance: what made an output, recorded in every one of them (``docs/experiments.md``, "Provenance").

:func:`provenance` gives one JSON-ready mapping::

    {
      "cavlc_version": "0.1.0",            # cavlc.__version__
      "git_commit": "27ffb0b...",          # HEAD of the source checkout cavlc runs from; null otherwise
      "git_dirty": false,                  # tracked files changed since that commit; null without a commit
      "python": "3.11.9",
      "packages": {"numpy": "2.1.3", ...}, # importlib.metadata versions of PACKAGES; null if not installed
      "scenario_hash": "9f2c...",          # document_hash of the scenario's SI document; a mapping for several
      "command": ["cavlc", "run", ...]     # sys.argv of this process (unless argv= is given)
    }

The command line is the process's ``sys.argv``: what a user typed for ``cavlc ...`` (its first item the
path of the ``cavlc`` script), the script's arguments for the Python API, the test runner's in tests.
It holds no time stamp, so that two runs of the same command give the same output where outputs are
compared byte for byte (recordings, ``results.parquet``).

The git commit is read only when cavlc runs from a source checkout: the directory above the package
holds ``pyproject.toml`` and is the top of a git work tree. Installed from a wheel (the package in
``site-packages``), without git, or when git fails, it is null. Git is asked twice (``rev-parse``,
``status``), never over the network and without taking the index lock; the answer (a few ms) is kept
for the life of the process, as are the package versions.

This module is in the package's bottom layer: it imports nothing of cavlc but its version. The hash of
a scenario is :func:`document_hash` of ``cavlc.scenario.to_document(scenario)``
(``cavlc.outputs.summary.scenario_hash``), the one hash of ``sweep.json`` and of every provenance.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import platform
import shlex
import shutil
import subprocess
import sys
from collections.abc import Mapping, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

from cavlc._version import __version__

#: Distributions whose versions every provenance records (their ``importlib.metadata`` names).
PACKAGES = ("numpy", "piqp", "qpsolvers", "daqp", "rerun-sdk", "pyarrow")

#: Where the package's source checkout would be: the directory above ``cavlc/``.
SOURCE_ROOT = Path(__file__).resolve().parent.parent

_GIT_TIMEOUT_S = 10.0


def document_hash(document: Mapping[str, Any]) -> str:
    """SHA-256 (hex) of a JSON-ready document: keys sorted, no spaces, NaN allowed."""
    text = json.dumps(document, sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()


def _git(root: Path, *args: str) -> str | None:
    """Standard output of ``git -C root args`` (stripped), or None when git is absent or fails."""
    exe = shutil.which("git")
    if exe is None:
        return None
    env = {k: v for k, v in os.environ.items() if k not in ("GIT_DIR", "GIT_WORK_TREE", "GIT_INDEX_FILE")}
    env.update(GIT_OPTIONAL_LOCKS="0", GIT_TERMINAL_PROMPT="0", LC_ALL="C")  # no index lock, no prompt
    try:
        proc = subprocess.run(
            [exe, "-C", str(root), "-c", "core.fsmonitor=false", *args],
            stdin=subprocess.DEVNULL,
            capture_output=True,
            text=True,
            env=env,
            timeout=_GIT_TIMEOUT_S,
            check=False,
        )
    except (OSError, subprocess.SubprocessError, ValueError):
        return None
    return proc.stdout.strip() if proc.returncode == 0 else None


def read_git_state(root: Path) -> tuple[str | None, bool | None]:
    """``(commit, dirty)`` of the source checkout at ``root``; ``(None, None)`` when ``root`` is not one
    (no ``pyproject.toml``, not the top of a git work tree, no commit yet) or git is absent or fails.
    ``dirty``: a tracked file differs from the commit (untracked files do not count, as for
    ``git describe --dirty``); None when git status fails."""
    if not (root / "pyproject.toml").is_file():
        return None, None
    out = _git(root, "rev-parse", "--show-toplevel", "--verify", "HEAD")
    lines = out.splitlines() if out else []
    if len(lines) != 2:
        return None, None
    top, commit = lines
    try:
        same = Path(top).resolve() == root.resolve()
    except OSError:
        return None, None
    if not same:  # the package sits inside some other repository (e.g. a virtualenv in one)
        return None, None
    status = _git(root, "status", "--porcelain", "--untracked-files=no")
    return commit, None if status is None else bool(status)


@functools.cache
def git_state() -> tuple[str | None, bool | None]:
    """``(commit, dirty)`` of the checkout cavlc runs from (:func:`read_git_state` of
    ``SOURCE_ROOT``), read once per process."""
    return read_git_state(SOURCE_ROOT)


@functools.cache
def _package_versions() -> tuple[tuple[str, str | None], ...]:
    out: list[tuple[str, str | None]] = []
    for name in PACKAGES:
        try:
            out.append((name, metadata.version(name)))
        except metadata.PackageNotFoundError:
            out.append((name, None))
    return tuple(out)


def package_versions() -> dict[str, str | None]:
    """The installed version of each of ``PACKAGES`` (None: not installed), read once per process."""
    return dict(_package_versions())


def provenance(
    scenario_hash: str | Mapping[str, str] | None = None, *, argv: Sequence[str] | None = None
) -> dict[str, Any]:
    """What made an output (see the module docstring). ``scenario_hash``: the hash of its scenario
    (``cavlc.outputs.summary.scenario_hash``), or hashes by name for several (a reproduction's
    sweeps); ``argv``: the command line, ``sys.argv`` when not given."""
    commit, dirty = git_state()
    hashes: str | dict[str, str] | None
    hashes = dict(scenario_hash) if isinstance(scenario_hash, Mapping) else scenario_hash
    return {
        "cavlc_version": __version__,
        "git_commit": commit,
        "git_dirty": dirty,
        "python": platform.python_version(),
        "packages": package_versions(),
        "scenario_hash": hashes,
        "command": [str(a) for a in (sys.argv if argv is None else argv)],
    }


def markdown_code(text: str) -> str:
    """``text`` as Markdown inline code."""
    fence = "``" if "`" in text else "`"
    pad = " " if fence == "``" else ""
    return f"{fence}{pad}{text}{pad}{fence}"


def markdown_line(prov: Mapping[str, Any]) -> str:
    """A provenance as one line of Markdown, for the top of a report."""
    commit = prov.get("git_commit")
    if commit:
        state = {True: ", uncommitted changes", False: "", None: ", state unknown"}[prov.get("git_dirty")]
        where = f"commit {markdown_code(str(commit)[:12])}{state}"
    else:
        where = "no git commit (not a source checkout)"
    packages = ", ".join(
        f"{name} {version if version is not None else 'absent'}"
        for name, version in dict(prov.get("packages") or {}).items()
    )
    hashes = prov.get("scenario_hash")
    if isinstance(hashes, Mapping):
        scenario = "; scenario hashes " + ", ".join(f"{k} {markdown_code(str(v)[:12])}" for k, v in hashes.items())
    elif hashes:
        scenario = f"; scenario hash {markdown_code(str(hashes)[:12])}"
    else:
        scenario = ""
    command = shlex.join([Path(a).name if i == 0 else a for i, a in enumerate(prov.get("command") or [])])
    return (
        f"*Provenance*: cavlc {prov.get('cavlc_version')}, {where}; Python {prov.get('python')}"
        + (f"; {packages}" if packages else "")
        + scenario
        + (f"; command {markdown_code(command)}" if command else "")
        + "."
    )


def with_markdown_line(text: str, prov: Mapping[str, Any]) -> str:
    """Markdown ``text`` with :func:`markdown_line` under its title (its first line, when a heading),
    else on top."""
    line = markdown_line(prov)
    head, _, rest = text.partition("\n")
    if head.startswith("#"):
        return f"{head}\n\n{line}\n\n{rest.lstrip(chr(10))}"
    return f"{line}\n\n{text}"
