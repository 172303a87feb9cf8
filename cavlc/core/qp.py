r"""The solver boundary: a dense QP, its result, and two ways to solve it.

A problem here is

.. math::

    \min_z \tfrac12 z^\top P z + q^\top z
    \quad\text{s.t.}\quad G z \le h,\; lb \le z \le ub .

Nothing a solver does escapes this module as an exception: every failure
becomes a :class:`QPStatus`. A solution is only reported ``SOLVED`` when the
backend says so *and* its constraint residual, recomputed here, is below
``tolerance`` (some backends hand back garbage ``x`` with a failed status).

Two paths:

- :func:`solve_with_qpsolvers`: any backend installed for ``qpsolvers``
  (``scenario.solver.backend``, options passed through as keyword arguments);
- :class:`NativePiqp`: ``piqp.DenseSolver`` set up once per QP *structure*
  (same P and G, identified by :attr:`QP.structure_key`) and then only
  ``update`` + ``solve``. Used when the backend is ``"piqp"``.
"""

from __future__ import annotations

import enum
import functools
import math
import time
import warnings
from collections.abc import Hashable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

#: Largest constraint violation accepted in a solution [same units as h].
DEFAULT_TOLERANCE = 1e-6

_max, _sum = np.maximum.reduce, np.add.reduce  # NaN-propagating, without np.max/np.sum's Python wrappers


class QPStatus(enum.Enum):
    """What came of a solve."""

    SOLVED = "solved"
    INFEASIBLE = "infeasible"
    MAX_ITER = "max_iter"
    NUMERICAL = "numerical"
    ERROR = "error"


@dataclass(frozen=True, eq=False)
class QP:
    """A dense QP ``min 1/2 z'Pz + q'z  s.t.  G z <= h, lb <= z <= ub``.

    ``structure_key``: QPs that share a key have identical ``P`` and ``G``
    (only ``q``, ``h``, ``lb``, ``ub`` differ); the native PIQP path then
    reuses its factorisation set-up. ``None`` means "set up every time".
    """

    P: FloatArray
    q: FloatArray
    G: FloatArray | None = None
    h: FloatArray | None = None
    lb: FloatArray | None = None
    ub: FloatArray | None = None
    structure_key: Hashable | None = None

    @property
    def n(self) -> int:
        return int(self.q.shape[0])

    @property
    def m(self) -> int:
        return 0 if self.G is None else int(self.G.shape[0])


@dataclass(frozen=True, eq=False)
class QPResult:
    """The outcome of one solve. ``x`` is ``None`` unless ``status`` is SOLVED."""

    x: FloatArray | None
    status: QPStatus
    iterations: int | None = None
    solve_time_s: float = field(default=0.0)  # wall time of the solve [s]
    residual: float = math.nan  # max constraint violation of the backend's x (nan if none)
    message: str = ""

    @property
    def solved(self) -> bool:
        return self.status is QPStatus.SOLVED


def constraint_residual(qp: QP, x: FloatArray) -> float:
    """Largest violation of ``G x <= h`` and ``lb <= x <= ub`` (0 when all hold; NaN if any term is NaN)."""
    # ufunc reductions directly: this runs once per QP, and np.max's wrappers cost more than the work
    worst = 0.0
    nan = False
    if qp.G is not None and qp.h is not None and qp.G.shape[0] > 0:
        t = float(_max(qp.G @ x - qp.h))
        nan, worst = t != t, max(worst, t)
    if qp.lb is not None:
        t = float(_max(qp.lb - x))
        nan, worst = nan or t != t, max(worst, t)
    if qp.ub is not None:
        t = float(_max(x - qp.ub))
        nan, worst = nan or t != t, max(worst, t)
    return math.nan if nan else worst


