"""The exoskeleton controllers (Zhang et al. 2025, Example 3), written once in CasADi SX.

Three modes share one incremental law per joint (i = 1 hip, 2 knee, 3 ankle):

* ``PID`` (0): the incremental PID of Eq. 36;
* ``PID_FF`` (1): Eq. 36 plus the dynamics feed-forward of Eq. 33 on the nominal model;
* ``PID_FF_PPC`` (2): mode 1 plus the prescribed-performance part of Eq. 34-35;
* ``MPC_FF_PPC`` (3): an MPC per joint instead of the PID, with the feed-forward and the
  PPC part (:mod:`controller_fmu.exo_mpc`; its fallback is mode 2, which this module
  computes in mode 3 too).

Reading of the equations (stated because the sources available give them only
in summary; see README, "Reconstruction")
---------------------------------------------------------------------------
Eq. 36. As in the incremental form of Eq. 24, "e(k+1)" is the one-step pseudo
error ``eps(k) = q_ref(k+1) - q(k)``, and

    dtau_pid(k) = Kp [eps(k) - eps(k-1)] + Ki eps(k) + Kd [eps(k) - 2 eps(k-1) + eps(k-2)].

``Kd = 0`` is the PI form of the gains as printed.

Eq. 33. The feed-forward is the spring torque the nominal model needs to follow
the reference, the link rows of Eq. 31 solved for it
(:func:`plant_fmu.sea_model.sea_inverse_dynamics`), evaluated **along the
reference one sample ahead**, ``q_ref(k+1), dq_ref(k+1), ddq_ref(k+1)``, with the
motor acceleration taken as the link's (the spring deflection's acceleration
neglected): measured accelerations are noise at 1 kHz, and the reference is
where the torque applied over ``[t_k, t_k+1]`` is to take the leg. The paper's
choice, the measured ``q, dq, ddq, ddtheta_m``, is not offered: the controller
has no velocity or acceleration inputs.

Eq. 34-35. The PPC part is the one of the SISO laws (Eq. 22-26): from the error
``e(k) = q_ref(k) - q(k)`` and the funnel, the reaching law gives the desired
next error ``E*(k+1)``, and the linear part's target moves from ``q_ref(k+1)``
to ``q_ref(k+1) - E*(k+1)``. For the one-step-ahead law of Eq. 24 this is
exactly its nonlinear part ``-g E*(k+1)``; with the PID as the linear part its
proportional and integral terms act on ``eps(k) - E*(k+1)``, while the
derivative term stays on ``eps`` (derivative on the unshifted error, as PIDs
take it off a set point: E* switches with sign(s), and a second difference of
those switches times Kd would reach the torque). So the PPC part is
``dtau_ppc(k) = -Kp [E*(k+1) - E*(k)] - Ki E*(k+1)`` and ``tau(mode 2) - tau(mode 1)``
is its accumulated sum (test ``test_ppc_part_is_the_accumulated_pi_of_the_desired_error``).
Near the funnel centre ``E*(k+1) ~ (1 - qT) e(k)``: the PID is asked to remove
only the fraction qT of the error per sample. The funnel guarantee of Theorem 1
rests on the linear part reaching its target in one step, which a PID does not:
whether the error stays inside the funnel is a measured result here, not a
consequence of the law.

Torque, saturation and histories
--------------------------------
``tau(k) = sat(tau_pid(k-1) + dtau_pid(k) + tau_ff(k), tau_max)``, and the PID's
accumulated part kept for the next sample is ``tau(k) - tau_ff(k)``: the saturated
value is what the incremental form remembers (anti-windup). Histories start at
rest: before the first sample ``eps(k-1) = eps(k-2) = eps(0)`` and the PID part is
``tau_0``. The funnel width follows Eq. 5 from ``rho_0`` in every mode, so that
the PID runs can be measured against the same funnel. If an input is NaN or
infinite the controller holds ``tau(k-1)``, keeps its histories, advances the
funnel, reports ``e = 0`` and sets ``measurement_hold``.

===============  =============================================  ==============  ========
symbol           meaning                                        unit            equation
===============  =============================================  ==============  ========
``eps``          pseudo error q_ref(k+1) - q(k)                 rad             36
``Kp``           proportional gain (on the increment)           N.m/rad         36
``Ki``           integral gain, per sample                      N.m/rad         36
``Kd``           derivative gain (second difference)            N.m/rad         36
``tau_ff``       feed-forward spring torque, nominal model      N.m             33
``E_star``       desired next error E*(k+1)                     rad             22, 34-35
``ppc_q``        reaching-law rate q                            1/s             17-18
``tau``          commanded joint torque tau_cmd                 N.m             34
===============  =============================================  ==============  ========

Defaults (the paper's Table 2 was not available): Kp = 300 N.m/rad and Ki = 3
N.m/rad per sample, the values given for Eq. 36 in the specification of this
controller (not checked against Table 2), for every joint (ASSUMED the same for
hip, knee and ankle); funnel and reaching law
ASSUMED, fixed before any run: rho_0 = 0.1 rad, rho_inf = 0.0175 rad (1 deg),
kappa = 0.995 per sample (time constant 0.2 s), chi = 1, q = 100 1/s (qT = 0.1);
tau_max = 100 N.m (ASSUMED).
"""

