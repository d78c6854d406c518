"""Mode 3 of the exoskeleton controller: MPC + feed-forward + PPC, per joint, in CasADi.

Remark 1 of Zhang et al. (2025) lets the PPC law's linear part be any model-based
controller. Here the PID of modes 0-2 is replaced, joint by joint, by the bounded MPC
step of :mod:`controller_fmu.mpc_laws`; the feed-forward of Eq. 33 and the PPC part
(the desired next error E*(k+1)) are those of mode 2 (:mod:`controller_fmu.exo_laws`).

Joint model (a derivation: the paper gives none for an MPC)
-----------------------------------------------------------
The feed-forward ``tau_ff`` is the motor torque of Eq. 31 on the nominal model (mode 1's);
the MPC acts on what is left, ``tau_fb = tau - tau_ff``, and on the deviation
``y = q - q_ref``. Per joint the model is the SEA joint linearized and decoupled from the
others (the feed-forward carries gravity, the coupling and the reference's own motion),
with the link inertia ``J = H_ii`` and the gravity stiffness ``k_g = dG_i/dq_i`` of the nominal
model at the gait's mean posture:

    J ddq          = K (theta - q) + D (dtheta - dq) - b_q dq - k_g q         (link)
    B ddtheta      = tau_m - K (theta - q) - D (dtheta - dq) - b_m dtheta     (rotor, B = J_m N^2)
    T_c dtau_m/dt  = tau_cmd - tau_m                                          (current loop)

five states, input ``tau_cmd``, output ``q`` (motor side referred to the link; Coulomb
friction left out). Discretized with a zero-order hold at T, its transfer function is
an ARX model of order (5, 5) (:func:`joint_models`); the MPC predicts with it in increments,
like the SISO laws, so a slowly varying model error acts as a constant perturbation.
The spring and the rotor are in the model because they dominate the joint: the rotor,
B = J_m N^2 = 0.26 kg m^2 at every joint, outweighs the foot's 0.0097 kg m^2 many times.

Why the locked-joint inertia H_ii and not the free-joint one 1/(H^-1)_ii: the other joints are
not free but held to their references by their own controllers (a locked joint is the limit
of a stiff one); and Table 1's mass matrix, as printed, is indefinite at the gait's mean
posture (eigenvalues -0.022, 0.0095, 0.375 kg m^2), so that its free-joint inertia is
negative at hip and knee: no physical model can be built on it. The gravity stiffness
(11.5, 2.6 and 0.0015 N.m/rad) changes the tracking little; it is kept because it belongs
to the deviation's dynamics. One model per joint at one posture (not scheduled along the
gait): the increments absorb the slow change of the joint's terms as a perturbation.

Terminal cost: the horizon N = 10 (10 ms) is short against the joints' spring-rotor periods
(72, 50 and 37 ms), and alone it does not track (RMS errors of 15-23 degrees). The predicted
state at the horizon's end is therefore charged with ``w_t`` times the joint model's
infinite-horizon cost of w_e and w_du (:mod:`controller_fmu.cost_to_go`), computed once at
initialization from the model and weights and kept in the state.

The target of ``y(k+1)`` is ``-E*(k+1)`` (``e = -y`` is to reach E*), held over the horizon.

Bounds: ``|tau(k)| <= tau_max`` and ``|tau(k) - tau(k-1)| <= dtau_max``. In the MPC's
input ``u = tau_fb`` they are ``-tau_max - tau_ff <= u <= tau_max - tau_ff`` and, for the
first increment, ``|du(k) + tau_ff(k) - tau_ff(k-1)| <= dtau_max``, the feed-forward held
over the horizon. Before the first sample the torque is taken as ``tau_0 + tau_ff(0)``:
the controller takes over a leg its feed-forward holds. The applied torque is clipped to
both bounds (a no-op for an accepted QP solution, which meets them to 1e-6), and so is
the fallback.

Fallback: if a joint's QP solution is rejected (:func:`~controller_fmu.mpc_laws.qp_result_function`),
the joint takes mode 2's torque (PID + FF + PPC, whose incremental form continues from the
applied torque), clipped to the bounds; ``qp_fallback[i]`` is 1.

State: the state of :mod:`controller_fmu.exo_laws` (in which ``tau(k-1)`` is the applied
torque), then per joint ``y(k-1)``, ``dy(k-1..k-4)``, ``dtau_fb(k-1..k-4)``, the warm
start ``du(k-1..k+M-2)`` and the cost-to-go weight ``w_t P`` (10 x 10, by columns; set at
initialization, constant after).

========================  ==============================================  ============
parameter                 meaning                                         unit
========================  ==============================================  ============
``horizon``               prediction horizon N                            samples
``moves``                 control horizon M                               samples
``dtau_max``              rate bound per sample                           N.m
``mpc_weight_error``      w_e, weight on the predicted deviation          1/rad^2
``mpc_weight_input``      w_u, weight on tau_fb                           1/(N.m)^2
``mpc_weight_increment``  w_du, weight on the increment of tau_fb         1/(N.m)^2
``mpc_weight_terminal``   w_t, weight on the cost-to-go at the end        -
``models``                per joint ARX model, y in rad per u in N.m      -
========================  ==============================================  ============

The default models are those of Table 1 (:data:`~controller_fmu.nominal_model.TABLE1`) at T = 1 ms: a
controller with another T or nominal model needs ``models=joint_models(nominal, T=T)``. A NaN input
at the very first sample holds ``tau_0``, while the next sample's rate bound is measured from
``tau_0 + tau_ff(0)``; and if ``|tau_0 + tau_ff(0)| > tau_max`` the first QP's bounds cross and the
joint falls back (both only at the start).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from fmu_builder.spec import ParameterCheck
from fmu_builder.step_rule import SAMPLE_TIME
from plant_fmu.arx import ArxModel, shift_history
from plant_fmu.gait_reference import GaitParameters, evaluate
from plant_fmu.sea_model import sea_hcg
from plant_fmu.sea_parameters import JOINT_NAMES, TRUE_PLANT, SeaParameters

from .exo_laws import DIAGNOSTICS as EXO_DIAGNOSTICS
from .exo_laws import (INPUT_NAMES, INPUTS, N, PARAMETER_SLOTS, STATE_BLOCKS, STATE_SIZE, ExoControllerParameters,
                       ExoMode, exo_law_function)
from .exo_laws import initial_state as exo_initial_state
from .exo_laws import named_parameters
from .exo_laws import parameter_vector as exo_parameter_vector
from .nominal_model import TABLE1, NominalModel
from .cost_to_go import RESIDUAL_TOLERANCE, cost_to_go_function
from .cost_to_go import state_size as terminal_state_size
from .mpc_laws import (QP_SOLVER, check_qp_solver, prediction_matrices, qp_result_function, qp_solve_function,
                       solution_size, terminal_matrices)

#: Order (na = nb) of each joint's ARX model.
JOINT_ORDER = 5
#: Per joint, the measured past the prediction starts from: y(k-1), 4 dy, 4 dtau_fb.
HISTORY_SIZE = 2 * JOINT_ORDER - 1
#: Diagnostics of mode 3: those of the other modes, then per joint the MPC's own.
DIAGNOSTICS = tuple(EXO_DIAGNOSTICS) + ("qp_fallback", "qp_residual", "qp_violation")
#: Per-joint tuning of mode 3, in the order of its parameter vector (after the models): (name, unit, meaning).
JOINT_TUNING = (("dtau_max", "N.m", "rate bound |tau(k) - tau(k-1)| <= dtau_max per sample, > 0"),
                ("mpc_weight_error", "", "MPC weight w_e on the predicted deviation q - q_ref, > 0, in 1/rad^2"),
                ("mpc_weight_input", "", "MPC weight w_u on tau_fb = tau - tau_ff, >= 0, in 1/(N.m)^2"),
                ("mpc_weight_increment", "", "MPC weight w_du on the increment of tau_fb, >= 0, in 1/(N.m)^2"),
                ("mpc_weight_terminal", "", "MPC weight w_t on the joint model's cost-to-go at the horizon's end "
                 "(1: the infinite-horizon cost of w_e and w_du; 0: none), >= 0"))
#: Length of a joint's incremental state at the horizon's end (:mod:`controller_fmu.cost_to_go`), the side of its
#: cost-to-go weight P.
TERMINAL_SIZE = terminal_state_size(JOINT_ORDER, JOINT_ORDER)


def joint_models(nominal: NominalModel = TABLE1, drives: SeaParameters = TRUE_PLANT,
                 posture: np.ndarray | None = None, T: float = SAMPLE_TIME) -> tuple[ArxModel, ...]:
    """Per joint, the ARX model (order 5, 5) of the module docstring: ``q`` (rad) per ``tau_cmd``
    (N.m), zero-order hold at ``T`` (s), link inertia ``H_ii`` and gravity stiffness ``dG_i/dq_i`` of
    ``nominal`` at ``posture`` (rad; default the mean of one gait cycle); springs, rotors, friction
    and drive from the catalogue values ``drives`` (the links of ``drives`` are not used)."""
    from scipy.signal import cont2discrete, ss2tf  # seconds to import: only when a model is built

    if posture is None:
        gait = GaitParameters()
        posture = evaluate(gait, np.arange(0.0, gait.period, T) + gait.ramp_time)[0].mean(axis=0)
    q = ca.SX.sym("q", N)
    H, _, G = sea_hcg()(q, ca.DM.zeros(N), nominal.plant_vector())
    terms = ca.Function("joint_terms", [q], [H, ca.jacobian(G, q)])(np.asarray(posture, dtype=float))
    H, G_q = (np.asarray(term) for term in terms)
    joints, drive = drives.joints, drives.drive
    models = []
    for i in range(N):
        J, k_g, B, K, D = H[i, i], G_q[i, i], joints.J_m[i] * joints.N[i] ** 2, joints.K[i], joints.D[i]
        T_c = drive.T_c
        # States q, dq, theta, dtheta, tau_m.
        A = np.array([[0.0, 1.0, 0.0, 0.0, 0.0],
                      [-(K + k_g) / J, -(D + joints.b_q[i]) / J, K / J, D / J, 0.0],
                      [0.0, 0.0, 0.0, 1.0, 0.0],
                      [K / B, D / B, -K / B, -(D + joints.b_m[i]) / B, 1.0 / B],
                      [0.0, 0.0, 0.0, 0.0, -1.0 / T_c]])
        b = np.array([[0.0], [0.0], [0.0], [0.0], [1.0 / T_c]])
        c = np.array([[1.0, 0.0, 0.0, 0.0, 0.0]])
        Ad, Bd, Cd, Dd, _ = cont2discrete((A, b, c, np.zeros((1, 1))), T, method="zoh")
        numerator, denominator = ss2tf(Ad, Bd, Cd, Dd)
        numerator, denominator = numerator.ravel() / denominator[0], denominator / denominator[0]
        models.append(ArxModel(tuple(denominator[1:]), tuple(numerator[1:])))
    return tuple(models)


@dataclass(frozen=True)
class ExoMpcParameters:
    """Mode 3's MPC, per joint (hip, knee, ankle).

    Attributes
    ----------
    horizon, moves : int
        N (1..200) and M (1..N), samples; fixed when an FMU is built.
    max_iter : int
        the QP solver's iteration cap, >= 1; fixed when an FMU is built.
    qp_solver : str
        one of :data:`controller_fmu.mpc_laws.QP_SOLVERS`; fixed when an FMU is built.
    dtau_max, mpc_weight_error, mpc_weight_input, mpc_weight_increment, mpc_weight_terminal : tuple of 3 float
        :data:`JOINT_TUNING`.
    models : tuple of 3 ArxModel
        The joint models, orders up to 5 (:func:`joint_models` by default).

    Defaults (ASSUMED): w_du = 1e-5 at the hip and 1e-4 at knee and ankle, dtau_max = 3 N.m
    per sample (3 kN.m/s), tuned on 2 s of Example 3 with N = 40 and no terminal cost; now
    N = 10 with the terminal cost at w_t = 1 (the infinite-horizon cost), which tracks at every
    joint where N = 10 alone did not (docs/mpc.md).
    """

    horizon: int = 10
    moves: int = 3
    max_iter: int = 100
    qp_solver: str = QP_SOLVER
    dtau_max: tuple[float, float, float] = (3.0, 3.0, 3.0)
    mpc_weight_error: tuple[float, float, float] = (1.0, 1.0, 1.0)
    mpc_weight_input: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mpc_weight_increment: tuple[float, float, float] = (1e-5, 1e-4, 1e-4)
    mpc_weight_terminal: tuple[float, float, float] = (1.0, 1.0, 1.0)
    models: tuple[ArxModel, ...] = field(default_factory=joint_models)

    def __post_init__(self) -> None:
        check_qp_solver(self.qp_solver)
        for name, low, high in (("horizon", 1, 200), ("moves", 1, self.horizon), ("max_iter", 1, 10_000)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
                raise ValueError(f"{name} = {value!r}: expected an integer in {low}..{high}")
        for name, _, _ in JOINT_TUNING:
            values = tuple(getattr(self, name))
            if len(values) != N or any(isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)
                                       for v in values):
                raise ValueError(f"{name} = {values!r}: expected {N} finite numbers ({', '.join(JOINT_NAMES)})")
            object.__setattr__(self, name, tuple(float(v) for v in values))
        object.__setattr__(self, "models", tuple(self.models))  # hashable: specs are cached by it
        if len(self.models) != N or any(not isinstance(m, ArxModel) or m.na > JOINT_ORDER or m.nb > JOINT_ORDER
                                        for m in self.models):
            raise ValueError(f"models: expected {N} ArxModel of orders up to {JOINT_ORDER}")
        # The conditions the FMU checks at fmi2ExitInitializationMode: one source.
        parameter_check().raise_errors(dict(zip(parameter_names(), parameter_vector(self))))


@functools.cache
def default_mpc() -> ExoMpcParameters:
    """The MPC the exoskeleton FMU is built with unless told otherwise (its joint models built on first use)."""
    return ExoMpcParameters()


def parameter_names() -> tuple[str, ...]:
    """FMU names of mode 3's parameter vector: the models, then :data:`JOINT_TUNING` per joint."""
    names = [f"mpc_{joint}_{c}[{j}]" for c in ("a", "b") for joint in JOINT_NAMES for j in range(1, JOINT_ORDER + 1)]
    return tuple(names + [f"{name}[{i + 1}]" for name, _, _ in JOINT_TUNING for i in range(N)])


