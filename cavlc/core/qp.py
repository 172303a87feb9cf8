r"""The solver boundary: groups of dense QPs of one structure, the backends that solve them, and the check.

A problem here is

.. math::

    \min_z \tfrac12 z^\top P z + q^\top z
    \quad\text{s.t.}\quad G z \le h,\; lb \le z \le ub .

The closed loop hands a backend a :class:`QPGroup`: QPs that share ``P``
and ``G`` (a :class:`QPStructure`) and their bounds ``lb``, ``ub``, each
with its own ``q`` and ``h`` and the run (*owner*) it belongs to. Every
backend goes through this one protocol (:class:`QPBackend`), so every
backend runs batched:

- :class:`NativePiqp` (``backend: piqp``, the default): a
  ``piqp.DenseSolver`` per owner and structure, set up once, then
  ``update`` + ``solve``;
- :class:`NativeDaqp` (``backend: daqp``): a ``daqp.Model`` per owner and
  structure, warm-started from that owner's previous solve of the structure;
- :class:`Qpsolvers`: any other backend installed for ``qpsolvers``, one
  ``solve_problem`` per QP.

A solver keeps state between solves (PIQP's result depends on what it
solved before, in its last bits; DAQP starts from its last active set), so
each owner has its own: a run's numbers then depend on its own QPs alone,
not on the other runs of its batch.

:func:`solve_group` is the one check, whatever the backend: QPs whose
vectors are invalid never reach it, and a solution is accepted only when
the backend says it solved the QP *and* its constraint residual, recomputed
here, is within ``tolerance`` (some backends hand back garbage ``x`` with a
failed status). Nothing a backend does escapes as an exception: every
failure is a :class:`QPStatus`, and an infeasible QP is a result.
"""

from __future__ import annotations

import enum
import functools
import math
import time
import warnings
from collections.abc import Callable, Hashable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol

import numpy as np
from numpy.typing import NDArray

from cavlc.core.arrays import BoolArray, FloatArray, IntArray, rowdot

#: Largest constraint violation accepted in a solution [same units as h].
DEFAULT_TOLERANCE = 1e-6


class QPStatus(enum.Enum):
    """What came of a solve."""

    SOLVED = "solved"
    INFEASIBLE = "infeasible"
    MAX_ITER = "max_iter"
    NUMERICAL = "numerical"
    ERROR = "error"


@dataclass(frozen=True, eq=False)
class QPStructure:
    """What every QP of a group shares: ``P`` (n, n) and ``G`` (m, n), read-only.

    Structures with equal ``key`` have equal matrices. A backend keeps its
    set-ups per structure object (made once per key by the MPC).
    """

    key: Hashable
    P: FloatArray
    G: FloatArray

    @property
    def n(self) -> int:
        return int(self.P.shape[0])

    @property
    def m(self) -> int:
        return int(self.G.shape[0])


@dataclass(frozen=True, eq=False)
class QPGroup:
    """QPs of one structure: ``q`` (k, n) and ``h`` (k, m) per QP, bounds ``lb``, ``ub`` (n,) shared.

    ``owners``: the run each QP belongs to, all different (a backend keeps its state per owner and
    structure).
    """

    structure: QPStructure
    q: FloatArray
    h: FloatArray
    lb: FloatArray
    ub: FloatArray
    owners: Sequence[int]


@dataclass
class Attempts:
    """What a backend made of the QPs it was given, before the check (by position in the group).

    ``x[r]`` may be a view into the backend's memory, valid until that
    owner's next solve of the structure (:func:`solve_group` reads it first).
    """

    x: list[Any]  # FloatArray or None
    status: list[QPStatus]
    messages: dict[int, str] = field(default_factory=dict)  # what a backend said (an exception, a warning)
    iterations: list[int] | None = None  # with effort
    seconds: list[float] | None = None  # wall time of each solve [s], with effort


@dataclass
class SolveStats:
    """What a backend's solves cost, for benchmarks: QPs, set-ups, and its own solve time where it reports one
    (PIQP with the ``compute_timings`` setting)."""

    qps: int = 0
    setups: int = 0
    solve_time_s: float = 0.0

    def add(self, other: SolveStats) -> None:
        self.qps += other.qps
        self.setups += other.setups
        self.solve_time_s += other.solve_time_s


