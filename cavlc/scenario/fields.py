"""Addressing scenario fields by their YAML path, on the dataclasses.

Pure: works on :mod:`cavlc.core.config` objects only. A path is dotted YAML keys,
``traffic.speed_mean`` or ``lane_changes.0.chdvs.FHDV1.cooperation``
Each part may be a glob pattern
(``*``, ``?``, ``[...]``) matching list indices and mapping keys:
``lane_changes.*.chdvs.FHDV?.cooperation``.

Sweeps use this to check that a grid axis names a numeric field and to
apply a variant's overrides to the base scenario; :func:`get_path` reads
the fields a path names (the command line uses it to tell when a preset
changes a field that ``--set`` set).
"""

from __future__ import annotations

import dataclasses
import re
import types
import typing
from collections.abc import Callable
from dataclasses import dataclass
from fnmatch import fnmatchcase
from functools import cache
from typing import Any, Literal, Union, get_args, get_origin

from cavlc.core import config
from cavlc.scenario.units import UnitError, kind_of_field, to_si

#: Tuple fields that YAML writes as a mapping, keyed by this field of the items.
KEYED: dict[tuple[type, str], str] = {
    (config.Scenario, "cooperation"): "name",
    (config.LaneChange, "chdvs"): "role",
}
#: Fields that are not addressable by path (set by their container).
HIDDEN: frozenset[tuple[type, str]] = frozenset({(config.CooperationProfile, "name"), (config.Chdv, "role")})


class FieldValueError(ValueError):
    """A value that the field a path names cannot hold (its type, its unit); ``str()`` says what was
    expected and what was found."""


class FieldPathError(KeyError):
    """A path that names no field; ``str()`` says why."""

    def __str__(self) -> str:
        return str(self.args[0])


def yaml_key(f: dataclasses.Field[Any]) -> str:
    """The YAML key of a dataclass field (see :mod:`cavlc.core.config`)."""
    if "key" in f.metadata:
        return str(f.metadata["key"])
    kind = kind_of_field(f.name)
    if kind is None:
        return f.name
    return re.sub(r"_(mps3|mps2|mps|m|s)$", "", f.name)


@cache
def hints(cls: Any) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def public_fields(cls: type) -> dict[str, dataclasses.Field[Any]]:
    """YAML key -> field, for the fields a user may write."""
    return {yaml_key(f): f for f in dataclasses.fields(cls) if (cls, f.name) not in HIDDEN}


def split_path(path: str) -> list[str]:
    """``lane_changes.0.chdvs`` -> ``["lane_changes", "0", "chdvs"]``.

    Brackets are glob character classes (``FHDV[12]``), not indices.
    """
    return path.split(".")


def strip_optional(tp: Any) -> tuple[Any, bool]:
    """``X | None`` -> ``(X, True)``."""
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(get_args(tp)) == 2:
            return args[0], True
    return tp, False


@dataclass(frozen=True)
class FieldInfo:
    """What a leaf field holds: ``type`` is one of float, int, str, bool."""

    path: str
    type: type
    kind: str | None  # quantity kind for floats with a unit
    optional: bool
    choices: tuple[str, ...] = ()

    @property
    def numeric(self) -> bool:
        return self.type in (int, float)


def field_info(path: str) -> FieldInfo:
    """Resolve ``path`` on the Scenario type; raises :class:`FieldPathError`."""
    parts = split_path(path)
    if parts[0] in ("sweep", "name", "description"):
        raise FieldPathError(f"{parts[0]!r} cannot be swept or overridden")
    cls: Any = config.Scenario
    done: list[str] = []
    i = 0
    while i < len(parts):
        part = parts[i]
        fields_ = public_fields(cls)
        matches = [k for k in fields_ if fnmatchcase(k, part)]
        if not matches:
            where = ".".join(done) or "the scenario"
            raise FieldPathError(f"{part!r} is not a field of {where} (fields: {', '.join(fields_)})")
        if len({_leaf_type(cls, fields_[m]) for m in matches}) > 1:
            raise FieldPathError(f"{part!r} matches fields of different types: {', '.join(matches)}")
        f = fields_[matches[0]]
        tp, optional = strip_optional(hints(cls)[f.name])
        done.append(part)
        i += 1
        if get_origin(tp) is tuple and dataclasses.is_dataclass(get_args(tp)[0]):
            if i >= len(parts):
                raise FieldPathError(f"{'.'.join(done)} is a collection; name an item and a field in it")
            done.append(parts[i])
            i += 1
            cls = get_args(tp)[0]
            continue
        if dataclasses.is_dataclass(tp):
            cls = tp
            continue
        if i < len(parts):
            raise FieldPathError(f"{'.'.join(done)} is a value, it has no field {parts[i]!r}")
        return _leaf(path, tp, optional, f.name)
    raise FieldPathError(f"{path} is a group of fields, not a value")


