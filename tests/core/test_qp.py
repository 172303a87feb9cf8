"""The solver boundary: groups of QPs of one structure, the backends, the one check, failures as statuses,
and a solver per owner (a run's numbers independent of its batch)."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import pytest
import qpsolvers
from core_helpers import scenario

from cavlc.core.mpc import FOLLOWER, LEADER, ChdvMpc
from cavlc.core.qp import (
    GroupSolution,
    NativeDaqp,
    NativePiqp,
    QPBackend,
    QPGroup,
    Qpsolvers,
    QPStatus,
    make_backend,
    max_violation,
    solve_group,
    structure,
)

NATIVE: dict[str, type[NativePiqp] | type[NativeDaqp]] = {"native-piqp": NativePiqp, "native-daqp": NativeDaqp}


def backend_of(name: str) -> QPBackend:
    """``native-piqp``, ``native-daqp``, or a qpsolvers backend through :class:`Qpsolvers`."""
    return NATIVE[name]() if name in NATIVE else Qpsolvers(name)


def group_of(key: str, P: np.ndarray, G: np.ndarray, q: np.ndarray, h: np.ndarray, lb: Any, ub: Any) -> QPGroup:
    q, h = np.atleast_2d(q), np.atleast_2d(h)
    return QPGroup(
        structure(key, P.copy(), G.copy()), q, h, np.asarray(lb, float), np.asarray(ub, float), range(len(q))
    )


def random_groups(n_groups: int = 8, per_group: int = 5, seed: int = 0) -> list[QPGroup]:
    """Random strictly convex QPs, ``per_group`` per structure; the last of each group infeasible (rows 0
    and 1 of G are g and -g, with h asking for g z <= h0 < -h1 <= g z)."""
    rng = np.random.default_rng(seed)
    out = []
    n, m = 8, 12
    for i in range(n_groups):
        M = rng.normal(size=(n, n))
        P = M @ M.T + 0.1 * np.eye(n)
        G = rng.normal(size=(m, n))
        G[1] = -G[0]
        x_feas = rng.uniform(-2.0, 2.0, size=(per_group, n))
        h = x_feas @ G.T + rng.uniform(0.1, 1.0, size=(per_group, m))
        h[-1, 0] = -h[-1, 1] - 1.0  # infeasible
        out.append(group_of(f"random{i}", P, G, rng.normal(size=(per_group, n)), h, [-4.0] * n, [4.0] * n))
    return out


def chdv_groups() -> list[QPGroup]:
    """The near CHDVs' QPs at every level, for both profiles, 20 random situations each."""
    sc = scenario()
    mpc = ChdvMpc(sc)
    profiles = [sc.profile("active"), sc.profile("inactive")]
    rng = np.random.default_rng(3)
    k = 20
    t = mpc.k_t
    tx = 30.0 * t + rng.normal(0.0, 2.0, size=(k, 1))
    tv = np.full((k, mpc.Np), 30.0) + rng.normal(0.0, 1.0, size=(k, 1))
    ty = np.tile(np.linspace(0.0, 3.0, mpc.Np), (k, 1))
    out = []
    for role, side in (("FHDV1", FOLLOWER), ("PHDV1", LEADER)):
        x0 = np.stack([-side * rng.uniform(8.0, 20.0, k), 30.0 + rng.normal(size=k)], axis=1)
        code = rng.integers(0, 2, k)
        lo = np.array([profiles[c].d_max_mps2 for c in code])
        hi = np.array([profiles[c].a_max_mps2 for c in code])
        far0 = x0 + np.array([-side * 25.0, 0.0])
        other0 = x0 + np.array([side * 25.0, 0.0])
        far = (far0, np.full(k, -5.08 if side == 1 else 5.08), None, None)
        pb = mpc.near_problems(
            role, side, np.arange(k), code, x0, np.full(k, 3.7), (tx, tv, ty), far, other0, (lo, hi), np.zeros(k)
        )
        for level in (0, 1, 2):
            out += [g for _, g in mpc.cast(pb, np.arange(k), level, profiles)]
    return out


RANDOM, CHDV = random_groups(), chdv_groups()


