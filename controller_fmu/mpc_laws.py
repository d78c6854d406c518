"""A model-predictive linear part for the SISO laws (MPC, MPC-PPC), written once in CasADi.

Remark 1 of Zhang et al. (2025): the linear part of the PPC law may be any
model-based controller that keeps the error small, while the nonlinear part keeps
the funnel. Here the linear part is a linear MPC on the nominal ARX model of
Eq. 1-2, in the increments of the one-step-ahead law (so offset-free against a
constant perturbation, like Eq. 24, as long as w_u = 0: an input weight penalises u
itself and trades a steady error for a smaller u), and the PPC part moves its target
by the desired next error E*(k+1), as Eq. 24 does for the one-step-ahead law.

Problem at sample k (decisions ``du(k), ..., du(k+M-1)``, u held after them)::

    min  w_e sum_j (r - y_hat(k+j))^2 + w_u sum_j u(k+j-1)^2 + w_du sum_i du(k+i-1)^2
    s.t. |u(k+j-1)| <= u_max,  |du(k+i-1)| <= du_max,  j = 1..N, i = 1..M

with the incremental prediction ``dy(m) = -sum a_i dy(m-i) + sum b_l du(m-l)``
from the measured increments, ``y_hat(k+j) = y(k) + dy(k+1) + ... + dy(k+j)``,
and the target ``r = y_d(k+1) - E*(k+1)`` held over the horizon (the law sees
y_d up to k+1 only; without PPC, ``E* = 0``). With N = 1, no input weights and
no active bound the minimiser is the one-step-ahead law of Eq. 24 (OSAC, or
OSAC-PPC with the PPC part): test ``test_horizon_one_is_the_one_step_ahead_law``.
The control horizon M (3 unless chosen) keeps the QP small whatever N: an active-set
solver's time per sample grows fast with its number of decisions.

Solver: DAQP 0.5.1 (a dual active-set QP solver for embedded MPC) through CasADi's
``daqp`` interface, with a fixed iteration cap and a primal tolerance of 1e-9; its C
is built into the FMUs and the exported library from the registry's sources
(:mod:`fmu_builder.daqp`), allocating from a static arena. It was chosen by
measurement (``ppc-cosim bench``, ``tests/test_qp_solver.py``): on 45 000 QPs of
closed loops and random ones of the same shapes, DAQP met quadprog's objective to
1e-8 and the bounds to 1e-9 on every one, where CasADi's qrqp missed 80 (some by
the whole bound: a known class of qrqp failures, casadi issue 3141). The solution is
still accepted only if it is finite, meets the bounds and the KKT stationarity
condition to a tolerance; otherwise the law falls back to the one-step-ahead
increment law of Eq. 24 (saturated to the same bounds) and the diagnostic
``qp_fallback`` is 1.

===============  =============================================  =============
symbol           meaning                                        unit
===============  =============================================  =============
``N``            prediction horizon                             samples
``M``            control horizon (decided increments), <= N     samples
``w_e``          weight on the tracking error                   1/(unit of y)^2
``w_u``          weight on the input                            1/(unit of u)^2
``w_du``         weight on the input increment                  1/(unit of u)^2
``u_max``        bound |u| <= u_max                             unit of u
``du_max``       bound |du| <= du_max per sample                unit of u
===============  =============================================  =============
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from fmu_builder.spec import ParameterCheck
from plant_fmu.arx import ArxModel, shift_history

from .siso_laws import DIAGNOSTICS as SISO_DIAGNOSTICS
from .siso_laws import (INPUT_NAMES, PARAMETER_NAMES, STATE_HEAD, STATE_INDEX, Law, SisoLawParameters, du_history_length,
                         law_function, state_size)
from .siso_laws import initial_state as siso_initial_state
from .siso_laws import parameter_vector as siso_parameter_vector

#: Tolerance of the acceptance test: stationarity residual relative to 1 + |g|, and bound violation
#: relative to 1 + the bound (the solver's own are tighter: DAQP's primal tolerance is QP_PRIMAL_TOLERANCE).
ACCEPT_TOLERANCE = 1e-6
#: Bounds at or above this are taken as none when scaling the QP (an FMU stands for none with 1e30).
NO_BOUND = 1e20
#: The finite stand-in of "no bound" that the QP is given for an infinite u_max or du_max, from Python as
#: from the FMU (whose start values must be finite), so that Python and the FMU solve the same QP.
NO_LIMIT = 1e30
#: The QP solver: CasADi's interface to DAQP (fmu_builder/daqp.py builds its C into the FMUs and the C export).
QP_SOLVER = "daqp"
#: The solvers an MPC may be built with: DAQP, and CasADi's qrqp, the one it replaced, kept for the bench's
#: comparison in one run (it misjudges some QPs: see the module docstring).
QP_SOLVERS = ("daqp", "qrqp")
#: DAQP's primal feasibility tolerance (its default is 1e-6): the scaled QP's bounds and rows within 1e-9.
QP_PRIMAL_TOLERANCE = 1e-9
#: Control horizon M unless one is given: few decisions keep the active-set iterations cheap.
DEFAULT_MOVES = 3
#: Diagnostics of the MPC law: those of the SISO laws, then the MPC's own.
DIAGNOSTICS = tuple(SISO_DIAGNOSTICS) + ("qp_fallback", "qp_residual", "qp_violation")


@dataclass(frozen=True)
class MpcParameters:
    """The MPC linear part.

    Attributes
    ----------
    horizon : int
        N, the prediction horizon (samples), 1 <= N <= 50.
    moves : int or None
        M, the control horizon: the first M increments are decided, u is held after them;
        1 <= M <= N. None (the default) takes min(N, :data:`DEFAULT_MOVES`).
    weight_error, weight_input, weight_increment : float
        w_e > 0, w_u >= 0, w_du >= 0 (see the module docstring); the FMU's ``mpc_weight_error``,
        ``mpc_weight_input``, ``mpc_weight_increment``, whose conditions (:func:`parameter_check`) and
        messages these are.
    du_max : float
        |du| <= du_max per sample (unit of u), > 0; ``inf`` for none. (|u| <= u_max is the
        SISO law's ``u_max``.)
    ppc : bool
        True: MPC-PPC (the target moved by E*(k+1)); False: MPC alone.
    max_iter : int
        the QP solver's iteration cap, >= 1.
    qp_solver : str
        one of :data:`QP_SOLVERS` (default :data:`QP_SOLVER`).
    """

    horizon: int = 10
    moves: int | None = None
    weight_error: float = 1.0
    weight_input: float = 0.0
    weight_increment: float = 0.0
    du_max: float = math.inf
    ppc: bool = True
    max_iter: int = 100
    qp_solver: str = QP_SOLVER

    def __post_init__(self) -> None:
        check_qp_solver(self.qp_solver)
        for name, low, high in (("horizon", 1, 50), ("max_iter", 1, 10_000)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
                raise ValueError(f"{name} = {value!r}: expected an integer in {low}..{high}")
        if self.moves is None:
            object.__setattr__(self, "moves", min(self.horizon, DEFAULT_MOVES))
        if isinstance(self.moves, bool) or not isinstance(self.moves, int) or not 1 <= self.moves <= self.horizon:
            raise ValueError(f"moves = {self.moves!r}: expected an integer in 1..horizon = {self.horizon}")
        for name in ("weight_error", "weight_input", "weight_increment"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"{name} = {value!r}: expected a finite number")
        if isinstance(self.du_max, bool) or not isinstance(self.du_max, (int, float)) or math.isnan(self.du_max):
            raise ValueError(f"du_max = {self.du_max!r}: expected a number > 0 (inf for none)")
        if not isinstance(self.ppc, bool):
            raise ValueError(f"ppc = {self.ppc!r}: expected True or False")
        parameter_check().raise_errors(
            {"mpc_weight_error": self.weight_error, "mpc_weight_input": self.weight_input,
             "mpc_weight_increment": self.weight_increment, "du_max": self.du_max})


#: The FMU parameters of the MPC's tuning (law 4 of the SISO controller FMU), in the order of
#: :func:`parameter_vector`'s tail after ``ppc``.
MPC_PARAMETERS = ("mpc_weight_error", "mpc_weight_input", "mpc_weight_increment", "du_max")


@functools.cache
def parameter_check() -> ParameterCheck:
    """The MPC's conditions on :data:`MPC_PARAMETERS`, part of the SISO controller FMU's check (with law 4),
    which :class:`MpcParameters` evaluates too."""
    return ParameterCheck.of("mpc_check", MPC_PARAMETERS, (
        (lambda P: P["mpc_weight_error"] <= 0, "mpc_weight_error: expected mpc_weight_error > 0"),
        (lambda P: P["mpc_weight_input"] < 0, "mpc_weight_input: expected mpc_weight_input >= 0"),
        (lambda P: P["mpc_weight_increment"] < 0, "mpc_weight_increment: expected mpc_weight_increment >= 0"),
        (lambda P: P["du_max"] <= 0, "du_max: expected du_max > 0"),
    ))


def parameter_vector(model: ArxModel, params: SisoLawParameters, mpc: MpcParameters) -> np.ndarray:
    """``p`` of :func:`mpc_law_function`: the SISO law's, then ``[ppc, w_e, w_u, w_du, du_max]``; an infinite
    u_max or du_max is given as :data:`NO_LIMIT`. The MPC predicts over its own horizon from k: an input delay
    is refused (ValueError), as the FMU's law 4 refuses it."""
    if params.input_delay != 0:
        raise ValueError(f"input_delay = {params.input_delay}: expected 0 under the MPC (law 4, MPC-PPC), whose "
                         "MPC does not predict through a delay")
    tail = [1.0 if mpc.ppc else 0.0, mpc.weight_error, mpc.weight_input, mpc.weight_increment,
            min(mpc.du_max, NO_LIMIT)]
    p = np.concatenate([siso_parameter_vector(model, params), tail])
    u_max = len(model.a) + len(model.b) + PARAMETER_NAMES.index("u_max")
    p[u_max] = min(p[u_max], NO_LIMIT)
    return p


def mpc_state_size(na: int, nb: int, moves: int) -> int:
    """The SISO state, then the previous solution ``du(k-1), ..., du(k+M-2)`` (warm start)."""
    return state_size(na, nb) + moves


def _prediction(na: int, nb: int, horizon: int) -> ca.Function:
    """``(y, dy window, du past, a, b, z) -> (y_hat(k+1..k+N), s_N)``, affine in z = du(k..k+N-1); ``s_N`` the
    state of the incremental prediction at its end, ``[y_hat(k+N), dy(k+N..k+N-na+1), du(k+N-1..k+N-nb+1)]``
    (the level, not the error: :mod:`controller_fmu.cost_to_go`)."""
    y = ca.SX.sym("y")
    dy_window = ca.SX.sym("dy_window", na)  # dy(k), ..., dy(k-na+1)
    du_past = ca.SX.sym("du_past", nb - 1)  # du(k-1), ..., du(k-nb+1)
    a, b, z = ca.SX.sym("a", na), ca.SX.sym("b", nb), ca.SX.sym("z", horizon)
    dys = list(ca.vertsplit(dy_window))[::-1]  # oldest first: dy(k-na+1), ..., dy(k)
    dus = list(ca.vertsplit(du_past))[::-1] + list(ca.vertsplit(z))  # du(k-nb+1), ..., du(k+N-1)
    offset_du = nb - 1  # index of du(k) in dus
    y_hat, level = [], y
    for j in range(1, horizon + 1):
        m = len(dys)  # dys[m] is dy(k+j)
        dy_next = -sum(a[i - 1] * dys[m - i] for i in range(1, na + 1)) \
            + sum(b[l - 1] * dus[offset_du + j - l] for l in range(1, nb + 1))
        dys.append(dy_next)
        level = level + dy_next
        y_hat.append(level)
    s_N = ca.vertcat(level, *dys[::-1][:na], *dus[::-1][:nb - 1])
    return ca.Function("mpc_prediction", [y, dy_window, du_past, a, b, z], [ca.vertcat(*y_hat), s_N])


#: Inputs of the bounded MPC step (see :func:`qp_problem`), in order.
QP_INPUTS = ("F", "G", "target", "u_prev", "u_lo", "u_hi", "du_max", "du0_lo", "du0_hi", "w_e", "w_u", "w_du",
             "warm", "h_terminal", "g_terminal")


def _qp_symbols(horizon: int, moves: int) -> list[ca.MX]:
    sizes = {"F": (horizon, 1), "G": (horizon, horizon), "warm": (moves, 1), "h_terminal": (moves, moves),
             "g_terminal": (moves, 1)}
    return [ca.MX.sym(name, *sizes.get(name, (1, 1))) for name in QP_INPUTS]


def solution_size(moves: int) -> int:
    """Length of a raw QP solution: the scaled decisions (M), bound (M) and row (M-1) multipliers."""
    return 3 * moves - 1


@functools.lru_cache(maxsize=None)
def qp_problem(horizon: int, moves: int) -> ca.Function:
    """The bounded MPC step, as a scaled QP.

    Decisions ``z = du(k..k+M-1)``, the first M = ``moves`` increments (the control horizon);
    u is held after them, over the rest of the N = ``horizon`` predicted samples. The step
    minimises ``w_e |F + G z - target|^2 + w_u |u_prev + L z|^2 + w_du |z|^2`` over the N
    samples (``G`` given for N increments, ``L`` the running sum: ``u(k+j-1) = u_prev + z_1 +
    ... + z_j``) plus a terminal cost ``z' h_terminal z + 2 g_terminal' z`` (the cost-to-go of
    :mod:`controller_fmu.cost_to_go` at the horizon's end; zero for none) subject to
    ``u_lo <= u(k+j-1) <= u_hi``, ``|z_j| <= du_max`` for j >= 2 and ``du0_lo <= z_1 <= du0_hi``;
    ``warm`` is the previous solution (shifted here).

    ``qp_problem(*QP_INPUTS) -> (h, g, a, lba, uba, lbx, ubx, x0, d)``: the solver's data in the
    scaled variables ``z / d``.
    """
    if not 1 <= moves <= horizon:
        raise ValueError(f"moves = {moves}: expected 1 <= moves <= horizon = {horizon}")
    symbols = _qp_symbols(horizon, moves)
    F, G_full, target, u_prev, u_lo, u_hi, du_max, du0_lo, du0_hi, w_e, w_u, w_du, warm, h_t, g_t = symbols
    G = G_full[:, :moves]
    L = ca.DM(np.tril(np.ones((horizon, moves))))
    ones = ca.DM.ones(horizon)
    H = 2 * (w_e * ca.mtimes(G.T, G) + w_u * ca.mtimes(L.T, L) + w_du * ca.DM.eye(moves) + h_t)
    g = 2 * (w_e * ca.mtimes(G.T, F - target * ones) + w_u * ca.mtimes(L.T, u_prev * ones) + g_t)
    # u(k) = u_prev + z_1 is bounded through z_1's own bounds (the intersection of both): a
    # constraint row with the same gradient as a variable bound makes the active set singular.
    # After the M moves u is constant: rows for u(k+1..k+M-1) bound all of it.
    A = L[1:moves, :]
    lbx = ca.vertcat(ca.fmax(du0_lo, u_lo - u_prev), -du_max * ca.DM.ones(moves - 1))
    ubx = ca.vertcat(ca.fmin(du0_hi, u_hi - u_prev), du_max * ca.DM.ones(moves - 1))
    rows = ca.DM.ones(moves - 1)
    # Scaled, so that the solver's absolute tolerances mean the same on every problem: the variables to the
    # bound on du (z = d y), the cost to unit largest Hessian entry.
    # A bound of NO_BOUND or more (the FMU's stand-in for none) does not set the scale.
    half_range = (u_hi - u_lo) / 2
    d = ca.if_else(du_max < NO_BOUND, du_max, ca.if_else(half_range < NO_BOUND, half_range, 1.0))
    H_y = H * d**2
    c = ca.fmax(ca.mmax(ca.fabs(H_y)), 1e-300)
    # The previous solution shifted by one sample, moved into this sample's bounds: the solver's starting point.
    x0 = ca.fmin(ca.fmax(ca.vertcat(warm[1:], warm[moves - 1]) if moves > 1 else warm, lbx), ubx)
    return ca.Function(f"mpc_qp_problem_N{horizon}_M{moves}", symbols,
                       [H_y / c, g * d / c, A * d, (u_lo - u_prev) * rows, (u_hi - u_prev) * rows, lbx / d, ubx / d,
                        x0 / d, d], list(QP_INPUTS), ["h", "g", "a", "lba", "uba", "lbx", "ubx", "x0", "d"])


def check_qp_solver(name: str) -> None:
    """ValueError unless ``name`` is one of :data:`QP_SOLVERS`."""
    if name not in QP_SOLVERS:
        raise ValueError(f"qp_solver = {name!r}: expected one of {QP_SOLVERS}")


def solver_options(solver: str, max_iter: int) -> dict:
    """The CasADi conic options the law builds ``solver`` (:data:`QP_SOLVERS`) with, capped at ``max_iter``."""
    if solver == "qrqp":
        return {"max_iter": max_iter, "print_iter": False, "print_header": False, "print_info": False,
                "error_on_fail": False}
    return {"error_on_fail": False, "daqp": {"iter_limit": max_iter, "primal_tol": QP_PRIMAL_TOLERANCE}}


@functools.lru_cache(maxsize=None)
def qp_solve_function(horizon: int, moves: int, max_iter: int, solver: str = QP_SOLVER) -> ca.Function:
    """``qp_solve(*QP_INPUTS) -> s``: ``solver`` (:data:`QP_SOLVERS`) on :func:`qp_problem`, capped at
    ``max_iter`` iterations; ``s`` the solution (:func:`solution_size`) in the scaled variables, its point
    taken :func:`onto_bounds`.

    A reported success is not trusted: :func:`qp_result_function` judges ``s`` itself. When the solver
    does not report success (iteration cap, infeasible data), the generated C returns an error code before
    writing ``s``, so the FMU wrappers and the C library leave NaN there and the law falls back; from
    Python, the solver's last point comes back and the acceptance test judges it. (A failure that raised in
    Python instead would make CasADi print every input of the QP to the process's standard output.)
    """
    symbols = _qp_symbols(horizon, moves)
    h, g, a, lba, uba, lbx, ubx, x0, _ = qp_problem(horizon, moves)(*symbols)
    check_qp_solver(solver)
    qp = ca.conic("mpc_qp", solver, {"h": ca.Sparsity.dense(moves, moves), "a": a.sparsity()},
                  solver_options(solver, max_iter))
    solution = qp(h=h, g=g, a=a, lba=lba, uba=uba, lbx=lbx, ubx=ubx, x0=x0)
    return ca.Function(f"mpc_qp_solve_N{horizon}_M{moves}", symbols,
                       [ca.vertcat(onto_bounds(solution["x"], lbx, ubx), solution["lam_x"], solution["lam_a"])],
                       list(QP_INPUTS), ["s"])


def onto_bounds(x, lower, upper):
    """``x`` moved onto its simple bounds where it lies past them; NaN stays NaN (for the acceptance test to see).

    An active-set solver meets an active bound only to the rounding of its KKT solve: up to 3e-8 past it (scaled)
    on QPs whose gradient is large against their Hessian, as the exoskeleton's terminal cost makes them."""
    return ca.if_else(x < lower, lower, ca.if_else(x > upper, upper, x))


@functools.lru_cache(maxsize=None)
def qp_result_function(horizon: int, moves: int) -> ca.Function:
    """``qp_result(*QP_INPUTS, s) -> (z, accepted, residual, violation)``.

    ``accepted`` is 1 if ``s`` is finite and meets the KKT conditions of :func:`qp_problem` to
    :data:`ACCEPT_TOLERANCE`: the bounds (``violation``, in the unit of u), stationarity, and
    multipliers of the right sign on active bounds only (``residual``, relative to 1 + |g|, the
    larger of the two). The problem is strictly convex, so ``z`` (the increments) is then its
    minimiser to that tolerance.
    """
    symbols = _qp_symbols(horizon, moves)
    s = ca.MX.sym("s", solution_size(moves))
    _, _, _, u_prev, u_lo, u_hi, du_max, du0_lo, du0_hi, *_ = symbols
    h, g, a, lba, uba, lbx, ubx, _, d = qp_problem(horizon, moves)(*symbols)
    y_opt, lam_x, lam_a = s[:moves], s[moves:2 * moves], s[2 * moves:]
    z = d * y_opt
    stationarity = ca.mmax(ca.fabs(ca.mtimes(h, y_opt) + g + ca.mtimes(a.T, lam_a) + lam_x))
    # CasADi's sign convention: a positive multiplier belongs to the upper bound, a negative one to the
    # lower; each must sit on its bound (a multiplier at an infinite bound is not finite slack: refused).
    ay = ca.mtimes(a, y_opt)
    slack = ca.vertcat(*[ca.if_else(lam > 0, lam * (upper - value), ca.if_else(lam < 0, lam * (lower - value), 0.0))
                         for lam, value, lower, upper in ((lam_x, y_opt, lbx, ubx), (lam_a, ay, lba, uba))
                         if lam.numel() > 0])
    complementarity = ca.mmax(ca.fabs(slack))
    residual = ca.fmax(stationarity, complementarity) / (1 + ca.mmax(ca.fabs(g)))
    u_path = u_prev + ca.cumsum(z)
    violation = ca.mmax(ca.vertcat(ca.mmax(u_path) - u_hi, u_lo - ca.mmin(u_path), ca.mmax(ca.fabs(z[1:]) - du_max)
                                   if moves > 1 else -ca.inf, z[0] - du0_hi, du0_lo - z[0]))
    scale = 1 + ca.fmin(ca.fmax(ca.fabs(u_lo), ca.fabs(u_hi)), du_max)
    # Element by element: NaN < inf is false, while fmax and mmax would pass over a NaN.
    finite = ca.sum1(ca.fabs(s) < ca.inf) == s.numel()
    accepted = ca.logic_and(finite, ca.logic_and(residual <= ACCEPT_TOLERANCE, violation <= ACCEPT_TOLERANCE * scale))
    return ca.Function(f"mpc_qp_result_N{horizon}_M{moves}", symbols + [s], [z, accepted, residual, violation],
                       list(QP_INPUTS) + ["s"], ["z", "accepted", "residual", "violation"])


@functools.lru_cache(maxsize=None)
def prediction_matrices(na: int, nb: int, horizon: int) -> ca.Function:
    """``(y, dy window, du past, a, b) -> (F, G)``: ``y_hat(k+1..k+N) = F + G z`` (SX, exact)."""
    return _affine_in_increments(na, nb, horizon, 0, "mpc_matrices")


@functools.lru_cache(maxsize=None)
def terminal_matrices(na: int, nb: int, horizon: int) -> ca.Function:
    """``(y, dy window, du past, a, b) -> (F_s, G_s)``: the prediction's state at its end ``s_N = F_s + G_s z``
    (see :func:`_prediction`; SX, exact)."""
    return _affine_in_increments(na, nb, horizon, 1, "mpc_terminal_matrices")


def _affine_in_increments(na: int, nb: int, horizon: int, output: int, name: str) -> ca.Function:
    """One output of :func:`_prediction` as ``(offset, Jacobian)`` in z."""
    z = ca.SX.sym("z", horizon)
    y, dy_window, du_past = ca.SX.sym("y"), ca.SX.sym("dy_window", na), ca.SX.sym("du_past", nb - 1)
    a, b = ca.SX.sym("a", na), ca.SX.sym("b", nb)
    value = _prediction(na, nb, horizon)(y, dy_window, du_past, a, b, z)[output]
    offset = ca.substitute(value, z, ca.DM.zeros(horizon))
    return ca.Function(name, [y, dy_window, du_past, a, b], [offset, ca.jacobian(value, z)])


def _qp_inputs(na: int, nb: int, horizon: int, x: ca.MX, w: ca.MX, p: ca.MX) -> tuple[list, dict]:
    """The SISO MPC's QP inputs (in the order of :data:`QP_INPUTS`) and the OSAC-PPC pieces it uses."""
    n_siso, n_p = state_size(na, nb), na + nb + len(PARAMETER_NAMES)
    x_siso, warm = x[:n_siso], x[n_siso:]
    a, b = p[:na], p[na:na + nb]
    u_max = p[na + nb + PARAMETER_NAMES.index("u_max")]
    use_ppc, w_e, w_u, w_du, du_max = (p[n_p + i] for i in range(5))
    # The one-step-ahead law with PPC: funnel, E*, hold, histories and the fallback control.
    u_fallback, x_next_siso, diag = law_function(Law.OSAC_PPC, na, nb)(x_siso, w, p[:n_p])
    started, y_prev, u_prev = (x_siso[STATE_INDEX[name]] for name in ("started", "y_prev", "u_prev"))
    head = len(STATE_HEAD)
    dy_past, du_history = x_siso[head:head + na - 1], x_siso[head + na - 1:n_siso]
    du_past = du_history[:nb - 1]  # the model's; the rest serves the one-step-ahead law's input delay
    valid = 1 - diag[list(SISO_DIAGNOSTICS).index("measurement_hold")]
    E_star = diag[list(SISO_DIAGNOSTICS).index("E_star")]
    y_used = x_next_siso[STATE_INDEX["y_prev"]]
    dy = ca.if_else(started, y_used - y_prev, 0.0)
    target = ca.if_else(valid, w[2], y_used) - use_ppc * E_star
    F, G = prediction_matrices(na, nb, horizon)(y_used, ca.vertcat(dy, dy_past), du_past, a, b)
    n_z = warm.numel()  # no terminal cost: the SISO plants' horizons see their dynamics whole
    inputs = [F, G, target, u_prev, -u_max, u_max, du_max, -du_max, du_max, w_e, w_u, w_du, warm,
              ca.DM.zeros(n_z, n_z), ca.DM.zeros(n_z)]
    pieces = {"u_fallback": u_fallback, "x_next_siso": x_next_siso, "diag": diag, "valid": valid,
              "u_prev": u_prev, "du_max": du_max, "u_max": u_max, "du_history": du_history, "y_used": y_used,
              "warm": warm}
    return inputs, pieces


def _symbols(na: int, nb: int, moves: int) -> tuple[ca.MX, ca.MX, ca.MX]:
    return (ca.MX.sym("x", mpc_state_size(na, nb, moves)), ca.MX.sym("w", len(INPUT_NAMES)),
            ca.MX.sym("p", na + nb + len(PARAMETER_NAMES) + 5))


@functools.lru_cache(maxsize=None)
def mpc_solve_function(na: int, nb: int, horizon: int, moves: int, max_iter: int,
                       solver: str = QP_SOLVER) -> ca.Function:
    """``solve(x, w, p) -> s``: the QP of MPC(-PPC) at this sample, solved by :data:`QP_SOLVER` (the expensive
    stage; :func:`mpc_law_function` then judges and applies ``s``). Arguments as there."""
    x, w, p = _symbols(na, nb, moves)
    inputs, _ = _qp_inputs(na, nb, horizon, x, w, p)
    s = qp_solve_function(horizon, moves, max_iter, solver)(*inputs)
    return ca.Function(f"mpc_solve_na{na}_nb{nb}_N{horizon}_M{moves}", [x, w, p], [s], ["x", "w", "p"], ["s"])


@functools.lru_cache(maxsize=None)
def mpc_law_function(na: int, nb: int, horizon: int, moves: int) -> ca.Function:
    """``step(x, w, p, s) -> (u, x_next, diag)`` of MPC or MPC-PPC for ARX orders (na, nb).

    ``x`` (:func:`mpc_state_size`), ``w = [y(k), y_d(k), y_d(k+1)]``, ``p`` from
    :func:`parameter_vector`, ``s`` from :func:`mpc_solve_function` at the same x, w, p;
    ``diag`` in the order of :data:`DIAGNOSTICS`. The SISO OSAC-PPC law of the same orders
    supplies the funnel, E*(k+1), the measurement hold and the fallback.
    """
    x, w, p = _symbols(na, nb, moves)
    s = ca.MX.sym("s", solution_size(moves))
    inputs, P = _qp_inputs(na, nb, horizon, x, w, p)
    z, accepted, residual, violation = qp_result_function(horizon, moves)(*inputs, s)
    u_prev, du_max, u_max, valid = P["u_prev"], P["du_max"], P["u_max"], P["valid"]
    # The fallback: Eq. 24's increment, saturated to the same bounds.
    du_fallback = ca.fmin(ca.fmax(P["u_fallback"] - u_prev, -du_max), du_max)
    u_fb = ca.fmin(ca.fmax(u_prev + du_fallback, -u_max), u_max)
    u = ca.if_else(valid, ca.if_else(accepted, u_prev + z[0], u_fb), u_prev)
    du = u - u_prev
    solved = ca.if_else(accepted, z, ca.DM.zeros(moves))
    x_next_siso = P["x_next_siso"]
    # The OSAC-PPC law's next state (funnel, histories of y), with this law's u and du.
    head = len(STATE_HEAD)
    x_next = ca.vertcat(x_next_siso[:STATE_INDEX["u_prev"]], u, x_next_siso[head:head + na - 1],
                        shift_history(du, P["du_history"], du_history_length(nb)), ca.if_else(valid, solved, P["warm"]))
    diag_out = ca.vertcat(P["diag"], ca.logic_and(valid, ca.logic_not(accepted)), residual, violation)
    return ca.Function(f"mpc_na{na}_nb{nb}_N{horizon}_M{moves}", [x, w, p, s], [u, x_next, diag_out],
                       ["x", "w", "p", "s"], ["u", "x_next", "diag"])


def initial_state(na: int, nb: int, params: SisoLawParameters, moves: int, u0: float = 0.0) -> np.ndarray:
    """At rest before the first sample: the SISO law's initial state and a zero warm start."""
    return np.concatenate([siso_initial_state(na, nb, params.funnel, u0), np.zeros(moves)])
