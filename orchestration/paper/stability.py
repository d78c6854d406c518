"""Linear stability of a closed loop, from the FMUs' own functions.

The components are coupled as in a co-simulation (:mod:`orchestration.paper.coupling`)
and linearized at an operating point. A loop spectral radius above 1 means the loop leaves
the rest point. Below 1, the smooth part contracts; the laws' switching term
(sign(s), differentiated as 0) is not in the linearization and keeps a
quasi-sliding band of its own (a small perturbation at rest chatters at a
fraction of rho_inf instead of decaying).

* SISO examples: ``PPCSisoController`` and ``ARXPlant`` at the set point
  (y = y_d, the funnel at rho_inf, no increments).
* Exoskeleton: the controllers of Example 3 as printed (PID, Eq. 36; PID + feed-forward,
  Eq. 33; PID + feed-forward + PPC, Eq. 34-35; Table 2's gains) and the SEA leg driven by
  motor torque, standing and at two gait points, held by gravity torque and moving at the
  gait's velocity (:func:`exo_stability_table`). The paper ran these gains on its
  hardware, so every one of these loops must be stable on the true plant: the table is how
  the plant's ASSUMED values are checked (:mod:`plant_fmu.sea_parameters`). Coulomb
  friction, ``tau_c tanh(v / v_s)``, linearizes at rest into a viscous term tau_c / v_s, so
  the held points depend on the ASSUMED v_s (the table shows how much).
"""

from __future__ import annotations

import dataclasses
import functools

import casadi as ca
import numpy as np

from controller_fmu.exo_fmu import exo_fmu_spec
from controller_fmu.exo_laws import (N, STATE_BLOCKS, ExoControllerParameters, ExoMode, motor_torque_feedforward,
                                     parameter_vector)
from controller_fmu.siso_fmu import fmu_parameters, siso_fmu_spec
from controller_fmu.siso_laws import STATE_INDEX, SisoLawParameters
from fmu_builder import FmuSpec
from plant_fmu.arx import ArxModel, rest_input
from plant_fmu.arx_fmu import MAX_ORDER, arx_fmu_spec
from plant_fmu.gait_reference import GaitParameters, evaluate
from plant_fmu.sea_fmu import sea_fmu_spec
from plant_fmu.sea_model import sea_initial_state
from plant_fmu.sea_parameters import MOTOR_ROTOR_INERTIA, PARAMETER_NAMES, TABLE_1, TRUE_PLANT, SeaParameters
from plant_fmu.sea_parameters import parameter_vector as plant_vector

from ..system import Connection
from .coupling import CoupledSystem, couple, jacobian_function, loop_modes, loop_spectral_radius, participation


def parameter_values(spec: FmuSpec, values: dict[str, float]) -> np.ndarray:
    """The spec's ``p`` from its start values, with ``values`` (by FMU name) set."""
    p = np.array(spec.start_values("parameter"), dtype=float)
    slots = {v.name: v.index for v in spec.variables if v.causality == "parameter"}
    for name, value in values.items():
        if name not in slots:
            raise ValueError(f"{spec.model_name}: no parameter named {name!r}")
        p[slots[name]] = value
    return p


def siso_loop_radius(nominal: ArxModel, plant: ArxModel, params: SisoLawParameters,
                     set_point: float = 1.0) -> float:
    """Spectral radius of the SISO loop linearized at rest at ``set_point`` (unit of y) (-).

    The funnel width, which converges on its own at the rate kappa, is left out
    (see :func:`~orchestration.paper.coupling.loop_spectral_radius`).
    """
    controller, arx = siso_fmu_spec(mpc=None), arx_fmu_spec()  # laws 0-3: the SX functions
    plant_values = {"na": plant.na, "nb": plant.nb, "T": params.T}
    for i in range(MAX_ORDER):
        plant_values[f"a[{i + 1}]"] = plant.a[i] if i < plant.na else 0.0
        plant_values[f"b[{i + 1}]"] = plant.b[i] if i < plant.nb else 0.0
    system = couple({"plant": arx, "controller": controller},
                    [Connection("controller", "u", "plant", "u"), Connection("plant", "y", "controller", "y")],
                    {"plant": parameter_values(arx, plant_values),
                     "controller": parameter_values(controller, fmu_parameters(nominal, params))},
                    params.T)
    u_rest = rest_input(plant, set_point)
    x_plant = np.concatenate([np.full(MAX_ORDER, set_point), np.full(MAX_ORDER - 1, u_rest)])
    x_controller = np.zeros(controller.sizes()[0])
    # At rest: the funnel at its limit (rho_inf, both bound factors 1), the histories at the set point.
    at_rest = {"rho": params.funnel.rho_inf, "chi_upper": 1.0, "chi_lower": 1.0, "started": 1.0,
               "y_prev": set_point, "u_prev": u_rest}
    for name, value in at_rest.items():
        x_controller[STATE_INDEX[name]] = value
    x_op = np.concatenate([x_plant, x_controller])
    assert [name for _, name in system.external] == ["y_ref", "y_ref_next"]
    e_op = np.full(len(system.external), set_point)
    radius, _ = loop_spectral_radius(system, x_op, e_op)
    return radius


