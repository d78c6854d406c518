"""``PPCExoController.fmu``: the exoskeleton controllers of :mod:`controller_fmu.exo_laws`.

One binary serves every mode: the Integer parameter ``mode`` (0 PID, 1 PID + FF,
2 PID + FF + PPC, 3 MPC + FF + PPC) selects the law. Mode 3's three QPs are the FMU's
solve stage (solved once per sample, and only in mode 3); its horizons are fixed when the
FMU is built (:func:`exo_fmu_spec`). Timing: the outputs are computed from the inputs
of t_k and the current state when read (direct feedthrough, declared);
``fmi2DoStep(t_k, h)`` commits the state; ``h`` must equal the parameter ``T``.

Variables (i = 1 hip, 2 knee, 3 ankle): parameters ``mode``, ``feedforward``, ``ppc_form``, ``T``,
``input_delay``, ``Kp[i]``,
``Ki[i]``, ``Kd[i]``, ``ppc_q[i]``, ``kappa[i]``, ``rho_0[i]``, ``rho_inf[i]``,
``chi_upper_0[i]``, ``chi_lower_0[i]``, ``tau_max[i]``, ``tau_0[i]`` and the nominal
model of the feed-forward, ``nominal_m[1]`` and so on (the plant's names with the
prefix ``nominal_``); inputs ``q_ref[i]``, ``q_ref_next[i]``, ``dq_ref_next[i]``,
``ddq_ref_next[i]``, ``q[i]``, ``theta_m[i]``; outputs ``tau[i]``, ``e[i]``, ``rho[i]``,
``bound_upper[i]``, ``bound_lower[i]``, ``outside_funnel[i]``, ``tau_ff[i]``,
``measurement_hold`` and ``qp_fallback[i]``. Mode 3 adds the parameters of
:func:`controller_fmu.exo_mpc.parameter_names` (joint models ``mpc_hip_a[j]``, ...,
``dtau_max[i]``, the weights, ``mpc_weight_terminal[i]``) and ``mpc_horizon``, ``mpc_moves`` (fixed at
build).

``PPCExoControllerDelayed`` (:func:`exo_delayed_fmu_spec`) is modes 0-2 with their outputs held one
step: no direct feedthrough, for masters that exchange values only between steps.
"""

from __future__ import annotations

import functools

import casadi as ca

from fmu_builder import FmuSpec, FmuVariable, ParameterCheck, with_held_outputs
from plant_fmu.sea_parameters import JOINT_NAMES

from . import exo_mpc
from .exo_laws import (
    DIAGNOSTICS,
    INPUTS,
    PARAMETER_SLOTS,
    SLOT_INDEX,
    STATE_SIZE,
    ExoControllerParameters,
    ExoMode,
    exo_law_function,
    fmu_parameters,
    initial_state_function,
    named_parameters,
    parameter_check,
)
from .input_delay import HELD_CONTROL, held_output_variables
from .mpc_mode import MpcMode, horizon_variables

N = len(JOINT_NAMES)

#: Outputs: (name, description, unit, diagnostic it reads or None for tau), per joint unless noted.
OUTPUTS = (("tau", "commanded joint torque tau(k) (direct feedthrough)", "N.m", None),
           ("e", "tracking error q_ref - q", "rad", "e"),
           ("rho", "funnel width rho_k (Eq. 5)", "rad", "rho"),
           ("bound_upper", "upper funnel bound chi_upper_k rho_k (Eq. 3, 6)", "rad", "bound_upper"),
           ("bound_lower", "lower funnel bound -chi_lower_k rho_k (Eq. 3, 7)", "rad", "bound_lower"),
           ("outside_funnel", "1 if e is outside the funnel (mode 2 then aims at its centre line)", "",
            "outside_funnel"),
           ("tau_ff", "feed-forward part of tau: Eq. 31's left side on the nominal model (Eq. 33; 0 in mode 0)",
            "N.m", "tau_ff"))
