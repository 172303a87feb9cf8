r"""The CHDVs' longitudinal double integrator and its condensed prediction.

State :math:`\bar x = [x, v]^\top` (position [m], speed [m/s]), input
:math:`u` (acceleration [m/s^2]), step :math:`\tau` [s] (eqs. 4-1, 4-3):

.. math::

    \bar x(k+1) = A \bar x(k) + B u(k),\quad
    A = \begin{bmatrix}1 & \tau\\ 0 & 1\end{bmatrix},\quad
    B = \begin{bmatrix}\tau^2/2\\ \tau\end{bmatrix}

(eq. 5-3; the paper prints :math:`B_1 = \tau/2`, which contradicts eq. 4-1.)

Condensed over the prediction horizon :math:`N_p` with :math:`N_c \le N_p`
free inputs, the inputs after step :math:`N_c` held at the last one
(:math:`u(k+j) = u(k+N_c-1)` for :math:`j \ge N_c`; the paper's
:math:`N_p = N_c + 1` is the special case), eqs. 6-8:

.. math::

    X = M_x \bar x(k) + M_u U,\qquad
    X = [\bar x(k+1)^\top, \dots, \bar x(k+N_p)^\top]^\top .
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def transition_matrices(tau: float) -> tuple[FloatArray, FloatArray]:
    """``(A, B)`` of eq. 5-3 with the corrected ``B = [tau^2/2, tau]`` (B has shape (2,))."""
    A = np.array([[1.0, tau], [0.0, 1.0]])
    B = np.array([0.5 * tau * tau, tau])
    return A, B


def advance(x: FloatArray, v: FloatArray, u: FloatArray, tau: float) -> tuple[FloatArray, FloatArray]:
    """One step of eqs. 4-1/4-3, elementwise over vehicles: ``(x + v tau + u tau^2/2, v + u tau)``.

    The motion of every vehicle of the closed loop (the CHDVs; the TCAV along its longitudinal axis).
    """
    return x + v * tau + 0.5 * u * tau**2, v + u * tau


def prediction_matrices(tau: float, Np: int, Nc: int) -> tuple[FloatArray, FloatArray]:
    r"""``(Mx, Mu)`` of eq. 8, shapes ``(2 Np, 2)`` and ``(2 Np, Nc)``.

    Rows are interleaved ``[x(k+1), v(k+1), x(k+2), ...]``. Column ``j`` of
    ``Mu`` is the response to input ``u(k+j)``; the last column also carries
    the held input of steps ``Nc+1..Np`` (for ``Np = Nc + 1`` its last block
    is :math:`(A + I) B`, eq. 8's last row).
    """
    if Np < 1 or Nc < 1 or Nc > Np:
        raise ValueError(f"need 1 <= Nc <= Np, got Np={Np}, Nc={Nc}")
    A, B = transition_matrices(tau)
    Mx = np.zeros((2 * Np, 2))
    Mu = np.zeros((2 * Np, Nc))
    Ak = np.eye(2)
    powers = [np.eye(2)]  # powers[i] = A^i
    for _ in range(Np):
        Ak = A @ Ak
        powers.append(Ak)
    for i in range(Np):  # predicted step i+1
        Mx[2 * i : 2 * i + 2, :] = powers[i + 1]
        for j in range(i + 1):  # input applied at step j contributes A^(i-j) B
            col = min(j, Nc - 1)
            Mu[2 * i : 2 * i + 2, col] += powers[i - j] @ B
    return Mx, Mu


def jerk_matrix(Nc: int) -> FloatArray:
    r"""The difference matrix :math:`C = D^\top D` of eq. 12-2, generalised to ``Nc``.

    ``D`` is the ``(Nc-1) x Nc`` first-difference matrix, so
    :math:`U^\top C U = \sum_j (u_{j+1} - u_j)^2`; for ``Nc = 4`` this is
    exactly eq. 12-2.
    """
    if Nc < 1:
        raise ValueError(f"need Nc >= 1, got {Nc}")
    D = np.zeros((max(Nc - 1, 0), Nc))
    for j in range(Nc - 1):
        D[j, j] = -1.0
        D[j, j + 1] = 1.0
    C: FloatArray = D.T @ D
    return C


def expand_inputs(U: FloatArray, Np: int) -> FloatArray:
    """The input applied at each of the ``Np`` steps: ``U`` then its last value held."""
    Nc = U.shape[0]
    out: FloatArray = np.concatenate([U, np.full(Np - Nc, U[-1])]) if Np > Nc else U[:Np].copy()
    return out


def simulate(x0: FloatArray, inputs: FloatArray, tau: float) -> FloatArray:
    """Step-by-step integration; returns the states after each input, shape ``(len(inputs), 2)``."""
    out = np.zeros((inputs.shape[0], 2))
    x, v = np.asarray(x0[:1], dtype=np.float64), np.asarray(x0[1:2], dtype=np.float64)
    for k, u in enumerate(inputs):
        x, v = advance(x, v, np.asarray(u, dtype=np.float64), tau)
        out[k] = x[0], v[0]
    return out
