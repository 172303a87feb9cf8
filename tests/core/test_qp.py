"""The solver boundary: native PIQP == qpsolvers PIQP, residuals, failures as statuses."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import qpsolvers
from core_helpers import scenario

from cavlc.core.mpc import ChdvMpc
from cavlc.core.qp import (
    QP,
    NativePiqp,
    QPSolver,
    QPStatus,
    constraint_residual,
    solve_with_qpsolvers,
)


def random_qps(n_qps: int = 40, seed: int = 0) -> list[QP]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n_qps):
        n, m = 8, 12
        M = rng.normal(size=(n, n))
        P = M @ M.T + 0.1 * np.eye(n)
        G = rng.normal(size=(m, n))
        x_feas = rng.normal(size=n)
        h = G @ x_feas + rng.uniform(0.0, 1.0, size=m)
        if i % 5 == 4:  # make some infeasible: two opposite rows
            G[0], h[0] = G[1], h[1] - 1.0
            G[1], h[1] = -G[1], -h[1]
            h[0] = -h[1] - 1.0
        lb, ub = x_feas - 2.0, x_feas + 2.0
        out.append(QP(P, rng.normal(size=n), G, h, lb, ub))
    return out


def chdv_qps() -> list[QP]:
    sc = scenario()
    mpc = ChdvMpc(sc)
    act, ina = sc.profile("active"), sc.profile("inactive")
    qps = []
    rng = np.random.default_rng(3)
    for _ in range(20):
        xT = 30.0 * mpc.k_t + rng.normal(0, 2)
        vT = np.full(5, 30.0) + rng.normal(0, 1)
        yT = np.linspace(0.0, 3.0, 5)
        for role, prof in (("FHDV1", act), ("PHDV1", ina)):
            x0 = np.array([rng.uniform(-20, -8) if role == "FHDV1" else rng.uniform(8, 20), 30 + rng.normal()])
            pb = mpc.near_problem(role, prof, x0, xT, vT, yT, 3.7)
            for level in (0, 1, 2):
                qps.append(mpc.to_qp(pb, level)[0])
    return qps


def test_native_piqp_equals_qpsolvers_piqp() -> None:
    native = NativePiqp()
    for qp in random_qps() + chdv_qps():
        a = native.solve(qp)
        b = solve_with_qpsolvers(qp, "piqp")
        assert a.status == b.status
        if a.x is not None and b.x is not None:
            np.testing.assert_allclose(a.x, b.x, atol=1e-5, rtol=1e-5)


def test_native_reuses_setup_and_copies_x() -> None:
    native = NativePiqp()
    qps = chdv_qps()
    keyed = [q for q in qps if q.structure_key is not None]
    first = native.solve(keyed[0])
    x_first = None if first.x is None else first.x.copy()
    for q in keyed[1:]:
        r = native.solve(q)
        fresh = NativePiqp().solve(QP(q.P, q.q, q.G, q.h, q.lb, q.ub))
        assert r.status == fresh.status
        if r.x is not None and fresh.x is not None:
            np.testing.assert_allclose(r.x, fresh.x, atol=1e-6)
    if x_first is not None:
        assert first.x is not None
        np.testing.assert_array_equal(first.x, x_first)  # not overwritten by later solves


@pytest.mark.parametrize("backend", qpsolvers.available_solvers)
def test_solutions_satisfy_their_constraints(backend: str) -> None:
    solver = QPSolver(backend)
    n_solved = 0
    for qp in random_qps() + chdv_qps():
        r = solver.solve(qp)
        if r.x is not None:
            n_solved += 1
            assert r.status is QPStatus.SOLVED
            assert constraint_residual(qp, r.x) <= 1e-6
        else:
            assert r.status is not QPStatus.SOLVED
    assert n_solved > 20


def test_infeasible_is_a_status_not_garbage() -> None:
    P = np.eye(2)
    G = np.array([[1.0, 0.0], [-1.0, 0.0]])
    h = np.array([-1.0, -1.0])  # x <= -1 and x >= 1
    qp = QP(P, np.zeros(2), G, h)
    for r in (
        NativePiqp().solve(qp),
        solve_with_qpsolvers(qp, "piqp"),
        QPSolver("daqp").solve(qp) if "daqp" in qpsolvers.available_solvers else NativePiqp().solve(qp),
    ):
        assert r.x is None and r.status is QPStatus.INFEASIBLE


@pytest.mark.parametrize("backend", sorted(qpsolvers.available_solvers))
def test_a_backends_warnings_become_the_result_not_warnings(backend: str) -> None:
    """An infeasible QP through any backend: no warning escapes, the result says it failed."""
    G = np.array([[1.0, 0.0], [-1.0, 0.0]])
    qp = QP(np.eye(2), np.zeros(2), G, np.array([-1.0, -1.0]))  # x <= -1 and x >= 1
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        r = solve_with_qpsolvers(qp, backend)
    assert r.x is None and not r.solved


def test_solver_exceptions_become_statuses() -> None:
    bad = QP(np.eye(2), np.zeros(3))  # inconsistent shapes
    assert NativePiqp().solve(bad).status is QPStatus.ERROR
    assert solve_with_qpsolvers(bad, "piqp").status is QPStatus.ERROR
    nan = QP(np.full((2, 2), np.nan), np.zeros(2))
    assert NativePiqp().solve(nan).x is None


def test_unknown_backend_and_option_are_rejected_up_front() -> None:
    with pytest.raises(ValueError, match="not installed"):
        QPSolver("no-such-solver")
    with pytest.raises(ValueError, match="unknown piqp settings"):
        NativePiqp({"eps_absolute": 1e-9})


def _box_qp(lb: np.ndarray, ub: np.ndarray) -> QP:
    """min 1/2 |z|^2 - 10 (z1 + z2) in a box: the optimum is the box's upper corner, or its nearest point."""
    G = np.array([[1.0, 1.0]])
    return QP(np.eye(2), np.array([-10.0, -10.0]), G, np.array([100.0]), lb, ub, structure_key="box")