# --- the exoskeleton controllers (Eq. 33-36) on the SEA leg --------------------------------------


def exo_loop(controller_params: ExoControllerParameters, posture: np.ndarray,
             leg: SeaParameters = TRUE_PLANT,
             velocity: np.ndarray | None = None) -> tuple[CoupledSystem, np.ndarray, np.ndarray, np.ndarray]:
    """``PPCExoController`` and the SEA leg coupled, at ``posture`` (rad, 3) moving at ``velocity``.

    Returns the system (its ``step(x, e, p_plant, p_controller)`` takes both parameter vectors),
    its state at the operating point, the external inputs there and the plant's parameters.
    The springs hold the gravity torque G(posture) and the motor torque equals it; links and
    motors move at ``velocity`` (rad/s, default 0: at rest, the leg's static equilibrium); the
    reference is at the posture with that velocity. The controller has settled: its funnel at
    (rho_inf, 1, 1), no error, its last torque the motor torque, its past link and motor
    angles those of the motion (so that its backward differences give ``velocity``) and, in
    modes 1-2, its last feed-forward Eq. 33 at that state. Moving, the point is not an
    equilibrium: the linearization there is the frozen-time dynamics of deviations, in which
    Coulomb friction at speed no longer acts as viscous damping.
    """
    if controller_params.mode == ExoMode.MPC_FF_PPC:
        raise ValueError("mode = 3 (MPC_FF_PPC): a QP solution has no derivatives; the analysis covers modes 0-2")
    velocity = np.zeros(N) if velocity is None else np.asarray(velocity, dtype=float)
    T = controller_params.T
    system = _exo_system(T)
    p_plant = plant_vector(leg)
    for i in range(N):
        p_plant[PARAMETER_NAMES.index(f"q_0_{i + 1}")] = posture[i]
    x_plant = np.asarray(sea_initial_state()(p_plant)).ravel()
    x_plant[N:2 * N] = x_plant[3 * N:4 * N] = velocity  # dq, dtheta_m
    theta_m, tau_m = x_plant[2 * N:3 * N], x_plant[4 * N:5 * N]
    feed_forward = np.zeros(N)
    if controller_params.mode >= ExoMode.PID_FF:
        zeros = np.zeros(N)
        feed_forward = np.asarray(motor_torque_feedforward()(posture, velocity, zeros, zeros,
                                                             controller_params.nominal.plant_vector())).ravel()
    settled = {"rho": np.asarray(controller_params.rho_inf), "chi_upper": np.ones(N), "chi_lower": np.ones(N),
               "eps_1": velocity * T, "eps_2": velocity * T, "tau_1": tau_m, "ff_1": feed_forward,
               "q_1": posture - velocity * T, "q_2": posture - 2 * velocity * T,
               "theta_1": theta_m - velocity * T, "theta_2": theta_m - 2 * velocity * T}
    x_controller = np.concatenate([[1.0]] + [settled.get(name, np.zeros(N)) for name in STATE_BLOCKS])
    e_op = np.zeros(len(system.external))
    reference = {"q_ref": posture, "q_ref_next": posture + velocity * T, "dq_ref_next": velocity}
    for k, (_, name) in enumerate(system.external):
        base, _, index = name.partition("[")
        if base in reference:
            e_op[k] = reference[base][int(index.rstrip("]")) - 1]
    return system, np.concatenate([x_plant, x_controller]), e_op, p_plant


