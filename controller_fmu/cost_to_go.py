"""The MPC's terminal cost: the infinite-horizon cost of an ARX model in increments, in CasADi.

A horizon shorter than the plant's slow dynamics sees too little of what an input does
(the SEA joints' spring-rotor modes last 37-72 ms, against 10 ms for N = 10 at 1 ms).
The standard remedy is to charge the predicted state at the horizon's end with the cost
that the rest would take under the unconstrained optimal (LQR) control: the MPC then
behaves like the infinite-horizon controller wherever no bound is active.

The state at sample m is that of the incremental prediction of :mod:`controller_fmu.mpc_laws`::

    s(m) = [e(m), dy(m), ..., dy(m-na+1), du(m-1), ..., du(m-nb+1)]

with ``e = y - r`` (the target r held), input ``du(m)``; the stage cost is the MPC's without
its input weight, ``w_e e(m+1)^2 + w_du du(m)^2``. The input weight w_u is left out: under a
free rigid-body mode (a root of A(z^-1) at z = 1, as in the exoskeleton's joint models) a held
input moves the output forever, so no input sequence that ends at rest on the target has a
finite input cost in general (the DARE with u in the state has no stabilizing solution).
The cost from sample m on is ``s(m)' P s(m)``
with P the stabilizing solution of the discrete algebraic Riccati equation (DARE), here the
limit of the Riccati recursion from P = 0 (the cost of ever more samples), run for
:data:`RICCATI_STEPS` steps; its residual is returned, for the FMU's check. The recursion
is used rather than a faster doubling algorithm because these ARX forms are ill-conditioned
(poles near 1 at fast sampling: P spans 20 decades), and the recursion, being a contraction,
does not accumulate rounding: it meets the DARE to 1e-13 to 1e-8, where a doubling algorithm
was at 1e-3 (``tests/test_cost_to_go.py`` compares it with SciPy's DARE solver). It needs
``R = w_e b_1^2 + w_du > 0`` and a model whose unstable modes the input moves.

=========  ==============================================  ==================
symbol     meaning                                         unit
=========  ==============================================  ==================
``P``      weight of the cost-to-go, (na+nb+1) square       that of s, squared
``w_e``    weight on the error                              1/(unit of y)^2
``w_du``   weight on the input increment                    1/(unit of u)^2
=========  ==============================================  ==================
"""

from __future__ import annotations

import functools

import casadi as ca

#: Steps of the Riccati recursion from P = 0: the cost of that many samples. Its error shrinks by about the square of
#: the closed loop's slowest pole each step (0.97 or less on the exoskeleton's joints at the shipped weights); 4000
#: steps reach the rounding floor (a residual of 1e-13 to 1e-8) for w_du from 1e-6 to 1 on all three.
RICCATI_STEPS = 4000
#: The DARE's residual, relative to the size of P, above which the cost-to-go counts as not converged: far above
#: the rounding floor, far below what a recursion that has not converged or diverged leaves (O(1) or not finite).
RESIDUAL_TOLERANCE = 1e-6


def state_size(na: int, nb: int) -> int:
    """Length of the incremental state s (module docstring)."""
    return na + nb


def incremental_system(a, b) -> tuple:
    """``(A, B)`` of ``s(m+1) = A s(m) + B du(m)`` for the model's ``a`` (na) and ``b`` (nb), CasADi SX."""
    na, nb = a.numel(), b.numel()
    n = state_size(na, nb)
    A, B = ca.SX.zeros(n, n), ca.SX.zeros(n, 1)
    # dy(m+1) = -a_1 dy(m) - ... - a_na dy(m-na+1) + b_1 du(m) + b_2 du(m-1) + ... + b_nb du(m-nb+1)
    for i in range(na):
        A[1, 1 + i] = -a[i]
    for j in range(1, nb):
        A[1, 1 + na + j - 1] = b[j]
    B[1] = b[0]
    A[0, :] = A[1, :]  # e(m+1) = e(m) + dy(m+1)
    A[0, 0] = 1.0
    B[0] = B[1]
    for i in range(1, na):  # the older increments shift down
        A[1 + i, i] = 1.0
    if nb > 1:
        B[1 + na] = 1.0  # du(m) becomes the newest past increment
        for j in range(1, nb - 1):
            A[1 + na + j, na + j] = 1.0
    return A, B


