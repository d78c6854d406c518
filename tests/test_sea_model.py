"""SEA exoskeleton plant: inertia, Lagrange vs H-C-G form, the linearization against a hand-built
linear model, energy, accuracy, coupling S, parameters (Table 1 refused as a true plant)."""

from __future__ import annotations

import dataclasses
import math

import casadi as ca
import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from fmu_builder.step_rule import SAMPLE_TIME
from plant_fmu import sea_model as sm
from plant_fmu.sea_parameters import (
    PARAMETER_DESCRIPTIONS,
    PARAMETER_NAMES,
    PARAMETER_UNITS,
    TABLE_1,
    TRUE_PLANT,
    DriveParameters,
    JointParameters,
    LinkParameters,
    SeaParameters,
    parameter_vector,
)

P_TRUE = parameter_vector(TRUE_PLANT)
RNG_SEED = 20250101


def random_states(n: int, seed: int = RNG_SEED) -> np.ndarray:
    """Random mechanical states (any angles, velocities of gait order, deflections of 0.1 rad)."""
    rng = np.random.default_rng(seed)
    x = np.zeros((n, sm.N_STATES))
    x[:, 0:3] = rng.uniform(-math.pi, math.pi, (n, 3))
    x[:, 3:6] = rng.uniform(-5.0, 5.0, (n, 3))
    x[:, 6:9] = x[:, 0:3] + rng.uniform(-0.1, 0.1, (n, 3))
    x[:, 9:12] = rng.uniform(-5.0, 5.0, (n, 3))
    x[:, 12:15] = rng.uniform(-20.0, 20.0, (n, 3))
    return x


def without_losses(params: SeaParameters) -> SeaParameters:
    """No spring damping, no friction (with tau_cmd = 0 and tau_m(0) = 0 the motor torque stays 0)."""
    zero = (0.0, 0.0, 0.0)
    joints = dataclasses.replace(params.joints, D=zero, b_q=zero, tau_cq=zero, b_m=zero, tau_cm=zero)
    return dataclasses.replace(params, joints=joints)


def total_energy(states: np.ndarray, p: np.ndarray) -> np.ndarray:
    kinetic, spring, gravity = sm.sea_energy()(states.T, p)
    return np.asarray(kinetic + spring + gravity).ravel()


def minimum_energy(p: np.ndarray) -> float:
    """Energy at rest with every segment hanging straight down and the springs relaxed."""
    x = np.zeros(sm.N_STATES)
    x[2] = x[8] = -math.pi / 2  # foot pointing down
    return float(total_energy(x[None, :], p)[0])


def swinging_state() -> np.ndarray:
    """A state far from rest: swinging links, deflected springs, moving rotors, no motor torque."""
    x = np.zeros(sm.N_STATES)
    x[0:3] = (0.5, -0.8, 0.3)
    x[3:6] = (1.0, -2.0, 3.0)
    x[6:9] = x[0:3] + np.array((0.05, -0.03, 0.02))
    x[9:12] = (0.5, 1.0, -1.0)
    return x


def gait_like_command(x0: np.ndarray, n: int) -> np.ndarray:
    """tau_cmd per 1 ms step: the initial gravity torque plus sines of 1 and 2.3 Hz.

    Hip 30 + 15 N m, knee -25 - 12 N m, ankle 8 + 4 N m: against the drives' friction the
    leg moves at gait-like speeds (up to 3.4 rad/s at the hip) over hip -0.05..0.82 rad,
    knee -0.18..0.48 rad, ankle 0.08..0.24 rad (from q_0 = 0.2, 0.3, 0.1).
    """
    t = np.arange(n) * SAMPLE_TIME
    amplitude = np.array([[30.0, 15.0], [-25.0, -12.0], [8.0, 4.0]])
    frequency = (1.0, 2.3)
    phase = np.array([[0.0, 1.0], [0.5, 2.0], [1.0, 0.3]])
    tau = np.tile(x0[12:15], (n, 1))
    for i, f in enumerate(frequency):
        tau += amplitude[:, i] * np.sin(2 * math.pi * f * t[:, None] + phase[:, i])
    return tau


GAIT_PLANT = dataclasses.replace(TRUE_PLANT, q_0=(0.2, 0.3, 0.1))


# --- inertia and the two forms of the equations of motion ----------------------------------


