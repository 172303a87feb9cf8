"""Identities of the double integrator and its condensed prediction (eqs. 5-8, 12-2)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from cavlc.core.dynamics import (
    advance,
    expand_inputs,
    jerk_matrix,
    prediction_matrices,
    simulate,
    transition_matrices,
)


def test_b_is_tau_squared_over_two() -> None:
    A, B = transition_matrices(0.2)
    np.testing.assert_allclose(A, [[1.0, 0.2], [0.0, 1.0]])
    np.testing.assert_allclose(B, [0.02, 0.2])  # not the paper's misprinted tau/2


@settings(max_examples=60, deadline=None)
@given(
    x0=st.tuples(st.floats(-1e3, 1e3), st.floats(0.0, 50.0)),
    tau=st.floats(0.01, 1.0),
    Np=st.integers(1, 10),
    data=st.data(),
)
def test_condensed_prediction_equals_step_by_step(
    x0: tuple[float, float], tau: float, Np: int, data: st.DataObject
) -> None:
    Nc = data.draw(st.integers(1, Np))
    U = np.array(data.draw(st.lists(st.floats(-6.0, 6.0), min_size=Nc, max_size=Nc)))
    Mx, Mu = prediction_matrices(tau, Np, Nc)
    X = Mx @ np.array(x0) + Mu @ U
    ref = simulate(np.array(x0), expand_inputs(U, Np), tau)
    np.testing.assert_allclose(X.reshape(Np, 2), ref, rtol=1e-9, atol=1e-7)


def test_last_input_is_held_and_paper_last_row() -> None:
    tau, Np, Nc = 0.2, 5, 4
    A, B = transition_matrices(tau)
    _, Mu = prediction_matrices(tau, Np, Nc)
    # eq. 8: the last block row ends with (A + I) B for Np = Nc + 1
    np.testing.assert_allclose(Mu[8:10, 3], (A + np.eye(2)) @ B)
    # only the last input moves the states after Nc
    U = np.array([0.0, 0.0, 0.0, 1.0])
    X = (Mu @ U).reshape(Np, 2)
    np.testing.assert_allclose(X[4, 1] - X[3, 1], tau * 1.0)  # speed still rising at step Np
    np.testing.assert_allclose(expand_inputs(np.array([1.0, 2.0]), 4), [1.0, 2.0, 2.0, 2.0])


def test_jerk_matrix_is_eq_12_2_and_generalises() -> None:
    C = jerk_matrix(4)
    np.testing.assert_array_equal(C, [[1, -1, 0, 0], [-1, 2, -1, 0], [0, -1, 2, -1], [0, 0, -1, 1]])
    rng = np.random.default_rng(1)
    for Nc in (1, 2, 3, 7):
        u = rng.normal(size=Nc)
        assert np.isclose(u @ jerk_matrix(Nc) @ u, np.sum(np.diff(u) ** 2))


@settings(max_examples=40, deadline=None)
@given(
    states=st.lists(
        st.tuples(st.floats(-1e3, 1e3), st.floats(0.0, 50.0), st.floats(-6.0, 6.0)), min_size=1, max_size=8
    ),
    tau=st.floats(0.01, 1.0),
)
def test_advance_is_one_step_of_eq_4_for_every_vehicle(states: list[tuple[float, float, float]], tau: float) -> None:
    x, v, u = (np.array(c) for c in zip(*states, strict=True))
    A, B = transition_matrices(tau)
    x1, v1 = advance(x, v, u, tau)
    expected = np.stack([x, v], axis=1) @ A.T + u[:, None] * B
    np.testing.assert_allclose(np.stack([x1, v1], axis=1), expected, rtol=1e-12, atol=1e-9)
    for i in range(len(x)):  # elementwise: a vehicle moves the same whatever else is moved with it
        xi, vi = advance(x[i : i + 1], v[i : i + 1], u[i : i + 1], tau)
        assert (xi[0], vi[0]) == (x1[i], v1[i])
