"""The readings a reproduction of the paper depends on, and the presets that choose them.

The paper leaves questions open that move its numbers: how long the TCAV may
wait, what "50%" means per lane change of Figure 9, how dense its traffic is,
how a human drives a CHDV, how the far CHDV enters the near one's rows. Each
is a :class:`Reading`: a question, its named choices, the choice the shipped
sweeps make and why (``docs/experiments.md``, "Readings"). A choice is a set
of field settings (SI values, :func:`cavlc.scenario.fields.set_path` paths),
or new variants for a sweep, applied over a sweep as it was loaded: a reading
chosen on the command line wins over the file.

A :class:`Preset` chooses one choice of every reading: ``plausible``, the
defaults, is the reading with traffic that could exist and drivers who behave
like drivers (``docs/model.md`` 3.16-3.20); ``paper-literal`` is the first
release's reading, literal where the paper is explicit and the first
release's calibration where it is not. ``cavlc reproduce --preset`` runs either,
``cavlc reproduce --sensitivity`` moves one reading at a time away from a
preset and reports what each choice does to each headline number.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from cavlc.core.config import Override, Scenario, Variant
from cavlc.experiments.plan import SweepError
from cavlc.scenario.fields import set_path

#: The three sweeps of the reproduction, by the key the report uses.
SWEEP_KEYS = ("fig7", "fig9", "fig10")


@dataclass(frozen=True)
class Choice:
    """One answer to a reading's question: field settings, and (for one sweep) variants that replace its own."""

    name: str
    settings: tuple[tuple[str, float | int | str | bool | None], ...] = ()
    variants: tuple[Variant, ...] | None = None


@dataclass(frozen=True)
class Reading:
    """An open question of the paper, the sweeps it concerns, and its choices (the first is the shipped one)."""

    name: str
    question: str
    sweeps: tuple[str, ...]
    choices: tuple[Choice, ...]
    why: str  # why the shipped sweeps make the choice they make

    def choice(self, name: str) -> Choice:
        for c in self.choices:
            if c.name == name:
                return c
        raise SweepError(
            f"reading {self.name!r}: expected one of {', '.join(repr(c.name) for c in self.choices)}, found {name!r}"
        )


def _fifty(pattern: str) -> tuple[Variant, ...]:
    """Figure 9's four variants, "50%" of a lane change's CHDVs active being ``pattern`` (CHDV role glob)."""
    rest = {"?HDV1": "?HDV2", "FHDV?": "PHDV?", "PHDV?": "FHDV?"}[pattern]
    half = (
        Override(f"lane_changes.*.chdvs.{pattern}.cooperation", "active"),
        Override(f"lane_changes.*.chdvs.{rest}.cooperation", "inactive"),
    )
    return (
        Variant("0/0", (Override("lane_changes.*.chdvs.*.cooperation", "inactive"),)),
        Variant("50/50", half),
        Variant(
            "50/100",
            (
                Override(f"lane_changes.0.chdvs.{pattern}.cooperation", "active"),
                Override(f"lane_changes.0.chdvs.{rest}.cooperation", "inactive"),
                Override("lane_changes.1.chdvs.*.cooperation", "active"),
            ),
        ),
        Variant("100/100", (Override("lane_changes.*.chdvs.*.cooperation", "active"),)),
    )


def _all(path: str, value: float | int | str | bool | None) -> tuple[tuple[str, float | int | str | bool | None], ...]:
    return ((path, value),)


def _inactive_range(r: float) -> tuple[tuple[str, float | int | str | bool | None], ...]:
    """The inactive profile's input range +-``r`` [m/s^2]."""
    return (("cooperation.inactive.a_max", r), ("cooperation.inactive.d_max", -r))