def test_inertia_symmetric_positive_definite_and_coupling_structure():
    inertia = sm.sea_inertia()
    joints = TRUE_PLANT.joints
    for x in random_states(20):
        H, M_L, M_R, S, B = (np.array(v) for v in inertia(x[0:3], P_TRUE))
        # 1e-14: H is assembled from sums of J^T J, symmetric up to round-off of O(1) entries.
        assert_allclose(H, H.T, rtol=0, atol=1e-14)
        assert np.linalg.eigvalsh(H).min() > 0.0
        expected_S = np.zeros((3, 3))
        sign = np.array(sm.JOINT_SIGN)
        for j in range(3):
            expected_S[:j, j] = sign[:j] * sign[j] * joints.J_m[j] * joints.N[j]
        # 1e-15 relative: S and B are the same products of parameters, at most one rounding apart.
        assert_allclose(S, expected_S, rtol=1e-15, atol=0)
        assert_allclose(B, np.diag(joints.B), rtol=1e-15, atol=0)
        # 1e-14: H = M_L + M_R + S B^-1 S^T exactly, up to round-off.
        assert_allclose(H, M_L + M_R + S @ np.linalg.solve(B, S.T), rtol=0, atol=1e-14)


@pytest.mark.parametrize("coupling", (True, False))
def test_hcg_form_equals_lagrange_equations(coupling):
    """M ddz + n from the Lagrangian equals the assembled H, S, B, C, G equations."""
    p = parameter_vector(dataclasses.replace(TRUE_PLANT, coupling=coupling))
    rng = np.random.default_rng(RNG_SEED + 1)
    K = np.array(TRUE_PLANT.joints.K)
    for x in random_states(30):
        q, dq, theta_m = x[0:3], x[3:6], x[6:9]
        a = rng.uniform(-50.0, 50.0, 6)
        M, lhs = (np.array(v) for v in sm.sea_lagrange()(x, a, p))
        H, _, _, S, B = (np.array(v) for v in sm.sea_inertia()(q, p))
        H2, C, G = (np.array(v) for v in sm.sea_hcg()(q, dq, p))
        elastic = K * (theta_m - q)
        expected = np.concatenate([
            H @ a[:3] + S @ a[3:] + C @ dq + G.ravel() - elastic,
            S.T @ a[:3] + B @ a[3:] + elastic,
        ])
        # 1e-10: O(100) N m terms built by two different symbolic routes, round-off ~1e-13.
        assert_allclose(lhs.ravel(), expected, rtol=0, atol=1e-10)
        # 1e-12: the kinetic-energy Hessian is the block matrix [[H, S], [S^T, B]].
        assert_allclose(M, np.block([[H, S], [S.T, B]]), rtol=0, atol=1e-12)
        # 0-level check that the two functions return the same H.
        assert_allclose(H2, H, rtol=0, atol=1e-15)


def test_dynamics_satisfy_hcg_equations_with_friction_and_drive():
    """The accelerations of sea_dynamics satisfy the H-C-G equations with all forces, and the
    motor torque follows the commanded one as a first-order lag of T_c."""
    j = TRUE_PLANT.joints
    K, D = np.array(j.K), np.array(j.D)
    v_s = j.v_s
    rng = np.random.default_rng(RNG_SEED + 2)
    for x in random_states(20, seed=RNG_SEED + 2):
        q, dq, theta_m, dtheta_m, tau_m = x[0:3], x[3:6], x[6:9], x[9:12], x[12:15]
        tau_cmd = rng.uniform(-50.0, 50.0, 3)
        dx = np.array(sm.sea_dynamics()(x, tau_cmd, P_TRUE)).ravel()
        # 1e-9 relative: one subtraction and one division of O(50) N m.
        assert_allclose(dx[12:15], (tau_cmd - tau_m) / TRUE_PLANT.drive.T_c, rtol=1e-9, atol=0)
        ddq, ddtheta = dx[3:6], dx[9:12]
        H, _, _, S, B = (np.array(v) for v in sm.sea_inertia()(q, P_TRUE))
        _, C, G = (np.array(v) for v in sm.sea_hcg()(q, dq, P_TRUE))
        tau_s = K * (theta_m - q) + D * (dtheta_m - dq)
        f_q = np.array(j.b_q) * dq + np.array(j.tau_cq) * np.tanh(dq / v_s)
        f_m = np.array(j.b_m) * dtheta_m + np.array(j.tau_cm) * np.tanh(dtheta_m / v_s)
        # 1e-9: accelerations up to ~1e3 rad/s^2 from the Schur-complement 3x3 solve, residuals ~1e-12 relative.
        assert_allclose(H @ ddq + S @ ddtheta + C @ dq + G.ravel(), tau_s - f_q, rtol=0, atol=1e-9)
        assert_allclose(S.T @ ddq + B @ ddtheta, tau_m - tau_s - f_m, rtol=0, atol=1e-9)


