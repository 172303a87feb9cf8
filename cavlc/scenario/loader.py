"""Loading scenario files: YAML -> schema -> frozen dataclasses -> semantic checks.

:func:`load_scenario` is the one way in. It reports every problem of a file
at once, as a :class:`~cavlc.errors.ScenarioError` whose diagnostics point at
``file:line:column``; nothing downstream reads YAML or dicts.
:func:`to_document` is the inverse (SI numbers), so that ``load, dump, load``
gives the same dataclasses.

Overrides (the command line's ``--set PATH=VALUE``) edit the parsed document
before any check (:func:`apply_overrides`), so that an overridden value is
checked exactly as the file's own would be: schema, units, semantic rules.
A problem in an overridden value is an :class:`OverrideDiagnostic`, which
names the override instead of a line of the file.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import re
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, get_args, get_origin

from cavlc.core import config
from cavlc.errors import Diagnostic, ScenarioError, ScenarioWarning
from cavlc.scenario.checks import check_semantics
from cavlc.scenario.fields import FieldPathError, field_info, hints, public_fields, strip_optional, yaml_key
from cavlc.scenario.schema import did_you_mean, schema_diagnostics
from cavlc.scenario.units import MPS_PER_MPH, UnitError, describe, kind_of_field, to_si, type_name
from cavlc.scenario.yamlsource import Path_, Source, display_path, parse_source, read_source


def load_scenario(path: str | Path, *, overrides: Sequence[tuple[str, Any]] = ()) -> config.Scenario:
    """Load and check a scenario (or sweep) file; raises :class:`ScenarioError`.

    ``overrides``: ``(PATH, VALUE)`` pairs applied to the file's document first, in order (see
    :func:`apply_overrides`); every problem, in the overrides or in the file, is reported at once.
    """
    return load_overridden(read_source(path), overrides)


def load_overridden(source: Source, overrides: Sequence[tuple[str, Any]]) -> config.Scenario:
    """:func:`load_source` of ``source`` with ``overrides`` applied (:func:`apply_overrides`); every problem,
    in the overrides or in the document, is reported at once."""
    patched, problems = apply_overrides(source, overrides)
    try:
        scenario = load_source(patched)
    except ScenarioError as exc:
        raise ScenarioError([*problems, *exc.diagnostics]) from None
    if problems:
        raise ScenarioError(problems)
    return scenario


def load_source(source: Source, *, use_schema: bool = True, warn: bool = True) -> config.Scenario:
    """Build the scenario of a parsed file. ``use_schema=False`` skips the
    JSON Schema stage (tests use it to check that schema and loader agree);
    ``warn``: issue a :class:`ScenarioWarning` for each doubtful value of a valid file."""
    if use_schema:
        errors = schema_diagnostics(source)
        if errors:
            raise ScenarioError(errors + _further_problems(source, errors))
    builder = _Converter(source)
    scenario = builder.scenario()
    if builder.errors:
        raise ScenarioError(sorted(builder.errors, key=lambda d: (d.line, d.column)))
    assert scenario is not None
    problems = check_semantics(scenario, source)
    if problems:
        raise ScenarioError(sorted(problems, key=lambda d: (d.line, d.column)))
    for note in builder.warnings if warn else ():
        warnings.warn(ScenarioWarning(note), stacklevel=2)
    return scenario


def _further_problems(source: Source, reported: list[Diagnostic]) -> list[Diagnostic]:
    """Semantic problems elsewhere in a file that has schema errors.

    The fields the schema rejected are dropped (so that they take their
    defaults) and the rest is converted and checked; problems at or under an
    already reported field are not repeated.
    """
    data = copy.deepcopy(source.data)
    bad_paths = {d.path for d in reported}
    for path in sorted(_paths_of(source, bad_paths), key=len, reverse=True):
        _drop(data, path)
    pruned = dataclasses.replace(source, data=data)  # keeps an OverriddenSource's overrides
    try:
        load_source(pruned, use_schema=False, warn=False)
    except ScenarioError as exc:
        return [
            d
            for d in exc.diagnostics
            if d not in reported
            and not _dropped_required(d, bad_paths)
            and not any(d.path == p or d.path.startswith(p + ".") or d.path.startswith(p + "[") for p in bad_paths if p)
        ]
    return []


def _dropped_required(d: Diagnostic, dropped: set[str]) -> bool:
    """Whether ``d`` is "missing key k" for a key that is present but was dropped as invalid."""
    prefix = "the key '"
    if not (d.expected.startswith(prefix) and d.expected.endswith("'")):
        return False
    key = d.expected[len(prefix) : -1]
    return (f"{d.path}.{key}" if d.path else key) in dropped


def _paths_of(source: Source, shown: set[str]) -> list[Path_]:
    return [p for p in (*source.marks, *source.key_marks) if display_path(p) in shown and p]


def _drop(data: Any, path: Path_) -> None:
    node = data
    for part in path[:-1]:
        try:
            node = node[part]
        except (KeyError, IndexError, TypeError):
            return
    if isinstance(node, dict):
        node.pop(path[-1], None)
    elif isinstance(node, list) and isinstance(path[-1], int) and path[-1] < len(node):
        node[path[-1]] = {}


# --------------------------------------------------------------------------- overrides


@dataclass(frozen=True)
class OverrideDiagnostic(Diagnostic):
    """A problem of a value given as an override (the command line's ``--set PATH=VALUE``), not of the file.

    ``override`` is the PATH as given, ``target`` the field it sets in the document's notation
    (``lane_changes[0].target_lane``); ``line`` and ``column`` are 0: the value has no place in the file.
    """

    override: str = ""
    target: str = ""

    def format(self) -> str:
        text = f"--set {self.override}: error: "
        if self.path and self.path != self.target:
            text += f"{self.path}: "
        text += f"expected {self.expected}, found {self.found}"
        if self.hint:
            text += f" ({self.hint})"
        return text


@dataclass(frozen=True)
class _Applied:
    """An override applied to a document: ``path`` is where its value now is, ``root`` the shallowest part of the
    document it wrote (``path`` itself, or the first mapping it had to create on the way)."""

    text: str
    path: Path_
    root: Path_


@dataclass
class _OverriddenSource(Source):
    """A :class:`Source` whose document overrides edited: a problem at or under what an override wrote names
    the override (the last one that wrote there)."""

    overrides: tuple[_Applied, ...] = ()

    def diagnostic(
        self, path: Path_, expected: str, found: str, *, key: bool = False, hint: str = "", written: bool = True
    ) -> Diagnostic:
        at = tuple(path)
        for o in reversed(self.overrides):
            if at[: len(o.root)] == o.root:
                return OverrideDiagnostic(
                    self.file,
                    0,
                    0,
                    display_path(at),
                    expected,
                    self.as_written(at, found) if written else found,
                    hint,
                    override=o.text,
                    target=display_path(o.path),
                )
        return super().diagnostic(path, expected, found, key=key, hint=hint, written=written)


class _OverridePathError(Exception):
    def __init__(self, expected: str, found: str) -> None:
        super().__init__(expected, found)
        self.expected = expected
        self.found = found


def apply_overrides(source: Source, overrides: Sequence[tuple[str, Any]]) -> tuple[Source, list[Diagnostic]]:
    """``source`` with each ``(PATH, VALUE)`` of ``overrides`` written into its document, in order, and the
    problems of those that could not be (each an :class:`OverrideDiagnostic`; those are left out).

    PATH is dotted YAML keys with list items by index: ``traffic.speed_mean``, ``lane_changes[0].target_lane``
    or ``lane_changes.0.target_lane``; ``["..."]`` quotes a key that has dots (``sweep.grid["traffic.seed"]``).
    Mappings on the way that the file does not have are created; an index must name an item the file has.
    VALUE is read as YAML reads a value: ``4`` an integer, ``1e-3`` a number, ``true`` a boolean, ``null`` (or
    nothing) null, ``[...]`` and ``{...}`` a list and a mapping, ``"..."`` a string; anything else is the string
    as written (``75 mph``); a VALUE that is not a string (from the Python API: ``4``, ``True``, a list) is
    taken as it is. Nothing is checked here but the path's shape: loading the result checks the values
    as it checks the file's, and its problems with them name the override.
    """
    if not overrides:
        return source, []
    data = copy.deepcopy(source.data)
    marks, key_marks = dict(source.marks), dict(source.key_marks)
    applied = list(source.overrides) if isinstance(source, _OverriddenSource) else []
    problems: list[Diagnostic] = []
    for raw_path, raw_value in overrides:
        text = raw_path.strip()

        def problem(path: str, expected: str, found: str, hint: str = "", text: str = text) -> None:
            problems.append(OverrideDiagnostic(source.file, 0, 0, path, expected, found, hint, text, text))

        try:
            parts = _override_parts(text)
        except _OverridePathError as exc:
            problem(text, exc.expected, exc.found)
            continue
        try:
            value = _override_value(raw_value, source.file) if isinstance(raw_value, str) else copy.deepcopy(raw_value)
        except ScenarioError as exc:
            for d in exc.diagnostics:
                rest = d.path[len("value") :] if d.path.startswith("value") else ""
                hint = "" if d.hint.startswith("first given on line") else d.hint
                problem(text + rest, d.expected, d.found, hint)
            continue
        try:
            path, root = _put(data, parts, value)
        except _OverridePathError as exc:
            problem(text, exc.expected, exc.found)
            continue
        for sub in (*(path[:n] for n in range(len(root), len(path))), *_paths_in(value, path)):
            marks[sub] = key_marks[sub] = (0, 0)  # known paths, for _further_problems; never shown
        applied.append(_Applied(text, path, root))
    patched = _OverriddenSource(
        file=source.file, data=data, text=source.text, marks=marks, key_marks=key_marks, overrides=tuple(applied)
    )
    return patched, problems


def split_override(item: str) -> tuple[str, str]:
    """``"PATH=VALUE"`` (the command line's ``--set``) -> ``(PATH, VALUE)``, split at the first ``=``;
    raises :class:`ScenarioError` for an item without one."""
    path, sep, value = item.partition("=")
    if not sep or not path.strip():
        text = item.strip()
        raise ScenarioError(
            [OverrideDiagnostic("", 0, 0, text, "PATH=VALUE (traffic.speed_mean=75 mph)", repr(item), "", text, text)]
        )
    return path.strip(), value


def override_field_path(path: str) -> str | None:
    """An override's PATH in the notation of :mod:`cavlc.scenario.fields` (``lane_changes.0.target_lane``,
    glob characters escaped); None for a malformed PATH or one with a key that has a dot."""
    try:
        keys = [str(p) for p in _override_parts(path.strip())]
    except _OverridePathError:
        return None
    if any("." in k for k in keys):
        return None
    return ".".join(re.sub(r"([*?\[])", r"[\1]", k) for k in keys)


_KEY = re.compile(r"[^.\[\]]+")
_BRACKET = re.compile(r"""\[(?:(?P<index>[0-9]+)|"(?P<dq>[^"]*)"|'(?P<sq>[^']*)')\]""")
_PATH_SHAPE = "a path of dotted keys and [index]es (traffic.speed_mean, lane_changes[0].target_lane)"