def _stage_cost(A, B, w_e, w_du) -> tuple:
    """``(Q, S, R)`` of the stage cost ``s'Q s + 2 s'S du + R du^2`` (module docstring)."""
    C_e, D_e = A[0, :], B[0]  # e(m+1) = C_e s + D_e du
    Q = w_e * ca.mtimes(C_e.T, C_e)
    S = w_e * C_e.T * D_e
    R = w_e * D_e ** 2 + w_du
    return Q, S, R


@functools.lru_cache(maxsize=None)
def _riccati_map(na: int, nb: int) -> ca.Function:
    """``(a, b, w_e, w_du, P) -> Q + A'PA - (A'PB + S)(R + B'PB)^-1(B'PA + S')``: the cost of one more sample
    before a cost-to-go P; the DARE is its fixed point."""
    a, b = ca.SX.sym("a", na), ca.SX.sym("b", nb)
    w_e, w_du = ca.SX.sym("w_e"), ca.SX.sym("w_du")
    n = state_size(na, nb)
    P = ca.SX.sym("P", n, n)
    A, B = incremental_system(a, b)
    Q, S, R = _stage_cost(A, B, w_e, w_du)
    K = ca.mtimes(A.T, ca.mtimes(P, B)) + S
    return ca.Function("riccati_map", [a, b, w_e, w_du, P],
                       [Q + ca.mtimes([A.T, P, A]) - ca.mtimes(K, K.T) / (R + ca.mtimes([B.T, P, B]))])


@functools.lru_cache(maxsize=None)
def _riccati_step(na: int, nb: int) -> ca.Function:
    """``[P_k, a, b, w_e, w_du] -> [P_k+1, a, b, w_e, w_du]``: one step of the Riccati recursion (the model and
    weights carried along, so that a fold of it needs no other input)."""
    n = state_size(na, nb)
    x = ca.SX.sym("x", n * n + na + nb + 2)
    a, b, w_e, w_du = x[n * n:n * n + na], x[n * n + na:n * n + na + nb], x[-2], x[-1]
    P_next = _riccati_map(na, nb)(a, b, w_e, w_du, ca.reshape(x[:n * n], n, n))
    # Symmetrised: rounding would otherwise let P drift from its transpose.
    return ca.Function("riccati_step", [x], [ca.vertcat(ca.vec((P_next + P_next.T) / 2), x[n * n:])])


@functools.lru_cache(maxsize=None)
def cost_to_go_function(na: int, nb: int) -> ca.Function:
    """``cost_to_go(a, b, w_e, w_du) -> (P, residual)``: the weight of the cost-to-go (module docstring)
    and the DARE's residual at it, relative to 1 + max|P|."""
    n = state_size(na, nb)
    a, b, w_e, w_du = ca.MX.sym("a", na), ca.MX.sym("b", nb), ca.MX.sym("w_e"), ca.MX.sym("w_du")
    # The steps as a loop in the generated C, not unrolled (the cost-to-go is evaluated once, at initialization).
    last = _riccati_step(na, nb).fold(RICCATI_STEPS)(ca.vertcat(ca.DM.zeros(n * n), a, b, w_e, w_du))
    P = ca.reshape(last[:n * n], n, n)
    residual = _residual(na, nb)(a, b, w_e, w_du, P)
    return ca.Function(f"cost_to_go_na{na}_nb{nb}", [a, b, w_e, w_du], [P, residual],
                       ["a", "b", "w_e", "w_du"], ["P", "residual"])


@functools.lru_cache(maxsize=None)
def _residual(na: int, nb: int) -> ca.Function:
    """The DARE's residual at P, :func:`_riccati_map` minus P, largest entry relative to 1 + max|P|."""
    a, b = ca.SX.sym("a", na), ca.SX.sym("b", nb)
    w_e, w_du = ca.SX.sym("w_e"), ca.SX.sym("w_du")
    n = state_size(na, nb)
    P = ca.SX.sym("P", n, n)
    relative = ca.mmax(ca.fabs(_riccati_map(na, nb)(a, b, w_e, w_du, P) - P)) / (1 + ca.mmax(ca.fabs(P)))
    return ca.Function("dare_residual", [a, b, w_e, w_du, P], [relative])