def test_christoffel_matrix_makes_dH_minus_2C_skew():
    q, dq = ca.SX.sym("q", 3), ca.SX.sym("dq", 3)
    H, C, _ = sm.sea_hcg()(q, dq, P_TRUE)
    N = ca.Function("N", [q, dq], [ca.jtimes(H, q, dq) - 2 * C])
    for x in random_states(10, seed=RNG_SEED + 3):
        Nx = np.array(N(x[0:3], x[3:6]))
        # 1e-12: skew-symmetry is an identity of the Christoffel form; O(10) entries.
        assert_allclose(Nx, -Nx.T, rtol=0, atol=1e-12)


# --- initial state, step, output ------------------------------------------------------------


@pytest.mark.parametrize("q_0", ((0.0, 0.0, 0.0), (0.4, -0.9, 0.2)))
def test_initial_state_is_static_under_gravity_command(q_0):
    p = parameter_vector(dataclasses.replace(TRUE_PLANT, q_0=q_0))
    x0 = np.array(sm.sea_initial_state()(p)).ravel()
    G = np.array(sm.sea_hcg()(q_0, np.zeros(3), p)[2]).ravel()
    # 1e-12: K ((q + G/K) - q) loses about K eps |q| = 3e-14 N m to cancellation.
    assert_allclose(np.array(TRUE_PLANT.joints.K) * (x0[6:9] - x0[0:3]), G, rtol=0, atol=1e-12)
    # 1e-14: the drive state is the same gravity torque, evaluated by another function.
    assert_allclose(x0[12:15], G, rtol=0, atol=1e-14)
    states = sm.simulate(x0, np.tile(G, (100, 1)), p)
    # 1e-12: an exact equilibrium; only round-off of the RK4 sums can move it.
    assert_allclose(states, np.tile(x0, (101, 1)), rtol=0, atol=1e-12)


def test_step_is_four_substeps_and_output_layout():
    assert (sm.N_SUBSTEPS, sm.DT_SUB) == (4, 0.25e-3)
    x = random_states(1, seed=RNG_SEED + 4)[0]
    u = np.array([3.0, -2.0, 0.5])
    x_sub = x
    for _ in range(sm.N_SUBSTEPS):
        x_sub = sm.sea_substep()(x_sub, u, P_TRUE)
    # 1e-13: the same arithmetic, once through MX calls and once from Python.
    assert_allclose(np.array(sm.sea_step()(x, u, P_TRUE)).ravel(), np.array(x_sub).ravel(),
                    rtol=1e-13, atol=1e-13)
    y = np.array(sm.sea_output()(x, u, P_TRUE)).ravel()
    j = TRUE_PLANT.joints
    tau_s = np.array(j.K) * (x[6:9] - x[0:3]) + np.array(j.D) * (x[9:12] - x[3:6])
    # 1e-13: the output is a copy of the state plus the spring torque.
    assert_allclose(y, np.concatenate([x[:12], tau_s, x[12:15]]), rtol=1e-13, atol=1e-13)
    assert len(sm.OUTPUT_NAMES) == y.size == len(sm.OUTPUT_UNITS)