def infeasible_group() -> QPGroup:
    """min |z|^2 / 2 subject to z_1 <= -1 and z_1 >= 1."""
    G = np.array([[1.0, 0.0], [-1.0, 0.0]])
    return group_of("infeasible", np.eye(2), G, np.zeros(2), np.array([-1.0, -1.0]), [-10.0] * 2, [10.0] * 2)


#: one structure for every box QP (a backend keeps its set-ups per structure)
BOX = structure("box", np.eye(2), np.array([[1.0, 1.0]]))


def box_group(lb: list[float], ub: list[float], rows: int = 1) -> QPGroup:
    """min |z|^2 / 2 - 10 (z_1 + z_2) in a box: the optimum is the box's upper corner (z_1 + z_2 <= 100)."""
    q, h = np.tile([-10.0, -10.0], (rows, 1)), np.full((rows, 1), 100.0)
    return QPGroup(BOX, q, h, np.array(lb), np.array(ub), range(rows))


def with_owners(group: QPGroup, rows: list[int], owners: list[int]) -> QPGroup:
    return QPGroup(group.structure, group.q[rows], group.h[rows], group.lb, group.ub, owners)


# ---- agreement -----------------------------------------------------------------------------------------------


def test_native_piqp_agrees_with_qpsolvers_piqp() -> None:
    native, other = NativePiqp(), Qpsolvers("piqp")
    n_both = 0
    for g in RANDOM + CHDV:
        a, b = solve_group(native, g), solve_group(other, g)
        np.testing.assert_array_equal(a.status, b.status)
        both = a.solved & b.solved
        n_both += int(both.sum())
        np.testing.assert_allclose(a.x[both], b.x[both], atol=1e-5, rtol=1e-5)
    assert n_both > 100


def test_native_daqp_agrees_with_native_piqp_on_chdv_qps() -> None:
    """The inputs within 1e-4 (PIQP's own precision at default settings is about that; they agree much
    better here), the slacks within 1e-3 (an interior point stops short of a bound: PIQP's slacks on
    inactive rows are ~1e-4, DAQP's 0)."""
    piqp, daqp = NativePiqp(), NativeDaqp()
    n_both = 0
    for g in CHDV:
        a, b = solve_group(piqp, g), solve_group(daqp, g)
        np.testing.assert_array_equal(a.solved, b.solved)
        n_both += int(a.solved.sum())
        nc = 4
        np.testing.assert_allclose(a.x[a.solved, :nc], b.x[b.solved, :nc], atol=1e-4)
        np.testing.assert_allclose(a.x[a.solved, nc:], b.x[b.solved, nc:], atol=1e-3)
    assert n_both > 60


@pytest.mark.parametrize("backend", [*NATIVE, *qpsolvers.available_solvers])
def test_solutions_satisfy_their_constraints(backend: str) -> None:
    solver = backend_of(backend)
    n_solved = n_feasible = 0
    for g in RANDOM + CHDV:
        sol = solve_group(solver, g)
        for r in range(len(g.q)):
            if sol.solved[r]:
                n_solved += 1
                assert sol.status[r] is QPStatus.SOLVED
                assert max_violation(g.structure.G, g.h[r], g.lb, g.ub, sol.x[r]) <= 1e-6
            else:
                assert np.isnan(sol.x[r]).all() and sol.status[r] is not QPStatus.SOLVED
        n_feasible += len(g.q) - (1 if g in RANDOM else 0)
    assert n_solved >= n_feasible // 4  # even the first-order backends pass the 1e-6 check that often
    if backend not in ("osqp", "scs"):  # interior-point and active-set backends: nearly all
        assert n_solved >= 0.9 * n_feasible


# ---- failures are statuses ---------------------------------------------------------------------------------


@pytest.mark.parametrize("backend", ["native-piqp", "native-daqp", "piqp"])
def test_infeasible_is_a_status_not_garbage(backend: str) -> None:
    sol = solve_group(backend_of(backend), infeasible_group())
    assert sol.status[0] is QPStatus.INFEASIBLE
    assert np.isnan(sol.x).all() and not sol.solved[0]
    assert sol.notes == {}  # infeasible is a result, not a failure worth telling


