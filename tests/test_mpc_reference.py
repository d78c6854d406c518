"""Independent references for the MPC laws: prediction, bounded QP and fallback computed in numpy.

Nothing in the reference path uses the project's CasADi pieces (prediction matrices, QP data,
solver, acceptance test): the prediction is the ARX model of Eq. 1 simulated over the horizon with
the perturbation estimate of Eq. 20 held, the QP is solved by an exact active-set enumeration in
numpy, and the fallback is Eq. 24 in its positional form (``numpy_law`` of the SISO tests).
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
from numpy.testing import assert_allclose

from controller_fmu.controller import MpcController
from controller_fmu.mpc_laws import MpcParameters
from controller_fmu.siso_laws import Law
from orchestration.paper.examples import EXAMPLE2_NOMINAL, PLANT, law_parameters
from reference_cost_to_go import riccati_cost_to_go, terminal_state
from reference_funnel import desired_next_error, siso_desired_next_error
from test_siso_laws import numpy_law


# --- the bounded least-squares QP, solved exactly -------------------------------------------------


def _kkt_point(H, g, C, d, S):
    """The minimiser of 1/2 z'Hz - g'z with rows S of C z <= d as equalities, and their multipliers."""
    n, size = H.shape[0], len(S)
    K = np.block([[H, C[S].T], [C[S], np.zeros((size, size))]])
    sol = np.linalg.solve(K, np.concatenate([g, d[S]]))
    return sol[:n], sol[n:]


def reference_qp(A, b, C, d):
    """argmin |A z - b|^2 subject to C z <= d (A of full column rank: strictly convex), and its active rows.

    The answer is certified, not trusted: a point that solves the KKT system of a set S of rows held as
    equalities, is feasible and has multipliers >= 0 on S is the unique minimiser (the KKT conditions
    are sufficient for a convex QP), exact to round-off. Candidate sets: none, then the rows SLSQP ends
    on, then every set of rows near SLSQP's point (SLSQP only guesses: its own tolerances are not
    trusted, which is why neither it nor trust-constr gives the reference value).
    """
    from scipy.optimize import minimize

    n = A.shape[1]
    H, g = A.T @ A, A.T @ b
    keep = np.isfinite(d)
    C, d = C[keep], d[keep]
    tol_z = 1e-12 * (1.0 + np.abs(d).max(initial=0.0))
    tol_lam = 1e-12 * (1.0 + np.abs(g).max())

    def certified(S):
        try:
            z, lam = _kkt_point(H, g, C, d, list(S))
        except np.linalg.LinAlgError:
            return None  # dependent rows (e.g. both bounds of one variable): not a candidate
        if np.all(C @ z <= d + tol_z) and np.all(lam >= -tol_lam):
            return z
        return None

    z = certified(())
    if z is not None:
        return z, []
    guess = minimize(lambda v: 0.5 * v @ H @ v - g @ v, np.zeros(n), jac=lambda v: H @ v - g, method="SLSQP",
                     constraints=[{"type": "ineq", "fun": lambda v: d - C @ v, "jac": lambda v: -C}],
                     options={"ftol": 1e-15, "maxiter": 500}).x
    slack = d - C @ guess
    S = [i for i in range(len(d)) if slack[i] < 1e-7 * (1.0 + abs(d[i]))]
    z = certified(S)
    if z is not None:
        return z, S
    near = [i for i in range(len(d)) if slack[i] < 1e-3 * (1.0 + abs(d[i]))]
    for size in range(1, min(n, len(near)) + 1):
        for S in itertools.combinations(near, size):
            z = certified(S)
            if z is not None:
                return z, list(S)
    raise AssertionError("reference QP: no active set satisfies the KKT conditions")


def mpc_reference_step(model, y_past, u_past, target, N, M, w_e, w_u, w_du, u_lo, u_hi, du_lo, du_hi, du_max,
                       terminal_weight=None):
    """The MPC's first move du(k) by the reference, and the active rows.

    ``y_past = [y(k), y(k-1), ...]``, ``u_past = [u(k-1), u(k-2), ...]`` (zeros before the start).
    Prediction: Eq. 1 positional, ``y(m) = -sum a_i y(m-i) + sum b_l u(m-l) + zeta(k)`` for
    m = k+1..k+N with zeta(k) of Eq. 20 held; this is the incremental prediction of the law's
    docstring written without differences (subtracting two consecutive lines gives it).
    ``u(k+i) = u(k-1) + du(k) + ... + du(k+i)``, du = 0 after the first M.
    Bounds: ``u_lo <= u(k+j) <= u_hi`` (j = 0..M-1; u is held after), ``du_lo <= du(k) <= du_hi``,
    ``|du(k+i)| <= du_max`` for i >= 1.
    ``terminal_weight`` (mode 3): P of the terminal cost ``s_N' P s_N``, s_N the incremental state at k+N
    (tests/reference_cost_to_go.py), taken from the same positional prediction; rows ``sqrt(P) s_N``.
    """
    a, b = np.array(model.a), np.array(model.b)
    na, nb = len(a), len(b)
    zeta = y_past[0] + a @ y_past[1:na + 1] - b @ u_past[:nb]

    def predict(z):
        u_future = u_past[0] + np.cumsum(np.concatenate([z, np.zeros(N - M)]))  # u(k..k+N-1)
        ys = list(y_past[::-1][-(na + 1):])  # ..., y(k-1), y(k): oldest first
        us = list(u_past[::-1][-nb:]) + list(u_future)  # u(k-nb), ..., u(k+N-1)
        out = []
        for j in range(1, N + 1):
            # y(k+j): ys[-i] is y(k+j-i); us index of u(k+j-l) is nb + j - l.
            y_next = -sum(a[i - 1] * ys[-i] for i in range(1, na + 1)) \
                + sum(b[l - 1] * us[nb + j - l] for l in range(1, nb + 1)) + zeta
            ys.append(y_next)
            out.append(y_next)
        return np.array(out), terminal_state(ys, us, target, na, nb)

    F, F_s = predict(np.zeros(M))
    G = np.column_stack([predict(e)[0] - F for e in np.eye(M)])  # the prediction is affine in z
    G_s = np.column_stack([predict(e)[1] - F_s for e in np.eye(M)])
    L = np.tril(np.ones((N, M)))
    # P = V diag(lambda) V': rows diag(sqrt(lambda)) V' s_N (P is semidefinite to rounding: negative ones are 0).
    lam, V = np.linalg.eigh(np.zeros((len(F_s), len(F_s))) if terminal_weight is None else terminal_weight)
    root = np.sqrt(np.clip(lam, 0.0, None))[:, None] * V.T
    A = np.vstack([np.sqrt(w_e) * G, np.sqrt(w_u) * L, np.sqrt(w_du) * np.eye(M), root @ G_s])
    rhs = np.concatenate([np.sqrt(w_e) * (target - F), -np.sqrt(w_u) * u_past[0] * np.ones(N), np.zeros(M),
                          -root @ F_s])
    Lm = np.tril(np.ones((M, M)))
    du_hi_v = np.concatenate([[du_hi], np.full(M - 1, du_max)])
    du_lo_v = np.concatenate([[du_lo], np.full(M - 1, -du_max)])
    C = np.vstack([np.eye(M), -np.eye(M), Lm, -Lm])
    d = np.concatenate([du_hi_v, -du_lo_v, np.full(M, u_hi - u_past[0]), np.full(M, u_past[0] - u_lo)])
    z, active = reference_qp(A, rhs, C, d)
    return z[0], active


# --- closed loop: controller against the reference at every sample -------------------------------


def step_and_sine(steps):
    """A step to 1 with a 20 Hz sine on top from sample 60 on: both a large move and tracking."""
    k = np.arange(steps + 1)
    return 1.0 + np.where(k >= 60, 0.3 * np.sin(2 * np.pi * 20.0 * k * 5e-4), 0.0)


def run_against_reference(params, mpc, nominal, plant, steps, y_ref, with_eq24=False):
    """MpcController on the ARX ``plant`` (simulated here); at each sample the reference's u(k)
    from the same measured past. Returns u, the reference's u (NaN at fallback samples), the
    fallback flags, the number of samples with an active bound, and (``with_eq24``, runs that stay
    inside the funnel) Eq. 24's clipped u."""
    controller = MpcController(nominal, params, mpc)
    na, nb = max(nominal.na, plant.na) + 1, max(nominal.nb, plant.nb) + 1
    y, u = np.zeros(steps + 1), np.zeros(steps)
    expected, fallback, eq24 = np.full(steps, np.nan), np.zeros(steps, bool), np.zeros(steps)
    n_active = 0
    u_max, du_max = params.u_max, mpc.du_max
    for k in range(steps):
        result = controller.step(y[k], y_ref[k], y_ref[k + 1])
        u[k] = result.u
        fallback[k] = result.diagnostics["qp_fallback"] == 1.0
        y_past = np.array([y[k - i] if k - i >= 0 else 0.0 for i in range(na + 1)])
        u_past = np.array([u[k - 1 - j] if k - 1 - j >= 0 else 0.0 for j in range(nb + 1)])
        E_star = siso_desired_next_error(Law.OSAC_PPC, params, y_ref[k] - y[k], k) if mpc.ppc else 0.0
        target = y_ref[k + 1] - E_star
        du, active = mpc_reference_step(nominal, y_past, u_past, target, mpc.horizon, mpc.moves,
                                        mpc.weight_error, mpc.weight_input, mpc.weight_increment,
                                        -u_max, u_max, -du_max, du_max, du_max)
        expected[k] = u_past[0] + du
        n_active += bool(active)
        if with_eq24:
            # Eq. 24 (OSAC-PPC, positional form, unsaturated), its increment clipped, then u clipped.
            u24 = numpy_law(Law.OSAC_PPC, nominal, params, y_past, u_past, y_ref[k], y_ref[k + 1], k)
            eq24[k] = np.clip(u_past[0] + np.clip(u24 - u_past[0], -du_max, du_max), -u_max, u_max)
        past_y = np.array([y[k - i] if k - i >= 0 else 0.0 for i in range(plant.na)])
        past_u = np.array([u[k - j] if k - j >= 0 else 0.0 for j in range(plant.nb)])
        y[k + 1] = -np.dot(plant.a, past_y) + np.dot(plant.b, past_u)
    return u, expected, fallback, n_active, eq24