def validate(qp: QP, matrices: bool = True) -> str | None:
    """What is wrong with the shapes or values of ``qp`` (``None`` if nothing).

    Checked before any backend sees the problem: PIQP crashes the process on
    inconsistent shapes, and its ``update()`` only prints errors.
    ``matrices=False`` skips the finiteness of ``P`` and ``G`` (already
    checked for a cached structure).
    """
    n = qp.q.shape[0] if qp.q.ndim == 1 else -1
    if n < 1 or qp.P.shape != (n, n):
        return f"P must be ({n}, {n}) for q of shape {qp.q.shape}, got {qp.P.shape}"
    if (qp.G is None) != (qp.h is None):
        return "G and h must be given together"
    if (
        qp.G is not None
        and qp.h is not None
        and (qp.G.ndim != 2 or qp.G.shape[1] != n or qp.h.shape != (qp.G.shape[0],))
    ):
        return f"G must be (m, {n}) and h (m,), got {qp.G.shape} and {qp.h.shape}"
    for name, b in (("lb", qp.lb), ("ub", qp.ub)):
        if b is not None and b.shape != (n,):
            return f"{name} must be ({n},), got {b.shape}"
    if not np.isfinite(qp.q).all() or (matrices and not np.isfinite(qp.P).all()):
        return "P and q must be finite"
    if qp.G is not None and qp.h is not None and (np.isnan(qp.h).any() or (matrices and not np.isfinite(qp.G).all())):
        return "G must be finite and h not NaN"
    for name, b in (("lb", qp.lb), ("ub", qp.ub)):
        if b is not None and np.any(np.isnan(b)):
            return f"{name} must not be NaN"
    return None


def _vectors_ok(qp: QP, n: int, m: int, bounds: bool = True) -> bool:
    """The quick check for a QP of a known structure (``P`` and ``G`` already validated):
    ``q``, ``h``, ``lb``, ``ub`` have the structure's shapes, ``q`` is finite and none is NaN.

    ``False`` only means "run :func:`validate`", which says what is wrong. Sums
    stand in for elementwise tests: a NaN anywhere makes the sum NaN (a false
    alarm from ``inf - inf`` or an overflow only costs the full check).
    ``bounds=False`` leaves ``lb``/``ub`` out (already checked: the same arrays as before).
    """
    q, h, lb, ub = qp.q, qp.h, qp.lb, qp.ub
    if q.shape != (n,) or not math.isfinite(_sum(q)):
        return False
    if m and (h is None or h.shape != (m,) or math.isnan(_sum(h))):
        return False
    if not bounds:
        return True
    return (lb is None or (lb.shape == (n,) and not math.isnan(_sum(lb)))) and (
        ub is None or (ub.shape == (n,) and not math.isnan(_sum(ub)))
    )


def _bounds_conflict(qp: QP, tolerance: float) -> bool:
    return qp.lb is not None and qp.ub is not None and bool((qp.lb > qp.ub + tolerance).any())


def _checked(
    qp: QP,
    x: FloatArray | None,
    status: QPStatus,
    iterations: int | None,
    elapsed_s: float,
    tolerance: float,
    message: str = "",
) -> QPResult:
    """Accept ``x`` only if the backend solved it and the residual is below ``tolerance``."""
    if x is None or not math.isfinite(_sum(x)):  # a sum of finite x overflows only for garbage
        bad = QPStatus.NUMERICAL if status is QPStatus.SOLVED else status
        return QPResult(None, bad, iterations, elapsed_s, math.nan, message or "no finite x")
    res = constraint_residual(qp, x)
    if status is not QPStatus.SOLVED:
        return QPResult(None, status, iterations, elapsed_s, res, message)
    if not res <= tolerance:  # NaN too
        return QPResult(
            None, QPStatus.NUMERICAL, iterations, elapsed_s, res, f"residual {res:.3g} above tolerance {tolerance:.3g}"
        )
    return QPResult(x, QPStatus.SOLVED, iterations, elapsed_s, res, message)


def _piqp_status(status: Any) -> QPStatus:
    return _piqp_statuses().get(status, QPStatus.ERROR)


@functools.cache
def _piqp_statuses() -> dict[Any, QPStatus]:
    import piqp

    return {
        piqp.PIQP_SOLVED: QPStatus.SOLVED,
        piqp.PIQP_PRIMAL_INFEASIBLE: QPStatus.INFEASIBLE,
        piqp.PIQP_DUAL_INFEASIBLE: QPStatus.INFEASIBLE,
        piqp.PIQP_MAX_ITER_REACHED: QPStatus.MAX_ITER,
        piqp.PIQP_NUMERICS: QPStatus.NUMERICAL,
    }


def _writable(a: FloatArray | None) -> FloatArray | None:
    return a if a is None or a.flags.writeable else a.copy()