@pytest.mark.parametrize("backend", [*NATIVE, *qpsolvers.available_solvers])
def test_lb_above_ub_makes_the_whole_group_infeasible(backend: str) -> None:
    solver = backend_of(backend)
    sol = solve_group(solver, box_group([0.0, 2.0], [1.0, 1.0], rows=3))
    assert all(s is QPStatus.INFEASIBLE for s in sol.status)
    assert not sol.solved.any() and np.isnan(sol.x).all() and sol.notes == {}
    assert solver.stats.qps == 0  # decided before any backend sees it


@pytest.mark.parametrize("backend", ["native-piqp", "native-daqp", "osqp"])
def test_lb_above_ub_is_seen_whatever_the_bound_arrays_are(backend: str) -> None:
    """Bounds that change between solves are checked again: a read-only view of an array that changes
    (its verdict is not kept: only arrays that own their data and are read-only are trusted not to change)."""
    solver = backend_of(backend)
    base = np.array([-1.0, -1.0])
    lb = base.view()
    ub = np.array([1.0, 2.0])
    lb.flags.writeable = ub.flags.writeable = False
    group = QPGroup(BOX, np.array([[-10.0, -10.0]]), np.array([[100.0]]), lb, ub, [0])
    assert solve_group(solver, group).solved[0]
    base[:] = [0.0, 3.0]  # now lb > ub
    sol = solve_group(solver, group)
    assert sol.status[0] is QPStatus.INFEASIBLE and not sol.solved[0] and sol.notes == {}


