"""Expansion of a sweep into samples: pure, no files.

A sweep (:class:`cavlc.core.config.Sweep`) over a base scenario is the Cartesian
product of its grid axes, times its variants, times ``samples`` Monte Carlo
samples. Each sample is a :class:`SampleSpec`: its coordinates, a stable
string ID and its own seed, so that any single sample can be re-run alone
(:func:`sample_scenario`).

Order: the global ``index`` runs over cells in row-major order of the axes
(the last axis fastest), then variants, then samples:
``index = (cell_flat * n_variants + variant) * samples + sample``.

Seeds: ``SeedSequence(entropy=sweep.seed, spawn_key=(*cell, sample))``
(paired variants, the default: a cell's variants share each sample's initial
states) or ``spawn_key=(*cell, variant, sample)`` (``sweep.paired_variants:
false``) gives 64 random bits, of which the top 63 are the sample's
``traffic.seed`` (non-negative, fits a signed 64-bit column). Seeds depend
only on the sweep's seed and the sample's coordinates, not on the order of
execution or on the number of workers.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import re
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from cavlc.core.config import Scenario, Sweep
from cavlc.errors import CavlcError
from cavlc.scenario.fields import set_path

_ID = re.compile(r"^(?:c(?P<cell>\d+(?:-\d+)*)\.)?v(?P<variant>\d+)\.s(?P<sample>\d+)$")


class SweepError(CavlcError):
    """A sweep that cannot be expanded or run as asked (bad input: exit code 2)."""


@dataclass(frozen=True)
class SampleSpec:
    """One sample of a sweep: where it sits and how it is seeded."""

    index: int  # global index, see the module docstring
    id: str  # e.g. "c3-5.v1.s07"
    cell: tuple[int, ...]  # index along each grid axis
    axis_values: tuple[float, ...]  # the cell's values, SI, one per axis
    variant_index: int
    variant: str
    sample: int
    seed: int  # traffic.seed of this sample


@dataclass(frozen=True)
class SweepPlan:
    """The whole expansion of a sweep; specs are generated, not stored."""

    base: Scenario  # the sweep's scenario (with its ``sweep`` section)
    sweep: Sweep
    axis_fields: tuple[str, ...]
    shape: tuple[int, ...]  # number of values per axis

    @property
    def n_cells(self) -> int:
        return math.prod(self.shape)

    @property
    def n_variants(self) -> int:
        return len(self.sweep.variants)

    @property
    def n_samples(self) -> int:
        return self.n_cells * self.n_variants * self.sweep.samples

    def specs(self) -> Iterator[SampleSpec]:
        """Every sample, in index order."""
        for flat, cell in enumerate(itertools.product(*(range(n) for n in self.shape))):
            for v in range(self.n_variants):
                for s in range(self.sweep.samples):
                    yield self._spec(flat, cell, v, s)

    def spec(self, index: int) -> SampleSpec:
        """The sample at global ``index``."""
        if not 0 <= index < self.n_samples:
            raise SweepError(f"expected a sample index from 0 to {self.n_samples - 1}, found {index}")
        rest, s = divmod(index, self.sweep.samples)
        flat, v = divmod(rest, self.n_variants)
        cell = tuple(int(i) for i in np.unravel_index(flat, self.shape)) if self.shape else ()
        return self._spec(flat, cell, v, s)

    def spec_by_id(self, sample_id: str) -> SampleSpec:
        """The sample named ``sample_id`` (see :func:`sample_id`)."""
        m = _ID.match(sample_id.strip())
        if m is None:
            raise SweepError(f"expected a sample ID like {self._example()}, found {sample_id!r}")
        cell = tuple(int(x) for x in m["cell"].split("-")) if m["cell"] else ()
        v, s = int(m["variant"]), int(m["sample"])
        inside = (
            len(cell) == len(self.shape)
            and all(0 <= i < n for i, n in zip(cell, self.shape, strict=True))
            and 0 <= v < self.n_variants
            and 0 <= s < self.sweep.samples
        )
        if not inside:
            raise SweepError(
                f"expected a sample ID of this sweep (grid {'x'.join(map(str, self.shape)) or '1'}, "
                f"{self.n_variants} variant(s), {self.sweep.samples} sample(s), e.g. {self._example()}), "
                f"found {sample_id!r}"
            )
        flat = int(np.ravel_multi_index(cell, self.shape)) if self.shape else 0
        return self._spec(flat, cell, v, s)

    def _example(self) -> str:
        return sample_id(tuple(0 for _ in self.shape), 0, 0, self.sweep.samples)

    def _spec(self, flat: int, cell: tuple[int, ...], v: int, s: int) -> SampleSpec:
        sw = self.sweep
        return SampleSpec(
            index=(flat * self.n_variants + v) * sw.samples + s,
            id=sample_id(cell, v, s, sw.samples),
            cell=cell,
            axis_values=tuple(a.values[i] for a, i in zip(sw.axes, cell, strict=True)),
            variant_index=v,
            variant=sw.variants[v].name,
            sample=s,
            seed=sample_seed(sw.seed, cell, v if not sw.paired_variants else None, s),
        )


def sample_id(cell: tuple[int, ...], variant: int, sample: int, samples: int) -> str:
    """``c3-5.v1.s07``: cell indices, variant index, sample index (zero-padded to the sweep's width)."""
    width = max(2, len(str(samples - 1)))
    head = f"c{'-'.join(str(i) for i in cell)}." if cell else ""
    return f"{head}v{variant}.s{sample:0{width}d}"


def sample_seed(sweep_seed: int, cell: tuple[int, ...], variant: int | None, sample: int) -> int:
    """The sample's ``traffic.seed``: 63 bits of ``SeedSequence(sweep_seed, spawn_key=(*cell, sample))``
    for paired variants (``variant=None``: every variant of a cell draws the same initial states
    for a sample index), else of ``SeedSequence(sweep_seed, spawn_key=(*cell, variant, sample))``."""
    key = (*cell, sample) if variant is None else (*cell, variant, sample)
    ss = np.random.SeedSequence(entropy=sweep_seed, spawn_key=key)
    return int(ss.generate_state(1, np.uint64)[0]) >> 1


def plan_sweep(scenario: Scenario) -> SweepPlan:
    """The plan of a sweep scenario; :class:`SweepError` if it has no ``sweep`` section."""
    if scenario.sweep is None:
        raise SweepError(
            f"scenario {scenario.name!r}: expected a sweep (a file with a 'sweep' section), "
            "found a single scenario; run it with 'cavlc run'"
        )
    sw = scenario.sweep
    _check_runs(scenario)
    return SweepPlan(
        base=scenario,
        sweep=sw,
        axis_fields=tuple(a.field for a in sw.axes),
        shape=tuple(len(a.values) for a in sw.axes),
    )


def _check_runs(scenario: Scenario) -> None:
    """Every run of the sweep must be one the loader would accept (a sweep built in Python, from
    ``with_reduced_grid`` or ``dataclasses.replace``, has not been through it): the rules and the bounds,
    of the base, of each variant and of each grid value (:func:`cavlc.scenario.checks.sweep_cell_problems`),
    and the size of the sweep; :class:`SweepError` names the first problems."""
    from cavlc.scenario.bounds import size_problems
    from cavlc.scenario.checks import cell_problems, sweep_cell_problems
    from cavlc.scenario.yamlsource import display_path

    problems = [f"{field}: expected {expected}, found {found}" for field, expected, found in cell_problems(scenario)]
    problems += [
        f"{display_path(p)}: expected {e}, found {f}" for p, e, f in size_problems(scenario) if p == ("sweep",)
    ]
    problems += [
        f"{display_path(where)}: expected {expected}, found {found}" + (f" ({what})" if what else "")
        for where, expected, found, what in sweep_cell_problems(scenario)
    ]
    if problems:
        more = f" (and {len(problems) - 3} more)" if len(problems) > 3 else ""
        raise SweepError(f"sweep {scenario.name!r}: runs the model cannot run: {'; '.join(problems[:3])}{more}")


def sample_scenario(plan: SweepPlan, spec: SampleSpec) -> Scenario:
    """The scenario one sample runs: the base, with the cell's axis values, the
    variant's overrides and the sample's seed; without the ``sweep`` section."""
    s = dataclasses.replace(plan.base, sweep=None)
    for axis, value in zip(plan.sweep.axes, spec.axis_values, strict=True):
        s, _ = set_path(s, axis.field, value)
    for o in plan.sweep.variants[spec.variant_index].overrides:
        s, _ = set_path(s, o.path, o.value)
    return dataclasses.replace(s, traffic=dataclasses.replace(s.traffic, seed=spec.seed))


def with_reduced_grid(scenario: Scenario, *, values: dict[str, tuple[float, ...]], samples: int) -> Scenario:
    """A copy of a sweep scenario with some axes' values replaced and another sample count."""
    if scenario.sweep is None:
        raise SweepError(f"scenario {scenario.name!r}: expected a sweep, found a single scenario")
    axes = tuple(dataclasses.replace(a, values=values.get(a.field, a.values)) for a in scenario.sweep.axes)
    return dataclasses.replace(scenario, sweep=dataclasses.replace(scenario.sweep, axes=axes, samples=samples))
