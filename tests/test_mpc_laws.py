"""The MPC linear part (SISO): the one-step-ahead law at N = 1, bounds at every sample, the QP fallback."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_allclose

from controller_fmu.mpc_laws import DIAGNOSTICS, MpcParameters, initial_state, mpc_step_function, parameter_vector
from controller_fmu.siso_laws import Law, law_function
from controller_fmu.siso_laws import initial_state as siso_initial_state
from controller_fmu.siso_laws import parameter_vector as siso_parameter_vector
from orchestration.paper_examples import EXAMPLE2_NOMINAL, PLANT, law_parameters, step_reference
from plant_fmu.arx import ArxPlant


def closed_loop(params, mpc, nominal=PLANT, plant_model=PLANT, steps=400, max_iter=100):
    """MPC law on the ARX plant along the step: u and the diagnostics per sample."""
    f = mpc_step_function(nominal.na, nominal.nb, mpc.horizon, mpc.moves, max_iter)
    p, x = parameter_vector(nominal, params, mpc), initial_state(nominal.na, nominal.nb, params, mpc.moves)
    plant, y_ref = ArxPlant(plant_model), step_reference()
    us, diags = [], []
    for k in range(steps):
        u, x, diag = f(x, np.array([plant.y, y_ref[k], y_ref[k + 1]]), p)
        us.append(float(u))
        diags.append(np.asarray(diag).ravel())
        plant.step(us[-1])
    return np.array(us), np.array(diags)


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
    assert not diags[:, DIAGNOSTICS.index("qp_fallback")].any()


def test_bounds_on_u_and_its_increment_hold_at_every_sample():
    params = dataclasses.replace(law_parameters(Law.OSAC_PPC, 200.0), u_max=0.3)
    mpc = MpcParameters(horizon=10, weight_increment=1e-3, du_max=0.02)
    us, diags = closed_loop(params, mpc, nominal=EXAMPLE2_NOMINAL)
    du = np.diff(np.concatenate([[0.0], us]))
    # 1e-9 of the bound: qrqp meets active bounds to its tolerance (1e-8 absolute here on O(0.3)).
    assert np.abs(us).max() <= 0.3 * (1 + 1e-9)
    assert np.abs(du).max() <= 0.02 * (1 + 1e-9)
    assert not diags[:, DIAGNOSTICS.index("qp_fallback")].any()
    assert np.abs(du).max() > 0.0199, "the increment bound is active in this run (else the test shows nothing)"


def test_a_failing_qp_falls_back_to_the_increment_law_and_says_so():
    """One qrqp iteration cannot solve a 10-step problem with active bounds: the fallback acts."""
    params = dataclasses.replace(law_parameters(Law.OSAC_PPC, 200.0), u_max=0.3)
    mpc = MpcParameters(horizon=10, weight_increment=1e-3, du_max=0.02)
    us, diags = closed_loop(params, mpc, steps=60, max_iter=1)
    fallback = diags[:, DIAGNOSTICS.index("qp_fallback")]
    assert fallback.any()
    du = np.diff(np.concatenate([[0.0], us]))
    # The fallback is saturated to the same bounds (1e-12: clipping is exact up to one subtraction).
    assert np.abs(us).max() <= 0.3 + 1e-12 and np.abs(du).max() <= 0.02 + 1e-12


@pytest.mark.parametrize("field, value", [("horizon", 0), ("weight_error", 0.0), ("weight_input", -1.0),
                                          ("du_max", 0.0), ("max_iter", 0)])
def test_bad_mpc_parameters_raise_naming_the_field(field, value):
    with pytest.raises(ValueError, match=f"^{field} = "):
        MpcParameters(**{field: value})