HOLD_OUTPUT = ("measurement_hold", "1 if an input was NaN or infinite: tau(k-1) was held")


def exo_fmu_spec(params: ExoControllerParameters | None = None, mpc: exo_mpc.ExoMpcParameters | None = None,
                 with_mode_3: bool = True) -> FmuSpec:
    """The FMU specification of ``PPCExoController``, with ``params`` (default
    :class:`~controller_fmu.exo_laws.ExoControllerParameters`; and ``mpc``'s tuning) as the start values
    and mode 3 built with ``mpc``'s horizon, control horizon and iteration cap (default
    :func:`~controller_fmu.exo_mpc.default_mpc`).

    ``with_mode_3 = False`` leaves mode 3 out: modes 0-2 alone, in CasADi SX, which the loop analysis of
    :mod:`orchestration.paper.stability` differentiates (a QP solution has no derivatives in CasADi).
    """
    if not with_mode_3:
        mpc = None
    elif mpc is None:
        mpc = exo_mpc.default_mpc()
    return _exo_fmu_spec(ExoControllerParameters() if params is None else params, mpc)


def _parameter_variables(params: ExoControllerParameters, mpc: exo_mpc.ExoMpcParameters | None) -> list[FmuVariable]:
    """The parameters, ``params`` (and ``mpc``'s tuning) as start values; without the MPC, no mode 3."""
    start_values = fmu_parameters(params)
    variables = []
    for index, slot in enumerate(PARAMETER_SLOTS):
        value = int(start_values[slot.name]) if slot.type == "Integer" else start_values[slot.name]
        maximum = slot.maximum if mpc is not None or slot.name != "mode" else int(ExoMode.PID_FF_PPC)
        variables.append(FmuVariable(slot.name, "parameter", index, slot.description, unit=slot.unit, start=value,
                                     type=slot.type, minimum=slot.minimum, maximum=maximum))
    if mpc is not None:
        values = exo_mpc.parameter_vector(mpc)
        for k, name in enumerate(exo_mpc.parameter_names()):
            description, unit, minimum = exo_mpc.parameter_description(name)
            variables.append(FmuVariable(name, "parameter", len(variables), description, unit=unit,
                                         start=float(values[k]), minimum=minimum))
        variables += horizon_variables("mode 3", mpc.horizon, mpc.moves, len(variables))
    return variables


def _io_variables(mpc: exo_mpc.ExoMpcParameters | None) -> list[FmuVariable]:
    """The inputs and outputs; mode 3 adds ``qp_fallback[i]``."""
    variables = []
    for block, (name, meaning, unit) in enumerate(INPUTS):
        variables += [FmuVariable(f"{name}[{i + 1}]", "input", block * N + i, f"{joint}: {meaning}", unit=unit)
                      for i, joint in enumerate(JOINT_NAMES)]
    for block, (name, description, unit, _) in enumerate(OUTPUTS):
        variables += [FmuVariable(f"{name}[{i + 1}]", "output", block * N + i, f"{joint}: {description}",
                                  unit=unit) for i, joint in enumerate(JOINT_NAMES)]
    variables.append(FmuVariable(HOLD_OUTPUT[0], "output", len(OUTPUTS) * N, HOLD_OUTPUT[1]))
    if mpc is not None:
        variables += [FmuVariable(f"qp_fallback[{i + 1}]", "output", len(OUTPUTS) * N + 1 + i,
                                  f"{joint}: mode 3: 1 if the QP solution was rejected and the joint took mode 2's "
                                  "torque, clipped to the bounds (also logged as a warning)")
                      for i, joint in enumerate(JOINT_NAMES)]
    return variables