def standing_linear_model(params: SeaParameters) -> tuple[np.ndarray, np.ndarray]:
    """(A_c, B_c) of the leg linearized standing (q = 0, at rest), written by hand in numpy.

    Independent of the CasADi model: the inertia from the link velocities at q = 0
    (thigh and shank hang down, the foot points forward), the rotors as rows of their
    absolute rates, gravity stiffness from the heights, Coulomb friction as its slope
    tau_c / v_s at rest, the current loop T_c dtau_m/dt = tau_cmd - tau_m.
    """
    L, J = params.links, params.joints
    m1, m2, m3 = L.m
    c1, c2, c3 = L.c
    l1, l2 = L.l
    m_r2, m_r3 = L.m_r
    # Absolute link angles phi = T q (joint signs 1, -1, 1); at phi = 0 the thigh, shank and the
    # knee and ankle axes move along x, the foot's centre of mass along y.
    T = np.array([[1.0, 0.0, 0.0], [1.0, -1.0, 0.0], [1.0, -1.0, 1.0]])
    rows = [  # (mass or inertia, its velocity per dphi) of every body's x and y motion and rotation
        (m1, [c1, 0, 0]), (L.I[0], [1, 0, 0]),
        (m2, [l1, c2, 0]), (L.I[1], [0, 1, 0]),
        (m3, [l1, l2, 0]), (m3, [0, 0, c3]), (L.I[2], [0, 0, 1]),
        (m_r2, [l1, 0, 0]), (m_r3, [l1, l2, 0]),
    ]
    M_phi = sum(w * np.outer(v, v) for w, v in rows)
    M = np.zeros((6, 6))
    M[:3, :3] = T.T @ M_phi @ T
    carrier = [np.zeros(3), T[0], T[1]]  # absolute rate of the trunk, thigh, shank per dq
    for j in range(3):
        a = np.zeros(6)
        a[:3] = carrier[j] * (1.0 if params.coupling else 0.0)
        a[3 + j] = sm.JOINT_SIGN[j] * J.N[j]
        M += J.J_m[j] * np.outer(a, a)
    g = L.g
    K_g = T.T @ np.diag([g * (m1 * c1 + (m2 + m3 + m_r2 + m_r3) * l1), g * (m2 * c2 + (m3 + m_r3) * l2), 0.0]) @ T
    K, D = np.diag(J.K), np.diag(J.D)
    b_q = np.diag(np.array(J.b_q) + np.array(J.tau_cq) / J.v_s)
    b_m = np.diag(np.array(J.b_m) + np.array(J.tau_cm) / J.v_s)
    stiffness = np.block([[K_g + K, -K], [-K, K]])
    damping = np.block([[D + b_q, -D], [-D, D + b_m]])
    M_inv = np.linalg.inv(M)
    A = np.zeros((15, 15))
    position, velocity = [0, 1, 2, 6, 7, 8], [3, 4, 5, 9, 10, 11]
    A[np.ix_(position, velocity)] = np.eye(6)
    A[np.ix_(velocity, position)] = -M_inv @ stiffness
    A[np.ix_(velocity, velocity)] = -M_inv @ damping
    A[np.ix_(velocity, [12, 13, 14])] = M_inv[:, 3:]
    A[12:15, 12:15] = -np.eye(3) / params.drive.T_c
    B = np.zeros((15, 3))
    B[12:15] = np.eye(3) / params.drive.T_c
    return A, B


@pytest.mark.parametrize("coupling", (True, False))
def test_linearization_at_standing_equals_the_hand_built_model(coupling):
    """CasADi's Jacobian of the dynamics and the 1 ms step's (A, B) against the numpy model.

    The motor-torque input reaches the links only through the current loop, the rotor and the
    spring: B_c is zero outside the tau_m rows, and the step's B is what the chain makes of it.
    """
    params = dataclasses.replace(TRUE_PLANT, coupling=coupling)
    p = parameter_vector(params)
    x0 = np.array(sm.sea_initial_state()(p)).ravel()
    A_ref, B_ref = standing_linear_model(params)
    x, u = ca.SX.sym("x", sm.N_STATES), ca.SX.sym("u", 3)
    dx = sm.sea_dynamics()(x, u, p)
    jacobians = ca.Function("dynamics_jacobians", [x, u], [ca.jacobian(dx, x), ca.jacobian(dx, u)])
    A_c, B_c = (np.array(v) for v in jacobians(x0, x0[12:15]))
    # 1e-9 relative to the largest entry (1/T_c = 6250 1/s): two exact routes, round-off only.
    assert_allclose(A_c, A_ref, rtol=0, atol=1e-9 * np.abs(A_ref).max())
    assert_allclose(B_c, B_ref, rtol=0, atol=1e-9 * np.abs(B_ref).max())
    # The 1 ms step against the exact zero-order-hold discretization of the hand-built model.
    h = SAMPLE_TIME
    block = expm(np.block([[A_ref, B_ref], [np.zeros((3, 18))]]) * h)
    A_d, B_d, _ = sm.linearize(x0, x0[12:15], p)
    fastest = np.abs(np.linalg.eigvals(A_ref[:12, :12])).max()  # fastest mechanical mode (1/s)
    # RK4's relative error per substep is (h_sub lambda)^5 / 120 for the fastest mode (1.0e3 1/s,
    # Coulomb friction at rest on the rotor), four substeps a step; the drive is exact. So 4e-5 of
    # each matrix's largest entry (measured: 2e-6 for A, 3e-7 for B).
    bound = 4 * (sm.DT_SUB * fastest) ** 5 / 120
    for step_matrix, exact in ((A_d, block[:15, :15]), (B_d, block[:15, 15:])):
        assert_allclose(step_matrix, exact, rtol=0, atol=bound * np.abs(exact).max())


