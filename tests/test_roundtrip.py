"""load -> to_document -> YAML -> load gives the same scenario; schema defaults equal the code's."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import pytest
import yaml
from jsonschema import Draft202012Validator

from cavlc.core import config
from cavlc.scenario import load_scenario, load_source, to_document
from cavlc.scenario.fields import public_fields
from cavlc.scenario.schema import schema
from cavlc.scenario.units import kind_of_field, to_si
from cavlc.scenario.yamlsource import dump_yaml, parse_source

#: Documents here are written in SI numbers (to_document), bare speeds included: the warning a user
#: gets for a bare speed (tests/test_cli_honesty.py) is not what these tests are about.
pytestmark = pytest.mark.filterwarnings("ignore::cavlc.errors.ScenarioWarning")

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = sorted((ROOT / "scenarios").glob("*.yaml"))


def validator() -> Draft202012Validator:
    return Draft202012Validator(schema())


def reload(document: dict[str, Any], name: str) -> config.Scenario:
    text = dump_yaml(document)
    return load_source(parse_source(text.encode(), name))


@pytest.mark.parametrize("path", SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_round_trip_gives_an_equal_scenario(path: Path) -> None:
    first = load_scenario(path)
    document = to_document(first)
    second = reload(document, str(path))
    assert second == first
    # and a second trip changes nothing more
    assert to_document(second) == document


@pytest.mark.parametrize("path", SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_dumped_document_is_schema_valid(path: Path) -> None:
    document = to_document(load_scenario(path))
    errors = [f"{list(e.absolute_path)}: {e.message}" for e in validator().iter_errors(document)]
    assert not errors


def test_dumped_document_is_in_si_numbers() -> None:
    document = to_document(load_scenario(ROOT / "scenarios" / "single.yaml"))
    assert document["traffic"]["speed_mean"] == pytest.approx(29.0576)
    assert document["traffic"]["speed_std"] == pytest.approx(1.34112)
    assert document["name"] == "single"


def test_round_trip_keeps_every_optional_value() -> None:
    text = """
name: everything
road: {lanes: 4, lane_width: 12 ft}
timing: {step: 100 ms, prediction_horizon: 7, control_horizon: 6, max_wait: 3 s, max_time: 1 min}
cav: {id: ego, lane: 1, speed: 60 mph, offset: -2 m}
controller: {tcav_accel: 0.2 g, abort_on_infeasible: false}
solver: {backend: osqp, options: {eps_abs: 1.0e-6, max_iter: 4000, polish: true}}
cooperation:
  polite: {velocity: soft, d_max: -3 m/s^2, a_max: 2, slack_weight: 5}
  inactive: {a_max: 1}
traffic: {seed: 3, headway: {policy: constant, standstill: 5 m}}
lane_changes:
  - target_lane: 2
    chdvs:
      FHDV2: {id: a, position: -40 m, speed: 28 m/s}
      FHDV1: {id: b, cooperation: polite, position: -15 m}
      PHDV1: {id: c, cooperation: active, position: 15 m}
      PHDV2: {id: d, position: 40 m, speed: 100 km/h}
  - target_lane: 3
sweep:
  samples: 3
  seed: 9
  grid:
    traffic.speed_mean: [50 mph, 60 mph]
    timing.prediction_horizon: {from: 7, to: 11, num: 3}  # every value above control_horizon (6)
  variants:
    - name: a
      set: {lane_changes.*.chdvs.*.cooperation: polite, traffic.seed: 4, controller.abort_on_infeasible: true}
    - name: b
  report: [completed, total_time]
