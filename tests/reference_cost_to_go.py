"""An independent numpy reading of the MPC's terminal cost (``controller_fmu.cost_to_go``).

The incremental state of an ARX model, ``s(m) = [e(m), dy(m..m-na+1), du(m-1..m-nb+1)]`` with ``e = y - r``,
is advanced here by simulating the increments themselves (no matrices from the project), and the cost-to-go of
``w_e e(m+1)^2 + w_du du(m)^2`` is obtained two ways that share nothing with the project's Riccati recursion:
SciPy's DARE solver, and the cost summed along a simulated closed loop.
"""

from __future__ import annotations

import numpy as np


def advance(s, du, a, b):
    """The incremental state one sample on, ``s(m+1)``, under the increment ``du(m)``."""
    na, nb = len(a), len(b)
    e, dys, dus = s[0], s[1:1 + na], s[1 + na:]
    dy_next = -np.dot(a, dys) + b[0] * du + np.dot(b[1:], dus)
    past_increments = np.concatenate([[du], dus[:-1]]) if nb > 1 else np.zeros(0)
    return np.concatenate([[e + dy_next, dy_next], dys[:-1], past_increments])


def linear_maps(a, b):
    """``(A, B)`` of :func:`advance`, column by column (it is linear)."""
    n = len(a) + len(b)
    A = np.column_stack([advance(column, 0.0, a, b) for column in np.eye(n)])
    return A, advance(np.zeros(n), 1.0, a, b)[:, None]


def stage_cost(a, b, w_e, w_du):
    """``(Q, S, R)`` of ``w_e e(m+1)^2 + w_du du^2 = s'Qs + 2 s'S du + R du^2``."""
    A, B = linear_maps(a, b)
    c, d = A[0], B[0, 0]
    return w_e * np.outer(c, c), (w_e * c * d)[:, None], np.array([[w_e * d * d + w_du]])


def dare_residual(P, a, b, w_e, w_du):
    """``Q + A'PA - (A'PB + S)(R + B'PB)^-1(B'PA + S') - P``, largest entry relative to 1 + max|P|."""
    A, B = linear_maps(a, b)
    Q, S, R = stage_cost(a, b, w_e, w_du)
    K = A.T @ P @ B + S
    return float(np.abs(Q + A.T @ P @ A - K @ np.linalg.solve(R + B.T @ P @ B, K.T) - P).max() / (1 + np.abs(P).max()))


def scipy_cost_to_go(a, b, w_e, w_du):
    """SciPy's stabilizing DARE solution (Q nudged by 1e-12 I: the non-minimal ARX state has modes at z = 0 that
    no cost sees, which its solver refuses)."""
    from scipy.linalg import solve_discrete_are

    A, B = linear_maps(a, b)
    Q, S, R = stage_cost(a, b, w_e, w_du)
    return solve_discrete_are(A, B, Q + 1e-12 * np.eye(len(A)), R, s=S)


def closed_loop_cost(P, s0, a, b, w_e, w_du, samples):
    """The MPC's stage cost summed over ``samples`` of the LQR loop that P defines, from ``s0``."""
    A, B = linear_maps(a, b)
    _, S, R = stage_cost(a, b, w_e, w_du)
    gain = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A + S.T)
    s, total = np.array(s0, dtype=float), 0.0
    for _ in range(samples):
        du = float(-(gain @ s)[0])
        s = advance(s, du, a, b)
        total += w_e * s[0] ** 2 + w_du * du ** 2
    return total


def riccati_cost_to_go(a, b, w_e, w_du, steps=4000):
    """The Riccati recursion from P = 0 in numpy (to the same fixed point as SciPy's solution, to rounding: the
    DARE's stabilizing solution is unique), for references that must match the law to its own rounding."""
    A, B = linear_maps(a, b)
    Q, S, R = stage_cost(a, b, w_e, w_du)
    P = np.zeros_like(A)
    for _ in range(steps):
        K = A.T @ P @ B + S
        P = Q + A.T @ P @ A - K @ K.T / (R + B.T @ P @ B)[0, 0]
        P = (P + P.T) / 2
    return P


def terminal_state(ys, us, target, na, nb):
    """``s_N`` from a positional prediction: ``ys`` = [..., y(k+N)] (past included, oldest first, at least
    na + 1 values), ``us`` = [..., u(k+N-1)] (at least nb values), the target r held."""
    dys = [ys[-1 - i] - ys[-2 - i] for i in range(na)]
    dus = [us[-j] - us[-j - 1] for j in range(1, nb)]
    return np.array([ys[-1] - target] + dys + dus)