def solve_with_qpsolvers(
    qp: QP, backend: str, options: Mapping[str, Any] | None = None, tolerance: float = DEFAULT_TOLERANCE
) -> QPResult:
    """Solve through ``qpsolvers.solve_problem(problem, solver=backend, **options)``."""
    problem_error = validate(qp)
    if problem_error is not None:
        return QPResult(None, QPStatus.ERROR, None, 0.0, math.nan, problem_error)
    if _bounds_conflict(qp, tolerance):
        return QPResult(None, QPStatus.INFEASIBLE, 0, 0.0, math.nan, "lb > ub")
    t0 = time.perf_counter()
    try:
        import qpsolvers

        # writable copies of shared read-only arrays (cached by the MPC): some backends' bindings
        # (daqp) refuse read-only buffers, and none may change what other QPs share
        G, h, lb, ub = (_writable(a) for a in (qp.G, qp.h, qp.lb, qp.ub))
        P = qp.P if qp.P.flags.writeable else qp.P.copy()
        problem = qpsolvers.Problem(P, qp.q.copy(), G, h, None, None, lb, ub)
        # a backend's warnings (a failed solve, a dense matrix converted to sparse) are not let out:
        # what they say becomes the result's status and message
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            sol = qpsolvers.solve_problem(problem, solver=backend, **dict(options or {}))
    except Exception as exc:  # a backend failure is a status, never an exception
        return QPResult(None, QPStatus.ERROR, None, time.perf_counter() - t0, math.nan, f"{type(exc).__name__}: {exc}")
    elapsed = time.perf_counter() - t0
    said = "; ".join(dict.fromkeys(str(w.message) for w in caught if "scipy.sparse" not in str(w.message)))
    iterations: int | None = None
    status = QPStatus.SOLVED if sol.found else QPStatus.INFEASIBLE
    info = sol.extras.get("info") if isinstance(sol.extras, dict) else None
    if info is not None and hasattr(info, "status") and backend == "piqp":
        status = _piqp_status(info.status)
        iterations = int(getattr(info, "iter", 0))
    x = None if sol.x is None else np.array(sol.x, dtype=np.float64)
    return _checked(qp, x, status, iterations, elapsed, tolerance, said)


@functools.cache
def _piqp_setting_names() -> frozenset[str]:
    import piqp

    settings = piqp.DenseSolver().settings
    return frozenset(k for k in dir(settings) if not k.startswith("_"))


@functools.cache
def _qpsolvers_backends() -> frozenset[str]:
    import qpsolvers

    return frozenset(qpsolvers.available_solvers)