#: What the plant measures for the controller: (plant output, controller input), per joint.
MEASUREMENTS = (("q", "q"), ("theta_m", "theta_m"))


@functools.lru_cache(maxsize=None)
def _exo_system(T: float) -> CoupledSystem:
    """The controller and the SEA leg coupled once, both parameter vectors left symbolic."""
    plant, controller = sea_fmu_spec(), exo_fmu_spec(with_mode_3=False)  # modes 0-2: the SX functions
    connections = [Connection("controller", f"tau[{i + 1}]", "plant", f"tau_cmd[{i + 1}]") for i in range(N)] + \
                  [Connection("plant", f"{output}[{i + 1}]", "controller", f"{name}[{i + 1}]")
                   for output, name in MEASUREMENTS for i in range(N)]
    return couple({"plant": plant, "controller": controller}, connections,
                  {"plant": ca.SX.sym("p_plant", plant.sizes()[2]),
                   "controller": ca.SX.sym("p_controller", controller.sizes()[2])}, T)


@functools.lru_cache(maxsize=None)
def _exo_jacobian(T: float) -> ca.Function:
    return jacobian_function(_exo_system(T))


def exo_analysis(controller_params: ExoControllerParameters, posture: np.ndarray,
                 leg: SeaParameters = TRUE_PLANT, velocity: np.ndarray | None = None) -> tuple[float, np.ndarray]:
    """Closed loop of the controller and the SEA leg, linearized at ``posture`` (rad, 3) moving at
    ``velocity`` (rad/s, 3; default at rest), see :func:`exo_loop`.

    Returns the loop's spectral radius (-) and, per joint, the largest |eigenvalue| of
    the modes that live mainly on that joint's states (by participation factors,
    which do not depend on units); NaN for a joint that carries no mode. The
    funnel widths, which settle on their own at the rate kappa, are left out.
    """
    system, x_op, e_op, p_plant = exo_loop(controller_params, posture, leg, velocity)
    n_plant = system.state_slices["plant"].stop
    n_controller = system.state_slices["controller"].stop - n_plant
    A = np.array(_exo_jacobian(controller_params.T)(x_op, e_op, p_plant, parameter_vector(controller_params)))
    loop, values, vectors, autonomous = loop_modes(A)
    if any(abs(v) >= 1.0 for v in autonomous.values()):
        raise ValueError(f"autonomous states do not settle: {autonomous}")
    radius = float(np.max(np.abs(values)))
    # Joint of each state: the plant's (q, dq, theta_m, dtheta_m, tau_m), 3 each, then the
    # controller's started flag (no joint) and its per-joint blocks, 3 each.
    joint_of = np.array([i % N for i in range(n_plant)] + [-1] + [i % N for i in range(n_controller - 1)])[loop]
    weights = participation(vectors)
    per_joint = np.full(N, np.nan)
    for mode, value in enumerate(values):
        j = int(np.argmax([weights[joint_of == k, mode].sum() for k in range(N)]))
        per_joint[j] = np.nanmax([per_joint[j], abs(value)])
    return radius, per_joint


def operating_points() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """(angles in rad, velocities in rad/s): standing at rest, and two points of the normative gait
    (heel strike, early swing) both held still and moving at the gait's velocity."""
    gait = GaitParameters(ramp_time=0.0)
    points = {"standing": (np.zeros(N), np.zeros(N))}
    for phase in (0.0, 0.6):
        q, dq, _ = evaluate(gait, phase * gait.period)
        points[f"gait {phase:.0%} held"] = (q[0], np.zeros(N))
        points[f"gait {phase:.0%} moving"] = (q[0], dq[0])
    return points


#: The controllers of Example 3 that the linearization covers (mode 3 solves a QP).
PRINTED_MODES = (ExoMode.PID, ExoMode.PID_FF, ExoMode.PID_FF_PPC)


