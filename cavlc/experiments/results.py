"""A sweep's results directory: identity, streamed Parquet parts, resume, compaction.

Layout of ``DIR``::

    sweep.json            identity of the sweep (hash of its loaded scenario) and its size; provenance
    sweep.yaml            the sweep as it ran (cavlc.experiments.session.write_sweep_file)
    parts/part-NNNNN.parquet   one file per finished batch, written atomically (temp + rename)
    results.parquet       all rows, ordered by sample index (written at the end)

A part either exists whole or not at all, so an interrupted sweep loses at
most the batches in flight; :func:`done_indices` tells a resumed sweep what
to skip. :func:`compact` reads the parts, orders the rows by ``index``
(dropping duplicates, which can only be identical re-runs) and writes
``results.parquet`` with fixed row groups and no timestamps, so that its
table is the same whatever the executor, the batches or the interruptions.

Provenance (:mod:`cavlc.provenance`: versions, git commit, the sweep's hash,
the command line) is in ``sweep.json`` (``provenance``: the latest run's;
``earlier_provenance``: those of the runs a resumed sweep completes) and in
the Parquet schema metadata of every part (the run that wrote it) and of
``results.parquet`` (the run that compacted it), under ``cavlc.provenance``.
It is no part of the identity: a sweep resumes whatever its provenance.

Columns (SI units; null where a value does not apply):

=========================  ==========================================================
``index``                  global sample index (see :mod:`cavlc.experiments.plan`)
``id``                     sample ID, e.g. ``c3-5.v1.s07`` (``cavlc run SWEEP --sample ID``)
``cell``                   index along each grid axis
*axis path*                one column per axis, named by its path (``traffic.speed_mean``), SI
``variant``                variant name; ``variant_index``, ``sample``, ``seed`` (traffic.seed)
``status``                 ``completed``, ``failed`` (never feasible within the wait),
                           ``aborted``, ``not_attempted``, or ``error`` (exception, see ``error``)
``reason``                 why the first unfinished lane change did not complete
``feasible_first_try``     every lane change was feasible at its first check
``feasible_within_wait``   every lane change became feasible within its waiting limit
``completed`` / ``failed`` the whole sequence completed / did not
``lc_*``                   per lane change: status, feasibility, waited [s], duration [s]
``waiting_time_s``         total waiting-adjusting time [s]
``total_time_s``           time from t = 0 to the end of the last lane change [s]; null if not completed
``over_10s_or_failed``     ``total_time_s > 10`` or not completed
``min_center_distance_m``  smallest TCAV-CHDV centre distance over the run [m]
``max_abs_jerk_mps3``      largest CHDV |jerk| [m/s^3]; ``tcav_max_abs_jerk_mps3`` the TCAV's
``max_abs_accel_mps2``     largest |acceleration| a CHDV applied [m/s^2]
``solver_failures``        QPs without a solution (``qp_failed``); also ``qp_solved``,
                           ``relaxations``, ``fallbacks``
``comfort_limited``        CHDV-steps whose driver's comfort limited the advice;
                           ``safety_brakes`` those whose driver braked to keep out of a buffer
``safety_violations``      violations found by :func:`cavlc.core.safety.check_trace`
                           (``overlaps``, ``buffer_contacts``, ``gap_violations`` by kind)
``min_ttc_s``              least time to collision over the run [s] (:func:`cavlc.core.ssm.run_measures`,
                           SUMO's definitions, ``docs/model.md`` 8); null: no pair ever closed in
``min_thw_s``              least time headway, bumper gap over the follower's speed [s]
``max_drac_mps2``          largest deceleration rate to avoid a crash [m/s^2]; 0: no pair closed in
``min_pet_s``              least post-encroachment time at a lane change's merge [s]; null: no merge
``ttc_below_s``            time in which some pair had a TTC below ``safety_measures.ttc`` [s]
                           (steps times tau; 0.0: never); ``thw_below_s`` likewise for the THW
                           (``safety_measures.thw``), ``drac_above_s`` for a DRAC above
                           ``safety_measures.drac``
``pet_below``              lane changes whose merge's PET is below ``safety_measures.pet``
``error``                  the exception text of an error row
=========================  ==========================================================
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from cavlc.core.config import Scenario
from cavlc.errors import output_error
from cavlc.experiments.plan import SweepError, SweepPlan
from cavlc.experiments.worker import Row
from cavlc.outputs.summary import scenario_hash
from cavlc.outputs.tracefile import atomic_write_text, durable_replace
from cavlc.provenance import provenance

FORMAT_VERSION = 1
ROW_GROUP = 4096
_PART = re.compile(r"^part-(\d+)\.parquet$")
#: Key of the provenance (JSON) in the schema metadata of the parts and of ``results.parquet``.
PROVENANCE_KEY = b"cavlc.provenance"
#: Key of a part's seal (JSON: the sweep's hash, its row count and the SHA-256 of its rows) in its metadata.
PART_KEY = b"cavlc.part"


def results_schema(axis_fields: Sequence[str], prov: dict[str, Any] | None = None) -> pa.Schema:
    """The Parquet schema of a sweep's rows (see the module docstring); with ``prov``, a provenance in
    its metadata (``PROVENANCE_KEY``)."""
    i64, f64, s, b = pa.int64(), pa.float64(), pa.string(), pa.bool_()
    fields = [
        ("index", i64),
        ("id", s),
        ("cell", pa.list_(i64)),
        *((name, f64) for name in axis_fields),
        ("variant", s),
        ("variant_index", i64),
        ("sample", i64),
        ("seed", i64),
        ("status", s),
        ("reason", s),
        ("feasible_first_try", b),
        ("feasible_within_wait", b),
        ("completed", b),
        ("failed", b),
        ("lane_changes", i64),
        ("lc_status", pa.list_(s)),
        ("lc_feasible_first_try", pa.list_(b)),
        ("lc_feasible_within_wait", pa.list_(b)),
        ("lc_waited_s", pa.list_(f64)),
        ("lc_duration_s", pa.list_(f64)),
        ("waiting_time_s", f64),
        ("total_time_s", f64),
        ("over_10s_or_failed", b),
        ("sim_time_s", f64),
        ("steps", i64),
        ("min_center_distance_m", f64),
        ("max_abs_jerk_mps3", f64),
        ("tcav_max_abs_jerk_mps3", f64),
        ("max_abs_accel_mps2", f64),
        ("qp_solved", i64),
        ("solver_failures", i64),
        ("relaxations", i64),
        ("fallbacks", i64),
        ("comfort_limited", i64),
        ("safety_brakes", i64),
        ("safety_violations", i64),
        ("overlaps", i64),
        ("buffer_contacts", i64),
        ("gap_violations", i64),
        ("min_ttc_s", f64),
        ("min_thw_s", f64),
        ("max_drac_mps2", f64),
        ("min_pet_s", f64),
        ("ttc_below_s", f64),
        ("thw_below_s", f64),
        ("drac_above_s", f64),
        ("pet_below", i64),
        ("error", s),
    ]
    meta = {b"cavlc.axes": json.dumps(list(axis_fields)).encode()}
    if prov is not None:
        meta[PROVENANCE_KEY] = json.dumps(prov, sort_keys=True).encode()
    return pa.schema([pa.field(n, t) for n, t in fields], metadata=meta)


def rows_to_table(rows: Sequence[Row], schema: pa.Schema) -> pa.Table:
    """Rows (mappings) -> a table of ``schema``; missing keys are null."""
    return pa.Table.from_pylist([dict(r) for r in rows], schema=schema)


# --------------------------------------------------------------------------- identity


#: SHA-256 of the loaded sweep scenario (its SI document, keys sorted): the one scenario hash
#: (:func:`cavlc.outputs.summary.scenario_hash`), named as ``sweep.json`` names it.
sweep_hash = scenario_hash


class ResultsDir:
    """The results directory of one sweep (see the module docstring)."""

    def __init__(self, path: Path, plan: SweepPlan) -> None:
        self.path = path
        self.plan = plan
        self.parts = path / "parts"
        #: what is running this sweep (not part of its identity)
        self.provenance = provenance(sweep_hash(plan.base))
        self.schema = results_schema(plan.axis_fields, self.provenance)
        self.identity = {
            "format": FORMAT_VERSION,
            "sweep": plan.base.name,
            "sweep_hash": sweep_hash(plan.base),
            "samples": plan.n_samples,
            "axes": list(plan.axis_fields),
            "shape": list(plan.shape),
            "variants": [v.name for v in plan.sweep.variants],
        }
        self._next_part = 0
        #: parts a resume found untrusted and removed (their samples run again), with the reason
        self.dropped: list[str] = []

    @property
    def results_file(self) -> Path:
        return self.path / "results.parquet"

    def open(self, *, resume: bool) -> set[int]:
        """Prepare the directory; return the indices already done (empty unless ``resume``).

        A directory holding another sweep's results is an error, and so is one
        holding this sweep's results without ``resume``; a directory that cannot be made or written (a
        file on the way, read-only) is an :class:`~cavlc.errors.OutputError`, one line.
        """
        try:
            return self._open(resume=resume)
        except OSError as exc:
            raise output_error(self.path, exc) from None

    def _open(self, *, resume: bool) -> set[int]:
        meta = self.path / "sweep.json"
        earlier: list[Any] = []
        if meta.exists():
            try:
                found = json.loads(meta.read_text())
            except (OSError, ValueError) as exc:
                raise SweepError(f"{meta}: expected a sweep identity (JSON), found an unreadable file: {exc}") from None
            if not isinstance(found, dict):
                raise SweepError(f"{meta}: expected a sweep identity (a JSON object), found {type(found).__name__}")
            if found.get("sweep_hash") != self.identity["sweep_hash"]:
                raise SweepError(
                    f"{self.path}: expected results of sweep {self.identity['sweep']!r} "
                    f"(hash {str(self.identity['sweep_hash'])[:12]}), found results of sweep "
                    f"{found.get('sweep')!r} (hash {str(found.get('sweep_hash'))[:12]}); "
                    "use another --out directory"
                )
            if not resume and (self._part_files() or self.results_file.exists()):
                raise SweepError(
                    f"{self.path}: expected an empty results directory, found results of this sweep; "
                    "pass --resume to complete them, or use another --out directory"
                )
            if resume and (self._part_files() or self.results_file.exists()):  # the runs whose rows it completes
                earlier = [*found.get("earlier_provenance", [])]
                earlier += [found["provenance"]] if "provenance" in found else []
        elif resume and self._part_files():
            raise SweepError(f"{self.path}: expected sweep.json beside the parts to resume, found none")
        elif not resume and self._part_files():
            raise SweepError(
                f"{self.path}: expected an empty results directory, found parts without sweep.json (of an unknown "
                "sweep); use another --out directory"
            )
        self.parts.mkdir(parents=True, exist_ok=True)
        for stale in (
            *self.parts.glob(".part-*"),
            *self.path.glob(".sweep.json.*"),
            *self.path.glob(".results.parquet.*"),
        ):
            stale.unlink(missing_ok=True)  # a file being written when a run was killed
        record = {**self.identity, "provenance": self.provenance}
        if earlier:
            record["earlier_provenance"] = earlier
        atomic_write_text(meta, json.dumps(record, indent=2) + "\n")
        files = self._trusted_parts() if resume else self._part_files()
        self._next_part = 1 + max((int(_PART.match(f.name)[1]) for f in self._part_files()), default=-1)  # type: ignore[index]
        if not resume:
            return set()
        done: set[int] = set()
        for f in files:
            done.update(pq.read_table(f, columns=["index"]).column("index").to_pylist())
        return done

    def _part_files(self) -> list[Path]:
        if not self.parts.is_dir():
            return []
        return sorted(p for p in self.parts.iterdir() if _PART.match(p.name))

    def write_part(self, rows: Sequence[Row]) -> Path:
        """Write one batch's rows as the next part, sealed (:func:`part_seal`), fsynced and renamed into
        place: a part is whole or absent."""
        from cavlc.outputs.tracefile import atomic_write_bytes

        table = rows_to_table(sorted(rows, key=lambda r: int(r["index"])), self.schema)
        seal = part_seal(table, str(self.identity["sweep_hash"]))
        table = table.replace_schema_metadata({**(self.schema.metadata or {}), PART_KEY: json.dumps(seal).encode()})
        target = self.parts / f"part-{self._next_part:05d}.parquet"
        self._next_part += 1
        sink = pa.BufferOutputStream()
        pq.write_table(table, sink)
        atomic_write_bytes(target, sink.getvalue().to_pybytes())
        return target

    def _trusted_parts(self) -> list[Path]:
        """The parts a resume may keep: each readable, sealed for this sweep, its rows as sealed and its
        indices in the plan. The others (a crash's truncated or empty file, flipped bits, another sweep's
        part) are removed, so that their samples run again; ``self.dropped`` says which and why."""
        kept: list[Path] = []
        for f in self._part_files():
            reason = self._part_problem(f)
            if reason is None:
                kept.append(f)
                continue
            self.dropped.append(f"{f.name}: {reason}")
            f.unlink(missing_ok=True)
        return kept

    def _part_problem(self, path: Path) -> str | None:
        try:
            table = pq.ParquetFile(path).read(use_threads=False)
        except Exception as exc:  # pyarrow raises several types for a damaged file
            return f"unreadable ({type(exc).__name__})"
        raw = (table.schema.metadata or {}).get(PART_KEY)
        if raw is None:
            return "not sealed (written before parts were)"
        try:
            seal = json.loads(raw)
        except ValueError:
            return "its seal is not JSON"
        if not isinstance(seal, dict) or seal.get("sweep_hash") != self.identity["sweep_hash"]:
            return "a part of another sweep"
        try:
            table = table.cast(self.schema)
        except (pa.ArrowInvalid, ValueError):
            return "its columns are not this sweep's"
        if part_seal(table, str(self.identity["sweep_hash"])) != seal:
            return "its rows differ from their seal (damaged)"
        index = table.column("index").to_numpy()
        if len(index) and (index.min() < 0 or index.max() >= self.plan.n_samples):
            return "indices outside the sweep"
        return None

    def compact(self) -> int:
        """Assemble every part into ``results.parquet`` (ordered by index); return its number of rows.

        Streamed: only the parts' ``index`` columns are held whole; the rows
        are read part by part and written one row group (:data:`ROW_GROUP`
        rows) at a time, so memory does not grow with the sweep. The file is
        the one :func:`write_table` writes for the whole table sorted by
        index with duplicates dropped (the first kept, in part order): same
        row groups, same settings, same bytes.
        """
        files = self._part_files()
        indices = [_read_part(f, ["index"]).column("index").to_numpy() for f in files]
        lengths = np.array([len(i) for i in indices], dtype=np.int64)
        index = np.concatenate(indices) if indices else np.zeros(0, dtype=np.int64)
        order = np.argsort(index, kind="stable")  # rows in part order, then by index; ties keep part order
        ranked = index[order]
        first = np.ones(len(ranked), dtype=bool)
        first[1:] = ranked[1:] != ranked[:-1]  # duplicates are identical re-runs of a sample: keep the first
        rows = order[first]  # positions in the concatenation of the parts, in output order
        starts = np.concatenate([[0], np.cumsum(lengths)])
        part_of = np.searchsorted(starts, rows, side="right") - 1
        tmp = self.results_file.with_name(f".{self.results_file.name}.{os.getpid()}.tmp")
        try:
            with pq.ParquetWriter(tmp, self.schema, compression="zstd") as writer:
                if len(rows) == 0:
                    writer.write_table(self.schema.empty_table(), row_group_size=ROW_GROUP)
                loaded: dict[int, pa.Table] = {}  # the parts of the row group being written (one may straddle two)
                for g in range(0, len(rows), ROW_GROUP):
                    group_rows, group_parts = rows[g : g + ROW_GROUP], part_of[g : g + ROW_GROUP]
                    needed = [int(p) for p in np.unique(group_parts)]
                    loaded = {p: loaded[p] if p in loaded else _read_part(files[p], schema=self.schema) for p in needed}
                    base = np.zeros(len(files), dtype=np.int64)  # where each needed part begins in their concatenation
                    base[needed] = np.concatenate([[0], np.cumsum(lengths[needed])[:-1]])
                    chunk = pa.concat_tables([loaded[p] for p in needed])
                    chunk = chunk.take(pa.array(base[group_parts] + group_rows - starts[group_parts]))
                    writer.write_table(chunk.replace_schema_metadata(self.schema.metadata), row_group_size=ROW_GROUP)
            durable_replace(tmp, self.results_file)
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            raise output_error(self.results_file, exc) from None
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        return len(rows)


def _read_part(path: Path, columns: list[str] | None = None, schema: pa.Schema | None = None) -> pa.Table:
    """One part, read on this thread (parts are small: the dataset reader and its thread pools cost
    more, ~13 MB of peak memory more, than they save); cast to ``schema`` if given."""
    table = pq.ParquetFile(path).read(columns=columns, use_threads=False)
    return table if schema is None or table.schema.equals(schema, check_metadata=True) else table.cast(schema)


def write_table(path: Path, table: pa.Table) -> None:
    """Write ``table`` deterministically and atomically (temp + rename)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        pq.write_table(table, tmp, row_group_size=ROW_GROUP, compression="zstd")
        durable_replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise output_error(path, exc) from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def read_provenance(path: Path) -> dict[str, Any] | None:
    """The provenance in the schema metadata of a ``results.parquet`` or a part (None: none, an older file)."""
    raw = (pq.read_schema(path).metadata or {}).get(PROVENANCE_KEY)
    return None if raw is None else dict(json.loads(raw))