class NativePiqp:
    """``piqp.DenseSolver`` kept per QP structure: setup once, then update + solve.

    Options are settings of ``piqp`` (``eps_abs``, ``max_iter``, ...); an
    unknown name is rejected when the object is made (``ValueError``).
    """

    def __init__(self, options: Mapping[str, Any] | None = None, tolerance: float = DEFAULT_TOLERANCE) -> None:
        import piqp

        self._piqp = piqp
        self.options = dict(options or {})
        self.tolerance = tolerance
        unknown = sorted(k for k in self.options if k not in _piqp_setting_names())
        if unknown:
            raise ValueError(f"unknown piqp settings {unknown}; expected names of piqp.DenseSolver().settings")
        self._solvers: dict[Hashable, _Cached] = {}
        self._current: Any = None

    def new_solver(self) -> Any:
        """A ``piqp.DenseSolver`` with this object's settings (not set up)."""
        solver = self._piqp.DenseSolver()
        for k, v in self.options.items():
            setattr(solver.settings, k, v)
        return solver

    def solve(self, qp: QP) -> QPResult:
        key = qp.structure_key
        cached = self._solvers.get(key) if key is not None else None
        n, m = qp.n, qp.m
        known = cached is not None and cached.shape == (n, m)
        # bounds of a known structure already checked, if these are the same read-only arrays (the MPC
        # shares them per structure): their NaN check is not repeated either
        same_bounds = known and cached is not None and cached.has_bounds(qp.lb, qp.ub)
        if not (known and _vectors_ok(qp, n, m, bounds=not same_bounds)):
            problem_error = validate(qp, matrices=not known)
            if problem_error is not None:
                return QPResult(None, QPStatus.ERROR, None, 0.0, math.nan, problem_error)
        if not same_bounds and _bounds_conflict(qp, self.tolerance):
            return QPResult(None, QPStatus.INFEASIBLE, 0, 0.0, math.nan, "lb > ub")
        t0 = time.perf_counter()
        try:
            if known and cached is not None:
                solver = cached.solver
                if not same_bounds:
                    cached.keep_bounds(qp.lb, qp.ub)
            else:
                solver = self._setup(qp)
            # every vector, every time (also right after setup): the lockstep engine's call sequence, so
            # both engines hand PIQP the same calls (a PIQP solve also depends on the calls before it:
            # after setup, or with the bounds left out of update, results differ in the last bits).
            # Keyword arguments only (piqp 0.7); shapes checked above since update() only prints errors.
            solver.update(c=qp.q, h_u=qp.h, x_l=qp.lb, x_u=qp.ub)
            self._current = solver
            status = solver.solve()
            result = solver.result
            x = np.array(result.x, dtype=np.float64, copy=True)  # result.x is overwritten by the next solve
            iterations = int(result.info.iter)
        except Exception as exc:
            if key is not None:
                self._solvers.pop(key, None)
            return QPResult(
                None, QPStatus.ERROR, None, time.perf_counter() - t0, math.nan, f"{type(exc).__name__}: {exc}"
            )
        return _checked(qp, x, _piqp_status(status), iterations, time.perf_counter() - t0, self.tolerance)

    def _setup(self, qp: QP) -> Any:
        solver = self.new_solver()
        G = None if qp.G is None else np.asfortranarray(qp.G)
        solver.setup(P=np.asfortranarray(qp.P), c=qp.q, G=G, h_u=qp.h, x_l=qp.lb, x_u=qp.ub)
        if qp.structure_key is not None:
            entry = _Cached(solver, (qp.n, qp.m))
            entry.keep_bounds(qp.lb, qp.ub)
            self._solvers[qp.structure_key] = entry
        return solver


class _Cached:
    """A set-up ``DenseSolver`` of one structure, and the read-only bound arrays it holds (if so)."""

    __slots__ = ("lb", "shape", "solver", "ub")

    def __init__(self, solver: Any, shape: tuple[int, int]) -> None:
        self.solver = solver
        self.shape = shape
        self.lb: FloatArray | None = None
        self.ub: FloatArray | None = None

    def keep_bounds(self, lb: FloatArray | None, ub: FloatArray | None) -> None:
        """Remember ``lb``/``ub`` only if neither can change (read-only arrays): identity then means equality."""
        frozen = all(b is not None and not b.flags.writeable for b in (lb, ub))
        self.lb, self.ub = (lb, ub) if frozen else (None, None)

    def has_bounds(self, lb: FloatArray | None, ub: FloatArray | None) -> bool:
        return self.lb is not None and lb is self.lb and ub is self.ub


class SolvesQP(Protocol):
    """Anything with ``solve(qp) -> QPResult`` (the loop accepts one, e.g. a test double)."""

    def solve(self, qp: QP) -> QPResult: ...


class QPSolver:
    """The solver the controller uses, chosen from ``scenario.solver``.

    ``backend == "piqp"`` (and ``native=True``) uses :class:`NativePiqp`;
    any other installed qpsolvers backend goes through
    :func:`solve_with_qpsolvers`.
    """

    def __init__(
        self,
        backend: str = "piqp",
        options: Mapping[str, Any] | None = None,
        native: bool = True,
        tolerance: float = DEFAULT_TOLERANCE,
    ) -> None:
        self.backend = backend
        self.options = dict(options or {})
        self.tolerance = tolerance
        self._native: NativePiqp | None = None
        if native and backend == "piqp":
            # qpsolvers is not imported on this path: it imports every installed backend (~0.25 s)
            self._native = NativePiqp(self.options, tolerance)
        elif backend not in _qpsolvers_backends():
            raise ValueError(f"QP backend {backend!r} is not installed; installed: {sorted(_qpsolvers_backends())}")

    def solve(self, qp: QP) -> QPResult:
        if self._native is not None:
            return self._native.solve(qp)
        return solve_with_qpsolvers(qp, self.backend, self.options, self.tolerance)