CASES = {
    # name: (nominal model, N, M, w_e, w_u, w_du, u_max, du_max, ppc). Free runs on the exact model (with
    # Example 2's model and no bound some of these loops diverge, which would hide early errors in the scale).
    "N5_M3_free": (PLANT, 5, 3, 1.0, 0.02, 0.05, np.inf, np.inf, False),
    "N10_M3_free": (PLANT, 10, 3, 2.0, 0.05, 0.01, np.inf, np.inf, False),
    "N5_M5_free": (PLANT, 5, 5, 1.0, 0.02, 0.05, np.inf, np.inf, False),
    "N10_M10_free": (PLANT, 10, 10, 1.0, 0.01, 0.02, np.inf, np.inf, False),
    # u_max = 1.2 holds y near 0.5 of the step to 1: du_max then u_max is active at every sample.
    "N5_M3_bounds": (EXAMPLE2_NOMINAL, 5, 3, 1.0, 0.02, 0.01, 1.2, 0.15, False),
    # u_max = 3.5 lets y track (steady u about 2.2 to 2.9); du_max is active on the way up.
    "N10_M3_bounds": (EXAMPLE2_NOMINAL, 10, 3, 1.0, 0.03, 0.005, 3.5, 0.15, False),
    "N10_M3_bounds_ppc": (EXAMPLE2_NOMINAL, 10, 3, 1.0, 0.03, 0.005, 3.5, 0.15, True),
    "N5_M5_bounds_ppc": (EXAMPLE2_NOMINAL, 5, 5, 1.0, 0.02, 0.01, 3.5, 0.15, True),
}