from __future__ import annotations

import enum
import functools
import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from plant_fmu.sea_fmu import fmi_name
from plant_fmu.sea_model import N_PARAMETERS, sea_inverse_dynamics
from plant_fmu.sea_parameters import (
    JOINT_NAMES,
    NOMINAL_MODEL,
    PARAMETER_DESCRIPTIONS,
    PARAMETER_NAMES,
    PARAMETER_RANGES,
    PARAMETER_UNITS,
    SeaParameters,
)
from plant_fmu.sea_parameters import parameter_vector as sea_parameter_vector

from .funnel import desired_next_error, error_ratio, next_width, reaching_law

N = len(JOINT_NAMES)


class ExoMode(enum.IntEnum):
    """Exoskeleton controller modes (the FMU's Integer parameter ``mode``)."""

    PID = 0  #: incremental PID, Eq. 36
    PID_FF = 1  #: PID + dynamics feed-forward, Eq. 33
    PID_FF_PPC = 2  #: PID + dynamics + prescribed performance, Eq. 34-35
    MPC_FF_PPC = 3  #: MPC + dynamics + prescribed performance (controller_fmu.exo_mpc)


#: Inputs, each per joint, in this order: (name, meaning, unit).
INPUTS = (("q_ref", "reference angle y_d(k)", "rad"),
          ("q_ref_next", "reference angle y_d(k+1)", "rad"),
          ("dq_ref_next", "reference velocity at k+1", "rad/s"),
          ("ddq_ref_next", "reference acceleration at k+1", "rad/s2"),
          ("q", "measured link angle q(k)", "rad"))
INPUT_NAMES = tuple(name for name, _, _ in INPUTS)

#: Per-joint tuning, in the order of the parameter vector: (name, unit, description).
JOINT_PARAMETERS = (
    ("Kp", "N.m/rad", "proportional gain of Eq. 36 (on the increment of the pseudo error)"),
    ("Ki", "N.m/rad", "integral gain of Eq. 36, per sample"),
    ("Kd", "N.m/rad", "derivative gain on the second difference; 0 is the paper as printed"),
    ("ppc_q", "1/s", "reaching-law rate q (Eq. 17-18), 0 < q T < 1; mode 2"),
    ("kappa", "", "funnel contraction factor per sample (Eq. 5), 0 < kappa < 1"),
    ("rho_0", "rad", "initial funnel width (Eq. 5)"),
    ("rho_inf", "rad", "final funnel width (Eq. 5), 0 <= rho_inf <= rho_0"),
    ("chi_upper_0", "", "upper bound factor: e < chi_upper rho (Eq. 6)"),
    ("chi_lower_0", "", "lower bound factor: e > -chi_lower rho (Eq. 7)"),
    ("tau_max", "N.m", "torque saturation |tau| <= tau_max, kept as tau(k-1) (anti-windup)"),
    ("tau_0", "N.m", "PID part of the torque before the first sample"),
)