def radii(params: ExoControllerParameters | None = None,
          leg: SeaParameters = TRUE_PLANT) -> dict[tuple[ExoMode, str], tuple[float, np.ndarray]]:
    """``{(mode, point): (loop radius, per-joint radii)}`` (-) of every mode of :data:`PRINTED_MODES`
    with the gains of ``params`` (default: the controller's defaults, Table 2) on ``leg``, at every
    point of :func:`operating_points`."""
    params = params or ExoControllerParameters()
    return {(mode, name): exo_analysis(dataclasses.replace(params, mode=mode), q, leg, velocity=v)
            for mode in PRINTED_MODES for name, (q, v) in operating_points().items()}


def _variant(leg: SeaParameters, **joints: tuple[float, float, float]) -> SeaParameters:
    return dataclasses.replace(leg, joints=dataclasses.replace(leg.joints, **joints))


def plant_variants() -> dict[str, SeaParameters]:
    """The true plant and, by label, the true plant with one ASSUMED choice undone."""
    joints = TRUE_PLANT.joints
    variants = {"true plant": TRUE_PLANT,
                "springs of [A], 272.25 N.m/rad, at every joint": _variant(TRUE_PLANT, K=(272.25,) * N),
                "rotor inertia without the gear's (the motor's catalogue value)":
                    _variant(TRUE_PLANT, J_m=(MOTOR_ROTOR_INERTIA,) * N),
                "drive friction per joint as Table 1 identified it (magnitudes of f_v, f_c)":
                    _variant(TRUE_PLANT, b_m=tuple(abs(v) for v in TABLE_1["f_v"]), tau_cm=TABLE_1["f_c"]),
                "spring damping 0.5 N.m.s/rad": _variant(TRUE_PLANT, D=(0.5,) * N)}
    variants.update({f"Coulomb smoothing v_s = {v_s:g} rad/s": _variant(TRUE_PLANT, v_s=v_s)
                     for v_s in (0.1, 1.0) if v_s != joints.v_s})
    return variants


def exo_stability_table(params: ExoControllerParameters | None = None) -> str:
    """Markdown: spectral radius per joint of each controller of Example 3 on the true plant, at the
    points of :func:`operating_points`, with the margin; then what the plant's ASSUMED values do to it
    (:func:`plant_variants`)."""
    params = params or ExoControllerParameters()
    table = radii(params)
    points = operating_points()
    lines = [f"Gains as printed (Table 2): Kp = {params.Kp} N.m/rad, Ki = {params.Ki} N.m/rad per sample, "
             f"Kd = {params.Kd}. Each controller with the SEA leg (motor torque through the current loops): "
             "spectral radius of the loop linearized at the point (1 ms step; above 1 is unstable); per joint, "
             "the largest |eigenvalue| of the modes that live mainly on that joint (participation factors). At "
             "rest Coulomb friction enters as viscous damping tau_c / v_s; moving at the gait's velocity it does "
             "not (frozen-time linearization of the deviations).", "",
             "| controller | point | q (deg) | dq (deg/s) | loop | hip | knee | ankle |",
             "|---|---|---|---|---|---|---|---|"]
    for (mode, name), (radius, per_joint) in table.items():
        q, v = points[name]
        angles = ", ".join(f"{a:.1f}" for a in np.rad2deg(q))
        rates = ", ".join(f"{a:.0f}" for a in np.rad2deg(v))
        lines.append(f"| {mode.name} | {name} | {angles} | {rates} | {radius:.6f} | "
                     + " | ".join(f"{r:.6f}" for r in per_joint) + " |")
    (worst_mode, worst_point), (margin, _) = max(table.items(), key=lambda item: item[1][0])
    lines += ["", f"Margin: the largest radius is {margin:.6f} ({worst_mode.name}, {worst_point}); "
              + ("every controller is stable at every point." if margin < 1.0 else "NOT every loop is stable."),
              "", "The largest radius over the points above, per controller, with one ASSUMED choice of the true "
              "plant undone:", "", "| plant | " + " | ".join(mode.name for mode in PRINTED_MODES) + " |",
              "|---|" + "---|" * len(PRINTED_MODES)]
    for label, leg in plant_variants().items():
        worst = {mode: 0.0 for mode in PRINTED_MODES}
        for (mode, _), (radius, _) in (table if leg is TRUE_PLANT else radii(params, leg)).items():
            worst[mode] = max(worst[mode], radius)
        lines.append(f"| {label} | " + " | ".join(f"{worst[mode]:.6f}" for mode in PRINTED_MODES) + " |")
    return "\n".join(lines) + "\n"