@pytest.mark.parametrize("case", CASES)
def test_mpc_first_move_matches_numpy_reference_along_a_closed_loop(case):
    """u(k) of MpcController on Eq. 29's plant (nominal model exact, or Example 2's) equals the first
    move of the reference QP at every sample: prediction by Eq. 1 over N > 1 samples, all three weights
    nonzero, bounds on u and du inactive ("free") or active; with ppc the target is moved by E*(k+1)
    of Eq. 22-23 on the closed-form funnel."""
    nominal, N, M, w_e, w_u, w_du, u_max, du_max, ppc = CASES[case]
    params = dataclasses.replace(law_parameters(Law.OSAC_PPC, 200.0), u_max=u_max)
    mpc = MpcParameters(horizon=N, moves=M, weight_error=w_e, weight_input=w_u, weight_increment=w_du,
                        du_max=du_max, ppc=ppc)
    steps = 120
    u, expected, fallback, n_active, _ = run_against_reference(params, mpc, nominal, PLANT, steps,
                                                               step_and_sine(steps))
    assert not fallback.any(), f"the QP was rejected at samples {np.flatnonzero(fallback)}"
    if np.isfinite(u_max):
        assert n_active >= 5, "bounds must be active at several samples, else this case shows nothing"
    else:
        assert n_active == 0
    scale = np.abs(expected).max()
    # 1e-8 of u's range: DAQP solves the KKT system of the same active set (its tolerances 1e-9 or less on the
    # scaled problem); a wrong weight, prediction or target moves u by percents.
    k_bad = np.flatnonzero(np.abs(u - expected) > 1e-8 * scale)
    assert_allclose(u / scale, expected / scale, rtol=0, atol=1e-8,
                    err_msg=f"{case}: MPC u(k) differs from the numpy reference (prediction, QP cost, bounds "
                            f"or target); first bad samples {k_bad[:5]}")