def _override_parts(text: str) -> list[str | int]:
    """An override's PATH as keys (str) and indices (int); ``.0`` stays a key until a list is met."""
    parts: list[str | int] = []
    pos = 0
    while pos < len(text):
        if text[pos] == "[" and parts:
            m = _BRACKET.match(text, pos)
            if m is None:
                raise _OverridePathError(_PATH_SHAPE, f"{text!r} (at {text[pos:]!r})")
            parts.append(int(m["index"]) if m["index"] is not None else (m["dq"] if m["dq"] is not None else m["sq"]))
            pos = m.end()
            continue
        if parts:
            if text[pos] != ".":
                raise _OverridePathError(_PATH_SHAPE, f"{text!r} (at {text[pos:]!r})")
            pos += 1
        m = _KEY.match(text, pos)
        if m is None:
            raise _OverridePathError(_PATH_SHAPE, f"{text!r} (at {text[pos:] or 'its end'!r})")
        key = m.group().strip()
        if any(c in key for c in "*?"):
            raise _OverridePathError(
                "a path naming one field", f"the pattern {key!r} (sweep variants take patterns, --set does not)"
            )
        parts.append(key)
        pos = m.end()
    if not parts:
        raise _OverridePathError(_PATH_SHAPE, "an empty path")
    return parts


