"""The MPC linear part (SISO): the one-step-ahead law at N = 1, bounds at every sample, the QP fallback."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_allclose

from controller_fmu.controller import MpcController
from controller_fmu.mpc_laws import MpcParameters
from controller_fmu.siso_laws import Law, law_function
from controller_fmu.siso_laws import initial_state as siso_initial_state
from controller_fmu.siso_laws import parameter_vector as siso_parameter_vector
from orchestration.paper.examples import EXAMPLE2_NOMINAL, PLANT, law_parameters, step_reference
from plant_fmu.arx import ArxPlant


def closed_loop(params, mpc, nominal=PLANT, plant_model=PLANT, steps=200):
    """MPC law on the ARX plant along the step: u and the diagnostics (by name) per sample."""
    controller, plant, y_ref = MpcController(nominal, params, mpc), ArxPlant(plant_model), step_reference()
    us, diags = [], []
    for k in range(steps):
        result = controller.step(plant.y, y_ref[k], y_ref[k + 1])
        us.append(result.u)
        diags.append(result.diagnostics)
        plant.step(result.u)
    return np.array(us), {name: np.array([d[name] for d in diags]) for name in diags[0]}


@pytest.mark.parametrize("ppc, law", [(False, Law.OSAC), (True, Law.OSAC_PPC)])
def test_horizon_one_is_the_one_step_ahead_law(ppc, law):
    """Unconstrained, N = 1, no input weights: MPC is OSAC, MPC-PPC is OSAC-PPC (Example 1, step)."""
    params = law_parameters(Law.OSAC_PPC, 200.0)
    us, diags = closed_loop(params, MpcParameters(horizon=1, ppc=ppc))
    g = law_function(law, 2, 2)
    x, p = siso_initial_state(2, 2, params.funnel), siso_parameter_vector(PLANT, params)
    plant, y_ref, expected = ArxPlant(PLANT), step_reference(), []
    for k in range(len(us)):
        u, x, _ = g(x, np.array([plant.y, y_ref[k], y_ref[k + 1]]), p)
        expected.append(float(u))
        plant.step(expected[-1])
    # 1e-12 of the control's range: a 1x1 QP solved by QR against the closed-form division.
    scale = np.abs(expected).max()
    assert_allclose(us / scale, np.array(expected) / scale, rtol=0, atol=1e-12)
    assert not diags["qp_fallback"].any()


def test_bounds_on_u_and_its_increment_hold_at_every_sample():
    params = dataclasses.replace(law_parameters(Law.OSAC_PPC, 200.0), u_max=0.3)
    mpc = MpcParameters(horizon=10, weight_increment=1e-3, du_max=0.02)
    us, diags = closed_loop(params, mpc, nominal=EXAMPLE2_NOMINAL)
    du = np.diff(np.concatenate([[0.0], us]))
    # 1e-9 of the bound: DAQP meets active bounds to its primal tolerance (1e-9 on the scaled problem).
    assert np.abs(us).max() <= 0.3 * (1 + 1e-9)
    assert np.abs(du).max() <= 0.02 * (1 + 1e-9)
    assert not diags["qp_fallback"].any()
    assert np.abs(du).max() > 0.0199, "the increment bound is active in this run (else the test shows nothing)"


def test_a_failing_qp_falls_back_to_the_increment_law_and_says_so():
    """One solver iteration cannot solve a 10-step problem with active bounds: the fallback acts."""
    params = dataclasses.replace(law_parameters(Law.OSAC_PPC, 200.0), u_max=0.3)
    mpc = MpcParameters(horizon=10, weight_increment=1e-3, du_max=0.02, max_iter=1)
    us, diags = closed_loop(params, mpc, steps=60)
    fallback = diags["qp_fallback"]
    assert fallback.any()
    du = np.diff(np.concatenate([[0.0], us]))
    # The fallback is saturated to the same bounds (1e-12: clipping is exact up to one subtraction).
    assert np.abs(us).max() <= 0.3 + 1e-12 and np.abs(du).max() <= 0.02 + 1e-12


def test_no_bound_at_1e30_is_no_bound():
    """The FMU's stand-in for "none" (1e30) gives the run with infinite bounds, not a frozen u."""
    params = law_parameters(Law.OSAC_PPC, 200.0)
    mpc = MpcParameters(horizon=10, weight_increment=1e-3)
    us, _ = closed_loop(params, mpc, steps=100)
    stand_in, _ = closed_loop(dataclasses.replace(params, u_max=1e30), dataclasses.replace(mpc, du_max=1e30),
                              steps=100)
    assert np.abs(us).max() > 0.1
    # 1e-9 of the control's range: the same QP with bounds 1e30 instead of inf, all inactive.
    assert_allclose(stand_in / np.abs(us).max(), us / np.abs(us).max(), rtol=0, atol=1e-9)


def test_a_reported_solution_off_its_active_set_is_refused():
    """The acceptance test checks the multipliers too: an interior point with a multiplier that makes
    stationarity hold (lam_x = -(H y + g)) is not optimal and must be refused."""
    import casadi as ca

    from controller_fmu.mpc_laws import qp_problem, qp_result_function

    horizon, moves = 5, 3
    F = np.linspace(0.1, 0.5, horizon)
    G = np.tril(np.ones((horizon, horizon)))
    inputs = [F, G, 1.0, 0.0, -10.0, 10.0, 0.5, -0.5, 0.5, 1.0, 0.0, 1e-3, np.zeros(moves),
              np.zeros((moves, moves)), np.zeros(moves)]
    h, g, *_ = (np.asarray(v) for v in qp_problem(horizon, moves)(*inputs))
    y = np.zeros(moves)  # interior: every bound is 0.5 away
    s = np.concatenate([y, -(h @ y + g.ravel()), np.zeros(moves - 1)])
    _, accepted, residual, _ = qp_result_function(horizon, moves)(*inputs, ca.DM(s))
    assert float(accepted) == 0.0 and float(residual) > 1e-3


@pytest.mark.parametrize("field, value, message", [
    ("horizon", 0, "horizon = 0"), ("max_iter", 0, "max_iter = 0"),
    # The FMU's conditions and messages, by the FMU's names.
    ("weight_error", 0.0, "mpc_weight_error: expected mpc_weight_error > 0"),
    ("weight_input", -1.0, "mpc_weight_input: expected mpc_weight_input >= 0"),
    ("du_max", 0.0, "du_max: expected du_max > 0")])
def test_bad_mpc_parameters_raise_naming_the_field(field, value, message):
    with pytest.raises(ValueError, match=f"^{message}"):
        MpcParameters(**{field: value})


def test_an_unknown_qp_solver_is_refused_by_name():
    with pytest.raises(ValueError, match=r"qp_solver = 'osqp': expected one of \('daqp', 'qrqp'\)"):
        MpcParameters(qp_solver="osqp")