def test_ppc_moves_the_target_by_the_desired_next_error():
    """With ppc the MPC's target is y_d(k+1) - E*(k+1), E* of Eq. 22-23 on the closed-form funnel: the
    MPC-PPC run matches the reference with that target, and its first move (same past as without PPC:
    at rest) differs from the reference's with E* = 0, so the match is not the MPC part alone."""
    N, M, w_e, w_u, w_du = 5, 3, 1.0, 0.02, 0.01
    params = law_parameters(Law.OSAC_PPC, 200.0)
    mpc = MpcParameters(horizon=N, moves=M, weight_error=w_e, weight_input=w_u, weight_increment=w_du, ppc=True)
    steps = 40
    y_ref = step_and_sine(steps)
    u, with_e_star, *_ = run_against_reference(params, mpc, EXAMPLE2_NOMINAL, PLANT, steps, y_ref)
    _, without, *_ = run_against_reference(params, dataclasses.replace(mpc, ppc=False), EXAMPLE2_NOMINAL, PLANT,
                                           steps, y_ref)
    scale = np.abs(with_e_star).max()
    # As above: the same active set, to 1e-8.
    assert_allclose(u / scale, with_e_star / scale, rtol=0, atol=1e-8,
                    err_msg="MPC-PPC's u(k) is not the reference with target y_d(k+1) - E*(k+1)")
    # E*(1) is O(1) here: the first moves with and without it differ by far more than that tolerance.
    assert np.abs(u[0] - without[0]) > 1e-3 * scale


