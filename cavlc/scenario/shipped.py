"""The scenarios cavlc ships, found in the installed package or in the source checkout.

A wheel holds the repository's ``scenarios/*.yaml`` as ``cavlc/scenarios`` and its
``schemas/scenario.schema.json`` as ``cavlc/schemas`` (``pyproject.toml``), so each shipped file's
modeline (``$schema=../schemas/scenario.schema.json``) resolves in the installed package as it does
in the repository. A scenario argument of the CLI is a file, or else the name of a shipped scenario
(``bilane`` or ``bilane.yaml``).
"""

from __future__ import annotations

import re
from importlib import resources
from pathlib import Path

from cavlc.errors import CavlcError, output_error

#: The modeline of a shipped scenario, relative to the scenario file.
MODELINE = re.compile(r"^# yaml-language-server: \$schema=\S+$", re.MULTILINE)


def _package_dir(name: str) -> Path | None:
    packaged = resources.files("cavlc") / name
    return Path(str(packaged)) if packaged.is_dir() else None


def shipped_dir() -> Path:
    """Where the shipped scenarios are: inside the installed package, else the source checkout's."""
    return _package_dir("scenarios") or Path(__file__).resolve().parents[2] / "scenarios"


def shipped() -> list[Path]:
    """The shipped scenario files, by name."""
    return sorted(shipped_dir().glob("*.yaml"))


def resolve(argument: Path) -> Path:
    """``argument`` itself if it names an existing file; else the shipped scenario of that name (with or without
    ``.yaml``); else ``argument`` unchanged (the loader then says it cannot read it)."""
    try:
        if argument.exists() or argument.parent != Path("."):
            return argument
    except OSError:  # not a possible file name (too long, ...): the loader says so
        return argument
    name = argument.name if argument.suffix in (".yaml", ".yml") else f"{argument.name}.yaml"
    candidate = shipped_dir() / name
    return candidate if candidate.is_file() else argument


def copy_to(directory: Path, schema_text: str) -> list[Path]:
    """Copy every shipped scenario into ``directory`` with the schema beside them as ``scenario.schema.json``,
    each modeline pointing at that copy (an editor with YAML language support finds it there). Files of
    the same name are not overwritten: a :class:`~cavlc.errors.CavlcError` names them and nothing is
    written."""
    sources = shipped()
    targets = [directory / p.name for p in sources] + [directory / "scenario.schema.json"]
    clash = [str(t) for t in targets if t.exists()]
    if clash:
        raise CavlcError(f"{directory}: error: expected no files of these names, found {', '.join(clash)}")
    out = []
    where: Path = directory
    try:
        directory.mkdir(parents=True, exist_ok=True)
        where = directory / "scenario.schema.json"
        where.write_text(schema_text, encoding="utf-8")
        for src, dst in zip(sources, targets, strict=False):
            text = MODELINE.sub(
                "# yaml-language-server: $schema=scenario.schema.json", src.read_text(encoding="utf-8"), 1
            )
            where = dst
            dst.write_text(text, encoding="utf-8")
            out.append(dst)
    except OSError as exc:  # a file on the way, a read-only or full disk: one line, not a traceback
        for done in out:
            done.unlink(missing_ok=True)
        raise output_error(where, exc) from None
    return out
