"""SEA plant against an independent reference written in numpy from the model's stated geometry.

The reference (:class:`Reference`) reads the parameter set's fields directly and rebuilds the
leg from the sign convention of :mod:`plant_fmu.sea_model`: absolute angles
``phi = T q`` (joint signs 1, -1, 1), thigh and shank along ``(sin phi, -cos phi)``, the
foot along ``(cos phi_3, sin phi_3)``, drive masses on the knee and ankle axes, rotor
rates ``Omega_{j-1} + sigma_j N_j dtheta_m,j``. Its equations of motion are Newton-Euler
projected on the generalized coordinates (``M ddz = Q - J^T (dJ dz) - dV/dz``), not the
Lagrangian that the CasADi model differentiates, and use none of the model's functions.
The model's functions are only what is checked.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp

from plant_fmu import sea_model as sm
from plant_fmu.sea_parameters import TRUE_PLANT, SeaParameters, parameter_vector

SIGMA = np.array([1.0, -1.0, 1.0])
#: phi = T q: each absolute angle is the signed sum of the joint angles up to it.
T = np.tril(np.ones((3, 3))) * SIGMA


def _axis(phi: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Thigh/shank direction (sin, -cos) and its first and second derivatives in phi."""
    s, c = np.sin(phi), np.cos(phi)
    return np.array([s, -c]), np.array([c, s]), np.array([-s, c])