@pytest.mark.parametrize("nominal, u_max, max_iter, reaches_u_max, min_accepted", [
    # One iteration: every QP rejected; u ramps at |du| = du_max up to u_max = 0.3 and stays there.
    (PLANT, 0.3, 1, True, 0),
    # Five iterations on Example 2's model: most QPs rejected (46 of 60), some accepted.
    (EXAMPLE2_NOMINAL, 1.0, 5, False, 3)], ids=["every_sample", "mixed"])
def test_fallback_is_eq24_increment_clipped_to_both_bounds(nominal, u_max, max_iter, reaches_u_max, min_accepted):
    """With the solver capped at a few iterations the QP is rejected at many samples; at each, u(k) equals
    Eq. 24's OSAC-PPC control (positional form, numpy), its increment clipped to |du| <= du_max and then
    u to |u| <= u_max. Where the QP is accepted, u(k) is the reference QP's first move."""
    params = dataclasses.replace(law_parameters(Law.OSAC_PPC, 200.0), u_max=u_max)
    mpc = MpcParameters(horizon=10, weight_increment=1e-3, du_max=0.02, max_iter=max_iter)
    steps = 60
    u, expected, fallback, _, eq24 = run_against_reference(params, mpc, nominal, PLANT, steps,
                                                           step_and_sine(steps), with_eq24=True)
    accepted = ~fallback
    assert fallback.sum() >= 40, "the fallback must act at many samples, else this test shows nothing"
    # 1e-12: Eq. 24 in incremental (law) and positional (numpy) form differ by round-off; clipping is exact.
    assert_allclose(u[fallback], eq24[fallback], rtol=0, atol=1e-12,
                    err_msg=f"fallback u(k) is not Eq. 24's increment clipped to the bounds, at fallback samples "
                            f"{np.flatnonzero(fallback)[:8]}")
    # What the comparison covers: the expected value is not u(k-1) at many samples, and reaches u_max.
    held = np.concatenate([[0.0], u[:-1]])
    assert np.sum(np.abs(eq24[fallback] - held[fallback]) > 1e-3) >= 20
    if reaches_u_max:
        assert np.isclose(np.abs(eq24[fallback]), u_max).sum() >= 5, "the u bound must act on fallback samples"
    assert accepted.sum() >= min_accepted
    # Accepted samples: the solver's point passed the KKT test at 1e-6 (ACCEPT_TOLERANCE) within few iterations,
    # so only that tolerance holds, in the unit of u (1 + u_max, the acceptance test's scale).
    assert_allclose(u[accepted], expected[accepted], rtol=0, atol=1e-6 * (1 + u_max),
                    err_msg="an accepted QP solution is not the reference's first move")


# --- exoskeleton, mode 3: the joint models and the per-joint MPC ---------------------------------


def joint_state_space(i, T):
    """The joint model of exo_mpc's docstring, continuous: states q, dq, theta, dtheta, tau_m; input tau_cmd;
    output q. Link inertia H_ii of Table 1 at the gait's mean posture (from the plant model's H, itself checked
    against hand-derived geometry in test_sea_reference.py), gravity stiffness dG_i/dq_i there by central
    differences of the plant model's G, drive values of the true plant."""
    from controller_fmu.nominal_model import TABLE1
    from plant_fmu.gait_reference import GaitParameters, evaluate
    from plant_fmu.sea_model import sea_hcg, sea_inertia
    from plant_fmu.sea_parameters import TRUE_PLANT

    gait = GaitParameters()
    posture = evaluate(gait, np.arange(0.0, gait.period, T) + gait.ramp_time)[0].mean(axis=0)
    J = float(np.asarray(sea_inertia()(posture, TABLE1.plant_vector())[0])[i, i])
    h, step = 1e-5, np.eye(3)[i]

    def gravity(q):
        return float(np.asarray(sea_hcg()(q, np.zeros(3), TABLE1.plant_vector())[2]).ravel()[i])

    k_g = (gravity(posture + h * step) - gravity(posture - h * step)) / (2 * h)
    jp, T_c = TRUE_PLANT.joints, TRUE_PLANT.drive.T_c
    B, K, D, b_q, b_m = jp.J_m[i] * jp.N[i] ** 2, jp.K[i], jp.D[i], jp.b_q[i], jp.b_m[i]
    # Rows: dq; J ddq = K (theta - q) + D (dtheta - dq) - b_q dq - k_g q; dtheta;
    # B ddtheta = tau_m - K (theta - q) - D (dtheta - dq) - b_m dtheta; T_c dtau_m = tau_cmd - tau_m.
    A = np.zeros((5, 5))
    A[0, 1] = A[2, 3] = 1.0
    A[1] = [-(K + k_g) / J, -(D + b_q) / J, K / J, D / J, 0.0]
    A[3] = [K / B, D / B, -K / B, -(D + b_m) / B, 1.0 / B]
    A[4, 4] = -1.0 / T_c
    b = np.zeros(5)
    b[4] = 1.0 / T_c
    return A, b