"""
    first = load_source(parse_source(text.encode(), "everything.yaml"))
    assert first.cav.speed_mps == pytest.approx(26.8224)
    assert first.solver.options_dict() == {"eps_abs": 1e-6, "max_iter": 4000, "polish": True}
    assert first.profile("inactive").a_max_mps2 == 1.0
    assert first.profile("inactive").velocity == "soft"  # the rest of the builtin kept
    assert first.sweep is not None and first.sweep.axes[1].values == (7.0, 9.0, 11.0)
    document = to_document(first)
    assert not list(validator().iter_errors(document))
    assert reload(document, "everything.yaml") == first


# --------------------------------------------------------------------------- defaults

#: Schema section -> dataclass holding its defaults.
SECTIONS: dict[str, type] = {
    "road": config.Road,
    "timing": config.Timing,
    "vehicle": config.VehicleGeometry,
    "limits": config.Limits,
    "safety": config.Safety,
    "weights": config.Weights,
    "traffic": config.Traffic,
    "cav": config.CavStart,
    "controller": config.Controller,
    "solver": config.SolverConfig,
}


def _resolve(sub: dict[str, Any]) -> dict[str, Any]:
    ref = sub.get("$ref")
    if ref:
        return {**schema()["$defs"][ref.split("/")[-1]], **{k: v for k, v in sub.items() if k != "$ref"}}
    return sub


def _schema_default_in_si(spec: dict[str, Any], field_name: str) -> Any:
    default = spec["default"]
    kind = kind_of_field(field_name)
    if kind is not None and default is not None:
        return to_si(kind, default)
    return default


def _compare_section(props: dict[str, Any], cls: type, where: str) -> list[str]:
    problems = []
    instance = cls()
    fields_ = public_fields(cls)
    assert set(props) == set(fields_), (where, sorted(props), sorted(fields_))
    for key, f in fields_.items():
        spec = _resolve(props[key])
        value = getattr(instance, f.name)
        if dataclasses.is_dataclass(value):
            problems += _compare_section(spec["properties"], type(value), f"{where}.{key}")
            continue
        if "default" not in spec:
            problems.append(f"{where}.{key}: no default in the schema (code: {value!r})")
            continue
        want = _schema_default_in_si(spec, f.name)
        if isinstance(value, tuple):  # solver options: sorted pairs <-> mapping
            value = dict(value)
        if want != value or type(want) is bool is not type(value):
            problems.append(f"{where}.{key}: schema {want!r}, code {value!r}")
    return problems


def test_schema_defaults_equal_the_dataclass_defaults() -> None:
    props = schema()["properties"]
    problems: list[str] = []
    for section, cls in SECTIONS.items():
        problems += _compare_section(props[section]["properties"], cls, section)
    assert not problems, "\n".join(problems)


def test_profile_and_chdv_defaults() -> None:
    defs = schema()["$defs"]
    active = config.CooperationProfile(name="active")
    for key in ("d_max", "a_max", "slack_weight"):
        f = public_fields(config.CooperationProfile)[key]
        assert _schema_default_in_si(defs["profile"]["properties"][key], f.name) == getattr(active, f.name)
    chdv = defs["chdv"]["properties"]
    assert chdv["cooperation"]["default"] == config.Chdv(role="FHDV1", id="x").cooperation


def test_sweep_defaults() -> None:
    props = schema()["properties"]["sweep"]["properties"]
    sweep = config.Sweep()
    assert props["samples"]["default"] == sweep.samples
    assert props["seed"]["default"] == sweep.seed
    assert props["grid"]["default"] == {} and sweep.axes == ()
    assert props["report"]["items"]["enum"] == list(config.OUTCOMES) == list(sweep.report)


def test_minimal_scenario_takes_every_default() -> None:
    scenario = load_source(parse_source(b"lane_changes: [{target_lane: 1}]\n", "minimal.yaml"))
    expected = config.Scenario(
        name="minimal",
        lane_changes=(
            config.LaneChange(
                target_lane=1,
                chdvs=tuple(config.Chdv(role=role, id=f"lc0.{role}") for role in config.ROLES),
            ),
        ),
    )
    assert scenario == expected
    for section, cls in SECTIONS.items():
        assert getattr(scenario, section) == cls()
    assert scenario.cooperation == config.builtin_profiles()
    assert scenario.sweep is None
    assert scenario.description == schema()["properties"]["description"]["default"]


def test_empty_sweep_takes_sweep_defaults() -> None:
    scenario = load_source(parse_source(b"lane_changes: [{target_lane: 1}]\nsweep: {}\n", "s.yaml"))
    assert scenario.sweep == config.Sweep()


# --------------------------------------------------------------------------- known problems


def test_dump_round_trip_of_number_like_names() -> None:
    """cavlc's dumper quotes strings that YAML 1.2 would read as numbers (yaml.safe_dump does not)."""
    text = 'lane_changes: [{target_lane: 1}]\nsweep:\n  variants: [{name: "1e3"}, {name: "0o17"}, {name: "null"}]\n'
    first = load_source(parse_source(text.encode(), "numbers.yaml"))
    assert reload(to_document(first), "numbers.yaml") == first
    plain = yaml.safe_dump(to_document(first), sort_keys=False)
    assert "name: 1e3" in plain  # the trap this guards against


def test_profiles_not_given_follow_the_limits_and_slack_weight() -> None:
    """Narrowed limits narrow the built-in profiles (active: the full range, inactive: the calibrated
    range inside the limits)."""
    from cavlc.core.config import INACTIVE_RANGE_MPS2

    text = "name: x\nlimits:\n  d_max: -0.1 m/s^2\nweights: {P: 7}\ncooperation: {inactive: {a_max: 0.2}}\n"
    text += "lane_changes: [{target_lane: 1}]\n"
    s = load_source(parse_source(text.encode(), "limits.yaml"))
    assert INACTIVE_RANGE_MPS2 > 0.1
    assert s.profile("active").d_max_mps2 == -0.1 and s.profile("active").a_max_mps2 == 5.08
    assert s.profile("inactive").d_max_mps2 == -0.1 and s.profile("inactive").a_max_mps2 == 0.2
    assert {p.slack_weight for p in s.cooperation} == {7.0}


def test_explicit_profile_outside_the_limits_points_at_the_profile() -> None:
    from cavlc.errors import ScenarioError

    text = "name: x\nlimits:\n  d_max: -4 m/s^2\ncooperation:\n  active: {d_max: -5 m/s^2}\n"
    text += "lane_changes: [{target_lane: 1}]\n"
    with pytest.raises(ScenarioError) as info:
        load_source(parse_source(text.encode(), "limits.yaml"))
    assert [(d.line, d.path) for d in info.value.diagnostics] == [(5, "cooperation.active")]