#: The characters of every plain YAML scalar that is not a string (numbers, booleans, null).
_PLAIN_SCALAR = re.compile(r"[0-9A-Za-z.+\-~_]*")


def _override_value(raw: str, file: str) -> Any:
    """An override's VALUE as YAML reads it (see :func:`apply_overrides`); raises :class:`ScenarioError` with
    diagnostics at ``value`` for one YAML rejects (``.inf``, a list that does not close)."""
    value = raw.strip()
    flow = value[:1] in ("[", "{", '"', "'")
    if not flow and not _PLAIN_SCALAR.fullmatch(value):
        return value  # a string: kept whole (YAML would drop a '# ...' and split at ': ')
    try:
        return parse_source(f"value: {value}\n".encode(), file).data["value"]
    except ScenarioError as exc:
        if not flow and all(d.expected == "valid YAML" for d in exc.diagnostics):
            return value  # '-' and the like: a string
        raise


def _put(data: dict[str, Any], parts: list[str | int], value: Any) -> tuple[Path_, Path_]:
    """Write ``value`` at ``parts`` into ``data``; returns its path and the root of what was written."""
    node: Any = data
    done: list[str | int] = []
    root: Path_ | None = None
    for i, part in enumerate(parts):
        last = i == len(parts) - 1
        where = display_path(tuple(done)) or "the document"
        if isinstance(node, dict):
            if isinstance(part, int):
                raise _OverridePathError(f"a key of the mapping {where}", f"the index [{part}]")
            done.append(part)
            if last:
                node[part] = value
            elif node.get(part) is None:  # not in the file (or null there): a mapping to fill
                node[part] = {}
                root = tuple(done) if root is None else root
            node = node[part]
        elif isinstance(node, list):
            index = part if isinstance(part, int) else int(part) if part.isdigit() else None
            if index is None:
                raise _OverridePathError(f"an index of the list {where}", repr(part))
            if index >= len(node):
                raise _OverridePathError(f"an index below {len(node)} ({where} has {len(node)} item(s))", f"[{index}]")
            done.append(index)
            if last:
                node[index] = value
            elif node[index] is None:
                node[index] = {}
                root = tuple(done) if root is None else root
            node = node[index]
        else:
            raise _OverridePathError("a path through the mappings and lists of the document", f"{where}, {_show(node)}")
    path = tuple(done)
    return path, root if root is not None else path