def _leaf_type(cls: type, f: dataclasses.Field[Any]) -> Any:
    return strip_optional(hints(cls)[f.name])[0]


def _leaf(path: str, tp: Any, optional: bool, name: str) -> FieldInfo:
    if get_origin(tp) is Literal:
        return FieldInfo(path, str, None, optional, tuple(str(a) for a in get_args(tp)))
    if tp in (int, float, str, bool):
        return FieldInfo(path, tp, kind_of_field(name) if tp is float else None, optional)
    raise FieldPathError(f"{path} is not a single value")


def set_path(obj: Any, path: str, value: Any) -> tuple[Any, int]:
    """A copy of ``obj`` with every field matching ``path`` set to ``value``.

    Returns the new object and the number of fields set (0: the path matched
    nothing in this scenario, for example ``lane_changes.3`` of a two-change
    sequence). ``value`` is of the field's type; a quantity may be given with
    its unit (``"75 mph"``), converted to SI as the file's would be. A value
    of the wrong type or unit raises :class:`FieldValueError` at once.
    """
    try:
        return _set(obj, split_path(path), value)
    except FieldValueError as exc:
        raise FieldValueError(f"{path}: {exc}") from None


def _set(obj: Any, parts: list[str], value: Any) -> tuple[Any, int]:
    return _walk(obj, parts, lambda cls, f, _current: _checked(cls, f, value))


def _walk(obj: Any, parts: list[str], visit: Callable[[Any, dataclasses.Field[Any], Any], Any]) -> tuple[Any, int]:
    """A copy of ``obj`` with every field matching ``parts`` replaced by ``visit(cls, field, current)``, and
    how many matched (the one matching of :func:`set_path` and :func:`get_path`)."""
    cls: Any = type(obj)
    changes: dict[str, Any] = {}
    total = 0
    for key, f in public_fields(cls).items():
        if not fnmatchcase(key, parts[0]):
            continue
        current = getattr(obj, f.name)
        rest = parts[1:]
        if not rest:
            changes[f.name] = visit(cls, f, current)
            total += 1
            continue
        tp, _ = strip_optional(hints(cls)[f.name])
        if get_origin(tp) is tuple and dataclasses.is_dataclass(get_args(tp)[0]):
            key_field = KEYED.get((cls, f.name))
            items = list(current)
            for index, item in enumerate(items):
                label = str(getattr(item, key_field)) if key_field else str(index)
                if fnmatchcase(label, rest[0]) and len(rest) > 1:
                    items[index], n = _walk(item, rest[1:], visit)
                    total += n
            changes[f.name] = tuple(items)
        elif dataclasses.is_dataclass(current):
            changes[f.name], n = _walk(current, rest, visit)
            total += n
    return (dataclasses.replace(obj, **changes) if changes else obj), total


def _checked(cls: Any, f: dataclasses.Field[Any], value: Any) -> Any:
    """``value`` as field ``f`` of ``cls`` holds it: a quantity in SI (from a number, or a string with its
    unit), a scalar of the field's type; other values (a whole section) as they are."""
    tp, optional = strip_optional(hints(cls)[f.name])
    if value is None:
        if optional:
            return None
        raise FieldValueError("expected a value, found null")
    if tp is float:
        kind = kind_of_field(f.name)
        if kind is not None:
            try:
                return to_si(kind, value)
            except UnitError as exc:
                raise FieldValueError(f"expected {exc.expected}, found {exc.found}") from None
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise FieldValueError(f"expected a number, found {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, float) and value.is_integer():  # a grid axis holds its values as floats
            return int(value)
        if isinstance(value, bool) or not isinstance(value, int):
            raise FieldValueError(f"expected an integer, found {value!r}")
        return value
    if tp is bool and not isinstance(value, bool):
        raise FieldValueError(f"expected true or false, found {value!r}")
    if tp is str and not isinstance(value, str):
        raise FieldValueError(f"expected a string, found {value!r}")
    if get_origin(tp) is Literal and value not in get_args(tp):
        choices = ", ".join(repr(a) for a in get_args(tp))
        raise FieldValueError(f"expected one of {choices}, found {value!r}")
    return value


def get_path(obj: Any, path: str) -> list[Any]:
    """The value of every field matching ``path``, matched as :func:`set_path` matches it (so a field
    ``get_path`` finds is one ``set_path`` sets); empty if it matches nothing."""
    found: list[Any] = []

    def visit(_cls: Any, _f: dataclasses.Field[Any], current: Any) -> Any:
        found.append(current)
        return current

    _walk(obj, split_path(path), visit)
    return found