def parameter_vector(mpc: ExoMpcParameters) -> np.ndarray:
    """Mode 3's parameter vector, in the order of :func:`parameter_names` (coefficients padded with 0)."""
    padded = [list(getattr(m, c)) + [0.0] * (JOINT_ORDER - len(getattr(m, c))) for c in ("a", "b") for m in mpc.models]
    tuning = [v for name, _, _ in JOINT_TUNING for v in getattr(mpc, name)]
    return np.array([v for row in padded for v in row] + tuning, dtype=float)


def parameter_description(name: str) -> tuple[str, str, float]:
    """(description, unit, minimum) of one of :func:`parameter_names` as an FMU parameter."""
    base, index = name.split("[")
    index = int(index[:-1])
    for tuning, unit, meaning in JOINT_TUNING:
        if base == tuning:
            return f"{JOINT_NAMES[index - 1]}: mode 3: {meaning}", unit, 0.0
    joint, coefficient = base.split("_")[1:]
    kind = "A(z^-1), 1 + a_1 z^-1 + ..." if coefficient == "a" else "B(z^-1), b_1 z^-1 + ..., in rad per N.m"
    return (f"{joint}: mode 3: coefficient {coefficient}_{index} of the joint model's {kind} "
            f"(q - q_ref per tau - tau_ff; 0 above the model's order)", "", -math.inf)