def zoh(A, b, T):
    """Zero-order hold by the exponential of the augmented matrix [[A, b], [0, 0]] T."""
    from scipy.linalg import expm

    n = len(b)
    E = expm(np.block([[A, b[:, None]], [np.zeros((1, n + 1))]]) * T)
    return E[:n, :n], E[:n, n]


def arx_impulse_response(model, n):
    """y(0..n-1) of Eq. 1 (zeta = 0) for u = 1 at sample 0 only."""
    y, u = np.zeros(n), np.zeros(n)
    u[0] = 1.0
    for k in range(n):
        y[k] = -sum(a * y[k - i] for i, a in enumerate(model.a, 1) if k - i >= 0) \
            + sum(bl * u[k - l] for l, bl in enumerate(model.b, 1) if k - l >= 0)
    return y


@pytest.fixture(scope="module")
def exo_models():
    from controller_fmu.exo_mpc import default_mpc

    return default_mpc().models


def test_joint_models_are_the_zoh_discretised_joint(exo_models):
    """Each joint's ARX (5, 5) model is the 5-state joint model discretised with a zero-order hold at
    1 ms: its poles are exp(eig(A) T), and its impulse response is C Ad^(k-1) Bd (Markov parameters),
    from the continuous model built here and scipy's matrix exponential."""
    T = 1e-3
    for i, model in enumerate(exo_models):
        A, b = joint_state_space(i, T)
        Ad, bd = zoh(A, b, T)
        poles = np.exp(np.linalg.eigvals(A) * T)
        # 1e-9: coefficients of a polynomial with roots near 1 (O(10) values); a wrong inertia, spring or
        # time constant moves them by far more.
        assert_allclose(model.a, np.real(np.poly(poles))[1:], rtol=0, atol=1e-9,
                        err_msg=f"joint {i}: A(z^-1) of the ARX model is not that of the ZOH joint model")
        n = 400
        markov = np.array([0.0] + [(np.linalg.matrix_power(Ad, k - 1) @ bd)[0] for k in range(1, n)])
        h = arx_impulse_response(model, n)
        # 1e-6 of the largest response: scipy's ss2tf (joint_models) forms B(z^-1) as a difference of two
        # polynomials with roots near 1, which costs about 7 digits (up to 1.4e-7 of b at the hip); a wrong
        # inertia, spring, damping or time constant changes the response by percents.
        assert_allclose(h / np.abs(markov).max(), markov / np.abs(markov).max(), rtol=0, atol=1e-6,
                        err_msg=f"joint {i}: impulse response of the ARX model is not the ZOH joint model's")


