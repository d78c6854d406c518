"""Example 3 as a monolithic simulation, and the per-joint metrics of an Example 3 run.

The CasADi controller law and the plant's CasADi step are called in turn, with no
FMU and no master: the reference against which the co-simulation of the same
system (the shipped scenarios) is checked. Time is ``t = k T`` from the integer k.

Set-up (ASSUMED where the paper's text was not available): the gait reference
(``GaitParameters`` defaults: scale 1, period 1.2 s, a quintic start from rest),
10 s; the leg starts at rest at the reference's first posture, the springs
holding gravity; the controller starts with its PID part at 0 (it knows nothing of
the leg's gravity torque beyond its feed-forward). A run stops when a joint angle
leaves [-pi, pi] or a value is not finite (it diverged).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller_fmu.exo_laws import (DIAGNOSTICS, ExoControllerParameters, ExoMode, exo_law_function, fmu_parameters,
                                     initial_state, parameter_vector)
from controller_fmu.exo_fmu import DELAYED_MODEL
from controller_fmu.exo_mpc import ExoMpcController, ExoMpcParameters
from controller_fmu.exo_mpc import diagnostic as mpc_diagnostic
from fmu_builder import SAMPLE_TIME
from plant_fmu.gait_reference import GaitParameters, evaluate
from plant_fmu.sea_model import sea_initial_state, sea_step
from plant_fmu.sea_parameters import JOINT_NAMES, TRUE_PLANT, SeaParameters
from plant_fmu.sea_parameters import parameter_vector as plant_vector

from ..metrics import tracking_metrics
from ..system import Component, Connection, SystemStructure, write_ssd
from .examples import HELD_OUTPUTS_NOTE

N = len(JOINT_NAMES)
DURATION = 10.0  #: s
DIVERGENCE_LIMIT = np.pi  #: rad: a joint angle beyond it ends the run
#: Recorded per sample k, each (n, 3): rad for angles and errors, N m for torques.
RECORDED = ("q_ref", "q", "theta_m", "tau", "e", "rho", "bound_upper", "bound_lower", "tau_ff", "outside_funnel")


@dataclass(frozen=True)
class ExoRun:
    """Samples of one Example 3 run.

    Attributes
    ----------
    t : numpy.ndarray
        Sample times k T (s), shape (n,).
    signals : dict of str to numpy.ndarray
        The :data:`RECORDED` signals, each (n, 3); in mode 3 also ``qp_fallback`` (1 where a joint's QP
        solution was rejected).
    diverged_at : float or None
        Time (s) at which the run left the divergence limit and stopped, or None.
    """

    t: np.ndarray
    signals: dict[str, np.ndarray]
    diverged_at: float | None

    def __getitem__(self, name: str) -> np.ndarray:
        return self.signals[name]


def simulate_exo(params: ExoControllerParameters, duration: float = DURATION,
                 gait: GaitParameters = GaitParameters(), leg: SeaParameters = TRUE_PLANT,
                 mpc: ExoMpcParameters | None = None, transport_delay: int = 0) -> ExoRun:
    """Run the controller ``params`` on the leg ``leg`` along ``gait`` for ``duration`` (s); mode 3
    with ``mpc``.

    ``transport_delay`` (samples, >= 0) holds each torque that many samples before the leg receives it
    (a Jacobi master: 1); until the first arrives the leg receives ``params.tau_0``. The recorded
    ``tau`` is the controller's output."""
    if isinstance(transport_delay, bool) or not isinstance(transport_delay, int) or transport_delay < 0:
        raise ValueError(f"transport_delay = {transport_delay!r}: expected a whole number of samples >= 0")
    n = round(duration / params.T)
    if n < 1 or abs(n * params.T - duration) > 1e-9 * duration:
        raise ValueError(f"duration = {duration!r}: expected a whole number of samples T = {params.T!r} s")
    t = np.arange(n + 1) * params.T
    q_ref, dq_ref, ddq_ref = evaluate(gait, t)
    p_leg = plant_vector(dataclasses.replace(leg, q_0=tuple(float(v) for v in q_ref[0])))
    x_leg = np.asarray(sea_initial_state()(p_leg)).ravel()
    if params.mode == ExoMode.MPC_FF_PPC:
        step_law = ExoMpcController(params, mpc).step
    else:
        law, p, state = exo_law_function(), parameter_vector(params), [initial_state(params)]

        def step_law(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            tau, state[0], diag = law(state[0], w, p)
            return np.asarray(tau).ravel(), np.asarray(diag).ravel()
    step = sea_step()
    slots = {name: DIAGNOSTICS.index(name) * N for name in ("e", "rho", "bound_upper", "bound_lower",
                                                             "tau_ff", "outside_funnel")}
    rows = {name: [] for name in RECORDED + (("qp_fallback",) if params.mode == ExoMode.MPC_FF_PPC else ())}
    diverged_at = None
    in_flight = [np.asarray(params.tau_0, dtype=float)] * transport_delay
    for k in range(n):
        q = x_leg[:N]
        if not np.all(np.isfinite(x_leg)) or np.max(np.abs(q)) > DIVERGENCE_LIMIT:
            diverged_at = float(t[k])
            break
        theta_m = x_leg[2 * N:3 * N]
        tau, diag = step_law(np.concatenate([q_ref[k], q_ref[k + 1], dq_ref[k + 1], ddq_ref[k + 1], q, theta_m]))
        rows["q_ref"].append(q_ref[k])
        rows["q"].append(q)
        rows["theta_m"].append(theta_m)
        rows["tau"].append(tau)
        for name, start in slots.items():
            rows[name].append(diag[start:start + N])
        if "qp_fallback" in rows:
            rows["qp_fallback"].append(mpc_diagnostic(diag, "qp_fallback"))
        in_flight.append(tau)
        x_leg = np.asarray(step(x_leg, in_flight.pop(0), p_leg)).ravel()
    count = len(rows["q"])
    return ExoRun(t[:count], {name: np.array(values).reshape(count, N) for name, values in rows.items()},
                  diverged_at)


#: Per-joint metrics of a run: (name, unit).
EXO_METRICS = (("RMS_e", "deg"), ("max_abs_e", "deg"), ("IAE", "rad s"), ("TV_tau", "N m"),
               ("inside_fraction", "-"), ("min_margin", "deg"))


def exo_metrics(run: ExoRun, T: float) -> list[dict[str, float]]:
    """Per joint, the :data:`EXO_METRICS` of a run (angles in degrees)."""
    out = []
    for i in range(N):
        m = tracking_metrics(run["e"][:, i], run["tau"][:, i], T, run["bound_upper"][:, i], run["bound_lower"][:, i])
        out.append({"RMS_e": float(np.rad2deg(m["RMS_e"])), "max_abs_e": float(np.rad2deg(m["max_abs_e"])),
                    "IAE": m["IAE"], "TV_tau": m["TV_u"], "inside_fraction": m["inside_fraction"],
                    "min_margin": float(np.rad2deg(m["min_margin"]))})
    return out


# --- the shipped Example 3 scenarios ------------------------------------------------------------

#: The Example 3 scenarios: (file stem, mode, label).
EXAMPLE3_SCENARIOS = (("example3_pid", ExoMode.PID, "PID (Eq. 36)"),
                      ("example3_pid_ff", ExoMode.PID_FF, "PID + dynamics (Eq. 33)"),
                      ("example3_pid_ff_ppc", ExoMode.PID_FF_PPC, "PID + dynamics + PPC (Eq. 34-35)"),
                      ("example3_mpc_ff_ppc", ExoMode.MPC_FF_PPC, "MPC + dynamics + PPC (mode 3, Remark 1)"))
#: The system file the Example 3 scenarios share.
EXAMPLE3_SYSTEM = "example3.ssd"
#: The Example 3 scenarios of modes 0-2 with ``input_delay = 1``, in the controller with held outputs under a
#: Jacobi master: each is ``<stem>_delayed`` of its scenario above, on :data:`EXAMPLE3_DELAYED_SYSTEM`.
EXAMPLE3_DELAYED = ("example3_pid", "example3_pid_ff", "example3_pid_ff_ppc")
EXAMPLE3_DELAYED_SYSTEM = "example3_delayed.ssd"
#: Per joint, the controller outputs a scenario records and tracks.
_RECORDED_OUTPUTS = ("tau", "e", "bound_upper", "bound_lower", "tau_ff", "outside_funnel")


def example3_system(fmu_dir: Path, params: ExoControllerParameters = ExoControllerParameters(),
                    gait: GaitParameters = GaitParameters()):
    """The Example 3 system: gait reference, controller (Table 2 written out), SEA leg at the gait's
    first posture; the controller reads the link and motor angles and drives the motor torques. A
    controller with an input delay (``params.input_delay >= 1``) is ``PPCExoControllerDelayed``, whose held
    output is one sample of that delay."""
    fmu_dir = Path(fmu_dir)
    values = fmu_parameters(params)
    table2 = ("Kp", "Ki", "ppc_q", "kappa", "rho_0", "rho_inf", "chi_upper_0", "chi_lower_0")
    controller = {"mode": int(params.mode), "T": params.T}
    delayed = params.input_delay >= 1
    if delayed:
        controller["input_delay"] = params.input_delay
    controller.update({f"{name}[{i}]": values[f"{name}[{i}]"] for name in table2 for i in (1, 2, 3)})
    q_0 = evaluate(gait, 0.0)[0][0]
    plant = {f"q_0[{i + 1}]": float(q_0[i]) for i in range(N)}
    connections = []
    for i in (1, 2, 3):
        connections += [Connection("gait", f"{name}[{i}]", "controller", f"{name}[{i}]")
                        for name in ("q_ref", "q_ref_next", "dq_ref_next", "ddq_ref_next")]
        connections += [Connection("plant", f"q[{i}]", "controller", f"q[{i}]"),
                        Connection("plant", f"theta_m[{i}]", "controller", f"theta_m[{i}]"),
                        Connection("controller", f"tau[{i}]", "plant", f"tau_cmd[{i}]")]
    components = (Component("gait", fmu_dir / "GaitReference.fmu"),
                  Component("controller", fmu_dir / f"{DELAYED_MODEL if delayed else 'PPCExoController'}.fmu",
                            controller),
                  Component("plant", fmu_dir / "SEAExoskeleton.fmu", plant))
    return SystemStructure("example3", components, tuple(connections), start_time=0.0, stop_time=DURATION)


def example3_scenario_text(stem: str, mode: ExoMode, label: str, delayed: bool = False) -> str:
    """The TOML of one Example 3 scenario (10 s, 1 ms, Gauss-Seidel), recording and tracking each joint;
    ``delayed``: on :data:`EXAMPLE3_DELAYED_SYSTEM` under Jacobi."""
    record = []
    for i in (1, 2, 3):
        record += [f"gait.q_ref[{i}]", f"plant.q[{i}]"] + [f"controller.{name}[{i}]" for name in _RECORDED_OUTPUTS]
        if mode == ExoMode.MPC_FF_PPC:
            record.append(f"controller.qp_fallback[{i}]")
    if delayed:
        label += ", input_delay = 1 under a Jacobi master"
    lines = [f"# Example 3 (Figures 11-14): {label}, Table 2 of the paper, on the SEA leg along the gait.",
             "# Written by orchestration.paper.exo_example.write_example3_scenarios.",
             *([f"# {HELD_OUTPUTS_NOTE}"] if delayed else []),
             f'title = "Example 3: {label}, Table 2"',
             f'system = "{EXAMPLE3_DELAYED_SYSTEM if delayed else EXAMPLE3_SYSTEM}"',
             f"stop_time = {DURATION!r}", f"step = {SAMPLE_TIME!r}",
             f'algorithm = "{"jacobi" if delayed else "gauss-seidel"}"',
             f'output = "results/{stem}"', "record = ["] + [f'    "{name}",' for name in record] + [
             "]", "", "[parameters]", f'"controller.mode" = {int(mode)}']
    for i, joint in enumerate(JOINT_NAMES, start=1):
        lines += ["", "[[tracking]]", f'name = "{joint}"', f'reference = "gait.q_ref[{i}]"',
                  f'output = "plant.q[{i}]"', f'error = "controller.e[{i}]"', f'control = "controller.tau[{i}]"',
                  f'bound_upper = "controller.bound_upper[{i}]"', f'bound_lower = "controller.bound_lower[{i}]"',
                  f"scale = {float(np.rad2deg(1.0))!r}", 'unit = "deg"']
    return "\n".join(lines) + "\n"


def write_example3_scenarios(folder: Path) -> list[Path]:
    """Write the Example 3 system and its scenarios into ``folder`` (the shipped ones are these)."""
    folder = Path(folder)
    # The FMUs of ``ppc-cosim build``, two folders above the scenarios, as in the shipped files.
    fmu_dir = folder / ".." / ".." / "fmus"
    paths = [folder / EXAMPLE3_SYSTEM, folder / EXAMPLE3_DELAYED_SYSTEM]
    write_ssd(example3_system(fmu_dir), paths[0])
    write_ssd(dataclasses.replace(example3_system(fmu_dir, ExoControllerParameters(input_delay=1)),
                                  name="example3_delayed"), paths[1])
    for stem, mode, label in EXAMPLE3_SCENARIOS:
        paths.append(folder / f"{stem}.toml")
        paths[-1].write_text(example3_scenario_text(stem, mode, label), encoding="utf-8")
        if stem in EXAMPLE3_DELAYED:
            paths.append(folder / f"{stem}_delayed.toml")
            paths[-1].write_text(example3_scenario_text(f"{stem}_delayed", mode, label, delayed=True),
                                 encoding="utf-8")
    return paths