@functools.cache
def parameter_check() -> ParameterCheck:
    """The conditions on mode 3's parameters (:func:`parameter_names`), part of the FMU's check, which
    :class:`ExoMpcParameters` evaluates too: the signs of the tuning, and a cost-to-go that converged
    wherever it is weighted (the joint's model, w_e and w_du set it)."""
    conditions = []
    for name, _, _ in JOINT_TUNING:
        strict = name in ("dtau_max", "mpc_weight_error")
        for i in range(1, N + 1):
            slot = f"{name}[{i}]"
            violated = (lambda P, s=slot: P[s] <= 0) if strict else (lambda P, s=slot: P[s] < 0)
            conditions.append((violated, f"{slot}: expected {name} {'>' if strict else '>='} 0"))
    for i, joint in enumerate(JOINT_NAMES):
        def diverged(P, i=i):
            _, residual = _cost_to_go(P, i)
            return ca.logic_and(P[f"mpc_weight_terminal[{i + 1}]"] > 0,
                                ca.logic_not(residual <= RESIDUAL_TOLERANCE))  # NaN counts as diverged
        conditions.append((diverged, f"mpc_weight_terminal[{i + 1}]: the cost-to-go of the {joint}'s model "
                           f"(mpc_{joint}_a, mpc_{joint}_b) under mpc_weight_error[{i + 1}] and "
                           f"mpc_weight_increment[{i + 1}] did not converge: expected a model whose unstable modes "
                           f"the torque moves, and w_e b_1^2 + w_du > 0 (or mpc_weight_terminal[{i + 1}] = 0)"))
    return ParameterCheck.of("exo_mpc_check", parameter_names(), conditions, symbol=ca.MX)