def _with_mode_3(mpc: exo_mpc.ExoMpcParameters, x, w, p, modes_0_2: tuple) -> tuple[MpcMode, tuple]:
    """Mode 3 added to modes 0-2: its solve stages (one QP per joint, a failure voids its own joint only)
    and (tau, x_next, qp_fallback) of the selected mode; outside mode 3 no QP is rejected."""
    n_exo, n_mpc = len(PARAMETER_SLOTS), len(exo_mpc.parameter_names())
    p_exo, p_mpc = p[:n_exo], p[n_exo:n_exo + n_mpc]
    mode = MpcMode.build(p[SLOT_INDEX["mode"]] == int(ExoMode.MPC_FF_PPC), [x, w, p], [
        (f"exo_solve_{joint}", exo_mpc.exo_mpc_solve_function(mpc.horizon, mpc.moves, mpc.max_iter, i,
                                                               mpc.qp_solver)(
            x, w, p_exo, p_mpc)) for i, joint in enumerate(JOINT_NAMES)])
    tau_3, x_next_3, diag_3 = exo_mpc.exo_mpc_law_function(mpc.horizon, mpc.moves)(x, w, p_exo, p_mpc, mode.s)
    start = exo_mpc.DIAGNOSTICS.index("qp_fallback") * N - (N - 1)
    tau, x_next, _ = modes_0_2
    return mode, tuple(mode.choose((tau_3, x_next_3, diag_3[start:start + N]), (tau, x_next, ca.DM.zeros(N))))


def _initial(sym, n_p: int, mpc: exo_mpc.ExoMpcParameters | None) -> ca.Function:
    """``x0(p)``: that of modes 0-2, then mode 3's (no history, the joints' cost-to-go weights)."""
    p = sym.sym("p", n_p)
    x0 = initial_state_function()(p[:len(PARAMETER_SLOTS)])
    if mpc is not None:
        n_exo, n_mpc = len(PARAMETER_SLOTS), len(exo_mpc.parameter_names())
        x0 = ca.vertcat(x0, exo_mpc.mpc_initial_function(mpc.moves)(p[n_exo:n_exo + n_mpc]))
    return ca.Function("exo_initial", [p], [x0])


@functools.lru_cache(maxsize=None)  # a spec is immutable: build its symbolic functions once
def _exo_fmu_spec(params: ExoControllerParameters, mpc: exo_mpc.ExoMpcParameters | None) -> FmuSpec:
    if mpc is None and params.mode == ExoMode.MPC_FF_PPC:
        raise ValueError("mode = 3 (MPC_FF_PPC) as start value: the spec without mode 3 (with_mode_3=False) has none")
    sym = ca.SX if mpc is None else ca.MX
    parameters = _parameter_variables(params, mpc)
    x = sym.sym("x", STATE_SIZE if mpc is None else exo_mpc.mpc_state_size(mpc.moves))
    w = sym.sym("w", len(INPUTS) * N)
    p = sym.sym("p", len(parameters))
    tau, x_next_exo, diag = exo_law_function()(x[:STATE_SIZE], w, p[:len(PARAMETER_SLOTS)])
    # Modes 0-2 leave mode 3's part of the state as it is and report no QP.
    x_next, fallback = ca.vertcat(x_next_exo, x[STATE_SIZE:]), sym.zeros(N)
    arguments, solve, warnings, checks = [x, w, p], (), (), [parameter_check()]
    if mpc is not None:
        mode, (tau, x_next, fallback) = _with_mode_3(mpc, x, w, p, (tau, x_next, fallback))
        arguments, solve = arguments + [mode.s], mode.solve
        warnings = tuple((f"qp_fallback[{i + 1}]", f"{joint}: the QP solution of mode 3 was rejected: mode 2's "
                          "torque, clipped to the bounds, was applied") for i, joint in enumerate(JOINT_NAMES))
        checks.append(exo_mpc.parameter_check())
    blocks = [tau] + [diag[DIAGNOSTICS.index(source) * N:(DIAGNOSTICS.index(source) + 1) * N]
                      for _, _, _, source in OUTPUTS[1:]]
    y = ca.vertcat(*blocks, diag[DIAGNOSTICS.index("measurement_hold") * N], *([] if mpc is None else [fallback]))
    return FmuSpec(
        model_name="PPCExoController",
        description="Exoskeleton controllers: incremental PID, + dynamics feed-forward, + prescribed performance "
                    "(Zhang et al. 2025, Eq. 33-36), and MPC + dynamics + PPC",
        update=ca.Function("exo_update", arguments, [x_next]),
        output=ca.Function("exo_output", arguments, [y]),
        initial=_initial(sym, len(parameters), mpc),
        step_size=params.T, step_size_parameter="T", exact_step=True,
        output_variability="discrete", variables=tuple(parameters + _io_variables(mpc)),
        check=ParameterCheck.combine("exo_check", [v.name for v in parameters], checks),
        documentation=_DOCUMENTATION, solve=solve, warning_outputs=warnings,
    )


