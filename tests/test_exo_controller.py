"""Exoskeleton controllers (Eq. 33-36): independent numpy checks, the feed-forward, and loop stability."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_allclose

from controller_fmu.exo_laws import (
    ExoControllerParameters,
    ExoMode,
    Feedforward,
    PpcForm,
    diagnostic,
    exo_law_function,
    initial_state,
    parameter_vector,
    state_blocks,
)
from controller_fmu.nominal_model import TABLE1, NominalModel
from orchestration.paper.stability import exo_loop, operating_points
from plant_fmu.sea_model import sea_lagrange
from plant_fmu.sea_parameters import TABLE_1, JointParameters, LinkParameters
from reference_funnel import exo_desired_next_errors, funnel_closed_form

NO_LIMIT = (1e9, 1e9, 1e9)
T = 1e-3


def run_law(params, inputs):
    """The CasADi law over a sequence of input rows (18 each); returns tau and diag per sample."""
    f, p, x = exo_law_function(), parameter_vector(params), initial_state(params)
    taus, diags = [], []
    for w in inputs:
        tau, x, diag = f(x, w, p)
        taus.append(np.asarray(tau).ravel())
        diags.append(np.asarray(diag).ravel())
    return np.array(taus), np.array(diags)


def random_inputs(n=80, seed=36):
    """Rows [q_ref, q_ref_next, dq_ref_next, ddq_ref_next, q, theta_m], y_d(k+1) consistent; the measured
    angles move smoothly (so that their differences are rates of a plausible size) with a deflection."""
    rng = np.random.default_rng(seed)
    t = np.arange(n + 1)[:, None] * T
    q_ref = 0.3 * np.sin(2.0 * t + np.array([0.0, 1.0, 2.0]))
    q = q_ref[:-1] + 0.02 * np.sin(7.0 * t[:-1] + np.array([0.5, 1.5, 2.5]))
    theta_m = q + 0.01 * np.cos(11.0 * t[:-1] + np.array([0.2, 0.4, 0.6]))
    dq, ddq = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    return np.hstack([q_ref[:-1], q_ref[1:], dq, ddq, q, theta_m])


def eq31_lhs(q, dq, ddq, ddtheta, nominal):
    """Eq. 31's left side on ``nominal``, independently: the link and motor rows of the Euler-Lagrange
    equations (derived from the energies, the spring's torque cancels in their sum) plus the friction
    tau_f = f_v dq + f_c tanh(dq / v_s), written here."""
    x = np.concatenate([q, dq, q + 0.01, np.zeros(3), np.zeros(3)])  # any deflection: it cancels
    lhs = np.asarray(sea_lagrange()(x, np.concatenate([ddq, ddtheta]), nominal.plant_vector())[1]).ravel()
    friction = np.array(nominal.b_q) * dq + np.array(nominal.tau_cq) * np.tanh(dq / nominal.v_s)
    return lhs[:3] + lhs[3:] + friction


@pytest.mark.parametrize("Kd", [(0.0, 0.0, 0.0), (10.0, 5.0, 1.0)], ids=["as printed", "with Kd"])
def test_mode_0_equals_eq36_computed_independently(Kd):
    """The CasADi law against the documented reading of Eq. 36, re-implemented in numpy."""
    params = ExoControllerParameters(mode=ExoMode.PID, Kd=Kd, tau_max=NO_LIMIT, tau_0=(1.0, -2.0, 0.5))
    inputs = random_inputs()
    taus, diags = run_law(params, inputs)
    tau, history = np.array(params.tau_0), []
    for k, w in enumerate(inputs):
        eps = w[3:6] - w[12:15]
        e1 = history[-1] if history else eps
        e2 = history[-2] if len(history) > 1 else e1
        tau = tau + np.array(params.Kp) * (eps - e1) + np.array(params.Ki) * eps \
            + np.array(params.Kd) * (eps - 2 * e1 + e2)
        history.append(eps)
        # 1e-12 N.m: sums of O(100) terms in another order.
        assert_allclose(taus[k], tau, rtol=0, atol=1e-12)
        assert_allclose(diagnostic(diags[k], "tau_ff"), 0.0, atol=0)


def test_table2_is_the_default():
    """The paper's Table 2 (and T = 1 ms, Kd = 0), as printed."""
    p = ExoControllerParameters()
    assert (p.Kp, p.Ki, p.Kd) == ((300.0, 300.0, 400.0), (3.0, 1.5, 4.0), (0.0, 0.0, 0.0))
    assert (p.ppc_q, p.kappa, p.rho_0, p.rho_inf) == ((5.0,) * 3, (0.001,) * 3, (2.0,) * 3, (0.05, 0.05, 0.03))
    assert (p.chi_upper_0, p.chi_lower_0, p.T) == ((1.0,) * 3, (1.0,) * 3, 1e-3)
    assert (p.mode, p.feedforward, p.ppc_form, p.nominal) == (ExoMode.PID_FF_PPC, Feedforward.MEASURED,
                                                              PpcForm.UNIT_GAIN, TABLE1)


def test_mode_1_adds_eq31_at_the_measured_state_in_differential_form():
    """tau(mode 1) - tau(mode 0) is Eq. 31's left side on Table 1 at the measured angles and their backward
    differences: the increments FF(k) - FF(k-1) accumulate to FF(k) (the first one from 0)."""
    inputs = random_inputs()
    base = ExoControllerParameters(mode=ExoMode.PID, tau_max=NO_LIMIT)
    tau_pid, _ = run_law(base, inputs)
    tau_ff, diags = run_law(dataclasses.replace(base, mode=ExoMode.PID_FF), inputs)
    q, theta = inputs[:, 12:15], inputs[:, 15:18]
    for k in range(len(inputs)):
        q1, q2 = q[max(k - 1, 0)], q[max(k - 2, 0)]
        t1, t2 = theta[max(k - 1, 0)], theta[max(k - 2, 0)]
        dq, ddq, ddtheta = (q[k] - q1) / T, (q[k] - 2 * q1 + q2) / T**2, (theta[k] - 2 * t1 + t2) / T**2
        expected = eq31_lhs(q[k], dq, ddq, ddtheta, TABLE1)
        # 1e-8 N.m: accelerations of O(1e3) rad/s^2 from second differences at 1 ms times inertias of O(1)
        # kg m^2, summed in another order through two symbolic routes (Lagrange, Christoffel).
        assert_allclose(tau_ff[k] - tau_pid[k], expected, rtol=0, atol=1e-8)
        assert_allclose(diagnostic(diags[k], "tau_ff"), expected, rtol=0, atol=1e-8)
    assert np.max(np.abs(np.diff(tau_ff - tau_pid, axis=0))) > 1.0, "the case must move the feed-forward"


def test_reference_option_evaluates_eq31_along_the_reference():
    inputs = random_inputs(seed=5)
    base = ExoControllerParameters(mode=ExoMode.PID, tau_max=NO_LIMIT)
    tau_pid, _ = run_law(base, inputs)
    tau_ff, _ = run_law(dataclasses.replace(base, mode=ExoMode.PID_FF, feedforward=Feedforward.REFERENCE), inputs)
    for k in range(0, len(inputs), 7):
        q, dq, ddq = inputs[k, 3:6], inputs[k, 6:9], inputs[k, 9:12]
        # 1e-10 N.m: two symbolic routes to O(10) N.m.
        assert_allclose(tau_ff[k] - tau_pid[k], eq31_lhs(q, dq, ddq, ddq, TABLE1), rtol=0, atol=1e-10)


# A funnel with lopsided, moving bounds and a fast rate, so that Eq. 6-7 matter within the case.
MOVING_FUNNEL = dict(kappa=(0.05, 0.02, 0.1), rho_0=(0.5, 0.4, 0.3), rho_inf=(0.1, 0.1, 0.1),
                     chi_upper_0=(2.0, 1.5, 1.0), chi_lower_0=(1.0, 3.0, 0.5))


@pytest.mark.parametrize("form", list(PpcForm), ids=lambda f: f.name)
def test_ppc_part_as_printed_and_as_target_shift(form):
    """tau(mode 2) - tau(mode 1): -E* accumulated with unit gain (Eq. 34-35, as printed), +E* (the opposite-sign
    option), or the accumulated -(Kp dE* + Ki E*) of the target-shift option, per joint, with E*(k+1) from the
    independent numpy funnel (Eq. 5-7 in closed form, 16-18, 22-23; tests/reference_funnel.py) at the measured
    e(k), not from the law's diagnostic; the diagnostic is then checked against it too. Kd is nonzero to show that
    the derivative term does not see E*."""
    params = ExoControllerParameters(mode=ExoMode.PID_FF, Kd=(7.0, 3.0, 1.0), tau_max=NO_LIMIT, ppc_form=form,
                                     ppc_q=(100.0, 50.0, 200.0), **MOVING_FUNNEL)
    inputs = random_inputs(seed=7)
    tau_1, _ = run_law(params, inputs)
    tau_2, diags = run_law(dataclasses.replace(params, mode=ExoMode.PID_FF_PPC), inputs)
    e = inputs[:, 0:3] - inputs[:, 12:15]  # e(k) = q_ref(k) - q(k) per joint
    E = exo_desired_next_errors(params, e)
    Kp, Ki = np.array(params.Kp), np.array(params.Ki)
    E_prev = np.vstack([E[:1], E[:-1]])
    increments = {PpcForm.UNIT_GAIN: -E, PpcForm.OPPOSITE_SIGN: E,
                  PpcForm.TARGET_SHIFT: -(Kp * (E - E_prev) + Ki * E)}[form]
    # 1e-9 N.m: differences of two O(100) N.m torques, each summed in another order.
    assert_allclose(tau_2 - tau_1, np.cumsum(increments, axis=0), rtol=0, atol=1e-9,
                    err_msg=f"{form.name}: the PPC torque against E* of the numpy funnel")
    # 1e-14 rad: E* is O(0.1) rad; the recursion and the closed form differ by round-off.
    assert_allclose(np.array([diagnostic(d, "E_star") for d in diags]), E, rtol=0, atol=1e-14,
                    err_msg="the law's E_star diagnostic against E* of the numpy funnel")


def test_funnel_bounds_follow_eq5_to_7_per_joint():
    params = ExoControllerParameters(**MOVING_FUNNEL)
    inputs = random_inputs(n=60)
    _, diags = run_law(params, inputs)
    k = np.arange(len(inputs))[:, None]
    rho, chi_u, chi_l = funnel_closed_form(np.array(params.kappa), np.array(params.rho_0), np.array(params.rho_inf),
                                           np.array(params.chi_upper_0), np.array(params.chi_lower_0), k)
    # 1e-14 rad: a recursion of 60 steps against the closed form.
    assert_allclose([diagnostic(d, "bound_upper") for d in diags], chi_u * rho, rtol=0, atol=1e-14)
    assert_allclose([diagnostic(d, "bound_lower") for d in diags], -chi_l * rho, rtol=0, atol=1e-14)


def test_saturation_both_ways_and_recovery_without_windup():
    params = ExoControllerParameters(mode=ExoMode.PID, tau_max=(5.0, 5.0, 5.0), Kp=(300.0,) * 3, Ki=(3.0,) * 3)

    def row(error):
        return np.concatenate([np.zeros(3), np.full(3, error), np.zeros(12)])

    taus, _ = run_law(params, [row(1.0)] * 3 + [row(-1.0), row(-0.99)])
    assert np.all(taus[2] == 5.0)
    assert np.all(taus[3] == -5.0)  # a sign change: Kp (-2) + Ki (-1) from 5 N.m: -598 -> -5, no windup
    # 1e-12 N.m: Kp (+0.01) + Ki (-0.99) from -5, two products of O(300) and O(3), rounded.
    assert_allclose(taus[4], -5.0 + 300.0 * 0.01 - 3.0 * 0.99, rtol=0, atol=1e-12)


def test_saturation_keeps_the_accumulated_part_net_of_the_feed_forward():
    """Anti-windup with feed-forward: the remembered accumulated part is tau_sat - tau_ff."""
    params = ExoControllerParameters(mode=ExoMode.PID_FF, tau_max=(2.0, 2.0, 2.0), feedforward=Feedforward.REFERENCE)
    f, p, x = exo_law_function(), parameter_vector(params), initial_state(params)
    w = np.concatenate([np.zeros(3), np.full(3, 0.5), np.zeros(3), np.full(3, 20.0), np.zeros(6)])
    tau, x, diag = f(x, w, p)
    ff = diagnostic(np.asarray(diag), "tau_ff")
    assert np.all(np.abs(np.asarray(tau).ravel()) == 2.0)
    X = state_blocks(np.asarray(x).ravel())
    # 1e-12 N.m: a subtraction of the stored values.
    assert_allclose(X["tau_1"] - X["ff_1"], np.asarray(tau).ravel() - ff, atol=1e-12)


def test_non_finite_input_holds_the_torque_and_is_flagged():
    params = ExoControllerParameters()
    f, p, x = exo_law_function(), parameter_vector(params), initial_state(params)
    w = random_inputs(2)[0]
    tau, x, _ = f(x, w, p)
    bad = w.copy()
    bad[16] = np.nan  # a motor angle
    tau_held, x_held, diag = f(x, bad, p)
    assert np.array_equal(np.asarray(tau_held), np.asarray(tau))
    assert diagnostic(np.asarray(diag), "measurement_hold")[0] == 1.0
    assert np.all(np.isfinite(np.asarray(diag)))
    before, after = state_blocks(np.asarray(x).ravel()), state_blocks(np.asarray(x_held).ravel())
    for name in ("eps_1", "eps_2", "E_1", "tau_1", "ff_1", "q_1", "q_2", "theta_1", "theta_2"):
        assert np.array_equal(after[name], before[name]), name  # histories kept
    assert np.all(after["rho"] < before["rho"])  # the funnel advanced


@pytest.mark.parametrize("field, value, message", [
    ("kappa", (0.5, 1.0, 0.5), "kappa[2]: expected 0 < kappa < 1"),
    ("rho_0", (0.01, 0.1, 0.1), "rho_0[1]: expected rho_0 >= rho_inf"),
    ("chi_lower_0", (1.0, 1.0, 0.0), "chi_lower_0[3]: expected chi_lower_0 > 0"),
    ("ppc_q", (100.0, 2000.0, 100.0), "ppc_q[2]: expected 0 < ppc_q * T < 1"),
    ("Kd", (0.0, -1.0, 0.0), "Kd[2]: expected Kd >= 0"),
    ("Kp", (300.0, 300.0), "Kp = (300.0, 300.0): expected 3 values"),
    ("mode", 4, "mode = 4: expected one of"),
    ("feedforward", 2, "feedforward = 2: expected one of"),
    ("ppc_form", 3, "ppc_form = 3: expected one of"),
    ("T", True, "T = True: expected a finite number (s)"),
])
def test_bad_parameters_raise_naming_the_field(field, value, message):
    with pytest.raises(ValueError) as error:
        ExoControllerParameters(**{field: value})
    assert str(error.value).startswith(message), str(error.value)


def test_the_fmu_integer_settings_keep_their_documented_numbers():
    """mode, feedforward and ppc_form are Integer FMU parameters: an importer sets ppc_form = 0 for the law as
    printed (Eq. 34-35), mode = 2 for PID + FF + PPC. Renumbering an option would silently change their runs."""
    assert {m.name: m.value for m in ExoMode} == {"PID": 0, "PID_FF": 1, "PID_FF_PPC": 2, "MPC_FF_PPC": 3}
    assert {f.name: f.value for f in Feedforward} == {"MEASURED": 0, "REFERENCE": 1}
    assert {f.name: f.value for f in PpcForm} == {"UNIT_GAIN": 0, "TARGET_SHIFT": 1, "OPPOSITE_SIGN": 2}


def test_mode_3_horizons_accept_their_smallest_values_and_refuse_below():
    """N = M = 1 (the one-step MPC) is a valid mode 3; N = 0 is refused naming the field."""
    from controller_fmu.exo_mpc import ExoMpcParameters

    assert ExoMpcParameters(horizon=1, moves=1).horizon == 1
    with pytest.raises(ValueError, match=r"^horizon = 0: expected an integer in 1\.\.200"):
        ExoMpcParameters(horizon=0, moves=1)


def test_table1_is_accepted_as_the_nominal_model_and_refused_as_a_true_plant():
    """Identified values (a negative inertia, negative viscous coefficients) are the controller's to use;
    a true plant with them is refused, naming the parameter."""
    assert ExoControllerParameters(nominal=TABLE1).nominal.I[0] == -0.304
    with pytest.raises(ValueError, match=r"^parameter I\[1\] = -0.304 is outside"):
        LinkParameters(I=TABLE_1["J"])
    with pytest.raises(ValueError, match=r"^parameter b_q\[1\] = -3.2967 is outside"):
        JointParameters(b_q=TABLE_1["f_v"])
    with pytest.raises(ValueError, match=r"^nominal N_2 = 0.0: expected N_2 > 0"):
        NominalModel(N=(100.0, 0.0, 80.0))
    with pytest.raises(ValueError, match=r"^nominal m_1 = nan: expected a finite number"):
        NominalModel(m=(float("nan"), 1.0, 1.0))


# --- the linearized loop (orchestration.paper.stability; its radii: tests/test_stability.py) -----------

POINTS = operating_points()


def test_linearization_matches_the_generic_coupling():
    """The cached symbolic loop equals the loop coupled with numbers (orchestration.paper.coupling.couple)."""
    from controller_fmu.exo_fmu import exo_fmu_spec
    from orchestration.paper.coupling import couple, linearization
    from orchestration.system import Connection
    from orchestration.paper.stability import MEASUREMENTS
    from plant_fmu.sea_fmu import sea_fmu_spec

    params = ExoControllerParameters(mode=ExoMode.PID_FF_PPC, Kd=(5.0, 0.0, 1.0))
    q, v = POINTS["gait 60% moving"]
    system, x_op, e_op, p_plant = exo_loop(params, q, velocity=v)
    connections = [Connection("controller", f"tau[{i}]", "plant", f"tau_cmd[{i}]") for i in (1, 2, 3)] + \
                  [Connection("plant", f"{output}[{i}]", "controller", f"{name}[{i}]")
                   for output, name in MEASUREMENTS for i in (1, 2, 3)]
    numeric = couple({"plant": sea_fmu_spec(), "controller": exo_fmu_spec(with_mode_3=False)}, connections,
                     {"plant": p_plant, "controller": parameter_vector(params)}, params.T)
    expected = linearization(numeric, x_op, e_op)
    got = linearization(system, x_op, e_op, p_plant, parameter_vector(params))
    # 1e-12 of the largest entry: the same expressions, parameters substituted before or after.
    assert_allclose(got, expected, rtol=0, atol=1e-12 * np.abs(expected).max())