def exo_mode3_against_reference(mpc, steps):
    """Mode 3 on the SEA leg (true plant, from the gait's first posture) along the gait; per sample and
    joint the reference torque from the measured past kept here: the MPC on the joint's ARX model
    (target -E*(k+1), u = tau - tau_ff, bounds of exo_mpc's docstring) and mode 2's torque (Eq. 36 +
    feed-forward + PPC, continuing from the applied torque), each clipped to |tau| <= tau_max and
    |tau(k) - tau(k-1)| <= dtau_max. E*(k+1) is the numpy funnel's (tests/reference_funnel.py) at the measured
    e(k) = q_ref(k) - q(k); tau_ff(k) is taken from the controller's diagnostics (Eq. 31's feed-forward, checked
    on its own in the exoskeleton controller's tests)."""
    from controller_fmu.exo_laws import ExoControllerParameters, ExoMode
    from controller_fmu.exo_mpc import ExoMpcController, diagnostic
    from plant_fmu.sea_model import sea_initial_state, sea_step
    from test_exo_fmu import gait_rows, leg_at_the_gait_start, measured

    params = ExoControllerParameters(mode=ExoMode.MPC_FF_PPC)
    controller = ExoMpcController(params, mpc)
    p_plant = leg_at_the_gait_start()
    x_plant = np.asarray(sea_initial_state()(p_plant)).ravel()
    tau_max, rate = np.array(params.tau_max), np.array(mpc.dtau_max)
    terminal = [mpc.mpc_weight_terminal[i] * riccati_cost_to_go(np.array(m.a), np.array(m.b), mpc.mpc_weight_error[i],
                                                                mpc.mpc_weight_increment[i])
                for i, m in enumerate(mpc.models)]
    taus, mpc_ref, mode2, fallback, actives = (np.zeros((steps, 3)) for _ in range(5))
    ys, us, ffs, eps = (np.zeros((steps, 3)) for _ in range(4))
    for k, reference in enumerate(gait_rows(steps)):
        w = measured(reference, x_plant)
        tau, diag = controller.step(w)
        taus[k], fallback[k] = tau, diagnostic(diag, "qp_fallback")
        ff = diagnostic(diag, "tau_ff")
        q_ref, q_ref_next, q = w[0:3], w[3:6], w[12:15]
        E_star = np.array([float(v) for v in desired_next_error(
            q_ref - q, k, np.array(params.kappa), np.array(params.rho_0), np.array(params.rho_inf),
            np.array(params.chi_upper_0), np.array(params.chi_lower_0), np.array(params.ppc_q) * params.T)])
        ys[k], ffs[k], eps[k] = q - q_ref, ff, q_ref_next - q
        # Before the first sample: tau(-1) = tau_0 + tau_ff(0), the leg at rest (dy = du = 0).
        tau_prev = taus[k - 1] if k else np.array(params.tau_0) + ff
        ff_prev = ffs[k - 1] if k else ff
        low, high = np.maximum(tau_prev - rate, -tau_max), np.minimum(tau_prev + rate, tau_max)
        for i in range(3):
            model = mpc.models[i]
            y_past = np.array([ys[max(k - j, 0), i] for j in range(model.na + 1)])
            # u = tau - tau_ff; before the start u(-1) = tau_0 (and no increments).
            u_hist = [us[k - 1 - j, i] if k - 1 - j >= 0 else params.tau_0[i] for j in range(model.nb + 1)]
            change = ff[i] - ff_prev[i]
            du, active = mpc_reference_step(model, y_past, np.array(u_hist), -E_star[i], mpc.horizon, mpc.moves,
                                            mpc.mpc_weight_error[i], mpc.mpc_weight_input[i],
                                            mpc.mpc_weight_increment[i], -tau_max[i] - ff[i], tau_max[i] - ff[i],
                                            -rate[i] - change, rate[i] - change, rate[i], terminal[i])
            mpc_ref[k, i] = np.clip(ff[i] + u_hist[0] + du, low[i], high[i])
            actives[k, i] = bool(active)
        # Mode 2 (Kd = 0, unit-gain PPC): the accumulated part tau(k-1) - tau_ff(k-1) (tau_0 at the start).
        accumulated = taus[k - 1] - ffs[k - 1] if k else np.array(params.tau_0)
        eps_prev = eps[k - 1] if k else eps[k]
        tau2 = accumulated + np.array(params.Kp) * (eps[k] - eps_prev) + np.array(params.Ki) * eps[k] - E_star + ff
        mode2[k] = np.clip(np.clip(tau2, -tau_max, tau_max), low, high)
        us[k] = taus[k] - ff
        x_plant = np.asarray(sea_step()(x_plant, tau, p_plant)).ravel()
    return taus, mpc_ref, mode2, fallback.astype(bool), actives.astype(bool)


