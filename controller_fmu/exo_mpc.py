"""Mode 3 of the exoskeleton controller: MPC + feed-forward + PPC, per joint, in CasADi.

Remark 1 of Zhang et al. (2025) lets the PPC law's linear part be any model-based
controller. Here the PID of modes 0-2 is replaced, joint by joint, by the bounded MPC
step of :mod:`controller_fmu.mpc_laws`; the feed-forward of Eq. 33 and the PPC part
(the desired next error E*(k+1)) are those of mode 2 (:mod:`controller_fmu.exo_laws`).

Joint model (a derivation, stated because the paper gives none for the MPC)
---------------------------------------------------------------------------
The feed-forward ``tau_ff`` is the spring torque the nominal model needs to follow the
reference. With ``tau = tau_ff + tau_fb``, the link rows of Eq. 31 minus the same rows
along the reference leave, per joint i and to first order,

    J_i (ddq_i - ddq_ref,i) = tau_fb,i + (model error, coupling to the other joints),

where ``J_i = H_ii(q_ref(k+1))`` of the nominal model (the motor acceleration taken as
the link's, as in the feed-forward; S is strictly upper triangular, so S adds nothing to
the diagonal). The drive is taken as ideal (tau_cmd reaches the spring at once): its lag
and the rest are left to the incremental form, which treats them as a perturbation that
changes little per sample. For ``y_i = q_i - q_ref,i`` and ``tau_fb,i`` held over each
sample (zero-order hold) the double integrator is, exactly,

    y(k+1) = 2 y(k) - y(k-1) + (T^2 / (2 J_i)) [tau_fb(k) + tau_fb(k-1)],

the ARX model ``a = (-2, 1)``, ``b = T^2 / (2 J_i) (1, 1)``, which the MPC of
:func:`~controller_fmu.mpc_laws.prediction_matrices` uses in increments. The target of
``y(k+1)`` is ``-E*(k+1)`` (the PPC part: ``e = -y`` is to reach E*), held over the horizon.

Bounds: ``|tau(k)| <= tau_max`` and ``|tau(k) - tau(k-1)| <= dtau_max``. In the MPC's
input ``u = tau_fb`` they are ``-tau_max - tau_ff <= u <= tau_max - tau_ff`` and, for the
first increment, ``|du(k) + tau_ff(k) - tau_ff(k-1)| <= dtau_max``, the feed-forward held
over the horizon. The applied torque is clipped to both bounds (a no-op for an accepted
QP solution, which meets them to 1e-6); so are the fallbacks.

Fallback: if the QP solution is rejected (see :func:`~controller_fmu.mpc_laws.qp_result_function`),
the joint takes mode 2's torque (PID + FF + PPC, whose incremental form continues from the
applied torque), clipped to the rate bound; ``qp_fallback[i]`` is 1.

State: the state of :mod:`controller_fmu.exo_laws` (in which ``tau(k-1)`` is the applied
torque), then per joint ``y(k-1)``, ``dy(k-1)``, ``dtau_fb(k-1)`` and the warm start
``du(k-1..k+M-2)``.
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from plant_fmu.sea_model import sea_inertia

from .exo_laws import DIAGNOSTICS as EXO_DIAGNOSTICS
from .exo_laws import INPUTS, N, PARAMETER_SLOTS, STATE_SIZE, ExoControllerParameters, exo_law_function
from .exo_laws import named_parameters, nominal_plant_vector
from .exo_laws import initial_state as exo_initial_state
from .mpc_laws import MpcParameters, prediction_matrices, qp_result_function, qp_solve_function, solution_size

#: The horizons the FMU is built with unless told otherwise: N = 10, M = 3, qrqp capped at 100 iterations.
EXO_MPC = MpcParameters(horizon=10, moves=3, max_iter=100)
#: Diagnostics of mode 3: those of the other modes, then per joint the MPC's own.
DIAGNOSTICS = tuple(EXO_DIAGNOSTICS) + ("qp_fallback", "qp_residual", "qp_violation")
#: The joint model's ARX denominator: the double integrator.
JOINT_A = (-2.0, 1.0)


def mpc_state_size(moves: int) -> int:
    """The state of modes 0-2, then per joint y(k-1), dy(k-1), dtau_fb(k-1) and M warm-start values."""
    return STATE_SIZE + N * (3 + moves)


def initial_state(params: ExoControllerParameters, moves: int) -> np.ndarray:
    """At rest before the first sample: that of modes 0-2, no MPC history."""
    return np.concatenate([exo_initial_state(params), np.zeros(N * (3 + moves))])


def _symbols(moves: int) -> tuple[ca.MX, ca.MX, ca.MX]:
    return (ca.MX.sym("x", mpc_state_size(moves)), ca.MX.sym("w", len(INPUTS) * N),
            ca.MX.sym("p", len(PARAMETER_SLOTS)))


def _joint_problems(horizon: int, moves: int, x: ca.MX, w: ca.MX, p: ca.MX) -> tuple[list[list], dict]:
    """Per joint, the inputs of the bounded MPC step (:data:`~controller_fmu.mpc_laws.QP_INPUTS`),
    and the pieces of mode 2 the law uses."""
    P = named_parameters(p)
    tau_pid, x_next_pid, diag = exo_law_function()(x[:STATE_SIZE], w, p)
    valid = 1 - diag[EXO_DIAGNOSTICS.index("measurement_hold") * N]
    per_joint = {name: diag[EXO_DIAGNOSTICS.index(name) * N:(EXO_DIAGNOSTICS.index(name) + 1) * N]
                 for name in ("tau_ff", "E_star")}
    started = x[0]
    tau_1, ff_1 = x[1 + 4 * N:1 + 5 * N], x[1 + 5 * N:1 + 6 * N]
    tail = x[STATE_SIZE:]
    y_prev, dy_prev, du_prev = tail[:N], tail[N:2 * N], tail[2 * N:3 * N]
    warm = tail[3 * N:]
    w_used = ca.if_else(valid, w, ca.DM.zeros(w.numel()))
    q_ref, q_ref_next, q = w_used[:N], w_used[N:2 * N], w_used[(len(INPUTS) - 1) * N:]
    y = ca.if_else(valid, q - q_ref, y_prev)
    dy = ca.if_else(started, y - y_prev, 0.0)
    inertia = ca.diag(sea_inertia()(q_ref_next, nominal_plant_vector(p))[0])
    ff = per_joint["tau_ff"]
    u_prev = tau_1 - ff_1
    problems = []
    for i in range(N):
        b = P["T"] ** 2 / (2 * inertia[i])
        F, G = prediction_matrices(2, 2, horizon)(y[i], ca.vertcat(dy[i], dy_prev[i]), du_prev[i],
                                                  ca.DM(JOINT_A), ca.vertcat(b, b))
        rate, change = P["dtau_max"][i], ff[i] - ff_1[i]
        problems.append([F, G, -per_joint["E_star"][i], u_prev[i], -P["tau_max"][i] - ff[i],
                         P["tau_max"][i] - ff[i], rate, -rate - change, rate - change,
                         P["mpc_weight_error"][i], P["mpc_weight_input"][i], P["mpc_weight_increment"][i],
                         warm[i * moves:(i + 1) * moves]])
    pieces = {"tau_pid": tau_pid, "x_next_pid": x_next_pid, "diag": diag, "valid": valid, "tau_1": tau_1,
              "ff": ff, "u_prev": u_prev, "y": y, "dy": dy, "tail": tail, "P": P}
    return problems, pieces


@functools.lru_cache(maxsize=None)
def exo_mpc_solve_function(horizon: int, moves: int, max_iter: int) -> ca.Function:
    """``solve(x, w, p) -> s``: the three joints' QPs of this sample, solved by qrqp (the
    expensive stage; :func:`exo_mpc_law_function` judges and applies ``s``)."""
    x, w, p = _symbols(moves)
    problems, _ = _joint_problems(horizon, moves, x, w, p)
    solve = qp_solve_function(horizon, moves, max_iter)
    s = ca.vertcat(*[solve(*problem) for problem in problems])
    return ca.Function(f"exo_mpc_solve_N{horizon}_M{moves}", [x, w, p], [s], ["x", "w", "p"], ["s"])


@functools.lru_cache(maxsize=None)
def exo_mpc_law_function(horizon: int, moves: int) -> ca.Function:
    """``law(x, w, p, s) -> (tau, x_next, diag)`` of mode 3.

    ``x`` (:func:`mpc_state_size`), ``w`` and ``p`` as for
    :func:`~controller_fmu.exo_laws.exo_law_function`, ``s`` from :func:`exo_mpc_solve_function`
    at the same x, w, p; ``diag`` in the order of :data:`DIAGNOSTICS` (3 each, 1 for
    ``measurement_hold``).
    """
    x, w, p = _symbols(moves)
    n_s = solution_size(moves)
    s = ca.MX.sym("s", N * n_s)
    problems, pieces = _joint_problems(horizon, moves, x, w, p)
    P, valid, tau_1, ff, u_prev = pieces["P"], pieces["valid"], pieces["tau_1"], pieces["ff"], pieces["u_prev"]
    result = qp_result_function(horizon, moves)
    taus, fallbacks, residuals, violations, warms = [], [], [], [], []
    for i in range(N):
        z, accepted, residual, violation = result(*problems[i], s[i * n_s:(i + 1) * n_s])
        wanted = ca.if_else(accepted, ff[i] + u_prev[i] + z[0], pieces["tau_pid"][i])
        rate, limit = P["dtau_max"][i], P["tau_max"][i]
        low, high = ca.fmax(tau_1[i] - rate, -limit), ca.fmin(tau_1[i] + rate, limit)
        taus.append(ca.if_else(valid, ca.fmin(ca.fmax(wanted, low), high), tau_1[i]))
        fallbacks.append(ca.logic_and(valid, ca.logic_not(accepted)))
        residuals.append(residual)
        violations.append(violation)
        warms.append(ca.if_else(accepted, z, ca.DM.zeros(moves)))
    tau = ca.vertcat(*taus)
    # Mode 2's state with the applied torque as tau(k-1): the fallback's incremental form continues from it.
    x_next_pid = pieces["x_next_pid"]
    x_next_exo = ca.vertcat(x_next_pid[:1 + 4 * N], tau, x_next_pid[1 + 5 * N:])
    tail = pieces["tail"]
    tail_next = ca.if_else(valid, ca.vertcat(pieces["y"], pieces["dy"], (tau - ff) - u_prev, *warms), tail)
    diag = ca.vertcat(pieces["diag"], *fallbacks, *residuals, *violations)
    return ca.Function(f"exo_mpc_N{horizon}_M{moves}", [x, w, p, s], [tau, ca.vertcat(x_next_exo, tail_next), diag],
                       ["x", "w", "p", "s"], ["tau", "x_next", "diag"])


@functools.lru_cache(maxsize=None)
def exo_mpc_step_function(horizon: int, moves: int, max_iter: int) -> ca.Function:
    """``step(x, w, p) -> (tau, x_next, diag)``: the law on the solve stage's solution, one call
    for a Python loop."""
    x, w, p = _symbols(moves)
    s = exo_mpc_solve_function(horizon, moves, max_iter)(x, w, p)
    tau, x_next, diag = exo_mpc_law_function(horizon, moves)(x, w, p, s)
    return ca.Function(f"exo_mpc_step_N{horizon}_M{moves}", [x, w, p], [tau, x_next, diag],
                       ["x", "w", "p"], ["tau", "x_next", "diag"])


def diagnostic(diag: np.ndarray, name: str) -> np.ndarray:
    """The entries of one diagnostic of mode 3 in a ``diag`` vector (3 values, 1 for measurement_hold)."""
    index = DIAGNOSTICS.index(name)
    hold = EXO_DIAGNOSTICS.index("measurement_hold")
    start = index * N - (N - 1 if index > hold else 0)
    return np.asarray(diag).ravel()[start:start + (1 if name == "measurement_hold" else N)]