def _nominal_indices() -> tuple[int, ...]:
    """Entries of the plant's parameter vector that the feed-forward depends on."""
    f = sea_inverse_dynamics()
    args = [ca.SX.sym(name, f.size1_in(i)) for i, name in enumerate(f.name_in())]
    jac = ca.jacobian(f(*args), args[-1])
    return tuple(sorted(set(jac.sparsity().get_col())))


#: Plant parameters of the nominal model the controller holds (PARAMETER_NAMES entries).
NOMINAL_NAMES = tuple(PARAMETER_NAMES[i] for i in _nominal_indices())


@dataclass(frozen=True)
class ParameterSlot:
    """One entry of the controller's parameter vector, as an FMU parameter."""

    name: str  #: FMU name, e.g. ``Kp[1]`` or ``nominal_m[2]``
    unit: str
    description: str
    type: str = "Real"
    minimum: float = -math.inf
    maximum: float = math.inf


def _slots() -> tuple[ParameterSlot, ...]:
    slots = [ParameterSlot("mode", "", "0 PID (Eq. 36), 1 PID + feed-forward (Eq. 33), "
                           "2 PID + feed-forward + PPC (Eq. 34-35), 3 MPC + feed-forward + PPC", "Integer", 0,
                           int(ExoMode.MPC_FF_PPC)),
             ParameterSlot("T", "s", "sample time; the communication step must equal it")]
    for name, unit, description in JOINT_PARAMETERS:
        slots += [ParameterSlot(f"{name}[{i + 1}]", unit, f"{joint}: {description}")
                  for i, joint in enumerate(JOINT_NAMES)]
    for name in NOMINAL_NAMES:
        unit = "" if PARAMETER_UNITS[name] == "-" else PARAMETER_UNITS[name]
        low, high = PARAMETER_RANGES[name]
        slots.append(ParameterSlot(f"nominal_{fmi_name(name)}", unit,
                                   f"nominal model (Eq. 33): {PARAMETER_DESCRIPTIONS[name]}",
                                   "Integer" if name == "coupling" else "Real", low, high))
    return tuple(slots)


#: The controller's parameter vector ``p``, slot by slot.
PARAMETER_SLOTS = _slots()
SLOT_INDEX = {slot.name: i for i, slot in enumerate(PARAMETER_SLOTS)}

#: State: [started, rho (3), eps(k-1) (3), eps(k-2) (3), E*(k) (3), tau(k-1) (3), tau_ff(k-1) (3)].
STATE_SIZE = 1 + 6 * N
#: Diagnostics, each per joint except ``measurement_hold``.
DIAGNOSTICS = ("e", "rho", "bound_upper", "bound_lower", "outside_funnel", "tau_ff", "E_star",
               "measurement_hold")