def _cost_to_go(P: dict, joint: int) -> tuple:
    """``(w_t P_joint, residual)`` of one joint, from mode 3's parameters by FMU name (:func:`parameter_names`)."""
    name = JOINT_NAMES[joint]
    a = ca.vertcat(*[P[f"mpc_{name}_a[{j}]"] for j in range(1, JOINT_ORDER + 1)])
    b = ca.vertcat(*[P[f"mpc_{name}_b[{j}]"] for j in range(1, JOINT_ORDER + 1)])
    weight, residual = cost_to_go_function(JOINT_ORDER, JOINT_ORDER)(
        a, b, P[f"mpc_weight_error[{joint + 1}]"], P[f"mpc_weight_increment[{joint + 1}]"])
    return P[f"mpc_weight_terminal[{joint + 1}]"] * weight, residual


def _joint_tail_size(moves: int) -> int:
    """Per joint: the history (:data:`HISTORY_SIZE`), M warm-start values, the cost-to-go weight (TERMINAL_SIZE^2)."""
    return HISTORY_SIZE + moves + TERMINAL_SIZE ** 2


def mpc_state_size(moves: int) -> int:
    """The state of modes 0-2, then per joint :func:`_joint_tail_size` values."""
    return STATE_SIZE + N * _joint_tail_size(moves)