class QPBackend(Protocol):
    """Solves the QPs ``rows`` of a group (their vectors checked), one owner's state per structure."""

    name: str
    stats: SolveStats

    def solve(self, group: QPGroup, rows: Sequence[int], effort: bool) -> Attempts: ...

    def release(self, owner: int) -> None:
        """Drop what is kept for ``owner`` (its run is finished)."""
        ...


@dataclass
class GroupSolution:
    """The checked result of a group: ``x`` (k, n), NaN where not solved."""

    x: FloatArray
    solved: BoolArray
    status: NDArray[Any]  # QPStatus per QP (object array)
    #: position -> (status, message) of each QP that failed other than as infeasible
    notes: dict[int, tuple[QPStatus, str]]
    iterations: IntArray  # 0 unless effort was asked for
    seconds: FloatArray


def solve_group(
    backend: QPBackend, group: QPGroup, tolerance: float = DEFAULT_TOLERANCE, effort: bool = False
) -> GroupSolution:
    """Solve ``group`` with ``backend`` and check every solution (the module docstring)."""
    st, H = group.structure, group.h
    k = len(group.owners)
    problem = _group_problem(group, tolerance)
    if problem:
        return _refused(k, st.n, problem)
    valid = _valid_rows(group.q, H)
    todo = list(range(k)) if valid is None else np.flatnonzero(valid).tolist()
    att = _attempt(backend, group, todo, effort)
    X = np.array(att.x) if len(todo) == k and all(x is not None for x in att.x) else _rows_of(att.x, todo, k, st.n)
    status = np.full(k, QPStatus.ERROR, dtype=object)
    status[todo] = att.status
    said = status == QPStatus.SOLVED
    with np.errstate(invalid="ignore", over="ignore"):  # NaN where x is not finite
        worst = _worst(st, X, H, group.lb, group.ub, None if said.all() else np.flatnonzero(said))
    solved = said & (worst <= tolerance)
    out = GroupSolution(X, solved, status, {}, np.zeros(k, dtype=np.int64), np.zeros(k))
    if effort and att.iterations is not None and att.seconds is not None and todo:
        out.iterations[todo], out.seconds[todo] = att.iterations, att.seconds
    if solved.all():
        return out
    X[~solved] = np.nan
    if valid is not None:  # invalid vectors: never sent
        for r in np.flatnonzero(~valid).tolist():
            out.notes[r] = (QPStatus.ERROR, _vector_problem(group.q[r], H[r]))
    position = dict(zip(todo, range(len(todo)), strict=True))
    for r in np.flatnonzero(~solved & (status != QPStatus.INFEASIBLE)).tolist():
        i = position.get(r)
        if i is None:  # noted above
            continue
        s = status[r]
        msg = att.messages.get(i, "")
        if s is QPStatus.ERROR:
            pass  # the backend raised: its message says why
        elif att.x[i] is None or not np.isfinite(att.x[i]).all():
            s, msg = (QPStatus.NUMERICAL if s is QPStatus.SOLVED else s), msg or "no finite x"
        elif s is QPStatus.SOLVED:
            s, msg = QPStatus.NUMERICAL, f"residual {float(worst[r]):.3g} above tolerance {tolerance:.3g}"
        status[r], out.notes[r] = s, (s, msg)
    return out


def _worst(
    st: QPStructure, X: FloatArray, H: FloatArray, lb: FloatArray, ub: FloatArray, rows: IntArray | None
) -> FloatArray:
    """Per row, the largest violation of ``G x <= h`` and ``lb <= x <= ub`` (NaN where ``x`` is not finite);
    only ``rows`` are looked at (``None``: all; the others are NaN)."""
    if rows is not None:
        worst = np.full(len(X), np.nan)
        if rows.size:
            worst[rows] = _worst(st, X[rows], H[rows], lb, ub, None)
        return worst
    out: FloatArray = np.maximum.reduce(rowdot(st.G, X) - H, axis=1) if st.m else np.zeros(len(X))
    return np.maximum(out, np.maximum.reduce(np.maximum(lb - X, X - ub), axis=1))


def _refused(k: int, n: int, problem: str) -> GroupSolution:
    """Every QP of a group refused before any solve: infeasible (``lb > ub``) or an error (``problem``)."""
    infeasible = problem == "lb > ub"
    status = np.full(k, QPStatus.INFEASIBLE if infeasible else QPStatus.ERROR, dtype=object)
    notes = {} if infeasible else {r: (QPStatus.ERROR, problem) for r in range(k)}
    return GroupSolution(
        np.full((k, n), np.nan), np.zeros(k, dtype=bool), status, notes, np.zeros(k, np.int64), np.zeros(k)
    )