#: The model name of the controller with held outputs (:func:`exo_delayed_fmu_spec`).
DELAYED_MODEL = "PPCExoControllerDelayed"


@functools.lru_cache(maxsize=None)
def exo_delayed_fmu_spec() -> FmuSpec:
    """``PPCExoControllerDelayed``: modes 0-2 of :func:`exo_fmu_spec` with their outputs computed in each
    step and held over the next (:func:`fmu_builder.spec.with_held_outputs`): no direct feedthrough, so a
    Jacobi master and a Gauss-Seidel one run it alike. The hold is one sample of delay, so ``input_delay``
    starts at 1 and takes 1..MAX_DELAY. Before the first step tau = tau_0 and the funnel is that of k = 0."""
    base = exo_fmu_spec(ExoControllerParameters(input_delay=1), with_mode_3=False)
    variables = held_output_variables(base.variables, "mode", ", 3 MPC", ("tau(k) (direct feedthrough)",
                                                                         f"tau(k-1): {HELD_CONTROL}"))
    p = ca.SX.sym("p", base.sizes().np)
    P = named_parameters(p)
    first = {"tau": P["tau_0"], "rho": P["rho_0"], "bound_upper": P["chi_upper_0"] * P["rho_0"],
             "bound_lower": -P["chi_lower_0"] * P["rho_0"]}
    y0 = ca.vertcat(*[first.get(name, ca.DM.zeros(N)) for name, _, _, _ in OUTPUTS], 0.0)
    return with_held_outputs(base, DELAYED_MODEL, base.description + ", outputs held one step",
                             ca.Function("exo_first_outputs", [p], [y0]), variables,
                             _DELAYED_DOCUMENTATION + base.documentation)


_DELAYED_DOCUMENTATION = """
<h2>Held outputs</h2>
<p>This is PPCExoController (modes 0-2) with its outputs computed in each fmi2DoStep(t_k, T) from the inputs
of t_k and held until the next step: read at t_k, tau is the torque of t_{k-1}. The outputs depend on no input
(declared in ModelStructure), so a master that exchanges values only between steps (Jacobi) and a
Gauss-Seidel one give the same run, and the torque reaches the leg one sample after its measurement.
input_delay (default 1) counts that sample and any further delay of the loop; modes 0-2 predict through it.
Before the first step tau = tau_0 and rho, bound_upper, bound_lower are those of k = 0, the other outputs
0.</p>
"""