@functools.lru_cache(maxsize=None)
def mpc_initial_function(moves: int) -> ca.Function:
    """``(p_mpc) -> x0_mpc``: mode 3's part of the state at the end of initialization: no history, and each
    joint's cost-to-go weight ``w_t P`` (computed here once: it depends on parameters only)."""
    p_mpc = ca.MX.sym("p_mpc", len(parameter_names()))
    P = dict(zip(parameter_names(), ca.vertsplit(p_mpc)))
    tails = [ca.vertcat(ca.DM.zeros(HISTORY_SIZE + moves), ca.vec(_cost_to_go(P, i)[0])) for i in range(N)]
    return ca.Function("exo_mpc_initial", [p_mpc], [ca.vertcat(*tails)], ["p_mpc"], ["x0_mpc"])


def initial_state(params: ExoControllerParameters, mpc: ExoMpcParameters) -> np.ndarray:
    """At rest before the first sample: that of modes 0-2, no MPC history, the cost-to-go weights."""
    return np.concatenate([exo_initial_state(params),
                           np.asarray(mpc_initial_function(mpc.moves)(parameter_vector(mpc))).ravel()])


def _block(name: str) -> slice:
    """The slots of one per-joint block of the modes 0-2 state (:data:`~controller_fmu.exo_laws.STATE_BLOCKS`)."""
    start = 1 + STATE_BLOCKS.index(name) * N
    return slice(start, start + N)


