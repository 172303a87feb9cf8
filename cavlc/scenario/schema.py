"""The scenario JSON Schema: where it lives, and its errors told for people.

``schemas/scenario.schema.json`` in the repository is the single source of
truth; the wheel ships the same file inside the package
(``cavlc/schemas/scenario.schema.json``, see ``pyproject.toml``), beside the shipped
scenarios (``cavlc/scenarios``), so that their modelines resolve there too.
"""

from __future__ import annotations

import difflib
import json
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

from cavlc.errors import Diagnostic
from cavlc.scenario.units import describe, type_name
from cavlc.scenario.yamlsource import Path_, Source

SCHEMA_NAME = "scenario.schema.json"


def schema_path() -> Path:
    """The schema file: inside the installed package (``cavlc/schemas``), else the source checkout's."""
    packaged = resources.files("cavlc") / "schemas" / SCHEMA_NAME
    if packaged.is_file():
        return Path(str(packaged))
    return Path(__file__).resolve().parents[2] / "schemas" / SCHEMA_NAME


def schema_text() -> str:
    return schema_path().read_text(encoding="utf-8")


@cache
def schema() -> dict[str, Any]:
    loaded: dict[str, Any] = json.loads(schema_text())
    return loaded


def _resolve(sub: Any) -> Any:
    """Follow a local ``$ref`` (``#/$defs/name``)."""
    while isinstance(sub, dict) and "$ref" in sub and sub["$ref"].startswith("#/$defs/"):
        extra = {k: v for k, v in sub.items() if k != "$ref"}
        sub = {**schema()["$defs"][sub["$ref"].split("/")[-1]], **extra}
    return sub


def _expected_of(sub: Any) -> str:
    """A reader's phrase for what a subschema accepts."""
    sub = _resolve(sub)
    if not isinstance(sub, dict):
        return "a valid value"
    if "x-cavlc-quantity" in sub:
        return describe(sub["x-cavlc-quantity"])
    if "enum" in sub:
        return "one of " + ", ".join(repr(v) for v in sub["enum"])
    if "anyOf" in sub:
        return " or ".join(_expected_of(s) for s in sub["anyOf"])
    kind = sub.get("type")
    names = {
        "object": "a mapping",
        "array": "a list",
        "string": "a string",
        "number": "a number",
        "integer": "an integer",
        "boolean": "true or false",
        "null": "null",
    }
    if kind == "string" and "pattern" in sub:  # the rule, as the schema states it
        rule = str(sub.get("description") or f"a string matching {sub['pattern']}")
        return rule[:1].lower() + rule[1:].rstrip(".")
    if isinstance(kind, str):
        phrase = names.get(kind, kind)
        if kind == "object" and "required" in sub:
            phrase += " with " + ", ".join(sub["required"])
        return phrase
    return str(sub.get("description", "a valid value"))


def _found(value: Any) -> str:
    if isinstance(value, dict | list):
        return type_name(value)
    if isinstance(value, bool):
        return str(value).lower()
    if value is None:
        return "null"
    return f"{type_name(value)} {value!r}" if not isinstance(value, str) else repr(value)


def did_you_mean(word: str, choices: list[str] | tuple[str, ...]) -> str:
    close = difflib.get_close_matches(word, list(choices), n=1, cutoff=0.6)
    return f"did you mean {close[0]!r}?" if close else ""


def schema_diagnostics(source: Source, data: Any | None = None) -> list[Diagnostic]:
    """Every place where ``data`` (default: the source's) breaks the schema."""
    from jsonschema import Draft202012Validator

    validator = Draft202012Validator(schema())
    instance = source.data if data is None else data
    out: list[Diagnostic] = []
    for error in validator.iter_errors(instance):
        out.extend(_translate(source, error))
    out.sort(key=lambda d: (d.line, d.column, d.path))
    return out


def _translate(source: Source, error: Any) -> list[Diagnostic]:
    path: Path_ = tuple(error.absolute_path)
    sub = error.schema
    value = error.instance
    kind = error.validator
    if kind == "additionalProperties" and error.validator_value is False:
        allowed = list(sub.get("properties", {}))
        unknown = [k for k in value if k not in allowed]
        return [
            source.diagnostic(
                (*path, k),
                "one of the keys " + ", ".join(allowed),
                f"the unknown key {k!r}",
                key=True,
                hint=did_you_mean(k, allowed),
            )
            for k in unknown
        ]
    if kind == "required":
        missing = [k for k in error.validator_value if k not in value]
        return [source.diagnostic(path, f"the key {k!r}", "a mapping without it") for k in missing]
    if kind == "propertyNames":
        bad = [k for k in value if not _name_ok(k, error.validator_value)]
        expected = _resolve(error.validator_value).get("description", "a valid name")
        return [source.diagnostic((*path, k), expected, repr(k), key=True) for k in bad] or [
            source.diagnostic(path, expected, "an invalid name")
        ]
    if kind == "enum":
        choices = [str(c) for c in error.validator_value]
        hint = did_you_mean(value, choices) if isinstance(value, str) else ""
        return [source.diagnostic(path, "one of " + ", ".join(map(repr, choices)), _found(value), hint=hint)]
    if kind in ("type", "anyOf", "oneOf", "pattern"):
        return [source.diagnostic(path, _expected_of(sub), _found(value))]
    if kind in ("minimum", "exclusiveMinimum", "maximum", "exclusiveMaximum"):
        stated = _resolve(sub).get("x-cavlc-bounds") if isinstance(sub, dict) else None
        if stated is not None and kind in ("minimum", "maximum"):  # the field's physical bounds, as the loader says
            unit = f" {stated['unit']}" if "unit" in stated else ""
            expected = f"a value from {stated['min']:g} to {stated['max']:g}{unit}"
            return [source.diagnostic(path, expected, _found(value))]
        op = {"minimum": ">=", "exclusiveMinimum": ">", "maximum": "<=", "exclusiveMaximum": "<"}[kind]
        return [source.diagnostic(path, f"a value {op} {error.validator_value}", _found(value))]
    if kind == "minItems":
        return [source.diagnostic(path, f"at least {error.validator_value} item(s)", f"{len(value)}")]
    if kind == "uniqueItems":
        return [source.diagnostic(path, "no repeated items", "a repeated item")]
    if kind == "minLength":
        return [source.diagnostic(path, "a non-empty string", "an empty string")]
    return [source.diagnostic(path, _expected_of(sub), f"{_found(value)} ({error.message})")]


def _name_ok(name: str, sub: Any) -> bool:
    import re

    pattern = _resolve(sub).get("pattern")
    return pattern is None or re.search(pattern, name) is not None
