"""QPs of the MPC linear part, to choose and check its solver by measurement.

Two sources, each QP in the scaled form the law hands its solver (:func:`controller_fmu.mpc_laws.qp_problem`:
``min 1/2 y'Hy + g'y`` subject to ``lba <= A y <= uba``, ``lbx <= y <= ubx``):

* :func:`closed_loop_qps`: every sample's QP of a closed loop of Example 2's MPC-PPC (its estimates on the true
  plant), as the law met them; :func:`exo_closed_loop_qps`: the joints' QPs of Example 3's mode 3;
* :func:`random_qps`: seeded random QPs of the same shapes: random impulse responses over four decades, targets,
  bounds from tight to none (the FMU's 1e30), weights with and without an input penalty.

:func:`judge` compares a solution with a reference one: the objective relative to max(1, |f_ref|) and the largest
violation of a bound or a row, both in the scaled variables.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import casadi as ca
import numpy as np

from controller_fmu.controller import MpcController
from controller_fmu.mpc_laws import NO_LIMIT, MpcParameters, _qp_inputs, _symbols, onto_bounds, qp_problem
from plant_fmu.arx import ArxPlant

from .closed_loop import simulate_siso
from .examples import EXAMPLE2_NOMINAL, PLANT, law_parameters


class Qp(NamedTuple):
    """One scaled QP (dense), as the solver is given it; ``x0`` its warm start."""

    h: np.ndarray
    g: np.ndarray
    a: np.ndarray
    lba: np.ndarray
    uba: np.ndarray
    lbx: np.ndarray
    ubx: np.ndarray
    x0: np.ndarray


def _qp(values) -> Qp:
    h, g, a, lba, uba, lbx, ubx, x0 = (np.array(v, dtype=float) for v in values[:8])
    return Qp(h, g.ravel(), a.reshape(-1, h.shape[0]), lba.ravel(), uba.ravel(), lbx.ravel(), ubx.ravel(),
              x0.ravel())


def closed_loop_qps(mpc: MpcParameters, reference: np.ndarray, u_max: float, q: float = 200.0) -> list[Qp]:
    """The QP of every sample of MPC-PPC ``mpc`` (Example 2's estimates on the true plant, Eq. 29) tracking
    ``reference`` (one value per sample) with |u| <= ``u_max`` and the funnel's q = ``q`` (1/s)."""
    from controller_fmu.siso_laws import Law

    params = dataclasses.replace(law_parameters(Law.OSAC_PPC, q), u_max=u_max)
    controller = MpcController(EXAMPLE2_NOMINAL, params, mpc)
    na, nb = EXAMPLE2_NOMINAL.na, EXAMPLE2_NOMINAL.nb
    x, w, p = _symbols(na, nb, mpc.moves)
    inputs, _ = _qp_inputs(na, nb, mpc.horizon, x, w, p)
    data = ca.Function("qp_data", [x, w, p], list(qp_problem(mpc.horizon, mpc.moves)(*inputs)))
    qps = []
    law = controller._law

    def recording(w_now):  # the QP of this sample, from the state and inputs the law sees
        qps.append(_qp(data(controller.state, w_now, controller._p)))
        return law(w_now)

    controller._law = recording
    simulate_siso(controller, ArxPlant(PLANT), reference)
    return qps


def exo_closed_loop_qps(seconds: float) -> list[Qp]:
    """The three joints' QPs of every sample of Example 3's mode 3 (Table 2, the default MPC, the SEA leg along
    the gait) over ``seconds`` (s), as the law met them."""
    from unittest import mock

    from controller_fmu import exo_mpc
    from controller_fmu.exo_laws import ExoControllerParameters, ExoMode

    from .exo_example import simulate_exo

    mpc = exo_mpc.default_mpc()
    x, w, p, p_mpc = exo_mpc._symbols(mpc.moves)
    problems, _ = exo_mpc._joint_problems(mpc.horizon, mpc.moves, x, w, p, p_mpc)
    data = [ca.Function("exo_qp_data", [x, w, p, p_mpc], list(qp_problem(mpc.horizon, mpc.moves)(*problem)))
            for problem in problems]
    qps = []
    step = exo_mpc.ExoMpcController.step

    def recording(controller, w_now):  # each joint's QP of this sample, from the state and inputs the law sees
        qps.extend(_qp(f(controller.state, w_now, controller.p, controller.p_mpc)) for f in data)
        return step(controller, w_now)

    with mock.patch.object(exo_mpc.ExoMpcController, "step", recording):
        simulate_exo(ExoControllerParameters(mode=ExoMode.MPC_FF_PPC), seconds, mpc=mpc)
    return qps


def random_qps(count: int, horizon: int, moves: int, seed: int = 0) -> list[Qp]:
    """``count`` seeded random QPs of the shape (N = ``horizon``, M = ``moves``), made by the law's own
    :func:`~controller_fmu.mpc_laws.qp_problem` from :func:`random_qp_inputs`."""
    problem = qp_problem(horizon, moves)
    return [_qp(problem(*args)) for args in random_qp_inputs(count, horizon, moves, seed)]


def random_qp_inputs(count: int, horizon: int, moves: int, seed: int = 0) -> list[list]:
    """``count`` seeded random inputs of the law's QP (:data:`~controller_fmu.mpc_laws.QP_INPUTS`): predictions
    from random impulse responses over four decades, targets, bounds from tight to none (the FMU's 1e30),
    weights with and without an input penalty."""
    rng = np.random.default_rng(seed)
    inputs = []
    for _ in range(count):
        impulse = np.cumsum(rng.normal(0.0, 1.0, horizon)) * rng.choice([1e-3, 1e-1, 1.0, 10.0])
        G = np.zeros((horizon, horizon))
        for i in range(horizon):
            G[i, :i + 1] = impulse[:i + 1][::-1]
        u_max = rng.choice([0.05, 0.3, 1.0, 10.0])
        du_max = rng.choice([0.01, 0.05, 1.0, NO_LIMIT])
        w_u, w_du = rng.choice([0.0, 1e-3, 1.0]), rng.choice([0.0, 1e-3, 1.0])
        if w_u == 0.0 and w_du == 0.0 and np.linalg.cond(G[:, :moves]) > 1e6:
            w_du = 1e-3  # keep the QP strictly convex and its Hessian well conditioned
        spread = du_max if du_max < 1e20 else 1.0
        inputs.append([rng.normal(0.0, 1.0, horizon), G, rng.normal(), rng.uniform(-u_max, u_max), -u_max, u_max,
                       du_max, -du_max, du_max, 1.0, w_u, w_du, rng.uniform(-spread, spread, moves),
                       *_random_terminal(rng, horizon, moves)])
    return inputs


def _random_terminal(rng: np.random.Generator, horizon: int, moves: int) -> tuple[np.ndarray, np.ndarray]:
    """A terminal cost ``(h_terminal, g_terminal)`` as mode 3 forms it, ``G_s' w_t P G_s`` and ``G_s' w_t P s``: a
    joint's model and cost-to-go (w_du and w_t drawn around the shipped ones) and a random end state ``s`` like
    those of the shipped closed loop, twice their sizes: an error (RMS 1.2e-3 rad there), the increments of a
    smooth motion (a velocity of RMS 1e-4 rad per sample, an acceleration of 1e-5), no past increments (beyond
    the M moves they are decisions, held at 0); none in a third."""
    if rng.uniform() < 1 / 3:
        return np.zeros((moves, moves)), np.zeros(moves)
    joint, w_du, w_t = rng.integers(3), rng.choice([1e-5, 1e-4, 1e-3]), rng.choice([0.1, 1.0, 10.0])
    P, G_s = _joint_terminal(int(joint), float(w_du), horizon)
    G_s = G_s[:, :moves]
    velocity, acceleration = rng.normal(0.0, 2e-4), rng.normal(0.0, 2e-5)
    s = np.r_[rng.normal(0.0, 2.4e-3), velocity + acceleration * np.arange(5), np.zeros(4)]
    return w_t * G_s.T @ P @ G_s, w_t * G_s.T @ P @ s


@functools.lru_cache(maxsize=None)
def _joint_terminal(joint: int, w_du: float, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """(P, G_s) of one joint of the shipped MPC (w_e = 1): its cost-to-go and the end state's map in the N moves."""
    from controller_fmu import exo_mpc
    from controller_fmu.cost_to_go import cost_to_go_function
    from controller_fmu.mpc_laws import terminal_matrices

    model, order = exo_mpc.default_mpc().models[joint], exo_mpc.JOINT_ORDER
    P = np.asarray(cost_to_go_function(order, order)(model.a, model.b, 1.0, w_du)[0])
    G_s = np.asarray(terminal_matrices(order, order, horizon)(0.0, np.zeros(order), np.zeros(order - 1), model.a,
                                                                  model.b)[1])
    return P, G_s


def objective(qp: Qp, x: np.ndarray) -> float:
    return float(0.5 * x @ qp.h @ x + qp.g @ x)


def violation(qp: Qp, x: np.ndarray) -> float:
    """The largest violation of a bound or a row (scaled variables); 0 inside."""
    ax = qp.a @ x
    return float(max(0.0, np.max(qp.lbx - x), np.max(x - qp.ubx), np.max(qp.lba - ax, initial=0.0),
                     np.max(ax - qp.uba, initial=0.0)))


def judge(qp: Qp, x: np.ndarray | None, reference: np.ndarray) -> tuple[float, float]:
    """(objective gap relative to max(1, |f_ref|), violation) of ``x`` against ``reference``; (inf, inf) for a
    missing or non-finite ``x``."""
    if x is None or not np.all(np.isfinite(x)):
        return np.inf, np.inf
    f_ref = objective(qp, reference)
    return abs(objective(qp, x) - f_ref) / max(1.0, abs(f_ref)), violation(qp, x)


def solve_with_casadi(qps: list[Qp], plugin: str, options: dict) -> list[tuple[np.ndarray, bool]]:
    """Each QP solved by CasADi's conic ``plugin`` (one solver per shape): (x, reported success), x taken onto its
    simple bounds as the law takes it (:func:`~controller_fmu.mpc_laws.onto_bounds`)."""
    solvers = {}
    out = []
    for qp in qps:
        key = (qp.h.shape[0], qp.a.shape[0])
        if key not in solvers:
            sparsity = {"h": ca.Sparsity.dense(*qp.h.shape), "a": ca.DM(qp.a).sparsity()}
            solvers[key] = ca.conic("qp", plugin, sparsity, options)
        solver = solvers[key]
        result = solver(h=qp.h, g=qp.g, a=qp.a, lba=qp.lba, uba=qp.uba, lbx=qp.lbx, ubx=qp.ubx, x0=qp.x0)
        x = np.array(onto_bounds(result["x"], qp.lbx, qp.ubx)).ravel()
        out.append((x, bool(solver.stats()["success"])))
    return out


def reference_solutions(qps: list[Qp], solver: str = "quadprog") -> list[np.ndarray]:
    """Each QP solved by an independent solver through qpsolvers (a test and bench dependency)."""
    import qpsolvers

    out = []
    for qp in qps:
        G = np.vstack([qp.a, -qp.a])
        h = np.concatenate([qp.uba, -qp.lba])
        out.append(qpsolvers.solve_qp(qp.h, qp.g, G, h, lb=qp.lbx, ub=qp.ubx, solver=solver))
    return out


#: The objective and violation bounds a solver must meet on every QP (the issue of the MPC's solver).
OBJECTIVE_TOLERANCE, VIOLATION_TOLERANCE = 1e-8, 1e-9


def solver_table(qps: list[Qp], solvers: dict[str, tuple[str, dict]]) -> list[str]:
    """Per solver (label -> CasADi plugin, options): QPs not reported solved, QPs whose solution misses
    quadprog's objective by more than :data:`OBJECTIVE_TOLERANCE` or violates a bound or row by more than
    :data:`VIOLATION_TOLERANCE`, and the worst of each."""
    reference = reference_solutions(qps)
    lines = [f"{'solver':28s} {'not_solved':>10s} {'gap>1e-8':>9s} {'viol>1e-9':>10s} {'worst_gap':>10s} "
             f"{'worst_viol':>11s}"]
    for label, (plugin, options) in solvers.items():
        results = solve_with_casadi(qps, plugin, options)
        judged = np.array([judge(qp, x, x_ref) for qp, (x, _), x_ref in zip(qps, results, reference)])
        lines.append(f"{label:28s} {sum(not ok for _, ok in results):10d} "
                     f"{int(np.sum(judged[:, 0] > OBJECTIVE_TOLERANCE)):9d} "
                     f"{int(np.sum(judged[:, 1] > VIOLATION_TOLERANCE)):10d} {judged[:, 0].max():10.2g} "
                     f"{judged[:, 1].max():11.2g}")
    return lines