def _symbols(moves: int) -> tuple[ca.MX, ca.MX, ca.MX, ca.MX]:
    return (ca.MX.sym("x", mpc_state_size(moves)), ca.MX.sym("w", len(INPUTS) * N),
            ca.MX.sym("p", len(PARAMETER_SLOTS)), ca.MX.sym("p_mpc", len(parameter_names())))


def _joint_problems(horizon: int, moves: int, x, w, p, p_mpc) -> tuple[list[list], dict]:
    """Per joint, the inputs of the bounded MPC step (:data:`~controller_fmu.mpc_laws.QP_INPUTS`),
    and the pieces of mode 2 the law uses."""
    P = named_parameters(p)
    n_c = N * JOINT_ORDER
    a, b = p_mpc[:n_c], p_mpc[n_c:2 * n_c]
    tuning = {name: p_mpc[2 * n_c + k * N:2 * n_c + (k + 1) * N] for k, (name, _, _) in enumerate(JOINT_TUNING)}
    tau_pid, x_next_pid, diag = exo_law_function()(x[:STATE_SIZE], w, p)
    valid = 1 - diag[EXO_DIAGNOSTICS.index("measurement_hold") * N]
    ff = diag[EXO_DIAGNOSTICS.index("tau_ff") * N:(EXO_DIAGNOSTICS.index("tau_ff") + 1) * N]
    E_star = diag[EXO_DIAGNOSTICS.index("E_star") * N:(EXO_DIAGNOSTICS.index("E_star") + 1) * N]
    started = x[0]
    # Before the first sample the torque is tau_0 + tau_ff(0): the feed-forward already holds the leg.
    ff_1 = ca.if_else(started, x[_block('ff_1')], ff)
    tau_1 = x[_block('tau_1')] + ca.if_else(started, ca.DM.zeros(N), ff)
    u_prev = tau_1 - ff_1
    w_used = ca.if_else(valid, w, ca.DM.zeros(w.numel()))
    q_ref, q = w_used[:N], w_used[INPUT_NAMES.index('q') * N:(INPUT_NAMES.index('q') + 1) * N]
    per_joint, n_history = _joint_tail_size(moves), HISTORY_SIZE
    problems, joints = [], []
    for i in range(N):
        tail = x[STATE_SIZE + i * per_joint:STATE_SIZE + (i + 1) * per_joint]
        y_prev, dy_past = tail[0], tail[1:JOINT_ORDER]
        du_past, warm = tail[JOINT_ORDER:n_history], tail[n_history:n_history + moves]
        terminal_weight = ca.reshape(tail[n_history + moves:], TERMINAL_SIZE, TERMINAL_SIZE)
        y = ca.if_else(valid, q[i] - q_ref[i], y_prev)
        dy = ca.if_else(started, y - y_prev, 0.0)
        model = (y, ca.vertcat(dy, dy_past), du_past, a[i * JOINT_ORDER:(i + 1) * JOINT_ORDER],
                 b[i * JOINT_ORDER:(i + 1) * JOINT_ORDER])
        F, G = prediction_matrices(JOINT_ORDER, JOINT_ORDER, horizon)(*model)
        target = -E_star[i]
        # The cost-to-go of the state at the horizon's end, s_N = F_s + G_s z, as a quadratic in the M moves.
        F_s, G_s = terminal_matrices(JOINT_ORDER, JOINT_ORDER, horizon)(*model)
        G_s = G_s[:, :moves]
        offset = F_s - ca.vertcat(target, ca.DM.zeros(TERMINAL_SIZE - 1))
        weighted = ca.mtimes(G_s.T, terminal_weight)
        rate, change = tuning["dtau_max"][i], ff[i] - ff_1[i]
        problems.append([F, G, target, u_prev[i], -P["tau_max"][i] - ff[i], P["tau_max"][i] - ff[i], rate,
                         -rate - change, rate - change, tuning["mpc_weight_error"][i],
                         tuning["mpc_weight_input"][i], tuning["mpc_weight_increment"][i], warm,
                         ca.mtimes(weighted, G_s), ca.mtimes(weighted, offset)])
        joints.append({"tail": tail, "y": y, "dy": dy, "dy_past": dy_past, "du_past": du_past, "rate": rate})
    pieces = {"tau_pid": tau_pid, "x_next_pid": x_next_pid, "diag": diag, "valid": valid, "tau_1": tau_1,
              "ff": ff, "u_prev": u_prev, "joints": joints, "P": P}
    return problems, pieces