def _foot_axis(phi: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Foot direction (cos, sin), at right angles to the shank at q_3 = 0, and its derivatives."""
    s, c = np.sin(phi), np.cos(phi)
    return np.array([c, s]), np.array([-s, c]), np.array([-c, -s])


class Reference:
    """Hand-derived numpy model of the leg for one parameter set."""

    def __init__(self, params: SeaParameters) -> None:
        L, J = params.links, params.joints
        self.params = params
        self.l1, self.l2 = L.l
        self.c1, self.c2, self.c3 = L.c
        self.m, self.I, self.m_r, self.g = np.array(L.m), np.array(L.I), np.array(L.m_r), L.g
        self.N, self.J_m = np.array(J.N), np.array(J.J_m)
        self.K, self.D = np.array(J.K), np.array(J.D)
        self.b_q, self.tau_cq = np.array(J.b_q), np.array(J.tau_cq)
        self.b_m, self.tau_cm = np.array(J.b_m), np.array(J.tau_cm)
        self.v_s, self.T_c = J.v_s, params.drive.T_c
        self.coupling = 1.0 if params.coupling else 0.0

    def bodies(self, q: np.ndarray) -> list[tuple[float, np.ndarray, np.ndarray, np.ndarray]]:
        """Point masses (mass, position, jacobian d pos / d q, d^2 pos / d phi_k^2 per column).

        Each position is ``sum_k a_k u_k(phi_k)`` with u the thigh, shank or foot axis, so its
        velocity is ``sum_k a_k u_k' omega_k`` and the velocity-product part of its acceleration
        ``sum_k a_k u_k'' omega_k^2``.
        """
        phi = T @ q
        axes = [_axis(phi[0]), _axis(phi[1]), _foot_axis(phi[2])]
        coefficients = [  # (mass, a_k of thigh, shank, foot)
            (self.m[0], (self.c1, 0.0, 0.0)),          # thigh centre of mass
            (self.m[1], (self.l1, self.c2, 0.0)),      # shank centre of mass
            (self.m[2], (self.l1, self.l2, self.c3)),  # foot centre of mass, c_3 along the foot
            (self.m_r[0], (self.l1, 0.0, 0.0)),        # knee drive
            (self.m_r[1], (self.l1, self.l2, 0.0)),    # ankle drive
        ]
        out = []
        for mass, a in coefficients:
            position = sum(a[k] * axes[k][0] for k in range(3))
            J_phi = np.column_stack([a[k] * axes[k][1] for k in range(3)])
            curvature = np.column_stack([a[k] * axes[k][2] for k in range(3)])
            out.append((mass, position, J_phi @ T, curvature))
        return out

    def rotor_rows(self) -> np.ndarray:
        """Row j: the absolute angular velocity of rotor j per (dq, dtheta_m)."""
        rows = np.zeros((3, 6))
        for j in range(3):
            if j > 0:
                rows[j, :3] = self.coupling * T[j - 1]  # the carrying link's rate
            rows[j, 3 + j] = SIGMA[j] * self.N[j]
        return rows

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """6x6 generalized mass matrix of (q, theta_m)."""
        M = np.zeros((6, 6))
        for mass, _, J, _ in self.bodies(q):
            M[:3, :3] += mass * J.T @ J
        M[:3, :3] += T.T @ np.diag(self.I) @ T  # link i turns at (T dq)_i
        R = self.rotor_rows()
        M += R.T @ np.diag(self.J_m) @ R
        return M

    def kinetic_energy(self, q, dq, dtheta_m) -> float:
        """Sum of the bodies' energies from their velocities (not through the mass matrix)."""
        omega = T @ dq
        E = 0.5 * float(np.sum(self.I * omega**2))
        for mass, _, J, _ in self.bodies(q):
            v = J @ dq
            E += 0.5 * mass * float(v @ v)
        carrier = self.coupling * np.array([0.0, omega[0], omega[1]])
        rotor = carrier + SIGMA * self.N * dtheta_m
        return E + 0.5 * float(np.sum(self.J_m * rotor**2))

    def gravity_energy(self, q) -> float:
        return self.g * sum(mass * pos[1] for mass, pos, _, _ in self.bodies(q))

    def gravity_torque(self, q) -> np.ndarray:
        """G = dV_g/dq = g sum_b m_b d y_b / dq."""
        return self.g * sum(mass * J[1] for mass, _, J, _ in self.bodies(q))

    def velocity_terms(self, q, dq) -> np.ndarray:
        """Coriolis and centrifugal torques sum_b m_b J_b^T (dJ_b/dt dq) on the links."""
        omega2 = (T @ dq) ** 2
        return sum(mass * J.T @ (curvature @ omega2) for mass, _, J, curvature in self.bodies(q))

    def friction(self, v, b, tau_c) -> np.ndarray:
        return b * v + tau_c * np.tanh(v / self.v_s)

    def spring_torque(self, x) -> np.ndarray:
        return self.K * (x[6:9] - x[0:3]) + self.D * (x[9:12] - x[3:6])

    def rhs(self, x: np.ndarray, tau_cmd: np.ndarray) -> np.ndarray:
        """dx/dt of the 15 states."""
        q, dq, dtheta_m, tau_m = x[0:3], x[3:6], x[9:12], x[12:15]
        tau_s = self.spring_torque(x)
        force = np.concatenate([
            tau_s - self.friction(dq, self.b_q, self.tau_cq) - self.gravity_torque(q)
            - self.velocity_terms(q, dq),
            tau_m - tau_s - self.friction(dtheta_m, self.b_m, self.tau_cm),
        ])
        a = np.linalg.solve(self.mass_matrix(q), force)
        return np.concatenate([dq, a[:3], dtheta_m, a[3:], (tau_cmd - tau_m) / self.T_c])


#: A test plant with every per-joint and per-link value distinct (an index mix-up shows), drive
#: masses on the knee and ankle axes, and a foot whose centre of mass is well off the ankle.
TEST_PLANT = dataclasses.replace(
    TRUE_PLANT,
    links=dataclasses.replace(TRUE_PLANT.links, c=(0.16, 0.15, 0.06), m_r=(1.1, 0.7),
                              I=(0.031, 0.022, 0.0097)),
    joints=dataclasses.replace(TRUE_PLANT.joints, N=(120.0, 100.0, 80.0), J_m=(2.6e-5, 3.1e-5, 2.2e-5),
                               K=(900.0, 1100.0, 272.25), D=(8.0, 10.0, 6.0),
                               b_q=(0.05, 0.07, 0.03), tau_cq=(0.05, 0.04, 0.06),
                               b_m=(12.0, 11.0, 9.0), tau_cm=(1.7, 1.5, 1.2)),
)

#: Postures (rad): standing, then three with hip, knee and ankle all off 0.
POSTURES = np.array([
    [0.0, 0.0, 0.0],
    [0.3, 0.1, -0.25],
    [0.6, 1.1, 0.35],
    [-0.4, 0.5, 0.8],
])


def moving_state() -> np.ndarray:
    """Non-equilibrium state: links and rotors moving at different rates, springs deflected."""
    x = np.zeros(sm.N_STATES)
    x[0:3] = (0.35, 0.6, -0.2)
    x[3:6] = (1.2, -2.1, 2.6)
    x[6:9] = x[0:3] + (0.02, -0.015, 0.03)
    x[9:12] = (2.0, -0.9, 1.5)  # dtheta_m - dq = (0.8, 1.2, -1.1): the damping works
    x[12:15] = (14.0, -9.0, 3.0)
    return x


COMMAND = np.array([20.0, -12.0, 5.0])  # tau_m approaches it from moving_state's (14, -9, 3)


@pytest.mark.parametrize("params", (TEST_PLANT, TRUE_PLANT, dataclasses.replace(TEST_PLANT, coupling=False)),
                         ids=("test-plant", "true-plant", "no-coupling"))
def test_gravity_potential_and_kinetic_energy_against_hand_derived_geometry(params):
    """G(q), the gravity and spring energies, the kinetic energy and H, S, B agree with the
    hand-derived geometry at postures with the ankle off 0 and random velocities."""
    ref = Reference(params)
    p = parameter_vector(params)
    rng = np.random.default_rng(31)
    for q in POSTURES:
        dq, dtheta_m = rng.uniform(-4.0, 4.0, 3), rng.uniform(-4.0, 4.0, 3)
        theta_m = q + rng.uniform(-0.05, 0.05, 3)
        x = np.concatenate([q, dq, theta_m, dtheta_m, np.zeros(3)])
        G = np.array(sm.sea_hcg()(q, dq, p)[2]).ravel()
        # 1e-12 N m: the same sums of O(10) N m terms in another order, round-off only.
        assert_allclose(G, ref.gravity_torque(q), rtol=0, atol=1e-12,
                        err_msg=f"gravity torque G(q) off the hand-derived geometry at q = {q}")
        kinetic, spring, gravity = (float(v) for v in sm.sea_energy()(x, p))
        # 1e-12 J: energies of O(10) J, round-off only.
        assert_allclose(gravity, ref.gravity_energy(q), rtol=0, atol=1e-12,
                        err_msg=f"gravity energy off the hand-derived heights at q = {q}")
        assert_allclose(spring, 0.5 * np.sum(ref.K * (theta_m - q) ** 2), rtol=0, atol=1e-12,
                        err_msg="spring energy is not K (theta_m - q)^2 / 2")
        assert_allclose(kinetic, ref.kinetic_energy(q, dq, dtheta_m), rtol=1e-12, atol=0,
                        err_msg=f"kinetic energy off the bodies' velocities at q = {q}")
        H, _, _, S, B = (np.array(v) for v in sm.sea_inertia()(q, p))
        M = ref.mass_matrix(q)
        # 1e-12 kg m^2: entries of O(1), round-off only.
        assert_allclose(H, M[:3, :3], rtol=0, atol=1e-12, err_msg=f"link inertia H(q) at q = {q}")
        assert_allclose(S, M[:3, 3:], rtol=0, atol=1e-12, err_msg="rotor-link coupling S")
        assert_allclose(B, M[3:, 3:], rtol=0, atol=1e-12, err_msg="reflected rotor inertia B")
        # The model's own H, S, B as a quadratic form give the bodies' energy (1e-12 relative).
        v = np.concatenate([dq, dtheta_m])
        assembled = 0.5 * v @ np.block([[H, S], [S.T, B]]) @ v
        assert_allclose(assembled, ref.kinetic_energy(q, dq, dtheta_m), rtol=1e-12, atol=0,
                        err_msg=f"1/2 v^T [[H, S], [S^T, B]] v is not the kinetic energy at q = {q}")


def test_reference_gravity_torque_is_the_gradient_of_its_potential():
    """Self-check of the reference: its G is the central difference of its own heights."""
    ref = Reference(TEST_PLANT)
    eps = 1e-6
    for q in POSTURES:
        fd = np.array([(ref.gravity_energy(q + eps * e) - ref.gravity_energy(q - eps * e)) / (2 * eps)
                       for e in np.eye(3)])
        # 1e-8 N m: truncation eps^2 |V'''| / 6 ~ 1e-12 and round-off 1e-16 |V| / eps ~ 1e-10.
        assert_allclose(ref.gravity_torque(q), fd, rtol=0, atol=1e-8,
                        err_msg="reference G is not dV/dq of the reference heights")


@pytest.mark.parametrize("params", (TEST_PLANT, TRUE_PLANT), ids=("test-plant", "true-plant"))
def test_dynamics_equal_the_reference_right_hand_side(params):
    """sea_dynamics equals the Newton-Euler reference, all 15 rates, at moving states with a
    command: links, rotors, drive masses, spring with its damping, friction, current loop."""
    ref = Reference(params)
    p = parameter_vector(params)
    rng = np.random.default_rng(32)
    states = [moving_state()]
    for _ in range(6):
        x = np.zeros(sm.N_STATES)
        x[0:3] = rng.uniform(-1.5, 1.5, 3)
        x[3:6] = rng.uniform(-5.0, 5.0, 3)
        x[6:9] = x[0:3] + rng.uniform(-0.05, 0.05, 3)
        x[9:12] = rng.uniform(-5.0, 5.0, 3)
        x[12:15] = rng.uniform(-30.0, 30.0, 3)
        states.append(x)
    for x in states:
        u = rng.uniform(-30.0, 30.0, 3)
        dx = np.array(sm.sea_dynamics()(x, u, p)).ravel()
        expected = ref.rhs(x, u)
        for rows, what in ((slice(3, 6), "link accelerations ddq"), (slice(9, 12), "motor accelerations"),
                           (slice(12, 15), "current-loop rate dtau_m/dt"), (slice(0, 3), "dq/dt"),
                           (slice(6, 9), "dtheta_m/dt")):
            # 1e-10 of the group's largest entry (accelerations up to ~1e3 rad/s^2, the lag's rate
            # up to ~1e5 N m/s): two eliminations of a 6x6 system of condition ~1e3, round-off
            # ~1e-13 relative (measured 3e-14 rad/s^2 absolute).
            scale = max(1.0, np.abs(expected[rows]).max())
            assert_allclose(dx[rows], expected[rows], rtol=0, atol=1e-10 * scale,
                            err_msg=f"{what} differ from the reference at x = {x}, tau_cmd = {u}")


def test_drive_rows_with_a_command():
    """The motor rows of Eq. 31, B ddtheta_m + S^T ddq = tau_m - tau_s - f_m with the spring's
    damping in tau_s, at a state where the rotors and links move at different rates; and the
    current loop's exact lag over one substep, tau_m(h) = tau_cmd + (tau_m0 - tau_cmd) exp(-h/T_c)."""
    params = TEST_PLANT
    ref = Reference(params)
    p = parameter_vector(params)
    x = moving_state()
    assert np.all(np.abs(x[9:12] - x[3:6]) > 0.5)  # the damping term is several N m
    dx = np.array(sm.sea_dynamics()(x, COMMAND, p)).ravel()
    ddq, ddtheta_m = dx[3:6], dx[9:12]
    M = ref.mass_matrix(x[0:3])
    B, S = M[3:, 3:], M[:3, 3:]
    tau_s = ref.K * (x[6:9] - x[0:3]) + ref.D * (x[9:12] - x[3:6])
    f_m = ref.b_m * x[9:12] + ref.tau_cm * np.tanh(x[9:12] / ref.v_s)
    # 1e-9 N m: torques of O(30) N m from accelerations of O(100) rad/s^2 times O(1) inertias.
    assert_allclose(B @ ddtheta_m + S.T @ ddq, x[12:15] - tau_s - f_m, rtol=0, atol=1e-9,
                    err_msg="motor rows: B ddtheta_m + S^T ddq != tau_m - K (theta_m - q) "
                            "- D (dtheta_m - dq) - f_m")
    # The link rows with the same tau_s (it acts on both sides of the spring).
    f_q = ref.b_q * x[3:6] + ref.tau_cq * np.tanh(x[3:6] / ref.v_s)
    lhs = M[:3, :3] @ ddq + S @ ddtheta_m + ref.velocity_terms(x[0:3], x[3:6]) + ref.gravity_torque(x[0:3])
    assert_allclose(lhs, tau_s - f_q, rtol=0, atol=1e-9,
                    err_msg="link rows: H ddq + S ddtheta_m + C dq + G != K (theta_m - q) "
                            "+ D (dtheta_m - dq) - f_q")
    # 1e-12 relative: one subtraction and one division.
    assert_allclose(dx[12:15], (COMMAND - x[12:15]) / ref.T_c, rtol=1e-12, atol=0,
                    err_msg="current loop is not T_c dtau_m/dt = tau_cmd - tau_m")
    x_next = np.array(sm.sea_substep()(x, COMMAND, p)).ravel()
    lag = COMMAND + (x[12:15] - COMMAND) * np.exp(-sm.DT_SUB / ref.T_c)
    # 1e-13 relative: the exact lag, one exponential and a product.
    assert_allclose(x_next[12:15], lag, rtol=1e-13, atol=0,
                    err_msg="one substep's motor torque is not the exact first-order lag")
    # The spring torque the plant outputs is the same K and D form.
    y = np.array(sm.sea_output()(x, COMMAND, p)).ravel()
    assert_allclose(y[12:15], tau_s, rtol=1e-14, atol=1e-13, err_msg="output tau_s")


def _standing_point():
    p = parameter_vector(TRUE_PLANT)
    x0 = np.array(sm.sea_initial_state()(p)).ravel()
    return TRUE_PLANT, x0, x0[12:15].copy()


@pytest.mark.parametrize(
    "point, eps, atol",
    [
        # Moving, with a command the drive has not reached: central differences of step 1e-5 carry
        # truncation eps^2 |x'''| / 6 ~ 4e-10 (measured to scale as eps^2) and round-off
        # ~1e-16 |x_next| / eps ~ 4e-10 (|x_next| up to 20 N m), so 5e-9.
        ((TEST_PLANT, moving_state(), COMMAND), 1e-5, 5e-9),
        # Standing at the gravity command: at rest the smoothed Coulomb friction bends on the
        # scale v_s = 0.01 rad/s (its third derivative ~ tau_c / v_s^3), so step 1e-8: truncation
        # ~2e-10, round-off ~1e-16 |x_next| / eps ~ 1e-10 (|x_next| ~ 0.02), so 2e-9.
        (_standing_point(), 1e-8, 2e-9),
    ],
    ids=("moving-with-command", "standing"),
)
def test_linearize_A_and_B_equal_finite_differences_of_the_step(point, eps, atol):
    """linearize's A and B, every entry, are the derivatives of the 1 ms step (central
    differences of sea_step) at the operating point; C picks q."""
    params, x_op, u_op = point
    p = parameter_vector(params)
    A, B, C = sm.linearize(x_op, u_op, p)
    assert A.shape == (15, 15) and B.shape == (15, 3) and C.shape == (3, 15)
    step = sm.sea_step()

    def central(f, z, k):
        dz = np.zeros(z.size)
        dz[k] = eps
        return (np.array(f(z + dz)).ravel() - np.array(f(z - dz)).ravel()) / (2 * eps)

    A_fd = np.column_stack([central(lambda x: step(x, u_op, p), x_op, k) for k in range(15)])
    B_fd = np.column_stack([central(lambda u: step(x_op, u, p), u_op, k) for k in range(3)])
    assert_allclose(A, A_fd, rtol=0, atol=atol,
                    err_msg="linearize A is not d x(k+1) / d x(k) of the 1 ms step")
    assert_allclose(B, B_fd, rtol=0, atol=atol,
                    err_msg="linearize B is not d x(k+1) / d tau_cmd of the 1 ms step (discrete, "
                            "zero-order hold over SAMPLE_TIME)")
    # 0: C is a selection matrix.
    assert_allclose(C, np.eye(3, 15), rtol=0, atol=0, err_msg="C does not pick q")


def test_substep_is_fourth_order_against_a_tight_reference():
    """The plant's substep converges with order 4: halving h divides the error after a fixed
    horizon by ~16 (a second-order scheme gives ~4). The reference is DOP853 at rtol 1e-12 of
    the numpy right-hand side, so neither side shares the CasADi model.

    10 ms from a moving state, the drive's lag active (tau_m 14 -> 20 N m etc.), at
    h = DT_SUB and DT_SUB / 2 (40 and 80 substeps); errors ~1e-7 and ~6e-9, far above the
    reference's own error (~1e-12, the difference to a run at rtol 1e-10 bounds it).
    """
    params = TEST_PLANT
    ref = Reference(params)
    p = parameter_vector(params)
    x0, u = moving_state(), COMMAND
    horizon = 0.01

    def reference(rtol):
        sol = solve_ivp(lambda t, x: ref.rhs(x, u), (0.0, horizon), x0, method="DOP853",
                        rtol=rtol, atol=rtol)
        assert sol.success, sol.message
        return sol.y[:12, -1]

    exact = reference(1e-12)
    reference_error = np.abs(reference(1e-10) - exact).max()
    errors = []
    for h in (sm.DT_SUB, sm.DT_SUB / 2):
        substep = sm.substep_function(h)
        x = x0
        for _ in range(round(horizon / h)):
            x = substep(x, u, p)
        errors.append(np.abs(np.array(x).ravel()[:12] - exact).max())
    # The measured errors must be far above the reference's error for the ratio to mean anything.
    assert errors[1] > 100 * reference_error, (errors, reference_error)
    ratio = errors[0] / errors[1]
    # 12..20: 2^4 = 16 up to the next-order term (measured 16.2; at h = 1 ms, 0.5 ms: 16.3).
    assert 12.0 < ratio < 20.0, (
        f"substep error ratio h / (h/2) = {ratio:.2f} (errors {errors[0]:.3g}, {errors[1]:.3g}): "
        f"RK4 gives ~16, a second-order scheme ~4 (an error that does not shrink with h means "
        f"the dynamics differ from the reference)")
    # The plant's own substep (DT_SUB) is the one measured, not a copy.
    x1 = np.array(sm.substep_function(sm.DT_SUB)(x0, u, p)).ravel()
    assert_allclose(x1, np.array(sm.sea_substep()(x0, u, p)).ravel(), rtol=0, atol=0,
                    err_msg="sea_substep is not substep_function(DT_SUB)")
