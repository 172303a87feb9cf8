"""Physical quantities written by people: SI numbers, or strings with a unit.

Pure: no YAML, no files. The accepted units of each kind are also listed in
the JSON Schema (``x-cavlc-units`` of each quantity in ``$defs``); a test
keeps the two lists equal.
"""

from __future__ import annotations

import math
import re

#: Factor to SI of every accepted unit, by kind of quantity.
#: One mile per hour in m/s (exactly: 1609.344 m / 3600 s).
MPS_PER_MPH = 0.44704

UNITS: dict[str, dict[str, float]] = {
    "length": {"m": 1.0, "km": 1000.0, "cm": 0.01, "ft": 0.3048, "mi": 1609.344},
    "speed": {"m/s": 1.0, "km/h": 1 / 3.6, "kph": 1 / 3.6, "mph": MPS_PER_MPH, "ft/s": 0.3048},
    "duration": {"s": 1.0, "ms": 0.001, "min": 60.0, "h": 3600.0},
    "acceleration": {"m/s^2": 1.0, "m/s2": 1.0, "m/s²": 1.0, "ft/s^2": 0.3048, "g": 9.80665},
    "jerk": {"m/s^3": 1.0, "m/s3": 1.0, "m/s³": 1.0, "ft/s^3": 0.3048},
}

#: The SI unit of each kind, as written in messages.
SI_UNIT: dict[str, str] = {"length": "m", "speed": "m/s", "duration": "s", "acceleration": "m/s^2", "jerk": "m/s^3"}

#: Field-name suffix -> kind (see :mod:`cavlc.core.config`).
SUFFIX_KIND: dict[str, str] = {
    "_mps3": "jerk",
    "_mps2": "acceleration",
    "_mps": "speed",
    "_m": "length",
    "_s": "duration",
}

_NUMBER = r"[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][-+]?[0-9]+)?"
_QUANTITY = re.compile(rf"^\s*(?P<num>{_NUMBER})\s*(?P<unit>\S.*?)?\s*$")


class UnitError(ValueError):
    """A quantity could not be read; ``expected`` says what the field takes."""

    def __init__(self, expected: str, found: str) -> None:
        self.expected = expected
        self.found = found
        super().__init__(f"expected {expected}, found {found}")


def kind_of_field(name: str) -> str | None:
    """The quantity kind a field name's unit suffix declares, or None."""
    for suffix, kind in SUFFIX_KIND.items():
        if name.endswith(suffix):
            return kind
    return None


def describe(kind: str) -> str:
    """What a field of this kind takes, for error messages."""
    units = ", ".join(UNITS[kind])
    return f"a {kind}: a number in {SI_UNIT[kind]}, or a string with one of the units {units}"


def to_si(kind: str, value: object) -> float:
    """Convert ``value`` (number, or string such as ``"65 mph"``) to SI.

    Raises :class:`UnitError` for a wrong type, a missing or unknown unit, or
    a non-finite number.
    """
    if isinstance(value, bool):
        raise UnitError(describe(kind), f"the boolean {str(value).lower()}")
    if isinstance(value, int | float):
        try:
            number = float(value)
        except OverflowError:  # an integer beyond the largest float
            raise UnitError(describe(kind), f"an integer of {len(str(abs(value)))} digits") from None
        if not math.isfinite(number):
            raise UnitError(describe(kind), repr(value))
        return number + 0.0  # -0.0 is 0.0 (numpy's random draws refuse a scale of -0.0)
    if not isinstance(value, str):
        raise UnitError(describe(kind), type_name(value))
    match = _QUANTITY.match(value)
    if match is None:
        raise UnitError(describe(kind), repr(value))
    unit = match.group("unit")
    if unit is None:
        raise UnitError(describe(kind), f"{value!r} (a number without a unit; write it as a number)")
    factor = UNITS[kind].get(unit)
    if factor is None:
        raise UnitError(describe(kind), f"{value!r} (unit {unit!r} is not a {kind} unit)")
    number = float(match.group("num")) * factor
    if not math.isfinite(number):
        raise UnitError(describe(kind), f"{value!r} (beyond the largest number, about 1.8e308 in SI)")
    return number + 0.0


def type_name(value: object) -> str:
    """A reader's name for the type of a parsed YAML value."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int):
        return "an integer"
    if isinstance(value, float):
        return "a number"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list):
        return "a list"
    if isinstance(value, dict):
        return "a mapping"
    return type(value).__name__