@functools.lru_cache(maxsize=None)
def exo_mpc_solve_function(horizon: int, moves: int, max_iter: int, joint: int,
                           solver: str = QP_SOLVER) -> ca.Function:
    """``solve(x, w, p, p_mpc) -> s_joint``: the QP of one joint (0 hip, 1 knee, 2 ankle) at this sample,
    solved by DAQP (the expensive stage; :func:`exo_mpc_law_function` judges and applies the three).
    One function per joint, so that one joint's failed solve does not void the others' solutions."""
    x, w, p, p_mpc = _symbols(moves)
    problems, _ = _joint_problems(horizon, moves, x, w, p, p_mpc)
    s = qp_solve_function(horizon, moves, max_iter, solver)(*problems[joint])
    return ca.Function(f"exo_mpc_solve_{JOINT_NAMES[joint]}_N{horizon}_M{moves}", [x, w, p, p_mpc], [s],
                       ["x", "w", "p", "p_mpc"], ["s"])


@functools.lru_cache(maxsize=None)
def exo_mpc_law_function(horizon: int, moves: int) -> ca.Function:
    """``law(x, w, p, p_mpc, s) -> (tau, x_next, diag)`` of mode 3.

    ``x`` (:func:`mpc_state_size`), ``w`` and ``p`` as for
    :func:`~controller_fmu.exo_laws.exo_law_function`, ``p_mpc`` from :func:`parameter_vector`,
    ``s`` the three joints' :func:`exo_mpc_solve_function` at the same arguments, one after the other; ``diag`` in the order of
    :data:`DIAGNOSTICS` (3 each, 1 for ``measurement_hold``).
    """
    x, w, p, p_mpc = _symbols(moves)
    n_s = solution_size(moves)
    s = ca.MX.sym("s", N * n_s)
    problems, pieces = _joint_problems(horizon, moves, x, w, p, p_mpc)
    P, valid, tau_1, ff, u_prev = pieces["P"], pieces["valid"], pieces["tau_1"], pieces["ff"], pieces["u_prev"]
    result = qp_result_function(horizon, moves)
    taus, fallbacks, residuals, violations, tails = [], [], [], [], []
    for i, joint in enumerate(pieces["joints"]):
        z, accepted, residual, violation = result(*problems[i], s[i * n_s:(i + 1) * n_s])
        wanted = ca.if_else(accepted, ff[i] + u_prev[i] + z[0], pieces["tau_pid"][i])
        limit = P["tau_max"][i]
        low, high = ca.fmax(tau_1[i] - joint["rate"], -limit), ca.fmin(tau_1[i] + joint["rate"], limit)
        tau_i = ca.fmin(ca.fmax(ca.fmin(ca.fmax(wanted, low), high), -limit), limit)
        taus.append(ca.if_else(valid, tau_i, tau_1[i]))
        fallbacks.append(ca.logic_and(valid, ca.logic_not(accepted)))
        residuals.append(residual)
        violations.append(violation)
        du = (taus[-1] - ff[i]) - u_prev[i]
        tail_next = ca.vertcat(joint["y"], shift_history(joint["dy"], joint["dy_past"], JOINT_ORDER - 1),
                               shift_history(du, joint["du_past"], JOINT_ORDER - 1),
                               ca.if_else(accepted, z, ca.DM.zeros(moves)), joint["tail"][-TERMINAL_SIZE ** 2:])
        tails.append(ca.if_else(valid, tail_next, joint["tail"]))
    tau = ca.vertcat(*taus)
    # Mode 2's state with the applied torque as tau(k-1): the fallback's incremental form continues from it.
    x_next_pid = pieces["x_next_pid"]
    tau_slots = _block('tau_1')
    x_next = ca.vertcat(x_next_pid[:tau_slots.start], ca.if_else(valid, tau, x[tau_slots]),
                        x_next_pid[tau_slots.stop:STATE_SIZE], *tails)
    diag = ca.vertcat(pieces["diag"], *fallbacks, *residuals, *violations)
    return ca.Function(f"exo_mpc_N{horizon}_M{moves}", [x, w, p, p_mpc, s], [tau, x_next, diag],
                       ["x", "w", "p", "p_mpc", "s"], ["tau", "x_next", "diag"])


