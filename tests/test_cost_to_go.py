"""The MPC's terminal cost (controller_fmu.cost_to_go) against an independent numpy reading
(tests/reference_cost_to_go.py): the DARE it must solve, SciPy's solution of it, and the cost that the
LQR loop it defines actually accumulates."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_allclose

import reference_cost_to_go as ref
from controller_fmu.cost_to_go import RESIDUAL_TOLERANCE, cost_to_go_function
from controller_fmu.exo_mpc import JOINT_ORDER, ExoMpcParameters, default_mpc
from plant_fmu.arx import ArxModel

#: The three joints' models (Table 1, 1 ms) and increment weights around the shipped ones.
CASES = [(joint, w_du) for joint in range(3) for w_du in (1e-5, 1e-4, 1e-2)]


def _ours(model, w_e, w_du):
    P, residual = cost_to_go_function(JOINT_ORDER, JOINT_ORDER)(model.a, model.b, w_e, w_du)
    return np.asarray(P), float(residual)


@pytest.mark.parametrize("joint, w_du", CASES)
def test_cost_to_go_solves_the_dare_as_scipy_does(joint, w_du):
    model = default_mpc().models[joint]
    a, b = np.array(model.a), np.array(model.b)
    P, residual = _ours(model, 1.0, w_du)
    assert residual <= RESIDUAL_TOLERANCE
    # 1e-8 of max|P|: the recursion's rounding floor on these ill-conditioned forms (P spans 20 decades) is
    # 1e-13 to 2e-9; a wrong stage cost, state or sign leaves an O(1) residual.
    assert ref.dare_residual(P, a, b, 1.0, w_du) <= 1e-8
    # 1e-5 of max|P|: SciPy's own residual is 2e-11 to 1.2e-7 on these cases (after the 1e-12 I it needs added to
    # Q), ours at most 2e-9; they differ by up to 3e-6 of max|P|, at the hip with w_du = 1e-2.
    P_scipy = ref.scipy_cost_to_go(a, b, 1.0, w_du)
    assert_allclose(P, P_scipy, rtol=0, atol=1e-5 * np.abs(P_scipy).max())


@pytest.mark.parametrize("joint, w_du", CASES[::4])
def test_cost_to_go_is_the_cost_its_closed_loop_accumulates(joint, w_du):
    """s0' P s0 is the stage cost summed along the LQR loop from s0, simulated by increments."""
    model = default_mpc().models[joint]
    a, b = np.array(model.a), np.array(model.b)
    P, _ = _ours(model, 2.0, w_du)
    rng = np.random.default_rng(joint)
    for _ in range(3):
        s0 = rng.normal(0.0, 1.0, len(a) + len(b)) * np.r_[1e-2, np.full(len(a), 1e-4), np.full(len(b) - 1, 1.0)]
        # 1e-7: the loop's slowest pole is below 0.975, so 20 000 samples leave nothing out; what is left is P's
        # accuracy (1e-8 of max|P| at most) on a sum that cancels little. A cost counted from e(m) instead of
        # e(m+1), or a missing w_du, is off by percents.
        assert_allclose(s0 @ P @ s0, ref.closed_loop_cost(P, s0, a, b, 2.0, w_du, 20_000), rtol=1e-7)


def test_a_cost_to_go_that_cannot_converge_is_refused():
    """A hip model the torque does not move (b = 0) has no finite cost-to-go: refused with the joint named,
    unless its terminal weight is 0."""
    still = ArxModel(default_mpc().models[0].a, (0.0,) * JOINT_ORDER)
    models = (still,) + default_mpc().models[1:]
    with pytest.raises(ValueError, match=r"mpc_weight_terminal\[1\]: the cost-to-go of the hip's model"):
        dataclasses.replace(default_mpc(), models=models)
    dataclasses.replace(default_mpc(), models=models, mpc_weight_terminal=(0.0, 1.0, 1.0))


def test_the_terminal_weight_scales_the_cost_to_go_in_the_state():
    """Mode 3's initial state carries w_t P per joint, P as computed here."""
    from controller_fmu.exo_laws import STATE_SIZE, ExoControllerParameters, ExoMode
    from controller_fmu.exo_mpc import TERMINAL_SIZE, initial_state

    mpc = dataclasses.replace(default_mpc(), mpc_weight_terminal=(0.5, 1.0, 2.0))
    x = initial_state(ExoControllerParameters(mode=ExoMode.MPC_FF_PPC), mpc)
    per_joint = (len(x) - STATE_SIZE) // 3
    for i, model in enumerate(mpc.models):
        tail = x[STATE_SIZE + i * per_joint:STATE_SIZE + (i + 1) * per_joint]
        P, _ = _ours(model, mpc.mpc_weight_error[i], mpc.mpc_weight_increment[i])
        # Exact: the same function, times w_t.
        assert_allclose(tail[-TERMINAL_SIZE ** 2:].reshape(TERMINAL_SIZE, TERMINAL_SIZE, order="F"),
                        mpc.mpc_weight_terminal[i] * P, rtol=0, atol=0)
        assert not tail[:-TERMINAL_SIZE ** 2].any()