# --- energy ---------------------------------------------------------------------------------


@pytest.mark.parametrize("coupling", (True, False))
def test_energy_conserved_without_losses(coupling):
    """No motor torque, no damping, no friction: 10 s at 1 ms (RK4, 4 substeps)."""
    p = parameter_vector(without_losses(dataclasses.replace(TRUE_PLANT, coupling=coupling)))
    x0 = swinging_state()
    states = sm.simulate(x0, np.zeros((10_000, 3)), p)
    energy = total_energy(states, p)
    scale = energy[0] - minimum_energy(p)  # the energy the motion can exchange, ~6.0 J
    drift = np.max(np.abs(energy - energy[0])) / scale
    # 1e-6: required bound; measured 1.5e-7 (coupling on) and 1.3e-7 (off).
    assert_allclose(drift, 0.0, rtol=0, atol=1e-6)
    # 0: tau_cmd = 0 from tau_m = 0: the exact lag keeps the motor torque exactly zero.
    assert_allclose(states[:, 12:15], 0.0, rtol=0, atol=0)


def test_energy_never_increases_with_losses():
    """Spring damping and friction on, no motor torque: the energy decreases at every step."""
    p = P_TRUE
    states = sm.simulate(swinging_state(), np.zeros((10_000, 3)), p)
    increase = np.max(np.diff(total_energy(states, p)))
    # 1e-12 J: round-off of summing energies of O(10 J) is ~1e-14 J; measured max change -2.2e-5 J.
    assert_allclose(max(increase, 0.0), 0.0, rtol=0, atol=1e-12)


# --- accuracy against a tight reference ------------------------------------------------------


def test_step_accuracy_against_tight_reference():
    """True plant with current loop and friction, 0.5 s of gait-like command (joint speeds up to 1.7 rad/s),
    tau_cmd held per 1 ms. (The integrator's order is measured in test_sea_reference.py.)"""
    p = parameter_vector(GAIT_PLANT)
    x0 = np.array(sm.sea_initial_state()(p)).ravel()
    n = 500
    tau = gait_like_command(x0, n)
    states = sm.simulate(x0, tau, p)
    f = sm.sea_dynamics()
    reference = [x0]
    x = x0
    for k in range(n):
        u = tau[k]
        sol = solve_ivp(lambda t, xx: np.asarray(f(xx, u, p)).ravel(),
                        (k * SAMPLE_TIME, (k + 1) * SAMPLE_TIME), x,
                        method="DOP853", rtol=1e-10, atol=1e-12)
        assert sol.success, sol.message
        x = sol.y[:, -1]
        reference.append(x)
    reference = np.array(reference)
    # 1e-6 rad: required bound; measured 8.2e-8 rad (knee; 1.0e-7 rad over 2 s).
    assert_allclose(states[:, 0:3], reference[:, 0:3], rtol=0, atol=1e-6)
    # 1e-9 N m: the motor torque is the current loop's exact response to the held command;
    # measured 1e-10 N m (the reference's own tolerance).
    assert_allclose(states[:, 12:15], reference[:, 12:15], rtol=0, atol=1e-9)


# --- the coupling S is real ------------------------------------------------------------------


def test_coupling_changes_the_response():
    """Same command, complete model vs S = 0: the knee angle differs by ~1e-3 rad within 2 s."""
    n = 2000
    runs = {}
    for coupling in (True, False):
        p = parameter_vector(dataclasses.replace(GAIT_PLANT, coupling=coupling))
        x0 = np.array(sm.sea_initial_state()(p)).ravel()
        runs[coupling] = sm.simulate(x0, gait_like_command(x0, n), p)
    difference = np.max(np.abs(runs[True][:, 0:3] - runs[False][:, 0:3]))
    # 1e-4 rad: 100x the integration error bound above; measured 1.1e-3 rad (knee).
    assert difference > 1e-4, f"S changes q by only {difference:.3g} rad"


# --- parameters -----------------------------------------------------------------------------