def _rows_of(xs: list[Any], todo: list[int], k: int, n: int) -> FloatArray:
    """The backend's ``x`` of the QPs ``todo`` as rows of a ``(k, n)`` array, NaN where there is none."""
    X = np.full((k, n), np.nan)
    got = [i for i, x in enumerate(xs) if x is not None]
    if got:
        X[[todo[i] for i in got]] = [xs[i] for i in got]
    return X


def _attempt(backend: QPBackend, group: QPGroup, todo: list[int], effort: bool) -> Attempts:
    """The backend's attempts at the QPs ``todo``; if the backend itself raises, each of them is an error."""
    if not todo:
        return Attempts([], [])
    try:
        return backend.solve(group, todo, effort)
    except Exception as exc:  # nothing a backend does escapes as an exception
        said = f"{type(exc).__name__}: {exc}"
        for owner in {group.owners[r] for r in todo}:
            backend.release(owner)  # its state may be half-updated
        return Attempts([None] * len(todo), [QPStatus.ERROR] * len(todo), dict.fromkeys(range(len(todo)), said))


def _group_problem(group: QPGroup, tolerance: float) -> str:
    """What is wrong with a group as a whole ("" if nothing; "lb > ub" makes every QP infeasible)."""
    st, k = group.structure, len(group.owners)
    if group.q.shape != (k, st.n) or group.h.shape != (k, st.m):
        return f"q must be ({k}, {st.n}) and h ({k}, {st.m}), got {group.q.shape} and {group.h.shape}"
    if len(set(group.owners)) != k:  # a backend's state is per owner: one QP each
        return "owners must differ within a group"
    return _bounds_problem(group.lb, group.ub, st.n, tolerance)


def _bounds_problem(lb: FloatArray, ub: FloatArray, n: int, tolerance: float) -> str:
    """What is wrong with a group's bounds ("" if nothing; "lb > ub" makes every QP infeasible).

    Groups mostly share a few bound arrays that own their data and are read-only (the MPC's, never
    made writable again): their verdict is kept by identity.
    """
    key = (id(lb), id(ub), n, tolerance)
    known = _BOUNDS_SEEN.get(key)
    if known is not None and known[0] is lb and known[1] is ub:
        return known[2]
    if lb.shape != (n,) or ub.shape != (n,):
        problem = f"lb and ub must be ({n},), got {lb.shape} and {ub.shape}"
    elif np.isnan(lb).any() or np.isnan(ub).any():
        problem = "lb and ub must not be NaN"
    else:
        problem = "lb > ub" if bool((lb > ub + tolerance).any()) else ""
    if all(a.flags.owndata and not a.flags.writeable for a in (lb, ub)):
        if len(_BOUNDS_SEEN) > 256:
            _BOUNDS_SEEN.clear()
        _BOUNDS_SEEN[key] = (lb, ub, problem)
    return problem


_BOUNDS_SEEN: dict[tuple[int, int, int, float], tuple[FloatArray, FloatArray, str]] = {}


def _valid_rows(Q: FloatArray, H: FloatArray) -> NDArray[np.bool_] | None:
    """Which rows have a finite ``q`` and an ``h`` without NaN (``h`` may be infinite); ``None``: all of them.

    Sums find the candidates (a NaN anywhere makes a sum NaN); a sum that overflowed or met ``inf - inf``
    is looked at row by row, in full."""
    with np.errstate(over="ignore", invalid="ignore"):
        if math.isfinite(float(np.add.reduce(Q, axis=None))) and not math.isnan(float(np.add.reduce(H, axis=None))):
            return None
        valid: NDArray[np.bool_] = np.isfinite(np.add.reduce(Q, axis=1)) & ~np.isnan(np.add.reduce(H, axis=1))
    for r in np.flatnonzero(~valid).tolist():
        valid[r] = bool(np.isfinite(Q[r]).all()) and not bool(np.isnan(H[r]).any())
    return valid


def _vector_problem(q: FloatArray, h: FloatArray) -> str:
    return "q must be finite" if not np.isfinite(q).all() else "h must not be NaN"


def structure(key: Hashable, P: FloatArray, G: FloatArray) -> QPStructure:
    """A :class:`QPStructure` after checking its matrices (shapes, finite); they become read-only."""
    n = P.shape[0] if P.ndim == 2 else -1
    if n < 1 or P.shape != (n, n) or G.ndim != 2 or G.shape[1] != n:
        raise ValueError(f"P must be (n, n) and G (m, n), got {P.shape} and {G.shape}")
    if not (np.isfinite(P).all() and np.isfinite(G).all()):
        raise ValueError("P and G must be finite")
    P.flags.writeable = G.flags.writeable = False
    return QPStructure(key, P, G)