class ExoMpcController:
    """Mode 3 from Python: the state kept here, one :meth:`step` per sample (solve, then law)."""

    def __init__(self, params: ExoControllerParameters, mpc: ExoMpcParameters | None = None) -> None:
        mpc = default_mpc() if mpc is None else mpc
        if params.mode != ExoMode.MPC_FF_PPC:
            raise ValueError(f"mode = {params.mode!r}: ExoMpcController runs mode 3 (MPC_FF_PPC)")
        self.solves = [exo_mpc_solve_function(mpc.horizon, mpc.moves, mpc.max_iter, i, mpc.qp_solver)
                       for i in range(N)]
        self.law = exo_mpc_law_function(mpc.horizon, mpc.moves)
        self.p, self.p_mpc = exo_parameter_vector(params), parameter_vector(mpc)
        self.state = initial_state(params, mpc)

    def step(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(tau (N.m, 3), diag) of this sample's inputs ``w``; the state advances."""
        s = ca.vertcat(*[solve(self.state, w, self.p, self.p_mpc) for solve in self.solves])
        tau, x_next, diag = self.law(self.state, w, self.p, self.p_mpc, s)
        self.state = np.asarray(x_next).ravel()
        return np.asarray(tau).ravel(), np.asarray(diag).ravel()


def diagnostic(diag: np.ndarray, name: str) -> np.ndarray:
    """The entries of one diagnostic of mode 3 in a ``diag`` vector (3 values, 1 for measurement_hold)."""
    index, hold = DIAGNOSTICS.index(name), EXO_DIAGNOSTICS.index("measurement_hold")
    start = index * N - (N - 1 if index > hold else 0)
    return np.asarray(diag).ravel()[start:start + (1 if name == "measurement_hold" else N)]