def test_parameter_vector_layout():
    assert len(PARAMETER_NAMES) == len(set(PARAMETER_NAMES)) == P_TRUE.size == sm.N_PARAMETERS
    assert set(PARAMETER_UNITS) == set(PARAMETER_DESCRIPTIONS) == set(PARAMETER_NAMES)
    index = {name: i for i, name in enumerate(PARAMETER_NAMES)}
    for name, value in (("l_1", 0.37), ("l_2", 0.36), ("m_1", 2.09), ("K_2", 1000.0), ("N_3", 100.0),
                        ("b_m_1", 12.2408), ("D_3", 10.0), ("m_r_2", 0.0), ("T_c", 5e-4), ("coupling", 1.0), ("q_0_1", 0.0)):
        # 0: the vector holds the dataclass values unchanged.
        assert_allclose(P_TRUE[index[name]], value, rtol=0, atol=0)
    assert PARAMETER_UNITS["K_1"] == "N.m/rad" and "hip" in PARAMETER_DESCRIPTIONS["K_1"]


def test_true_links_are_table_1_where_it_is_physical():
    """m, m L_c and L of the true plant are Table 1's; its inertia only at the ankle, where it is physical."""
    links = TRUE_PLANT.links
    # 1e-15 relative: the centres of mass are Table 1's first moments divided by its masses, one rounding.
    assert_allclose(np.array(links.m) * np.array(links.c), TABLE_1["m_L_c"], rtol=1e-15, atol=0)
    assert links.m == TABLE_1["m"] and links.l == TABLE_1["L"] and links.I[2] == TABLE_1["J"][2]
    assert all(0.0 <= c <= l for c, l in zip(links.c, links.l))


@pytest.mark.parametrize(
    "make, message",
    [
        # The FMU's messages, by the FMU's names.
        (lambda: LinkParameters(I=TABLE_1["J"]), r"^parameter I\[1\] = -0.304 is outside \[2.22507e-308, inf\]$"),
        (lambda: JointParameters(b_m=TABLE_1["f_v"]), r"^parameter b_m\[1\] = -3.2967 is outside \[0, inf\]$"),
    ],
)
def test_table_1_is_refused_as_a_true_plant(make, message):
    """Table 1's negative hip inertia and negative viscous friction cannot describe a physical joint."""
    with pytest.raises(ValueError, match=message):
        make()


@pytest.mark.parametrize(
    "make, field",
    [
        (lambda: JointParameters(K=(1000.0, -1.0, 272.25)), r"parameter K\[2\]"),
        (lambda: JointParameters(J_m=(0.0, 1.8e-5, 1.8e-5)), r"parameter J_m\[1\]"),
        (lambda: JointParameters(tau_cm=(1.0, 1.0, -0.1)), r"parameter tau_cm\[3\]"),
        (lambda: JointParameters(N=(120.0, math.nan, 80.0)), r"parameter N\[2\]"),
        (lambda: JointParameters(v_s=0.0), "parameter v_s"),
        (lambda: LinkParameters(c=(0.5, 0.15, 0.07)), r"c\[1\]: expected c\[1\] <= l\[1\]"),
        (lambda: LinkParameters(m=(6.0, 2.79)), "m"),
        (lambda: LinkParameters(I=(0.08, -0.03, 0.004)), r"parameter I\[2\]"),
        (lambda: LinkParameters(m_r=(1.0, -0.8)), r"parameter m_r\[3\]"),
        (lambda: LinkParameters(g=math.inf), "parameter g"),
        (lambda: DriveParameters(T_c=-5e-4), "parameter T_c"),
        (lambda: DriveParameters(T_c=0.0), "parameter T_c"),
        (lambda: SeaParameters(q_0=(4.0, 0.0, 0.0)), r"parameter q_0\[1\]"),
        (lambda: SeaParameters(coupling=1), "coupling"),
        (lambda: SeaParameters(joints=None), "joints"),
        (lambda: sm.linearize(np.zeros(15), np.zeros(3), np.zeros(3)), "p"),
    ],
)
def test_bad_parameters_raise_naming_the_field(make, field):
    with pytest.raises(ValueError, match=rf"^{field} "):
        make()


def test_open_loop_at_standing_is_marginal():
    """Standing (q_0 = 0) with the gravity torque commanded: spectral radius of the 1 ms step is 1.

    The horizontal foot has no gravity stiffness and the input is the motor torque, so the
    foot angle is a free (integrating) mode: an eigenvalue at 1, none outside.
    """
    x0 = np.array(sm.sea_initial_state()(P_TRUE)).ravel()
    A, _, _ = sm.linearize(x0, x0[12:15], P_TRUE)
    radius = np.max(np.abs(np.linalg.eigvals(A)))
    # 1e-9: the integrating mode is exactly 1 in theory; the eigen-solve rounds at ~1e-15 of |A| ~ 1e2.
    assert_allclose(radius, 1.0, rtol=0, atol=1e-9)