# ---- backends ---------------------------------------------------------------------------------------------------


class _PerOwner:
    """A backend's solver objects, per structure and owner, and the structures each owner holds one of."""

    def __init__(self) -> None:
        self.by_key: dict[QPStructure, dict[int, Any]] = {}
        self.keys_of: dict[int, list[QPStructure]] = {}

    def of(self, key: QPStructure) -> dict[int, Any]:
        got = self.by_key.get(key)
        if got is None:
            got = self.by_key[key] = {}
        return got

    def add(self, key: QPStructure, owner: int, solver: Any) -> None:
        self.by_key[key][owner] = solver
        self.keys_of.setdefault(owner, []).append(key)

    def release(self, owner: int) -> None:
        for key in self.keys_of.pop(owner, []):
            self.by_key[key].pop(owner, None)

    def held(self) -> int:
        return sum(len(v) for v in self.by_key.values())


@functools.cache
def _piqp_statuses() -> dict[int, QPStatus]:
    """PIQP's statuses by their integer value (a lookup by the enum object hashes it in Python: slower)."""
    import piqp

    return {
        piqp.PIQP_SOLVED.value: QPStatus.SOLVED,
        piqp.PIQP_PRIMAL_INFEASIBLE.value: QPStatus.INFEASIBLE,
        piqp.PIQP_DUAL_INFEASIBLE.value: QPStatus.INFEASIBLE,
        piqp.PIQP_MAX_ITER_REACHED.value: QPStatus.MAX_ITER,
        piqp.PIQP_NUMERICS.value: QPStatus.NUMERICAL,
    }


@functools.cache
def piqp_setting_names() -> frozenset[str]:
    import piqp

    settings = piqp.DenseSolver().settings
    return frozenset(k for k in dir(settings) if not k.startswith("_"))


class NativePiqp:
    """``piqp.DenseSolver`` per owner and structure: set up once, then ``update`` + ``solve``.

    Options are settings of ``piqp`` (``eps_abs``, ``max_iter``, ...); an
    unknown name is rejected when the object is made (``ValueError``). Every
    vector is passed to ``update``, also right after ``setup`` (a PIQP solve
    depends on the calls before it, in its last bits: one call sequence for
    every QP keeps runs comparable). ``setup`` takes keyword arguments,
    ``update`` its positional order of piqp 0.7 (``P, c, A, b, G, h_l, h_u,
    x_l, x_u``: a third cheaper to parse, per QP). Each solver's solution
    ``result.x`` is a view of its memory, taken once and read after every
    solve (the next solve of that solver overwrites it).
    """

    name = "piqp"

    def __init__(self, options: Mapping[str, Any] | None = None) -> None:
        import piqp

        self._piqp = piqp
        self.options = dict(options or {})
        unknown = sorted(k for k in self.options if k not in piqp_setting_names())
        if unknown:
            raise ValueError(f"unknown piqp settings {unknown}; expected names of piqp.DenseSolver().settings")
        self.timings = bool(self.options.get("compute_timings", False))
        self.stats = SolveStats()
        self._solvers = _PerOwner()  # owner -> (solver, its result, the view of its x)
        self._fortran: dict[QPStructure, tuple[FloatArray, FloatArray]] = {}
        self._statuses = _piqp_statuses()

    def new_solver(self) -> Any:
        """A ``piqp.DenseSolver`` with this backend's settings (not set up)."""
        solver = self._piqp.DenseSolver()
        for k, v in self.options.items():
            setattr(solver.settings, k, v)
        return solver

    def release(self, owner: int) -> None:
        self._solvers.release(owner)

    def held(self) -> int:
        """How many set-up solvers are kept (for tests: none once every run is released)."""
        return self._solvers.held()

    def _setup(self, st: QPStructure, owner: int, q: FloatArray, h: FloatArray, lb: FloatArray, ub: FloatArray) -> Any:
        mats = self._fortran.get(st)
        if mats is None:
            mats = self._fortran[st] = (np.asfortranarray(st.P), np.asfortranarray(st.G))
        d = self.new_solver()
        d.setup(P=mats[0], c=q, G=mats[1], h_u=h, x_l=lb, x_u=ub)
        res = d.result
        entry = (d, res, res.x)
        self._solvers.add(st, owner, entry)
        self.stats.setups += 1
        return entry

    def solve(self, group: QPGroup, rows: Sequence[int], effort: bool) -> Attempts:
        st = group.structure
        per = self._solvers.of(st)
        lb, ub, owners, statuses, timings = group.lb, group.ub, group.owners, self._statuses, self.timings
        q_rows, h_rows = list(group.q), list(group.h)  # row views
        xs: list[Any] = []
        status: list[QPStatus] = []
        messages: dict[int, str] = {}
        its: list[int] = []
        secs: list[float] = []
        solve_s = 0.0
        for i, r in enumerate(rows):
            owner, q, h = owners[r], q_rows[r], h_rows[r]
            t0 = time.perf_counter() if effort else 0.0
            try:
                entry = per.get(owner) or self._setup(st, owner, q, h, lb, ub)
                d = entry[0]
                d.update(None, q, None, None, None, None, h, lb, ub)
                status.append(statuses.get(d.solve().value, QPStatus.ERROR))
                xs.append(entry[2])  # read by solve_group before this owner's next solve (owners differ in a group)
                if timings:  # PIQP's own time, for benchmarks only
                    solve_s += entry[1].info.solve_time
                if effort:
                    its.append(int(entry[1].info.iter))
                    secs.append(time.perf_counter() - t0)
            except Exception as exc:  # a backend failure is a status
                per.pop(owner, None)
                xs.append(None)
                status.append(QPStatus.ERROR)
                messages[i] = f"{type(exc).__name__}: {exc}"
                if effort:
                    its.append(0)
                    secs.append(time.perf_counter() - t0)
        self.stats.qps += len(rows)
        self.stats.solve_time_s += solve_s
        return Attempts(xs, status, messages, its if effort else None, secs if effort else None)