@dataclass(frozen=True)
class ExoControllerParameters:
    """Tuning of the exoskeleton controllers, per joint (hip, knee, ankle).

    Attributes
    ----------
    mode : ExoMode
        Which controller (default PID_FF_PPC).
    Kp, Ki, Kd : tuple of 3 float
        Gains of Eq. 36 (N.m/rad; Ki per sample), Kp, Ki > 0, Kd >= 0.
    ppc_q : tuple of 3 float
        Reaching-law rate (1/s), 0 < ppc_q T < 1.
    kappa, rho_0, rho_inf, chi_upper_0, chi_lower_0 : tuple of 3 float
        Funnel of Eq. 5-7 (rho in rad): 0 < kappa < 1, 0 <= rho_inf <= rho_0, chi > 0.
    tau_max : tuple of 3 float
        Saturation |tau| <= tau_max (N.m), > 0.
    tau_0 : tuple of 3 float
        PID part of the torque before the first sample (N.m).
    T : float
        Sample time (s), > 0.
    nominal : SeaParameters
        Nominal model of the feed-forward (only the links, rotors and link friction are used).
    """

    mode: ExoMode = ExoMode.PID_FF_PPC
    Kp: tuple[float, float, float] = (300.0, 300.0, 300.0)
    Ki: tuple[float, float, float] = (3.0, 3.0, 3.0)
    Kd: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ppc_q: tuple[float, float, float] = (100.0, 100.0, 100.0)
    kappa: tuple[float, float, float] = (0.995, 0.995, 0.995)
    rho_0: tuple[float, float, float] = (0.1, 0.1, 0.1)
    rho_inf: tuple[float, float, float] = (0.0175, 0.0175, 0.0175)
    chi_upper_0: tuple[float, float, float] = (1.0, 1.0, 1.0)
    chi_lower_0: tuple[float, float, float] = (1.0, 1.0, 1.0)
    tau_max: tuple[float, float, float] = (100.0, 100.0, 100.0)
    tau_0: tuple[float, float, float] = (0.0, 0.0, 0.0)
    T: float = 1e-3
    nominal: SeaParameters = NOMINAL_MODEL

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "mode", ExoMode(self.mode))
        except ValueError:
            raise ValueError(f"mode = {self.mode!r}: expected one of {[m.name for m in ExoMode]} (0..3)") from None
        for name, _, _ in JOINT_PARAMETERS:
            values = tuple(getattr(self, name))
            if len(values) != N:
                raise ValueError(f"{name} = {values!r}: expected {N} values ({', '.join(JOINT_NAMES)})")
            for i, v in enumerate(values, start=1):
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                    raise ValueError(f"{name}[{i}] = {v!r}: expected a finite number")
            object.__setattr__(self, name, tuple(float(v) for v in values))
        if isinstance(self.T, bool) or not isinstance(self.T, (int, float)) or not math.isfinite(self.T):
            raise ValueError(f"T = {self.T!r}: expected a finite number (s)")
        if not isinstance(self.nominal, SeaParameters):
            raise ValueError(f"nominal = {self.nominal!r}: expected a SeaParameters")
        # The conditions are those the FMU checks at fmi2ExitInitializationMode: one source.
        p = parameter_vector(self)
        violated = np.asarray(parameter_check()(p)).ravel()
        for flag, (slot, message) in zip(violated, CHECKS):
            if flag:
                raise ValueError(f"{message} (got {slot} = {p[SLOT_INDEX[slot]]:g})")


def parameter_vector(params: ExoControllerParameters) -> np.ndarray:
    """The numeric ``p`` of :func:`exo_law_function`, in the order of :data:`PARAMETER_SLOTS`."""
    p_plant = sea_parameter_vector(params.nominal)
    values = [float(params.mode), params.T]
    for name, _, _ in JOINT_PARAMETERS:
        values += list(getattr(params, name))
    values += [p_plant[PARAMETER_NAMES.index(name)] for name in NOMINAL_NAMES]
    return np.array(values, dtype=float)


def fmu_parameters(params: ExoControllerParameters) -> dict[str, float]:
    """The FMU parameter values (by FMU name) that run ``params``."""
    return {slot.name: float(v) for slot, v in zip(PARAMETER_SLOTS, parameter_vector(params))}


def initial_state(params: ExoControllerParameters) -> np.ndarray:
    """State at rest before the first sample."""
    return np.asarray(initial_state_function()(parameter_vector(params))).ravel()


def named_parameters(p) -> dict:
    """Per-joint parameters as 3-vectors, scalars as themselves."""
    P = {"mode": p[SLOT_INDEX["mode"]], "T": p[SLOT_INDEX["T"]]}
    for name, _, _ in JOINT_PARAMETERS:
        first = SLOT_INDEX[f"{name}[1]"]
        P[name] = p[first:first + N]
    return P