def _paths_in(value: Any, path: Path_) -> list[Path_]:
    """``path`` and the path of everything inside ``value`` (written there)."""
    out = [path]
    if isinstance(value, dict):
        for k, v in value.items():
            out += _paths_in(v, (*path, k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            out += _paths_in(v, (*path, i))
    return out


# --------------------------------------------------------------------------- conversion


class _InvalidError(Exception):
    """Raised inside the converter once a diagnostic has been recorded."""


class _Converter:
    """Plain data -> dataclasses, by the field types and unit suffixes of :mod:`cavlc.core.config`.

    Independent of the JSON Schema: it checks types, units, keys and enums
    itself, so that tests can hold the two against each other.
    """

    def __init__(self, source: Source) -> None:
        self.source = source
        self.errors: list[Diagnostic] = []
        #: ``file:line:column: warning: ...`` texts of a valid file (:class:`ScenarioWarning`)
        self.warnings: list[str] = []
        #: profile name -> the YAML keys the file gives for it
        self.explicit_profile_fields: dict[str, set[str]] = {}

    def fail(self, path: Path_, expected: str, found: str, *, key: bool = False, hint: str = "") -> _InvalidError:
        self.errors.append(self.source.diagnostic(path, expected, found, key=key, hint=hint))
        return _InvalidError()

    def quantity(self, kind: str, raw: Any, path: Path_) -> float:
        """``raw`` in SI units; a warning for a bare non-zero number in a speed field (45 is 45 m/s, about
        100 mph: a reader of a traffic scenario may have meant mph or km/h)."""
        try:
            value = to_si(kind, raw)
        except UnitError as exc:
            raise self.fail(path, exc.expected, exc.found) from None
        if kind == "speed" and not isinstance(raw, str) and value != 0.0:
            d = self.source.diagnostic(path, "", "")
            where = f"--set {d.override}" if isinstance(d, OverrideDiagnostic) else f"{d.file}:{d.line}:{d.column}"
            self.warnings.append(
                f"{where}: warning: {d.path}: the bare number {raw:g} is read in m/s ({value / MPS_PER_MPH:.4g} mph, "
                f"{value * 3.6:.4g} km/h); write '{raw:g} m/s' to say so, or '{raw:g} mph' or '{raw:g} km/h'"
            )
        return value

    def scenario(self) -> config.Scenario | None:
        data = dict(self.source.data)
        special = {
            "name": self._name,
            "cooperation": self._cooperation,
            "lane_changes": self._lane_changes,
            "sweep": self._sweep,
            "solver": self._solver,
        }
        try:
            scenario: config.Scenario = self.build(config.Scenario, data, (), special)
        except _InvalidError:
            return None
        return self._derive_profiles(scenario)

    def _derive_profiles(self, s: config.Scenario) -> config.Scenario:
        """Fill the profile fields the file does not give from ``limits`` and ``weights.P``
        (:func:`cavlc.core.config.profile_defaults`)."""
        profiles = []
        for p in s.cooperation:
            base = config.profile_defaults(p.name, s.limits, s.weights.p_slack)
            given = self.explicit_profile_fields.get(p.name, set())
            changes = {
                f.name: getattr(base, f.name)
                for f in dataclasses.fields(p)
                if f.name != "name" and yaml_key(f) not in given
            }
            profiles.append(dataclasses.replace(p, **changes))
        return dataclasses.replace(s, cooperation=tuple(profiles))

    def build(
        self,
        cls: Any,
        raw: Any,
        path: Path_,
        special: dict[str, Any] | None = None,
        given: dict[str, Any] | None = None,
    ) -> Any:
        """One dataclass from a mapping; ``special`` converters by YAML key,
        ``given`` values for fields the YAML does not hold."""
        if not isinstance(raw, dict):
            raise self.fail(path, "a mapping", type_name(raw))
        special = special or {}
        fields_ = public_fields(cls)
        kwargs: dict[str, Any] = dict(given or {})
        broken = False
        for key in raw:
            if key not in fields_:
                self.fail(
                    (*path, key),
                    "one of the keys " + ", ".join(fields_),
                    f"the unknown key {key!r}",
                    key=True,
                    hint=did_you_mean(key, tuple(fields_)),
                )
                broken = True
        for key, f in fields_.items():
            try:
                if key in special:
                    kwargs[f.name] = special[key](raw.get(key), (*path, key))
                elif key in raw:
                    kwargs[f.name] = self.value(hints(cls)[f.name], raw[key], (*path, key), f.name)
                elif (
                    f.name not in kwargs
                    and f.default is dataclasses.MISSING
                    and f.default_factory is dataclasses.MISSING
                ):
                    raise self.fail(path, f"the key {key!r}", "a mapping without it")
            except _InvalidError:
                broken = True
        if broken:
            raise _InvalidError()
        return cls(**kwargs)

    def value(self, tp: Any, raw: Any, path: Path_, name: str) -> Any:
        tp, optional = strip_optional(tp)
        if raw is None:
            if optional:
                return None
            raise self.fail(path, _phrase(tp, name), "null")
        if dataclasses.is_dataclass(tp):
            return self.build(tp, raw, path)
        if get_origin(tp) is Literal:
            choices = [str(a) for a in get_args(tp)]
            if raw not in choices:
                hint = did_you_mean(raw, choices) if isinstance(raw, str) else ""
                raise self.fail(path, "one of " + ", ".join(map(repr, choices)), _show(raw), hint=hint)
            return raw
        if tp is float:
            kind = kind_of_field(name)
            if kind is not None:
                return self.quantity(kind, raw, path)
            if isinstance(raw, bool) or not isinstance(raw, int | float):
                raise self.fail(path, "a number", _show(raw))
            return float(raw)
        if tp is int:
            if isinstance(raw, bool) or not isinstance(raw, int):
                raise self.fail(path, "an integer", _show(raw))
            return raw
        if tp is bool:
            if not isinstance(raw, bool):
                raise self.fail(path, "true or false", _show(raw))
            return raw
        if tp is str:
            if not isinstance(raw, str):
                raise self.fail(path, "a string", _show(raw))
            return raw
        raise TypeError(f"no converter for {tp!r} at {display_path(path)}")  # a bug, not a user error

    # -- the fields whose YAML shape differs from the dataclass ------------------

    def _name(self, raw: Any, path: Path_) -> str:
        if raw is None:
            return Path(self.source.file).stem if self.source.file else "scenario"
        if not isinstance(raw, str):
            raise self.fail(path, "a string", _show(raw))
        return raw

    def _solver(self, raw: Any, path: Path_) -> config.SolverConfig:
        if raw is None:
            return config.SolverConfig()
        if not isinstance(raw, dict):
            raise self.fail(path, "a mapping with backend and options", type_name(raw))
        options_by_backend = solver_options()
        broken = False
        for key in raw:
            if key not in ("backend", "options"):
                self.fail(
                    (*path, key),
                    "one of the keys backend, options",
                    f"the unknown key {key!r}",
                    key=True,
                    hint=did_you_mean(key, ("backend", "options")),
                )
                broken = True
        backend = raw.get("backend", config.SolverConfig.backend)
        if not isinstance(backend, str) or backend not in options_by_backend:
            hint = did_you_mean(backend, tuple(options_by_backend)) if isinstance(backend, str) else ""
            raise self.fail(
                (*path, "backend"), "one of " + ", ".join(map(repr, options_by_backend)), _show(backend), hint=hint
            )
        options = raw.get("options") or {}
        if not isinstance(options, dict):
            raise self.fail((*path, "options"), "a mapping of option -> value", type_name(options))
        allowed = options_by_backend[backend]
        pairs = []
        for name, value in options.items():
            p = (*path, "options", name)
            if name not in allowed:
                known = ", ".join(allowed) if allowed else "none"
                self.fail(
                    p,
                    f"an option of {backend} (known: {known})",
                    f"{name!r}",
                    key=True,
                    hint=did_you_mean(name, tuple(allowed)),
                )
                broken = True
                continue
            want = allowed[name]
            ok = {
                "boolean": isinstance(value, bool),
                "integer": isinstance(value, int) and not isinstance(value, bool),
                "number": isinstance(value, int | float) and not isinstance(value, bool),
            }[want]
            if ok and want in ("number", "integer") and value < 0:
                ok = False
            if ok and want == "number" and ("eps" in name or "tol" in name) and value <= 0:
                ok = False
            if not ok:
                phrase = {"boolean": "true or false", "integer": "an integer >= 0", "number": "a number >= 0"}[want]
                if want == "number" and ("eps" in name or "tol" in name):
                    phrase = "a number > 0"
                self.fail(p, phrase, _show(value))
                broken = True
                continue
            pairs.append((name, value))
        if broken:
            raise _InvalidError()
        return config.SolverConfig(backend=backend, options=tuple(sorted(pairs)))

    def _cooperation(self, raw: Any, path: Path_) -> tuple[config.CooperationProfile, ...]:
        profiles = {p.name: p for p in config.builtin_profiles()}
        if raw is None:
            return tuple(profiles.values())
        if not isinstance(raw, dict):
            raise self.fail(path, "a mapping of profile name -> profile", type_name(raw))
        broken = False
        for name, body in raw.items():
            if isinstance(body, dict):
                self.explicit_profile_fields[name] = set(body)
            base = dataclasses.asdict(profiles.get(name, config.CooperationProfile(name=name)))
            try:
                profile = self.build(
                    config.CooperationProfile,
                    body if body is not None else {},
                    (*path, name),
                    given={**base, "name": name},
                )
            except _InvalidError:
                broken = True
                continue
            profiles[name] = profile
        if broken:
            raise _InvalidError()
        return tuple(profiles.values())

    def _lane_changes(self, raw: Any, path: Path_) -> tuple[config.LaneChange, ...]:
        if raw is None:
            raise self.fail((), "the key 'lane_changes'", "a mapping without it")
        if not isinstance(raw, list):
            raise self.fail(path, "a list of lane changes", type_name(raw))
        if not raw:
            raise self.fail(path, "at least 1 lane change", "an empty list")
        out: list[config.LaneChange] = []
        broken = False
        for k, item in enumerate(raw):
            try:
                out.append(
                    self.build(
                        config.LaneChange, item, (*path, k), special={"chdvs": lambda r, p, k=k: self._chdvs(r, p, k)}
                    )
                )
            except _InvalidError:
                broken = True
        if broken:
            raise _InvalidError()
        return tuple(out)

    def _chdvs(self, raw: Any, path: Path_, k: int) -> tuple[config.Chdv, ...]:
        raw = {} if raw is None else raw
        if not isinstance(raw, dict):
            raise self.fail(path, "a mapping of role -> CHDV", type_name(raw))
        broken = False
        for role in raw:
            if role not in config.ROLES:
                self.fail(
                    (*path, role),
                    "one of the roles " + ", ".join(config.ROLES),
                    f"{role!r}",
                    key=True,
                    hint=did_you_mean(role, config.ROLES),
                )
                broken = True
        out = []
        for role in config.ROLES:
            body = raw.get(role, {})
            try:
                out.append(
                    self.build(
                        config.Chdv,
                        body if body is not None else {},
                        (*path, role),
                        given={"role": role, "id": f"lc{k}.{role}"},
                    )
                )
            except _InvalidError:
                broken = True
        if broken:
            raise _InvalidError()
        return tuple(out)

    def _sweep(self, raw: Any, path: Path_) -> config.Sweep | None:
        if raw is None:
            return None
        special = {"grid": self._grid, "variants": self._variants, "report": self._report}
        sweep: config.Sweep = self.build(config.Sweep, raw, path, special=special)
        return sweep

    def _grid(self, raw: Any, path: Path_) -> tuple[config.SweepAxis, ...]:
        raw = {} if raw is None else raw
        if not isinstance(raw, dict):
            raise self.fail(path, "a mapping of field path -> values", type_name(raw))
        axes = []
        broken = False
        for name, spec in raw.items():
            try:
                axes.append(config.SweepAxis(field=name, values=self._axis_values(name, spec, (*path, name))))
            except _InvalidError:
                broken = True
        if broken:
            raise _InvalidError()
        return tuple(axes)

    def _axis_values(self, name: str, spec: Any, path: Path_) -> tuple[float, ...]:
        try:
            info = field_info(name)
        except FieldPathError as exc:
            raise self.fail(path, "a path to a numeric scenario field", f"{name!r}: {exc}", key=True) from None
        if not info.numeric:
            raise self.fail(
                path, "a path to a numeric scenario field", f"{name!r}, which holds a {info.type.__name__}", key=True
            )

        def number(v: Any, p: Path_) -> float:
            if info.kind is not None:
                return self.quantity(info.kind, v, p)
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise self.fail(p, "a number", _show(v))
            if info.type is int and float(v) != int(v):
                raise self.fail(p, "an integer", _show(v))
            return float(v)

        if isinstance(spec, list):
            if not spec:
                raise self.fail(path, "at least 1 item(s)", "0")
            return tuple(number(v, (*path, i)) for i, v in enumerate(spec))
        if isinstance(spec, dict):
            extra = set(spec) - {"from", "to", "step", "num"}
            if extra or not {"from", "to"} <= set(spec) or ("step" in spec) == ("num" in spec):
                raise self.fail(path, "a list, or {from, to, step}, or {from, to, num}", f"keys {sorted(spec)}")
            lo, hi = number(spec["from"], (*path, "from")), number(spec["to"], (*path, "to"))
            if "num" in spec:
                n = spec["num"]
                if isinstance(n, bool) or not isinstance(n, int) or n < 1:
                    raise self.fail((*path, "num"), "an integer >= 1", _show(n))
                if n > 10_000:
                    raise self.fail((*path, "num"), "at most 10000 values", f"{n}")
                values = tuple(lo + (hi - lo) * i / (n - 1) for i in range(n)) if n > 1 else (lo,)
            else:
                step = number(spec["step"], (*path, "step"))
                if step <= 0 or hi < lo:
                    raise self.fail(path, "from <= to and a positive step", f"from {lo}, to {hi}, step {step}")
                count = math.floor((hi - lo) / step + 1e-9) + 1
                if count > 10_000:
                    raise self.fail(path, "at most 10000 values", f"{count}")
                values = tuple(lo + i * step for i in range(count))
            if info.type is int and any(v != int(v) for v in values):
                raise self.fail(
                    path, f"a range of integers for the integer field {name}", ", ".join(f"{v:g}" for v in values)
                )
            return values
        raise self.fail(path, "a list, or {from, to, step}, or {from, to, num}", type_name(spec))

    def _variants(self, raw: Any, path: Path_) -> tuple[config.Variant, ...]:
        if raw is None:
            return (config.Variant(name="base"),)
        if not isinstance(raw, list) or not raw:
            raise self.fail(path, "a non-empty list of variants", type_name(raw))
        out = []
        broken = False
        for i, item in enumerate(raw):
            try:
                if not isinstance(item, dict):
                    raise self.fail((*path, i), "a mapping with name and set", type_name(item))
                for key in item:
                    if key not in ("name", "set"):
                        self.fail(
                            (*path, i, key),
                            "one of the keys name, set",
                            f"the unknown key {key!r}",
                            key=True,
                            hint=did_you_mean(key, ("name", "set")),
                        )
                        broken = True
                name = item.get("name")
                if not isinstance(name, str) or not name:
                    raise self.fail(
                        (*path, i, "name") if "name" in item else (*path, i),
                        "a non-empty name",
                        _show(name) if "name" in item else "a variant without one",
                    )
                overrides = self._overrides(item.get("set") or {}, (*path, i, "set"))
                out.append(config.Variant(name=name, overrides=overrides))
            except _InvalidError:
                broken = True
        if broken:
            raise _InvalidError()
        return tuple(out)

    def _overrides(self, raw: Any, path: Path_) -> tuple[config.Override, ...]:
        if not isinstance(raw, dict):
            raise self.fail(path, "a mapping of field path -> value", type_name(raw))
        out = []
        broken = False
        for name, value in raw.items():
            p = (*path, name)
            try:
                info = field_info(name)
            except FieldPathError as exc:
                self.fail(p, "a path to a scenario field", f"{name!r}: {exc}", key=True)
                broken = True
                continue
            try:
                converted = self.value(
                    info.type if not info.choices else Literal[info.choices], value, p, _unit_name(info.kind)
                )
            except _InvalidError:
                broken = True
                continue
            if info.type is int and isinstance(converted, float):
                converted = int(converted)
            out.append(config.Override(path=name, value=converted))
        if broken:
            raise _InvalidError()
        return tuple(out)

    def _report(self, raw: Any, path: Path_) -> tuple[str, ...]:
        if raw is None:
            return config.OUTCOMES
        if not isinstance(raw, list) or not raw:
            raise self.fail(path, "a non-empty list of outcomes", type_name(raw))
        broken = False
        for i, item in enumerate(raw):
            if item not in config.OUTCOMES:
                hint = did_you_mean(item, config.OUTCOMES) if isinstance(item, str) else ""
                self.fail((*path, i), "one of " + ", ".join(config.OUTCOMES), _show(item), hint=hint)
                broken = True
        if len(set(map(str, raw))) != len(raw):
            self.fail(path, "no repeated items", "a repeated item")
            broken = True
        if broken:
            raise _InvalidError()
        return tuple(raw)


def solver_options() -> dict[str, dict[str, str]]:
    """Backend -> option -> JSON type, the closed lists of the schema's ``solver``."""
    from cavlc.scenario.schema import schema

    out: dict[str, dict[str, str]] = {}
    for rule in schema()["properties"]["solver"]["allOf"]:
        backend = rule["if"]["properties"]["backend"]["const"]
        props = rule["then"]["properties"]["options"]["properties"]
        out[backend] = {name: spec["type"] for name, spec in props.items()}
    return out


def _unit_name(kind: str | None) -> str:
    """A field name whose suffix declares ``kind`` (for :meth:`_Converter.value`)."""
    suffix = {"length": "_m", "duration": "_s", "speed": "_mps", "acceleration": "_mps2"}
    return "value" + suffix[kind] if kind else "value"


def _phrase(tp: Any, name: str) -> str:
    kind = kind_of_field(name)
    if kind is not None:
        return describe(kind)
    return {float: "a number", int: "an integer", bool: "true or false", str: "a string"}.get(tp, "a value")


def _show(value: Any) -> str:
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, bool):
        return str(value).lower()
    if value is None:
        return "null"
    if isinstance(value, int | float):
        return f"{type_name(value)} {value!r}"
    return type_name(value)


def to_document(s: config.Scenario, *, speed_units: bool = False) -> dict[str, Any]:
    """The scenario as a YAML-ready document in SI numbers (inverse of loading).

    ``speed_units``: write each speed as a string with its unit, ``"29.0576 m/s"`` (the same number), as a
    file meant to be read again should (a bare number in a speed field draws a :class:`ScenarioWarning`);
    the hashes of scenarios are of the plain document.
    """
    doc = _dump(s, speed_units)
    doc["cooperation"] = {p.name: _dump(p, speed_units) for p in s.cooperation}
    doc["lane_changes"] = [
        {"target_lane": lc.target_lane, "chdvs": {c.role: _dump(c, speed_units) for c in lc.chdvs}}
        for lc in s.lane_changes
    ]
    doc["solver"] = {"backend": s.solver.backend, "options": dict(s.solver.options)}
    if s.sweep is not None:
        sw = s.sweep

        def at(path: str, value: Any) -> Any:
            try:
                speed = speed_units and field_info(path).kind == "speed"
            except FieldPathError:
                speed = False
            return _with_unit(value) if speed else value

        doc["sweep"] = {
            "samples": sw.samples,
            "seed": sw.seed,
            "grid": {a.field: [at(a.field, v) for v in a.values] for a in sw.axes},
            "variants": [
                {"name": v.name, "set": {o.path: at(o.path, o.value) for o in v.overrides}} for v in sw.variants
            ],
            "report": list(sw.report),
        }
    return doc


def _with_unit(value: Any) -> Any:
    """A speed in m/s as the string that loads back to the same float."""
    return f"{value!r} m/s" if isinstance(value, float) and math.isfinite(value) else value


def _dump(obj: Any, speed_units: bool = False) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, f in public_fields(type(obj)).items():
        value = getattr(obj, f.name)
        if value is None and f.default is None:  # null where the default is not: written, so it loads back
            continue
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            out[key] = _dump(value, speed_units)
        elif not isinstance(value, tuple):
            out[key] = _with_unit(value) if speed_units and kind_of_field(f.name) == "speed" else value
    return out