#: One QP of a group (its row): ``(x, status, iterations, message)``; raising is a failure of the backend.
SolveOne = Callable[[int], tuple[Any, QPStatus, int, str]]


def _each(group: QPGroup, rows: Sequence[int], effort: bool, one: SolveOne, drop: Callable[[int], None]) -> Attempts:
    """The QPs ``rows`` one by one through ``one``; an exception drops that owner's state (``drop``)."""
    xs: list[Any] = []
    status: list[QPStatus] = []
    messages: dict[int, str] = {}
    its: list[int] = []
    secs: list[float] = []
    for i, r in enumerate(rows):
        t0 = time.perf_counter()
        try:
            x, s, n, said = one(r)
        except Exception as exc:  # a backend failure is a status
            drop(group.owners[r])
            x, s, n, said = None, QPStatus.ERROR, 0, f"{type(exc).__name__}: {exc}"
        xs.append(x)
        status.append(s)
        if said:
            messages[i] = said
        if effort:
            its.append(n)
            secs.append(time.perf_counter() - t0)
    return Attempts(xs, status, messages, its if effort else None, secs if effort else None)


@functools.cache
def daqp_setting_names() -> frozenset[str]:
    import daqp

    return frozenset(daqp.Model().settings)


class NativeDaqp:
    """``daqp.Model`` per owner and structure (DAQP, a dual active-set solver): set up once, then
    ``update`` + ``solve``, each solve warm-started from that owner's previous active set.

    DAQP takes ``blower <= [z; G z] <= bupper``: the bounds come first, and
    writable buffers only. Its exit flags: 1 (and 2, soft optimum) solved, -1
    infeasible, -4 iteration limit, others numerical. Options are DAQP settings
    (``primal_tol``, ...).
    """

    name = "daqp"
    _FLAGS: ClassVar[dict[int, QPStatus]] = {
        1: QPStatus.SOLVED,
        2: QPStatus.SOLVED,
        -1: QPStatus.INFEASIBLE,
        -4: QPStatus.MAX_ITER,
    }

    def __init__(self, options: Mapping[str, Any] | None = None) -> None:
        import daqp

        self._daqp = daqp
        self.options = dict(options or {})
        unknown = sorted(k for k in self.options if k not in daqp_setting_names())
        if unknown:
            raise ValueError(f"unknown daqp settings {unknown}; expected keys of daqp.Model().settings")
        self.stats = SolveStats()
        self._models = _PerOwner()
        self._writable: dict[QPStructure, tuple[FloatArray, FloatArray]] = {}

    def release(self, owner: int) -> None:
        self._models.release(owner)

    def held(self) -> int:
        return self._models.held()

    def solve(self, group: QPGroup, rows: Sequence[int], effort: bool) -> Attempts:
        st = group.structure
        if st not in self._writable:
            self._writable[st] = (st.P.copy(), st.G.copy())
        P, G = self._writable[st]
        per = self._models.of(st)
        k = len(group.owners)
        upper = np.concatenate([np.broadcast_to(group.ub, (k, st.n)), group.h], axis=1)
        lower = np.concatenate([np.broadcast_to(group.lb, (k, st.n)), np.full((k, st.m), -np.inf)], axis=1)

        def one(r: int) -> tuple[Any, QPStatus, int, str]:
            owner = group.owners[r]
            d = per.get(owner)
            if d is None:
                d = self._daqp.Model()
                if self.options:
                    d.settings = self.options
                d.setup(P, group.q[r], G, upper[r], lower[r], np.zeros(st.n + st.m, dtype=np.int32))
                self._models.add(st, owner, d)
                self.stats.setups += 1
            else:
                d.update(f=group.q[r], bupper=upper[r], blower=lower[r])
            x, _, flag, info = d.solve()
            return x, self._FLAGS.get(int(flag), QPStatus.NUMERICAL), int(info["iterations"]), ""

        self.stats.qps += len(rows)
        return _each(group, rows, effort, one, lambda owner: per.pop(owner, None))