def _nominal_plant_vector(p: ca.SX) -> ca.SX:
    """The plant's parameter vector with the nominal entries; the others do not enter Eq. 33."""
    entries = [ca.SX(0.0)] * N_PARAMETERS
    for name in NOMINAL_NAMES:
        entries[PARAMETER_NAMES.index(name)] = p[SLOT_INDEX[f"nominal_{fmi_name(name)}"]]
    return ca.vertcat(*entries)


def _checks() -> tuple[tuple[str, object, str], ...]:
    """(slot, condition on p that is true when violated, message), per joint."""
    checks = [("T", lambda p: p[SLOT_INDEX["T"]] <= 0, "T: expected T > 0 (s)")]

    def per_joint(name: str, condition, expected: str) -> None:
        for i in range(N):
            slot = f"{name}[{i + 1}]"
            checks.append((slot, functools.partial(condition, i=i), f"{slot}: expected {expected}"))

    def value(p, name, i):
        return p[SLOT_INDEX[f"{name}[{i + 1}]"]]

    per_joint("Kp", lambda p, i: value(p, "Kp", i) <= 0, "Kp > 0 (N.m/rad)")
    per_joint("Ki", lambda p, i: value(p, "Ki", i) <= 0, "Ki > 0 (N.m/rad per sample)")
    per_joint("Kd", lambda p, i: value(p, "Kd", i) < 0, "Kd >= 0 (N.m/rad)")
    per_joint("ppc_q", lambda p, i: ca.logic_or(value(p, "ppc_q", i) * p[SLOT_INDEX["T"]] <= 0,
                                                value(p, "ppc_q", i) * p[SLOT_INDEX["T"]] >= 1),
              "0 < ppc_q * T < 1")
    per_joint("kappa", lambda p, i: ca.logic_or(value(p, "kappa", i) <= 0, value(p, "kappa", i) >= 1),
              "0 < kappa < 1")
    per_joint("rho_inf", lambda p, i: value(p, "rho_inf", i) < 0, "rho_inf >= 0 (rad)")
    per_joint("rho_0", lambda p, i: value(p, "rho_0", i) < value(p, "rho_inf", i), "rho_0 >= rho_inf (rad)")
    per_joint("chi_upper_0", lambda p, i: value(p, "chi_upper_0", i) <= 0, "chi_upper_0 > 0")
    per_joint("chi_lower_0", lambda p, i: value(p, "chi_lower_0", i) <= 0, "chi_lower_0 > 0")
    per_joint("tau_max", lambda p, i: value(p, "tau_max", i) <= 0, "tau_max > 0 (N.m)")
    return tuple(checks)


#: Cross-parameter conditions: (slot, violated(p), message naming the parameter).
CHECKS = tuple((slot, message) for slot, _, message in _checks())


@functools.lru_cache(maxsize=None)
def parameter_check() -> ca.Function:
    """``check(p) -> violated``: 1 per entry of :data:`CHECKS` that ``p`` violates."""
    p = ca.SX.sym("p", len(PARAMETER_SLOTS))
    return ca.Function("exo_check", [p], [ca.vertcat(*[condition(p) for _, condition, _ in _checks()])])


@functools.lru_cache(maxsize=None)
def initial_state_function() -> ca.Function:
    """``x0(p)``: at rest, funnel at rho_0, PID part tau_0, no feed-forward yet."""
    p = ca.SX.sym("p", len(PARAMETER_SLOTS))
    P = named_parameters(p)
    zeros = ca.SX.zeros(N)
    return ca.Function("exo_initial", [p], [ca.vertcat(0.0, P["rho_0"], zeros, zeros, zeros, P["tau_0"], zeros)])