READINGS: tuple[Reading, ...] = (
    Reading(
        "fig7_wait",
        "Figure 7's waiting limit: the text's '2 seconds' or its '20 time steps' (4 s at tau = 0.2 s)?",
        ("fig7",),
        (Choice("20 steps (4 s)", _all("timing.max_wait", 4.0)), Choice("2 s", _all("timing.max_wait", 2.0))),
        "the number of steps is what a simulation counts; '2 seconds' is read as the rounding of a text that "
        "says both (docs/model.md 3.13)",
    ),
    Reading(
        "bilane_wait",
        "Figures 9 and 10's waiting limit per lane change: 'smaller than 6 seconds', or the 2 s / 20 steps "
        "the same section also states?",
        ("fig9", "fig10"),
        (
            Choice("6 s", _all("timing.max_wait", 6.0)),
            Choice("20 steps (4 s)", _all("timing.max_wait", 4.0)),
            Choice("2 s", _all("timing.max_wait", 2.0)),
        ),
        "the text gives 6 s as the limit of Figure 9 ('the CAV waiting time is set to be smaller than 6 seconds'), "
        "after the 2 s it names for emergencies",
    ),
    Reading(
        "fifty_percent",
        "Figure 9's '50%' per lane change: the near pair (FHDV1, PHDV1), or Figure 7's 50% patterns "
        "(both FHDVs, or both PHDVs)?",
        ("fig9",),
        (
            Choice("FHDVs", variants=_fifty("FHDV?")),
            Choice("near pair", variants=_fifty("?HDV1")),
            Choice("PHDVs", variants=_fifty("PHDV?")),
        ),
        "chosen by fit (docs/experiments.md): the text rules out the near pair (with it Figure 9's 50/50 is "
        "Figure 10's 'near' run again, which the paper reports as 0.58 and 0.67) and does not choose between "
        "Figure 7's two 50% patterns; FHDVs gives Figure 9's 50/50 and 50/100 shares, PHDVs does not",
    ),
    Reading(
        "traffic",
        "Initial states: speeds drawn independently of the vehicle ahead, or safe following (3.16)?",
        SWEEP_KEYS,
        (
            Choice("safe following", _all("traffic.generator", "safe_following")),
            Choice("independent", _all("traffic.generator", "independent")),
        ),
        "every same-lane pair can avoid contact by braking (issue 13); independent is the first release's draw, "
        "documented unsafe: it starts samples on collision courses",
    ),
    Reading(
        "headway",
        "Initial headway's time gap T (gap = 3 m + T v; the paper: 'set based on the initial velocity')",
        SWEEP_KEYS,
        (
            Choice("0.5 s", _all("traffic.headway.time_gap", 0.5)),
            Choice("0.075 s (first calibration)", _all("traffic.headway.time_gap", 0.075)),
            Choice("1.0 s", _all("traffic.headway.time_gap", 1.0)),
        ),
        "calibrated inside the plausible band 0.5-2 s: the band's dense edge is the closest to the paper's "
        "feasibility (docs/model.md section 7); 0.075 s is the first release's fit, outside the band",
    ),
    Reading(
        "inactive_range",
        "An inactive CHDV's input range (+-r m/s^2 of advice around cruising; the paper: active ones have "
        "'larger rates')",
        SWEEP_KEYS,
        (
            Choice("0.25", _inactive_range(0.25)),
            Choice("1.156 (first calibration)", _inactive_range(1.15625)),
            Choice("0.1", _inactive_range(0.1)),
            Choice("0.5", _inactive_range(0.5)),
        ),
        "calibrated toward the 0% feasibility (docs/model.md section 7): the lower r, the lower it is, but the "
        "0.35 is out of reach in plausible traffic; 0.25 is a choice, advice an inactive driver still takes",
    ),
    Reading(
        "inactive_compliance",
        "How much of the advice an inactive driver applies, beside his own car-following (3.18)",
        SWEEP_KEYS,
        (
            Choice("1 (all)", _all("cooperation.inactive.compliance", 1.0)),
            Choice("0.5", _all("cooperation.inactive.compliance", 0.5)),
            Choice("0 (none)", _all("cooperation.inactive.compliance", 0.0)),
        ),
        "his partial compliance is his narrow range around cruising (inactive_range); a compliance below 1 "
        "blends in his own car-following, the IDM at the traffic's time gap (docs/model.md 3.18)",
    ),
    Reading(
        "keeps_safe",
        "Does every driver brake for the vehicle ahead whatever the advice (3.18)?",
        SWEEP_KEYS,
        (Choice("yes", _all("cooperation.*.keeps_safe", True)), Choice("no", _all("cooperation.*.keeps_safe", False))),
        "a human driver keeps himself safe (issue 13); 'no' is the first release's: the advice is the input",
    ),
    Reading(
        "reaction_time",
        "How late the drivers' safety layer sees the gap closing (3.18)",
        SWEEP_KEYS,
        (
            Choice("1 s", _all("cooperation.*.reaction_time", 1.0)),
            Choice("0 s", _all("cooperation.*.reaction_time", 0.0)),
        ),
        "a typical driver's brake reaction time in an expected situation is about 1 s (Green 2000: 0.7-1.5 s)",
    ),
    Reading(
        "comfort_jerk",
        "The jerk a driver accepts ('will not accept a certain threshold level of sharp change in speed', 3.19)",
        SWEEP_KEYS,
        (
            Choice("2.5 m/s^3 (ISO 15622)", _all("cooperation.*.comfort_jerk", 2.5)),
            Choice("none", _all("cooperation.*.comfort_jerk", None)),
        ),
        "ISO 15622's limit on an ACC's average jerk, 2.5 m/s^3; none in the first release",
    ),
    Reading(
        "far_rows",
        "The far CHDV in the near CHDVs' secondary-collision rows (eqs. 13-4, 14-4; docs/model.md 3.6)",
        SWEEP_KEYS,
        (
            Choice("planned", _all("controller.far_rows", "planned")),
            Choice("physical", _all("controller.far_rows", "physical")),
            Choice("cooperation", _all("controller.far_rows", "cooperation")),
        ),
        "the far CHDV's own plan is what the near one can count on, and the only reading in which far "
        "cooperation acts (docs/model.md 3.6); physical is the first release's",
    ),
    Reading(
        "tcav_accel",
        "The TCAV's acceleration during a lane change (eq. 3's cap a_max^L, or milder)",
        SWEEP_KEYS,
        (
            Choice("2 m/s^2", _all("controller.tcav_accel", 2.0)),
            Choice("eq. 3 cap", _all("controller.tcav_accel", None)),
            Choice("1 m/s^2", _all("controller.tcav_accel", 1.0)),
        ),
        "ISO 15622's limit on an ACC's acceleration, 2 m/s^2; eq. 3 as printed asks for its cap a_max^L "
        "(3.02 m/s^2) in every lane change, and in a bi-lane change takes the TCAV past 100 mph",
    ),
    Reading(
        "hold_to_fit",
        "May the TCAV start holding its speed where accelerating takes its end point out of the window (3.9)?",
        SWEEP_KEYS,
        (
            Choice("no", _all("controller.hold_to_fit", False)),
            Choice("yes", _all("controller.hold_to_fit", True)),
        ),
        "a merging driver matches his speed to the gap; accelerating at 2 m/s^2 over the 2-3 s of a lane "
        "change gains 4-9 m on the gap, more than the window's half width at 45-50 mph, where the T v gaps "
        "are shortest (no first try there); 'no' is the first release's",
    ),
)