@functools.cache
def qpsolvers_backends() -> frozenset[str]:
    import qpsolvers

    return frozenset(qpsolvers.available_solvers)


class Qpsolvers:
    """Any backend installed for ``qpsolvers``: ``qpsolvers.solve_problem(problem, solver=name, **options)``
    per QP (no state is kept between solves; qpsolvers reports no iterations). A backend's warnings
    are not let out: what they say becomes the QP's message."""

    def __init__(self, name: str, options: Mapping[str, Any] | None = None) -> None:
        if name not in qpsolvers_backends():
            raise ValueError(f"QP backend {name!r} is not installed; installed: {sorted(qpsolvers_backends())}")
        self.name = name
        self.options = dict(options or {})
        self.stats = SolveStats()
        self._writable: dict[QPStructure, tuple[FloatArray, FloatArray]] = {}

    def release(self, owner: int) -> None:
        return None

    def solve(self, group: QPGroup, rows: Sequence[int], effort: bool) -> Attempts:
        import qpsolvers

        st = group.structure
        if st not in self._writable:  # some bindings (daqp) refuse read-only buffers; none may change shared ones
            self._writable[st] = (st.P.copy(), st.G.copy())
        P, G = self._writable[st]

        def one(r: int) -> tuple[Any, QPStatus, int, str]:
            q, h, lb, ub = group.q[r].copy(), group.h[r].copy(), group.lb.copy(), group.ub.copy()
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                sol = qpsolvers.solve_problem(
                    qpsolvers.Problem(P, q, G, h, None, None, lb, ub), solver=self.name, **self.options
                )
            said = "; ".join(dict.fromkeys(str(w.message) for w in caught if "scipy.sparse" not in str(w.message)))
            x = None if sol.x is None else np.array(sol.x, dtype=np.float64)
            return x, QPStatus.SOLVED if sol.found else QPStatus.INFEASIBLE, 0, said

        self.stats.qps += len(rows)
        return _each(group, rows, effort, one, lambda owner: None)


def make_backend(name: str, options: Mapping[str, Any] | None = None) -> QPBackend:
    """The backend called ``name`` (``piqp``: :class:`NativePiqp`; ``daqp``: :class:`NativeDaqp`;
    anything else installed for qpsolvers: :class:`Qpsolvers`); ``ValueError`` for an unknown name or option."""
    if name == "piqp":
        return NativePiqp(options)
    if name == "daqp":
        return NativeDaqp(options)
    return Qpsolvers(name, options)


def max_violation(G: FloatArray, h: FloatArray, lb: FloatArray, ub: FloatArray, x: FloatArray) -> float:
    """Largest violation of ``G x <= h`` and ``lb <= x <= ub`` of one ``x`` (0 when all hold; NaN if NaN).

    Written apart from :func:`solve_group`'s batched check, for checking a solution on its own.
    """
    worst = max(float(np.max(G @ x - h)) if G.shape[0] else 0.0, float(np.max(lb - x)), float(np.max(x - ub)), 0.0)
    return math.nan if np.isnan(x).any() else worst