@functools.lru_cache(maxsize=None)
def exo_law_function() -> ca.Function:
    """``law(x, w, p) -> (tau, x_next, diag)``: one sample of the selected mode.

    ``x`` the state (:data:`STATE_SIZE`), ``w`` the inputs of :data:`INPUTS` stacked per
    joint (15), ``p`` from :func:`parameter_vector`; ``tau`` (N.m, 3), ``diag`` in the order
    of :data:`DIAGNOSTICS` (3 each, 1 for ``measurement_hold``). Pure: no state is kept.
    """
    x = ca.SX.sym("x", STATE_SIZE)
    w = ca.SX.sym("w", len(INPUTS) * N)
    p = ca.SX.sym("p", len(PARAMETER_SLOTS))
    P = named_parameters(p)
    started, rho = x[0], x[1:1 + N]
    eps_1, eps_2, E_1, tau_1, ff_1 = (x[1 + k * N:1 + (k + 1) * N] for k in range(1, 6))

    valid = ca.SX(1.0)
    for k in range(w.numel()):
        valid = ca.logic_and(valid, ca.fabs(w[k]) < ca.inf)
    # Non-finite inputs are replaced before use so that no NaN reaches any branch.
    w_used = ca.if_else(valid, w, ca.DM.zeros(w.numel()))
    q_ref, q_ref_next, dq_ref_next, ddq_ref_next, q = (w_used[k * N:(k + 1) * N] for k in range(len(INPUTS)))

    e = q_ref - q
    rho_next = next_width(rho, P["kappa"], P["rho_inf"])
    theta, inside = error_ratio(e, rho, P["chi_upper_0"], P["chi_lower_0"])
    Theta = 1.0 + reaching_law(theta - 1.0, P["ppc_q"] * P["T"])
    E_star = desired_next_error(Theta, rho_next, P["chi_upper_0"], P["chi_lower_0"])
    # Mode 3 computes mode 2 as its fallback.
    E_used = ca.if_else(P["mode"] >= int(ExoMode.PID_FF_PPC), E_star, ca.DM.zeros(N))

    eps = q_ref_next - q
    eps_prev = ca.if_else(started, eps_1, eps)
    eps_prev2 = ca.if_else(started, eps_2, eps)
    E_prev = ca.if_else(started, E_1, E_used)
    # P and I act on the pseudo error to the shifted target; D stays on the unshifted one, so that a
    # switch of sign(s) in E* does not reach the torque through the second difference.
    dtau = (P["Kp"] * ((eps - E_used) - (eps_prev - E_prev)) + P["Ki"] * (eps - E_used)
            + P["Kd"] * (eps - 2 * eps_prev + eps_prev2))
    inverse = sea_inverse_dynamics()(q_ref_next, dq_ref_next, ddq_ref_next, ddq_ref_next, _nominal_plant_vector(p))
    ff = ca.if_else(P["mode"] >= int(ExoMode.PID_FF), inverse, ca.DM.zeros(N))
    tau_free = ca.fmin(ca.fmax(tau_1 - ff_1 + dtau + ff, -P["tau_max"]), P["tau_max"])
    tau = ca.if_else(valid, tau_free, tau_1)

    held = ca.vertcat(eps_1, eps_2, E_1, tau_1, ff_1)
    x_next = ca.vertcat(ca.fmax(started, valid), rho_next,
                        ca.if_else(valid, ca.vertcat(eps, eps_prev, E_used, tau, ff), held))
    outside = ca.logic_and(ca.logic_not(inside), rho > 0)
    diag = ca.vertcat(e, rho, P["chi_upper_0"] * rho, -P["chi_lower_0"] * rho, outside,
                      ca.if_else(valid, ff, ff_1), E_star, ca.logic_not(valid))
    return ca.Function("exo_law", [x, w, p], [tau, x_next, diag], ["x", "w", "p"], ["tau", "x_next", "diag"])


def diagnostic(diag: np.ndarray, name: str) -> np.ndarray:
    """The entries of one diagnostic in a ``diag`` vector (3 values, or 1 for measurement_hold)."""
    start = DIAGNOSTICS.index(name) * N
    return np.asarray(diag).ravel()[start:start + (1 if name == "measurement_hold" else N)]