@pytest.fixture(scope="module")
def exo_mpc_small(exo_models):
    from controller_fmu.exo_mpc import ExoMpcParameters

    # The shipped N = 10, M = 3 and terminal cost (weighted unequally); a small w_u makes the input weight count;
    # dtau_max = 0.2 N.m per sample makes the rate bound act while the torque builds up.
    return ExoMpcParameters(horizon=10, moves=3, dtau_max=(0.2, 0.2, 0.2), mpc_weight_input=(1e-5, 1e-5, 1e-5),
                            mpc_weight_terminal=(1.0, 0.5, 2.0), models=exo_models)


def test_exo_mode3_torque_is_the_per_joint_mpc_reference(exo_mpc_small):
    """Mode 3's torque equals, joint by joint and sample by sample, the reference MPC on the joint's
    ARX model (prediction by Eq. 1 with the held perturbation, exact QP, nonzero w_e, w_u, w_du) with the
    feed-forward added, along 150 samples of the gait on the SEA leg."""
    taus, mpc_ref, _, fallback, actives = exo_mode3_against_reference(exo_mpc_small, 150)
    assert not fallback.any(), f"a joint's QP was rejected at samples {np.flatnonzero(fallback.any(axis=1))}"
    assert actives.sum() >= 5, "the bounds must act at some samples, else they are not checked"
    scale = np.abs(mpc_ref).max()
    # 1e-8 of the torque's range: the same active set solved by DAQP (its tolerances 1e-9 or less on the scaled
    # problem) and by the reference's KKT system.
    assert_allclose(taus / scale, mpc_ref / scale, rtol=0, atol=1e-8,
                    err_msg="mode 3's torque is not the per-joint MPC reference (joint prediction, QP or bounds)")


def test_exo_mode3_fallback_is_mode2_clipped(exo_mpc_small):
    """With the solver capped at two iterations some joints' QPs are rejected (180 of 450): there the torque
    equals mode 2's (PID + feed-forward + PPC, continuing from the applied torque), clipped to |tau| <= tau_max
    and to the rate bound around tau(k-1); elsewhere it is the MPC reference's."""
    capped = dataclasses.replace(exo_mpc_small, max_iter=2)
    taus, mpc_ref, mode2, fallback, _ = exo_mode3_against_reference(capped, 150)
    assert fallback.sum() >= 10, "the fallback must act at several samples, else this test shows nothing"
    held = np.vstack([np.zeros((1, 3)), taus[:-1]])
    # 1e-10 N.m: the same sums in the law and here (torques O(10) N.m).
    assert_allclose(taus[fallback], mode2[fallback], rtol=0, atol=1e-10,
                    err_msg="mode 3's fallback torque is not mode 2's torque clipped to the bounds")
    assert np.sum(np.abs(mode2[fallback] - held[fallback]) > 1e-3) >= 5, "mode 2 must differ from tau(k-1)"
    assert (~fallback).sum() >= 10, "and accepted at several, so that both branches are seen"
    # Accepted after two iterations: the acceptance test's 1e-6, relative to 1 + the rate bound (N.m).
    assert_allclose(taus[~fallback], mpc_ref[~fallback], rtol=0, atol=1e-6 * (1 + 0.2),
                    err_msg="an accepted QP solution of mode 3 is not the reference's")