_DOCUMENTATION = """
<h2>Control laws and wiring</h2>
<p>Controllers of a 3-joint SEA lower-limb exoskeleton (i = 1 hip, 2 knee, 3 ankle; Zhang et al., Front. Robot.
AI 12:1534040, 2025, Example 3); tau is the motor torque command (link side) of Eq. 31. mode 0: incremental PID
on the pseudo error eps = q_ref_next - q (Eq. 36); mode 1: plus the feed-forward of Eq. 33, the left side of
Eq. 31 on the nominal model (default: Table 1 of the paper) in differential form, tau_ff(k) - tau_ff(k-1);
mode 2: plus the prescribed-performance part of Eq. 34-35, the desired next error E*(k+1) of the reaching law
subtracted from the increment with unit gain (N.m per rad). Options: feedforward = 0 evaluates Eq. 33 at the
measured state (q, theta_m and their backward differences at T, as printed), 1 along the reference one sample
ahead; ppc_form = 0 is the unit-gain addition (as printed), 1 moves the PID's target by E* instead, 2 adds +E* (the opposite sign, to test it). Wire q_ref
to the reference at t_k, q_ref_next, dq_ref_next, ddq_ref_next to the reference at t_k + T, q to the link
encoders, theta_m to the motor encoders divided by the gear ratio, and tau to the drives' torque command. Set
the inputs of t_k, read tau, then call fmi2DoStep(t_k, T). Histories start at rest: no increments before the
first sample, the accumulated torque is tau_0, the past measurements are the first ones.</p>
<p>tau is saturated at tau_max and the saturated value is what the incremental form remembers (anti-windup).
The funnel -chi_lower_k rho_k &lt; e &lt; chi_upper_k rho_k of Eq. 5-7 (rho_k+1 = kappa rho_inf + (1 - kappa)
rho_k, chi_k+1 = kappa + (1 - kappa) chi_k) is computed in every mode; outside_funnel[i] is 1 when e[i] is
outside it (mode 2 then aims at its centre line). A NaN or infinite input makes fmi2DoStep return fmi2Error
(logged) with the state unchanged; the outputs stay finite. Invalid parameters are refused at
fmi2ExitInitializationMode with a message naming the parameter. The nominal model accepts identified values
that are not physical (Table 1's negative J_1 and viscous coefficients); only gear ratios, rotor inertias and
the friction's velocity scale must be positive.</p>
<h2>Mode 3: MPC + feed-forward + PPC</h2>
<p>Per joint, the PID is replaced by a linear MPC on tau - tau_ff, predicting q - q_ref with the joint model
mpc_&lt;joint&gt;_a[1..5], mpc_&lt;joint&gt;_b[1..5] (an ARX model in rad per N.m; the defaults are the nominal
SEA joint with its spring, rotor and current loop, linearized and discretized), over mpc_horizon samples with mpc_moves decided
increments (both fixed when the FMU is built), weights mpc_weight_error, mpc_weight_input, mpc_weight_increment,
mpc_weight_terminal (on the joint model's infinite-horizon cost of the state at the horizon's end, computed once
when initialization ends; a model whose cost does not converge is refused there), and the bounds
|tau| &lt;= tau_max, |tau(k) - tau(k-1)| &lt;= dtau_max. Its target is the desired next error
E*(k+1) of the PPC part. The three QPs are solved by DAQP, once per sample. A joint whose QP solution
fails the acceptance test takes mode 2's torque, clipped to the bounds: qp_fallback[i] is then 1 and a warning
is logged. Before the first sample the torque is taken as tau_0 + tau_ff(0).</p>
<h2>Input delay: which FMU for which master</h2>
<p>input_delay (d, samples, 0..4) is the delay from the measurement q(k) to the sample at which tau(k) first acts
on the drives. With d &gt; 0 modes 0-2 apply their law at k + d: the link angles extrapolated along the
parabola of the last three samples, the reference along its rate and acceleration, the funnel enforced on the
predicted error. Under a Gauss-Seidel master that reads tau after setting the inputs of t_k (as this FMU's
feedthrough declares), d = 0 is the paper. Under a master that exchanges values only between steps (Jacobi:
Maestro's default, libcosim; by MathWorks' account Simulink's FMU block too, and tools that sample a
co-simulation FMU may; set their communication step size to T) take PPCExoControllerDelayed, whose outputs are held one step
and whose input_delay starts at 1. On a real target (the exported C library) set d to the cycles between the
encoder read and the moment the drives apply the torque (an EtherCAT cycle that writes the command with the
next frame: 1, or 2 if the drive applies it at the sync event after that). Mode 3 takes d = 0 only.</p>
"""