def read_results(path: Path) -> tuple[pa.Table, list[str]]:
    """A ``results.parquet`` and its axis fields."""
    table = pq.read_table(path)
    meta = table.schema.metadata or {}
    axes = json.loads(meta.get(b"cavlc.axes", b"[]"))
    return table, [str(a) for a in axes]


def part_seal(table: pa.Table, sweep_hash_: str) -> dict[str, Any]:
    """What a part's metadata holds to be trusted on resume: its sweep's hash, its row count and the
    SHA-256 of its rows (as JSON, NaN written as NaN, so the same values give the same digest whatever
    Parquet's buffers hold)."""
    rows = table.replace_schema_metadata(None).to_pylist()
    digest = hashlib.sha256(json.dumps(rows, sort_keys=True, allow_nan=True, default=str).encode()).hexdigest()
    return {"sweep_hash": sweep_hash_, "rows": table.num_rows, "sha256": digest}


def missing(plan: SweepPlan, done: Iterable[int]) -> list[int]:
    """Indices of the plan not in ``done``, in order."""
    seen = set(done)
    return [i for i in range(plan.n_samples) if i not in seen]


def identity_of(scenario: Scenario) -> dict[str, Any]:
    """The identity ``sweep.json`` records (for reports); its provenance is not part of it."""
    return {"sweep": scenario.name, "sweep_hash": sweep_hash(scenario)}
