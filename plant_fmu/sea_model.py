"""SEA exoskeleton leg: flexible-joint model driven by motor torque, in CasADi SX.

Planar hip-knee-ankle chain (thigh, shank, foot) hanging from a trunk fixed in
space; each joint is driven through a series spring. The model is the complete
flexible-joint model with constant motor-link inertial coupling (Eq. 31-32 of
Zhang et al., Front. Robot. AI 12:1534040, 2025):

    H(q) ddq + S ddtheta_m + C(q, dq) dq + G(q) = tau_s - f_q(dq)
    S^T ddq  + B ddtheta_m                      = tau_m - tau_s - f_m(dtheta_m)
    H(q) = M_L(q) + M_R(q) + S B^-1 S^T,   tau_s = K (theta_m - q) + D (dtheta_m - dq)

The equations of motion are **derived** symbolically from the kinetic and
potential energy (Lagrange, CasADi gradients and jacobians; :func:`sea_lagrange`);
the H, C, G form above is assembled independently from the link jacobians and
Christoffel symbols (:func:`sea_inertia`, :func:`sea_hcg`) and a test shows both agree.

Geometry and sign convention
----------------------------
Sagittal plane seen from the wearer's right, x forward, y up, hip axis at the
origin; rotations counterclockwise positive. The joint angles follow the clinical
convention of the gait data (Schwartz et al. 2008), flexion positive: ``q_1`` is
the thigh angle from the downward vertical (hip flexion > 0), ``q_2`` the knee
flexion (the shank turns clockwise relative to the thigh, so its relative
rotation is ``-q_2``), ``q_3`` the ankle angle, 0 with the foot at right angles
to the shank (dorsiflexion > 0). With the joint signs ``sigma = (1, -1, 1)``
(:data:`JOINT_SIGN`) the absolute angles are ``phi_i = sigma_1 q_1 + ... + sigma_i q_i``;
thigh and shank point along ``(sin phi, -cos phi)``, the foot along
``(cos phi_3, sin phi_3)``.

Rotor kinetic energy and the coupling S
---------------------------------------
Motor angles are referred to the link side, in the joint's own sign: the rotor
of joint j turns by ``sigma_j N_j theta_m,j`` relative to the link carrying it
(link j-1; the hip motor sits on the fixed trunk). Its absolute angular velocity
is ``Omega_{j-1} + sigma_j N_j dtheta_m,j`` with
``Omega_{j-1} = sigma_1 dq_1 + ... + sigma_{j-1} dq_{j-1}`` (``Omega_0 = 0``), so its
kinetic energy ``J_m,j (Omega_{j-1} + sigma_j N_j dtheta_m,j)^2 / 2`` gives
``B_jj = J_m,j N_j^2``, the strictly upper-triangular
``S_ij = sigma_i sigma_j J_m,j N_j`` for ``i < j``, and the carried rotor inertia
``S B^-1 S^T``. The drive masses ``m_r`` (point masses on the knee and
ankle axes) give ``M_R(q)``. With ``coupling = 0`` the rotor velocity is
``N_j dtheta_m,j`` alone: S = 0 and ``H = M_L + M_R`` (the reduced model).

Drive
-----
The input is the motor torque of Eq. 31, ``tau_cmd``: the torque (link side, through
the gear) that the controller asks each joint's current loop for. The paper's joints
are driven that way ("actively controlled through current loops"): the controller's
torque becomes a current set point, and the servo drive's current loop makes the
motor torque follow it. That loop is modelled as a first-order lag of time constant
``T_c`` (bandwidth ``1 / (2 pi T_c)``), whose state is the motor torque ``tau_m``:

    T_c dtau_m/dt = tau_cmd - tau_m

Nothing closes a loop on the spring torque: the rotor, the spring and the link
respond to ``tau_m`` as the mechanics have them. The controller is what closes the
loop, on the link angle. The drive's friction (motor and gear, the heavy part)
acts on the motor side, ``f_m(dtheta_m)`` referred to the link side; the link side
has its bearings only, ``f_q(dq)``.

State layout (15 states) and signals
------------------------------------
``x = [q (0:3), dq (3:6), theta_m (6:9), dtheta_m (9:12), tau_m (12:15)]``;
input ``tau_cmd`` (3); output ``y = [q, dq, theta_m, dtheta_m, tau_s, tau_m]`` (18).
The output does not depend on ``tau_cmd`` (no direct feedthrough). The mechanical
model alone (motor torque zero) is the case ``tau_cmd = 0``, ``tau_m(0) = 0``: the
drive state then stays exactly zero.

===============  ===================================================  ===========  ========
symbol           meaning                                              unit         equation
===============  ===================================================  ===========  ========
``q``            link angles hip, knee, ankle                         rad          31
``theta_m``      motor angles, referred to the link side              rad          31
``tau_s``        spring torque K (theta_m - q) + D (dtheta_m - dq)    N m          31
``tau_m``        motor torque, link side (the current loop's output)  N m          31
``tau_cmd``      commanded motor torque, link side: u of Eq. 31       N m          31
``M_L``          link inertia matrix                                  kg m^2       32
``M_R``          inertia of the drive masses carried by the links     kg m^2       32
``B``            reflected rotor inertia diag(J_m N^2)                kg m^2       31-32
``S``            coupling, S_ij = sigma_i sigma_j J_m,j N_j, i < j    kg m^2       31-32
``H``            M_L + M_R + S B^-1 S^T                               kg m^2       32
``C``            Coriolis/centrifugal matrix (Christoffel symbols)    kg m^2/s     31
``G``            gravity torque                                       N m          31
``f_q, f_m``     friction b v + tau_c tanh(v / v_s), link / motor     N m          -
``T_c``          current-loop time constant                           s            -
===============  ===================================================  ===========  ========

Integration: fixed substeps ``DT_SUB = 0.25 ms``, ``N_SUBSTEPS = 4`` per 1 ms step,
``tau_cmd`` held (zero-order hold); the current loop's lag exactly, the mechanics
by explicit RK4 (:func:`sea_substep`).
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from fmu_builder.step_rule import SAMPLE_TIME

from .sea_parameters import PARAMETER_NAMES, SeaParameters, parameter_vector

#: RK4 substeps per step of :func:`sea_step`, which is SAMPLE_TIME: the plant is sampled at 1 kHz.
N_SUBSTEPS = 4
#: Fixed internal substep (s).
DT_SUB = SAMPLE_TIME / N_SUBSTEPS

N_JOINTS = 3
#: Drive states per model: the current-loop lag of each joint.
N_DRIVE_STATES = 3
N_STATES = 4 * N_JOINTS + N_DRIVE_STATES
N_PARAMETERS = len(PARAMETER_NAMES)


#: Joint signs sigma: link i turns by sigma_i q_i (counterclockwise) relative to its parent,
#: so that knee flexion, which turns the shank clockwise, is positive like hip flexion.
JOINT_SIGN = (1.0, -1.0, 1.0)


def _absolute(values: ca.SX) -> list[ca.SX]:
    """Absolute link angles (or rates) from joint angles (or rates): cumulative signed sums."""
    out, total = [], ca.SX(0.0)
    for i in range(N_JOINTS):
        total = total + JOINT_SIGN[i] * values[i]
        out.append(total)
    return out


def _names(base: str) -> tuple[str, ...]:
    return tuple(f"{base}_{i}" for i in range(1, N_JOINTS + 1))


STATE_NAMES = _names("q") + _names("dq") + _names("theta_m") + _names("dtheta_m") + _names("tau_m")
STATE_UNITS = ("rad",) * 3 + ("rad/s",) * 3 + ("rad",) * 3 + ("rad/s",) * 3 + ("N.m",) * 3
INPUT_NAMES = _names("tau_cmd")
INPUT_UNITS = ("N.m",) * 3
OUTPUT_NAMES = (_names("q") + _names("dq") + _names("theta_m") + _names("dtheta_m")
                + _names("tau_s") + _names("tau_m"))
OUTPUT_UNITS = STATE_UNITS[:12] + ("N.m",) * 6


# --- symbolic building blocks ---------------------------------------------------------------


class _Params:
    """Named views of the symbolic parameter vector (order of PARAMETER_NAMES)."""

    def __init__(self, p: ca.SX) -> None:
        d = dict(zip(PARAMETER_NAMES, ca.vertsplit(p)))
        self.l1, self.l2 = d["l_1"], d["l_2"]
        self.c = [d["c_1"], d["c_2"], d["c_3"]]
        self.m = [d["m_1"], d["m_2"], d["m_3"]]
        self.I = [d["I_1"], d["I_2"], d["I_3"]]
        self.m_r2, self.m_r3, self.g = d["m_r_2"], d["m_r_3"], d["g"]

        def vec(base: str) -> ca.SX:
            return ca.vertcat(*[d[f"{base}_{i}"] for i in range(1, 4)])

        self.N, self.J_m, self.K, self.D = vec("N"), vec("J_m"), vec("K"), vec("D")
        self.b_q, self.tau_cq, self.b_m, self.tau_cm = vec("b_q"), vec("tau_cq"), vec("b_m"), vec("tau_cm")
        self.v_s, self.T_c = d["v_s"], d["T_c"]
        self.q_0 = vec("q_0")
        self.coupling = d["coupling"]


def _split_state(x: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX, ca.SX]:
    return x[0:3], x[3:6], x[6:9], x[9:12], x[12:15]


def _kinematics(q: ca.SX, P: _Params) -> tuple[ca.SX, ca.SX, list[ca.SX]]:
    """Knee and ankle positions and the three centres of mass (m)."""
    phi1, phi2, phi3 = _absolute(q)
    e1 = ca.vertcat(ca.sin(phi1), -ca.cos(phi1))
    e2 = ca.vertcat(ca.sin(phi2), -ca.cos(phi2))
    # The foot axis is at right angles to the shank when q_3 = 0.
    f3 = ca.vertcat(ca.cos(phi3), ca.sin(phi3))
    knee = P.l1 * e1
    ankle = knee + P.l2 * e2
    com = [P.c[0] * e1, knee + P.c[1] * e2, ankle + P.c[2] * f3]
    return knee, ankle, com


def _carrier_rates(dq: ca.SX) -> list[ca.SX]:
    """Absolute angular velocity of the link carrying each rotor: trunk, thigh, shank."""
    return [ca.SX(0.0)] + _absolute(dq)[:2]


def _kinetic_energy(q: ca.SX, dq: ca.SX, dtheta_m: ca.SX, P: _Params) -> ca.SX:
    """Links, drive masses and rotors (J)."""
    knee, ankle, com = _kinematics(q, P)
    omega = _absolute(dq)
    T = ca.SX(0.0)
    for i in range(3):
        v = ca.jtimes(com[i], q, dq)
        T += 0.5 * P.m[i] * ca.dot(v, v) + 0.5 * P.I[i] * omega[i] ** 2
    v_knee = ca.jtimes(knee, q, dq)
    v_ankle = ca.jtimes(ankle, q, dq)
    T += 0.5 * P.m_r2 * ca.dot(v_knee, v_knee) + 0.5 * P.m_r3 * ca.dot(v_ankle, v_ankle)
    carrier = _carrier_rates(dq)
    for j in range(3):
        rotor_rate = P.coupling * carrier[j] + JOINT_SIGN[j] * P.N[j] * dtheta_m[j]
        T += 0.5 * P.J_m[j] * rotor_rate**2
    return T


def _gravity_energy(q: ca.SX, P: _Params) -> ca.SX:
    knee, ankle, com = _kinematics(q, P)
    height = sum(P.m[i] * com[i][1] for i in range(3)) + P.m_r2 * knee[1] + P.m_r3 * ankle[1]
    return P.g * height


def _spring_energy(q: ca.SX, theta_m: ca.SX, P: _Params) -> ca.SX:
    deflection = theta_m - q
    return 0.5 * ca.dot(P.K * deflection, deflection)


def _friction(v: ca.SX, b: ca.SX, tau_c: ca.SX, v_s: ca.SX) -> ca.SX:
    return b * v + tau_c * ca.tanh(v / v_s)


def _lagrange_terms(x: ca.SX, P: _Params) -> tuple[ca.SX, ca.SX]:
    """Generalized mass matrix M(z) and bias n(z, dz) of d/dt dL/ddz - dL/dz = M ddz + n."""
    q, dq, theta_m, dtheta_m, _ = _split_state(x)
    z, dz = ca.vertcat(q, theta_m), ca.vertcat(dq, dtheta_m)
    L = (_kinetic_energy(q, dq, dtheta_m, P) - _spring_energy(q, theta_m, P)
         - _gravity_energy(q, P))
    dL_ddz = ca.gradient(L, dz)
    M = ca.jacobian(dL_ddz, dz)
    # d/dt dL/ddz = M ddz + (d dL/ddz / dz) dz
    n = ca.mtimes(ca.jacobian(dL_ddz, z), dz) - ca.gradient(L, z)
    return M, n


def _nonconservative_forces(x: ca.SX, P: _Params) -> ca.SX:
    """Generalized forces on (q, theta_m) other than the elastic spring torque."""
    q, dq, theta_m, dtheta_m, tau_m = _split_state(x)
    spring_damping = P.D * (dtheta_m - dq)
    Q_q = spring_damping - _friction(dq, P.b_q, P.tau_cq, P.v_s)
    Q_theta = tau_m - spring_damping - _friction(dtheta_m, P.b_m, P.tau_cm, P.v_s)
    return ca.vertcat(Q_q, Q_theta)


def _drive_rate(x: ca.SX, tau_cmd: ca.SX, P: _Params) -> ca.SX:
    """Time derivative of the current-loop state tau_m: a first-order lag behind tau_cmd."""
    return (tau_cmd - x[12:15]) / P.T_c


def _symbols() -> tuple[ca.SX, ca.SX, ca.SX]:
    return ca.SX.sym("x", N_STATES), ca.SX.sym("tau_cmd", N_JOINTS), ca.SX.sym("p", N_PARAMETERS)


# --- CasADi functions (built once) ----------------------------------------------------------


@functools.lru_cache(maxsize=None)
def sea_dynamics() -> ca.Function:
    """Continuous dynamics ``sea_dynamics(x, tau_cmd, p) -> dx``.

    Accelerations from the Euler-Lagrange equations ``M(z) ddz + n(z, dz) = Q``,
    ``z = (q, theta_m)``, with Q the spring damping, friction and motor torque;
    the drive state follows the current-loop lag.
    """
    x, tau_cmd, p = _symbols()
    P = _Params(p)
    M, n = _lagrange_terms(x, P)
    r = _nonconservative_forces(x, P) - n
    # M = [[H, S], [S^T, B]] with B diagonal: eliminate ddtheta_m (Schur complement) so that
    # only a 3x3 system is solved symbolically; a 6x6 solve costs several times more in C.
    M_qq, M_qt, b_diag = M[0:3, 0:3], M[0:3, 3:6], ca.diag(M[3:6, 3:6])
    coupling_over_b = M_qt / ca.repmat(b_diag.T, 3, 1)  # S B^-1
    ddq = ca.solve(M_qq - ca.mtimes(coupling_over_b, M_qt.T), r[0:3] - ca.mtimes(coupling_over_b, r[3:6]))
    ddtheta_m = (r[3:6] - ca.mtimes(M_qt.T, ddq)) / b_diag
    q, dq, theta_m, dtheta_m, _ = _split_state(x)
    dx = ca.vertcat(dq, ddq, dtheta_m, ddtheta_m, _drive_rate(x, tau_cmd, P))
    return ca.Function("sea_dynamics", [x, tau_cmd, p], [dx], ["x", "tau_cmd", "p"], ["dx"])


@functools.lru_cache(maxsize=None)
def sea_lagrange() -> ca.Function:
    """Euler-Lagrange left-hand side ``sea_lagrange(x, a, p) -> (M, lhs)``.

    ``a = (ddq, ddtheta_m)``; ``M`` the generalized mass matrix (6x6, the Hessian
    of the kinetic energy in ``(dq, dtheta_m)``); ``lhs = d/dt dL/ddz - dL/dz``
    at acceleration ``a``, including the elastic spring torque.
    """
    x, _, p = _symbols()
    a = ca.SX.sym("a", 2 * N_JOINTS)
    M, n = _lagrange_terms(x, _Params(p))
    return ca.Function("sea_lagrange", [x, a, p], [M, ca.mtimes(M, a) + n],
                       ["x", "a", "p"], ["M", "lhs"])


@functools.lru_cache(maxsize=None)
def sea_inertia() -> ca.Function:
    """Assembled inertia ``sea_inertia(q, p) -> (H, M_L, M_R, S, B)`` (Eq. 31-32).

    ``M_L = sum_i m_i Jv_i^T Jv_i + I_i Jw_i^T Jw_i`` over the links' centres of mass,
    ``M_R`` the same for the drive masses, ``B = diag(J_m N^2)``, ``S`` strictly upper
    triangular with ``S_ij = sigma_i sigma_j J_m,j N_j`` (i < j; zero when ``coupling = 0``), and
    ``H = M_L + M_R + S B^-1 S^T``.
    """
    q = ca.SX.sym("q", N_JOINTS)
    p = ca.SX.sym("p", N_PARAMETERS)
    P = _Params(p)
    knee, ankle, com = _kinematics(q, P)
    M_L = ca.SX.zeros(3, 3)
    for i in range(3):
        Jv = ca.jacobian(com[i], q)
        Jw = ca.horzcat(*[ca.SX(JOINT_SIGN[k]) if k <= i else ca.SX(0.0) for k in range(3)])
        M_L += P.m[i] * ca.mtimes(Jv.T, Jv) + P.I[i] * ca.mtimes(Jw.T, Jw)
    J_knee, J_ankle = ca.jacobian(knee, q), ca.jacobian(ankle, q)
    M_R = P.m_r2 * ca.mtimes(J_knee.T, J_knee) + P.m_r3 * ca.mtimes(J_ankle.T, J_ankle)
    B_diag = P.J_m * P.N**2
    S = ca.SX.zeros(3, 3)
    for j in range(3):
        for i in range(j):
            S[i, j] = P.coupling * JOINT_SIGN[i] * JOINT_SIGN[j] * P.J_m[j] * P.N[j]
    H = M_L + M_R + ca.mtimes([S, ca.diag(1.0 / B_diag), S.T])
    return ca.Function("sea_inertia", [q, p], [H, M_L, M_R, S, ca.diag(B_diag)],
                       ["q", "p"], ["H", "M_L", "M_R", "S", "B"])


@functools.lru_cache(maxsize=None)
def sea_hcg() -> ca.Function:
    """Link-side terms ``sea_hcg(q, dq, p) -> (H, C, G)``.

    ``C_ij = sum_k c_ijk dq_k`` with the Christoffel symbols
    ``c_ijk = (dH_ij/dq_k + dH_ik/dq_j - dH_jk/dq_i) / 2`` of the assembled H (so that
    ``dH/dt - 2C`` is skew-symmetric), and ``G = dV_g/dq``.
    """
    q, dq = ca.SX.sym("q", N_JOINTS), ca.SX.sym("dq", N_JOINTS)
    p = ca.SX.sym("p", N_PARAMETERS)
    H = sea_inertia()(q, p)[0]
    dH = [ca.jacobian(H[:, k], q) for k in range(3)]  # dH[k][i, l] = dH_ik / dq_l
    C = ca.SX.zeros(3, 3)
    for i in range(3):
        for j in range(3):
            C[i, j] = sum(0.5 * (dH[j][i, k] + dH[k][i, j] - dH[k][j, i]) * dq[k] for k in range(3))
    G = ca.gradient(_gravity_energy(q, _Params(p)), q)
    return ca.Function("sea_hcg", [q, dq, p], [H, C, G], ["q", "dq", "p"], ["H", "C", "G"])


@functools.lru_cache(maxsize=None)
def sea_inverse_dynamics() -> ca.Function:
    """Spring torque the link side needs: ``sea_inverse_dynamics(q, dq, ddq, ddtheta_m, p) -> tau_s``.

    The link rows of Eq. 31 solved for the spring torque,
    ``tau_s = H(q) ddq + S ddtheta_m + C(q, dq) dq + G(q) + f_q(dq)`` (N m), with the
    link friction ``f_q = b_q dq + tau_cq tanh(dq / v_s)``. It depends on the links, the
    rotors (through H and S) and the link friction only, not on the springs or drives.
    """
    q, dq = ca.SX.sym("q", N_JOINTS), ca.SX.sym("dq", N_JOINTS)
    ddq, ddtheta_m = ca.SX.sym("ddq", N_JOINTS), ca.SX.sym("ddtheta_m", N_JOINTS)
    p = ca.SX.sym("p", N_PARAMETERS)
    P = _Params(p)
    H, C, G = sea_hcg()(q, dq, p)
    S = sea_inertia()(q, p)[3]
    tau_s = (ca.mtimes(H, ddq) + ca.mtimes(S, ddtheta_m) + ca.mtimes(C, dq) + G
             + _friction(dq, P.b_q, P.tau_cq, P.v_s))
    return ca.Function("sea_inverse_dynamics", [q, dq, ddq, ddtheta_m, p], [tau_s],
                       ["q", "dq", "ddq", "ddtheta_m", "p"], ["tau_s"])


@functools.lru_cache(maxsize=None)
def sea_energy() -> ca.Function:
    """Energies ``sea_energy(x, p) -> (kinetic, spring, gravity)`` (J).

    Kinetic: links, drive masses and rotors; gravity: zero at the hip height.
    """
    x, _, p = _symbols()
    P = _Params(p)
    q, dq, theta_m, dtheta_m, _ = _split_state(x)
    return ca.Function(
        "sea_energy", [x, p],
        [_kinetic_energy(q, dq, dtheta_m, P), _spring_energy(q, theta_m, P), _gravity_energy(q, P)],
        ["x", "p"], ["kinetic", "spring", "gravity"],
    )


@functools.lru_cache(maxsize=None)
def sea_substep() -> ca.Function:
    """One substep of ``DT_SUB``: ``sea_substep(x, tau_cmd, p) -> x_next``; see :func:`substep_function`."""
    return substep_function(DT_SUB)


@functools.lru_cache(maxsize=None)
def substep_function(h: float) -> ca.Function:
    """One substep of length ``h`` (s): ``(x, tau_cmd, p) -> x_next``. The plant uses ``h = DT_SUB``
    (:func:`sea_substep`); other lengths let a test measure the integrator's order.

    The current loop is linear and ``tau_cmd`` is held, so the motor torque is known
    exactly over the substep, ``tau_m(s) = tau_cmd + (tau_m(0) - tau_cmd) exp(-s / T_c)``;
    RK4 integrates the 12 mechanical states with that torque at its stage times. The
    drive is thus exact for any T_c > 0 (RK4 on the lag alone would need
    T_c > DT_SUB / 2.79 to stay stable), and the mechanics are fourth order.
    """
    x, tau_cmd, p = _symbols()
    T_c = _Params(p).T_c
    f = sea_dynamics()
    h = float(h)

    def motor_torque(s: float) -> ca.SX:
        return tau_cmd + (x[12:15] - tau_cmd) * ca.exp(-s / T_c)

    def rate(mechanical: ca.SX, s: float) -> ca.SX:
        return f(ca.vertcat(mechanical, motor_torque(s)), tau_cmd, p)[0:12]

    z = x[0:12]
    k1 = rate(z, 0.0)
    k2 = rate(z + 0.5 * h * k1, 0.5 * h)
    k3 = rate(z + 0.5 * h * k2, 0.5 * h)
    k4 = rate(z + h * k3, h)
    x_next = ca.vertcat(z + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4), motor_torque(h))
    return ca.Function("sea_substep", [x, tau_cmd, p], [x_next], ["x", "tau_cmd", "p"], ["x_next"])


@functools.lru_cache(maxsize=None)
def sea_step() -> ca.Function:
    """One 1 ms step, ``N_SUBSTEPS`` RK4 substeps with tau_cmd held: ``sea_step(x, tau_cmd, p) -> x_next``."""
    # MX calls keep one copy of the substep instead of inlining it four times.
    x = ca.MX.sym("x", N_STATES)
    tau_cmd = ca.MX.sym("tau_cmd", N_JOINTS)
    p = ca.MX.sym("p", N_PARAMETERS)
    substep = sea_substep()
    x_next = x
    for _ in range(N_SUBSTEPS):
        x_next = substep(x_next, tau_cmd, p)
    return ca.Function("sea_step", [x, tau_cmd, p], [x_next], ["x", "tau_cmd", "p"], ["x_next"])


@functools.lru_cache(maxsize=None)
def sea_output() -> ca.Function:
    """Measured signals ``sea_output(x, tau_cmd, p) -> y``, y in the order of OUTPUT_NAMES.

    ``y = [q, dq, theta_m, dtheta_m, tau_s, tau_m]``; ``tau_cmd`` is accepted for a
    uniform signature and does not enter y (no direct feedthrough).
    """
    x, tau_cmd, p = _symbols()
    P = _Params(p)
    q, dq, theta_m, dtheta_m, tau_m = _split_state(x)
    tau_s = P.K * (theta_m - q) + P.D * (dtheta_m - dq)
    y = ca.vertcat(q, dq, theta_m, dtheta_m, tau_s, tau_m)
    return ca.Function("sea_output", [x, tau_cmd, p], [y], ["x", "tau_cmd", "p"], ["y"])


@functools.lru_cache(maxsize=None)
def sea_initial_state() -> ca.Function:
    """Initial state ``sea_initial_state(p) -> x0`` at the angles q_0 of p.

    Links and motors at rest; the springs hold gravity, ``K (theta_m - q_0) = G(q_0)``;
    the drive state holds the spring, ``tau_m = G(q_0)``. The leg stays at rest if the
    first ``tau_cmd`` is the gravity torque ``G(q_0)``; any other command starts it moving.
    """
    p = ca.SX.sym("p", N_PARAMETERS)
    P = _Params(p)
    G0 = _gravity_torque(P.q_0, P)
    zeros = ca.SX.zeros(N_JOINTS)
    x0 = ca.vertcat(P.q_0, zeros, P.q_0 + G0 / P.K, zeros, G0)
    return ca.Function("sea_initial_state", [p], [x0], ["p"], ["x0"])


def _gravity_torque(q_value: ca.SX, P: _Params) -> ca.SX:
    """G at an expression q_value (the gradient needs a pure symbol, so substitute)."""
    q = ca.SX.sym("q", N_JOINTS)
    G = ca.gradient(_gravity_energy(q, P), q)
    return ca.substitute(G, q, q_value)


@functools.lru_cache(maxsize=None)
def _step_jacobians() -> ca.Function:
    x = ca.MX.sym("x", N_STATES)
    tau_cmd = ca.MX.sym("tau_cmd", N_JOINTS)
    p = ca.MX.sym("p", N_PARAMETERS)
    x_next = sea_step()(x, tau_cmd, p)
    return ca.Function("sea_step_jacobians", [x, tau_cmd, p],
                       [ca.jacobian(x_next, x), ca.jacobian(x_next, tau_cmd)],
                       ["x", "tau_cmd", "p"], ["A", "B"])


# --- numeric helpers ------------------------------------------------------------------------


def _as_p(p: np.ndarray | SeaParameters) -> np.ndarray:
    if isinstance(p, SeaParameters):
        return parameter_vector(p)
    p = np.asarray(p, dtype=float).ravel()
    if p.size != N_PARAMETERS:
        raise ValueError(f"p has {p.size} entries: expected {N_PARAMETERS} (PARAMETER_NAMES)")
    return p


def linearize(x_op, u_op, p) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Discrete-time linearization of the 1 ms step at an operating point.

    ``x(k+1) - x_next_op ~= A (x(k) - x_op) + B (tau_cmd(k) - u_op)``, ``q(k) = C x(k)``.

    Parameters
    ----------
    x_op : array_like, shape (15,)
        Operating state (layout of :data:`STATE_NAMES`).
    u_op : array_like, shape (3,)
        Operating command tau_cmd (N m).
    p : array_like or SeaParameters
        Parameter vector (:func:`parameter_vector`) or the set itself.

    Returns
    -------
    A : (15, 15), B : (15, 3), C : (3, 15) numpy.ndarray
        Jacobians of :func:`sea_step` (CasADi AD) and the map from x to q.
        The operating point need not be an equilibrium (then A, B describe the
        deviation from the nominal trajectory over one step). At zero velocity the
        smoothed Coulomb friction linearizes to a viscous term ``tau_c / v_s``.
    """
    x_op = np.asarray(x_op, dtype=float).ravel()
    u_op = np.asarray(u_op, dtype=float).ravel()
    if x_op.size != N_STATES or u_op.size != N_JOINTS:
        raise ValueError(f"x_op, u_op have {x_op.size}, {u_op.size} entries: "
                         f"expected {N_STATES}, {N_JOINTS}")
    A, B = _step_jacobians()(x_op, u_op, _as_p(p))
    C = np.zeros((N_JOINTS, N_STATES))
    C[:, 0:N_JOINTS] = np.eye(N_JOINTS)
    return np.array(A), np.array(B), C


@functools.lru_cache(maxsize=16)
def _simulator(n: int) -> ca.Function:
    return sea_step().mapaccum("sea_simulate", n)


def simulate(x0, tau_cmd, p) -> np.ndarray:
    """States over ``n`` steps of :func:`sea_step` with ``tau_cmd[k]`` held in step k.

    Parameters
    ----------
    x0 : array_like, shape (15,)
    tau_cmd : array_like, shape (n, 3)
        Command per 1 ms step (N m).
    p : array_like or SeaParameters

    Returns
    -------
    numpy.ndarray, shape (n + 1, 15)
        ``x(0), ..., x(n)``.
    """
    tau_cmd = np.atleast_2d(np.asarray(tau_cmd, dtype=float))
    n = tau_cmd.shape[0]
    p = _as_p(p)
    states = _simulator(n)(np.asarray(x0, dtype=float), tau_cmd.T, np.tile(p[:, None], (1, n)))
    return np.vstack([np.asarray(x0, dtype=float).ravel(), np.array(states).T])