def _frozen(*v: float) -> np.ndarray:
    a = np.array(v)
    a.flags.writeable = False
    return a


def test_native_path_never_solves_with_stale_bounds() -> None:
    """Shared read-only bounds are passed once per solver; any other bounds reach PIQP every time."""
    solver = NativePiqp()
    lo1, hi1 = _frozen(-1.0, -1.0), _frozen(1.0, 2.0)
    for _ in range(2):  # the second solve reuses the bounds already in the solver
        x = solver.solve(_box_qp(lo1, hi1)).x
        assert x is not None and np.allclose(x, [1.0, 2.0], atol=1e-6)
    x = solver.solve(_box_qp(_frozen(-1.0, -1.0), _frozen(3.0, 0.5))).x  # other read-only arrays
    assert x is not None and np.allclose(x, [3.0, 0.5], atol=1e-6)
    lo, hi = np.array([-1.0, -1.0]), np.array([4.0, 4.0])  # writable: may change in place between solves
    x = solver.solve(_box_qp(lo, hi)).x
    assert x is not None and np.allclose(x, [4.0, 4.0], atol=1e-6)
    hi[:] = [0.25, 0.75]
    x = solver.solve(_box_qp(lo, hi)).x
    assert x is not None and np.allclose(x, [0.25, 0.75], atol=1e-6)
    x = solver.solve(_box_qp(lo1, hi1)).x  # back to the first arrays
    assert x is not None and np.allclose(x, [1.0, 2.0], atol=1e-6)
    conflict = solver.solve(_box_qp(_frozen(0.0, 2.0), _frozen(1.0, 1.0)))
    assert conflict.status is QPStatus.INFEASIBLE and conflict.x is None