@pytest.mark.parametrize("backend", [*NATIVE, *qpsolvers.available_solvers])
def test_a_backends_warnings_never_escape(backend: str) -> None:
    """Infeasible and badly scaled QPs through any backend: no warning escapes, the result says it failed."""
    solver = backend_of(backend)
    bad_scale = group_of(
        "scale", np.diag([1e-9, 1e9]), np.array([[1e9, 1.0]]), np.array([1e9, -1e-9]), np.ones(1), [-1e9] * 2, [1e9] * 2
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sol = solve_group(solver, infeasible_group())
        solve_group(solver, bad_scale)
        said = solver.solve(infeasible_group(), [0], False).messages.get(0, "")
    assert not sol.solved[0] and np.isnan(sol.x).all()
    if backend in ("clarabel", "osqp", "scs"):  # these warn about an infeasible QP: it became the message
        assert "infeasible" in said.lower()


class BoomError(Exception):
    pass


class _RaisingSolver:
    """A piqp.DenseSolver stand-in whose set-up raises."""

    def __init__(self) -> None:
        self.settings = type("Settings", (), {})()

    def setup(self, **_: Any) -> None:
        raise BoomError("no solver today")


class RaisingPiqp(NativePiqp):
    def new_solver(self) -> Any:
        return _RaisingSolver()


def _raise(*_: Any, **__: Any) -> Any:
    raise BoomError("no solver today")


def test_a_backend_exception_becomes_error_with_its_message(monkeypatch: pytest.MonkeyPatch) -> None:
    group = box_group([-1.0, -1.0], [1.0, 2.0], rows=2)
    piqp = RaisingPiqp()
    sol = solve_group(piqp, group)
    assert list(sol.status) == [QPStatus.ERROR] * 2 and not sol.solved.any()
    assert sol.notes == {r: (QPStatus.ERROR, "BoomError: no solver today") for r in (0, 1)}
    assert piqp.held() == 0  # nothing half set up is kept
    monkeypatch.setattr(qpsolvers, "solve_problem", _raise)
    sol = solve_group(Qpsolvers("piqp"), group)
    assert sol.notes == {r: (QPStatus.ERROR, "BoomError: no solver today") for r in (0, 1)}
    daqp = NativeDaqp()
    monkeypatch.setattr(daqp, "_daqp", type("NoDaqp", (), {"Model": staticmethod(_raise)}))  # its daqp module
    sol = solve_group(daqp, group)
    assert sol.notes == {r: (QPStatus.ERROR, "BoomError: no solver today") for r in (0, 1)}


@pytest.mark.parametrize("backend", ["native-piqp", "native-daqp", "piqp", "clarabel"])
def test_nan_in_one_qp_is_an_error_of_that_qp_alone(backend: str) -> None:
    group = box_group([-1.0, -1.0], [1.0, 2.0], rows=4)
    q, h = group.q.copy(), group.h.copy()
    q[1, 0] = np.nan
    h[2, 0] = np.nan
    h[3, 0] = np.inf  # an inactive row: fine
    sol = solve_group(backend_of(backend), QPGroup(group.structure, q, h, group.lb, group.ub, range(4)))
    np.testing.assert_array_equal(sol.solved, [True, False, False, True])
    assert sol.notes[1] == (QPStatus.ERROR, "q must be finite")
    assert sol.notes[2] == (QPStatus.ERROR, "h must not be NaN")
    assert set(sol.notes) == {1, 2}
    np.testing.assert_allclose(sol.x[[0, 3]], [[1.0, 2.0]] * 2, atol=1e-6)


@pytest.mark.parametrize(
    ("lb", "ub", "message"),
    [
        ([-1.0, np.nan], [1.0, 2.0], "lb and ub must not be NaN"),
        ([-1.0, -1.0, -1.0], [1.0, 2.0, 3.0], "lb and ub must be (2,), got (3,) and (3,)"),
    ],
)
def test_bad_bounds_are_an_error_of_every_qp_of_the_group(lb: list[float], ub: list[float], message: str) -> None:
    backend = NativePiqp()
    sol = solve_group(backend, box_group(lb, ub, rows=2))
    assert not sol.solved.any() and list(sol.status) == [QPStatus.ERROR] * 2
    assert sol.notes == {0: (QPStatus.ERROR, message), 1: (QPStatus.ERROR, message)}
    assert backend.stats.qps == 0  # never reached the backend


def test_a_solution_is_accepted_only_within_the_tolerance() -> None:
    """A backend that says 'solved' with x outside the box: NUMERICAL, with the residual in the note."""

    class Liar(NativePiqp):
        def solve(self, group: QPGroup, rows: Any, effort: bool) -> Any:
            att = super().solve(group, rows, effort)
            att.x = [np.array(x) + 1e-3 for x in att.x]
            return att

    sol = solve_group(Liar(), box_group([-1.0, -1.0], [1.0, 2.0]))
    assert sol.status[0] is QPStatus.NUMERICAL and not sol.solved[0]
    assert sol.notes[0][1].startswith("residual 0.001")
    assert solve_group(Liar(), box_group([-1.0, -1.0], [1.0, 2.0]), tolerance=1e-2).solved[0]


def test_structures_are_checked_and_read_only() -> None:
    st = structure("k", np.eye(2), np.ones((3, 2)))
    assert (st.n, st.m) == (2, 3)
    assert not st.P.flags.writeable and not st.G.flags.writeable
    with pytest.raises(ValueError, match="must be"):
        structure("k", np.eye(2), np.ones((3, 3)))
    with pytest.raises(ValueError, match="finite"):
        structure("k", np.diag([1.0, np.inf]), np.ones((1, 2)))


# ---- a solver per owner --------------------------------------------------------------------------------------


@pytest.mark.parametrize("make", [NativePiqp, NativeDaqp])
def test_a_solver_per_owner_keeps_owners_independent(make: Any) -> None:
    """Owner 0 solves A then B, owner 1 only B: owner 1's B is a fresh solve, bit for bit."""
    for g in (RANDOM[0], CHDV[0], CHDV[-1]):
        A, B = with_owners(g, [1], [0]), with_owners(g, [2, 2], [0, 1])
        backend = make()
        solve_group(backend, A)
        both = solve_group(backend, B)
        fresh = solve_group(make(), with_owners(g, [2], [7]))
        assert fresh.solved[0]
        np.testing.assert_array_equal(both.x[1], fresh.x[0])
        np.testing.assert_allclose(both.x[0], fresh.x[0], atol=1e-5)  # owner 0's B: the same QP, other history


@pytest.mark.parametrize("make", [NativePiqp, NativeDaqp])
def test_release_drops_an_owners_solvers(make: Any) -> None:
    backend = make()
    for g in (RANDOM[0], RANDOM[1]):
        solve_group(backend, with_owners(g, [0, 1], [0, 1]))
    assert backend.held() == 4  # two owners, two structures
    setups = backend.stats.setups
    solve_group(backend, with_owners(RANDOM[0], [0], [0]))
    assert backend.stats.setups == setups  # kept: set up once
    backend.release(0)
    assert backend.held() == 2
    backend.release(0)  # twice: harmless
    backend.release(99)  # never seen: harmless
    assert backend.held() == 2
    solve_group(backend, with_owners(RANDOM[0], [0], [0]))
    assert backend.stats.setups == setups + 1 and backend.held() == 3
    backend.release(0)
    backend.release(1)
    assert backend.held() == 0


@pytest.mark.parametrize("make", [NativePiqp, NativeDaqp])
def test_kept_solvers_solve_with_the_data_they_are_given(make: Any) -> None:
    """One owner, one structure, new bounds and vectors every solve: never a stale one (a stale one would
    answer one of the other corners)."""
    backend = make()
    g = box_group([-1.0, -1.0], [4.0, 4.0])
    pulled = QPGroup(g.structure, np.array([[5.0, -10.0]]), g.h, g.lb, g.ub, [0])  # z_1 pulled down instead
    cases = [
        (box_group([-1.0, -1.0], [1.0, 2.0]), [1.0, 2.0]),
        (box_group([-1.0, -1.0], [3.0, 0.5]), [3.0, 0.5]),
        (g, [4.0, 4.0]),
        (pulled, [-1.0, 4.0]),
        (box_group([-1.0, -1.0], [1.0, 2.0]), [1.0, 2.0]),
    ]
    for group, corner in cases:
        x = solve_group(backend, group).x[0]
        np.testing.assert_allclose(x, solve_group(make(), group).x[0], atol=1e-9)  # as a fresh solver
        np.testing.assert_allclose(x, corner, atol=1e-6)
    assert backend.stats.setups == 1
    # the same bound arrays, changed in place between solves
    g.ub[:] = [0.25, 0.75]
    np.testing.assert_allclose(solve_group(backend, g).x[0], [0.25, 0.75], atol=1e-6)
    g.lb[:] = [0.5, 0.5]  # now lb > ub
    sol = solve_group(backend, g)
    assert sol.status[0] is QPStatus.INFEASIBLE and np.isnan(sol.x).all()
    g.lb[:], g.ub[:] = [-1.0, -1.0], [1.0, 2.0]
    np.testing.assert_allclose(solve_group(backend, g).x[0], [1.0, 2.0], atol=1e-6)


@pytest.mark.parametrize("make", [NativePiqp, NativeDaqp])
def test_a_solution_is_not_overwritten_by_later_solves(make: Any) -> None:
    backend = make()
    g = CHDV[0]
    first = solve_group(backend, with_owners(g, [0], [0]))
    kept = first.x.copy()
    for r in range(1, len(g.q)):
        solve_group(backend, with_owners(g, [r], [0]))
    np.testing.assert_array_equal(first.x, kept)


def test_effort_counts_iterations() -> None:
    sol: GroupSolution = solve_group(NativePiqp(), CHDV[0], effort=True)
    assert np.all(sol.iterations[sol.solved] >= 1)
    assert np.all(solve_group(NativePiqp(), CHDV[0]).iterations == 0)


# ---- options -------------------------------------------------------------------------------------------------


def test_unknown_backend_and_options_are_rejected_up_front() -> None:
    with pytest.raises(ValueError, match="not installed"):
        Qpsolvers("no-such-solver")
    with pytest.raises(ValueError, match="not installed"):
        make_backend("no-such-solver")
    with pytest.raises(ValueError, match="unknown piqp settings"):
        NativePiqp({"eps_absolute": 1e-9})
    with pytest.raises(ValueError, match="unknown piqp settings"):
        make_backend("piqp", {"eps_absolute": 1e-9})
    with pytest.raises(ValueError, match="unknown daqp settings"):
        NativeDaqp({"primal_tolerance": 1e-9})
    assert isinstance(make_backend("piqp", {"eps_abs": 1e-9}), NativePiqp)
    assert isinstance(make_backend("daqp"), NativeDaqp)
    assert isinstance(make_backend("osqp"), Qpsolvers)


def test_known_options_reach_the_solver() -> None:
    """PIQP stopped after one iteration: not solved, and said so."""
    sol = solve_group(NativePiqp({"max_iter": 1}), CHDV[0])
    assert not sol.solved.any()
    assert all(s is QPStatus.MAX_ITER for s in sol.status)
    assert all(n[0] is QPStatus.MAX_ITER for n in sol.notes.values()) and len(sol.notes) == len(CHDV[0].q)