def reading(name: str) -> Reading:
    for r in READINGS:
        if r.name == name:
            return r
    raise SweepError(f"expected a reading among {', '.join(r.name for r in READINGS)}, found {name!r}")


@dataclass(frozen=True)
class Preset:
    name: str
    description: str
    choices: tuple[tuple[str, str], ...]  # (reading, choice), one for every reading

    def choice_of(self, reading_name: str) -> str:
        return dict(self.choices)[reading_name]


PRESETS: tuple[Preset, ...] = (
    Preset(
        "plausible",
        "traffic that could exist and drivers who behave like drivers (the defaults): safe following at "
        "T = 0.5 s, every driver keeps safe after 1 s and accepts 2.5 m/s^3, the far CHDV's plan in the near "
        "rows, the TCAV at 2 m/s^2, inactive drivers take +-0.25 m/s^2 of advice (docs/model.md section 7)",
        tuple((r.name, r.choices[0].name) for r in READINGS),
    ),
    Preset(
        "paper-literal",
        "the first release's reading: the paper where it is explicit, the first calibration where it is not "
        "(independent speeds at T = 0.075 s, the advice is the car's input, eq. 3's TCAV acceleration)",
        (
            ("fig7_wait", "20 steps (4 s)"),
            ("bilane_wait", "6 s"),
            ("fifty_percent", "near pair"),
            ("traffic", "independent"),
            ("headway", "0.075 s (first calibration)"),
            ("inactive_range", "1.156 (first calibration)"),
            ("inactive_compliance", "1 (all)"),
            ("keeps_safe", "no"),
            ("reaction_time", "0 s"),
            ("comfort_jerk", "none"),
            ("far_rows", "physical"),
            ("tcav_accel", "eq. 3 cap"),
            ("hold_to_fit", "no"),
        ),
    ),
)

#: The preset the shipped defaults are (tested).
DEFAULT_PRESET = "plausible"


def preset(name: str) -> Preset:
    for p in PRESETS:
        if p.name == name:
            return p
    raise SweepError(f"expected a preset among {', '.join(p.name for p in PRESETS)}, found {name!r}")


def apply_choice(scenario: Scenario, r: Reading, c: Choice) -> Scenario:
    """``scenario`` with choice ``c`` of reading ``r`` (its settings win over the scenario's own)."""
    for path, value in c.settings:
        scenario, count = set_path(scenario, path, value)
        if count == 0:
            raise SweepError(f"reading {r.name!r}, choice {c.name!r}: {path!r} matches no field of {scenario.name!r}")
    if c.variants is not None:
        if scenario.sweep is None:
            raise SweepError(f"reading {r.name!r}: expected a sweep, found the single scenario {scenario.name!r}")
        scenario = dataclasses.replace(scenario, sweep=dataclasses.replace(scenario.sweep, variants=c.variants))
    return scenario


def apply_readings(scenario: Scenario, sweep_key: str | None, chosen: Mapping[str, str]) -> Scenario:
    """``scenario`` (the reproduction's sweep ``sweep_key``, or ``None``: any scenario, model readings only)
    with the chosen choice of each reading in ``chosen`` that concerns it."""
    for name, choice_name in chosen.items():
        r = reading(name)
        concerns = sweep_key in r.sweeps if sweep_key is not None else r.sweeps == SWEEP_KEYS
        if concerns:
            scenario = apply_choice(scenario, r, r.choice(choice_name))
    return scenario


def parse_readings(items: Iterable[str]) -> dict[str, str]:
    """``NAME=CHOICE`` items (the command line's ``--reading``) as a mapping, each checked."""
    out: dict[str, str] = {}
    for item in items:
        name, sep, choice_name = item.partition("=")
        if not sep:
            raise SweepError(f"expected --reading NAME=CHOICE, found {item!r}")
        reading(name.strip()).choice(choice_name.strip())
        out[name.strip()] = choice_name.strip()
    return out
