"""Units: conversions, spellings, errors, and the schema's unit lists."""

from __future__ import annotations

import math
import re

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cavlc.errors import ScenarioError
from cavlc.scenario import load_source
from cavlc.scenario.schema import schema
from cavlc.scenario.units import SI_UNIT, SUFFIX_KIND, UNITS, UnitError, describe, kind_of_field, to_si
from cavlc.scenario.yamlsource import parse_source

KINDS = ("length", "speed", "duration", "acceleration", "jerk")


@pytest.mark.parametrize(
    ("kind", "text", "si"),
    [
        ("speed", "65 mph", 29.0576),
        ("speed", "100 km/h", 27.777777777777779),
        ("speed", "100 kph", 27.777777777777779),
        ("speed", "10 ft/s", 3.048),
        ("speed", "3 m/s", 3.0),
        ("duration", "200 ms", 0.2),
        ("duration", "2 min", 120.0),
        ("duration", "0.5 h", 1800.0),
        ("duration", "6 s", 6.0),
        ("acceleration", "5.08 m/s^2", 5.08),
        ("acceleration", "5.08 m/s2", 5.08),
        ("acceleration", "5.08 m/s²", 5.08),
        ("acceleration", "1 g", 9.80665),
        ("acceleration", "-0.5 g", -4.903325),
        ("acceleration", "10 ft/s^2", 3.048),
        ("jerk", "2 m/s^3", 2.0),
        ("jerk", "10 ft/s^3", 3.048),
        ("length", "3.7 m", 3.7),
        ("length", "1 mi", 1609.344),
        ("length", "1 km", 1000.0),
        ("length", "370 cm", 3.7),
        ("length", "10 ft", 3.048),
        ("length", "1e3 m", 1000.0),
        ("length", ".5 km", 500.0),
        ("length", "+2 m", 2.0),
    ],
)
def test_known_conversions(kind: str, text: str, si: float) -> None:
    assert to_si(kind, text) == pytest.approx(si, rel=1e-12)


@pytest.mark.parametrize("text", ["65 mph", "65mph", " 65  mph ", "65\tmph", "65.0 mph", "6.5e1 mph"])
def test_spacing_and_number_spellings(text: str) -> None:
    assert to_si("speed", text) == pytest.approx(29.0576)


@pytest.mark.parametrize(("kind", "value"), [("length", 3), ("speed", 29.5), ("duration", 0), ("acceleration", -5.08)])
def test_numbers_are_si(kind: str, value: float) -> None:
    result = to_si(kind, value)
    assert result == value and isinstance(result, float)


@pytest.mark.parametrize(
    ("kind", "value", "in_found"),
    [
        ("length", "65 mph", "'mph' is not a length unit"),
        ("speed", "3.7 m", "'m' is not a speed unit"),
        ("duration", "0.2 kg", "'kg' is not a duration unit"),
        ("duration", "0.2", "a number without a unit"),
        ("speed", "65 mps", "'mps' is not a speed unit"),
        ("speed", "65 MPH", "'MPH' is not a speed unit"),
        ("length", "m", "'m'"),
        ("length", "", "''"),
        ("length", True, "boolean"),
        ("length", None, "null"),
        ("length", [1, "m"], "a list"),
        ("length", float("nan"), "nan"),
        ("length", float("inf"), "inf"),
    ],
)
def test_wrong_values_list_the_kinds_units(kind: str, value: object, in_found: str) -> None:
    with pytest.raises(UnitError) as info:
        to_si(kind, value)
    assert in_found in info.value.found
    assert info.value.expected == describe(kind)
    for unit in UNITS[kind]:
        assert unit in info.value.expected
    assert SI_UNIT[kind] in info.value.expected


def test_wrong_kind_in_a_file_lists_the_fields_units() -> None:
    text = "lane_changes: [{target_lane: 1}]\nroad:\n  lane_width: 65 mph\n"
    with pytest.raises(ScenarioError) as info:
        load_source(parse_source(text.encode(), "w.yaml"))
    (d,) = info.value.diagnostics
    assert (d.line, d.path) == (3, "road.lane_width")
    for unit in UNITS["length"]:
        assert unit in d.expected
    assert "mph" not in d.expected


def test_suffixes_name_the_kinds() -> None:
    assert set(SUFFIX_KIND.values()) == set(KINDS) == set(UNITS) == set(SI_UNIT)
    assert kind_of_field("lane_width_m") == "length"
    assert kind_of_field("speed_mps") == "speed"
    assert kind_of_field("a_max_mps2") == "acceleration"
    assert kind_of_field("comfort_jerk_mps3") == "jerk"
    assert kind_of_field("step_s") == "duration"
    assert kind_of_field("lanes") is None
    assert kind_of_field("seed") is None


def test_si_unit_has_factor_one() -> None:
    for kind in KINDS:
        assert UNITS[kind][SI_UNIT[kind]] == 1.0


@pytest.mark.parametrize("kind", KINDS)
def test_schema_unit_lists_equal_the_code(kind: str) -> None:
    definition = schema()["$defs"][kind]
    assert definition["x-cavlc-units"] == list(UNITS[kind])
    assert definition["x-cavlc-quantity"] == kind


def _string_pattern(kind: str) -> re.Pattern[str]:
    (string,) = [s for s in schema()["$defs"][kind]["anyOf"] if s.get("type") == "string"]
    return re.compile(string["pattern"])


@pytest.mark.parametrize("kind", KINDS)
def test_schema_pattern_accepts_exactly_the_units(kind: str) -> None:
    pattern = _string_pattern(kind)
    for unit in UNITS[kind]:
        for text in (f"1 {unit}", f"1{unit}", f" -2.5e3  {unit} ", f".5 {unit}"):
            assert pattern.search(text), (kind, text)
            to_si(kind, text)  # and the code reads what the schema accepts
    for other in KINDS:
        for unit in UNITS[other]:
            if unit not in UNITS[kind]:
                assert not pattern.search(f"1 {unit}"), (kind, unit)
    for text in ("1", "1 ", "mph", "1 m m", "1,5 m", "1 mps", "1 M", "1 meters", "nan m", "1 x"):
        assert not pattern.search(text), (kind, text)


def test_mps_is_not_a_speed() -> None:
    assert not _string_pattern("speed").search("65 mps")
    with pytest.raises(UnitError):
        to_si("speed", "65 mps")


_finite = st.floats(allow_nan=False, allow_infinity=False, min_value=-1e12, max_value=1e12)


@settings(max_examples=200, deadline=None)
@given(x=_finite, kind=st.sampled_from(KINDS), data=st.data())
def test_property_string_quantity_is_number_times_factor(x: float, kind: str, data: st.DataObject) -> None:
    unit = data.draw(st.sampled_from(list(UNITS[kind])))
    text = f"{x!r} {unit}"
    assert _string_pattern(kind).search(text), text
    assert to_si(kind, text) == pytest.approx(x * UNITS[kind][unit], rel=1e-12, abs=1e-300)


@settings(max_examples=100, deadline=None)
@given(x=st.integers(min_value=-(10**9), max_value=10**9), kind=st.sampled_from(KINDS), data=st.data())
def test_property_integer_quantities(x: int, kind: str, data: st.DataObject) -> None:
    unit = data.draw(st.sampled_from(list(UNITS[kind])))
    assert to_si(kind, f"{x}{unit}") == pytest.approx(x * UNITS[kind][unit])
    assert math.isfinite(to_si(kind, x))
