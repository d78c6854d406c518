"""Joint-angle reference of Example 3: scaled normative gait, periodic, started from rest.

Example 3 of Zhang et al., Front. Robot. AI 12:1534040 (2025) tracks "scaled
versions of gait cycle joint angles" at T = 1 ms. The angles used here are the
mean sagittal-plane hip, knee and ankle angles of typically developing children
walking at their free speed,

    Schwartz MH, Rozumalski A, Trost JP (2008). The effect of walking speed on
    the gait of typically developing children. J Biomech 41(8):1639-1650,

shipped as ``plant_fmu/data/gait_schwartz2008_free.csv`` (percent of the gait
cycle 0, 2, ..., 100; degrees; flexion positive for hip and knee, dorsiflexion
positive for the ankle; its header carries the citation). The subjects are
children; the table serves as the normative shape of the gait, which the
reference scales in amplitude and time. Joint order everywhere: 1 hip,
2 knee, 3 ankle.

===============  ===========================================================  =========
symbol           meaning                                                      unit
===============  ===========================================================  =========
``phi``          gait phase, ``t / period`` wrapped to [0, 1)                 -
``n``            number of harmonics of the fit (``harmonics``)               -
``c_0``          mean angle of each joint                                     rad
``a_k, b_k``     cosine and sine coefficients of harmonic k = 1..n            rad
``g``            fitted gait angles, ``c_0 + sum a_k cos 2 pi k phi +``       rad
                 ``b_k sin 2 pi k phi``
``scale``        amplitude scale of the gait angles (about zero)              -
``period``       gait cycle duration                                          s
``q_f``          periodic reference, ``scale * g(phi(t))``                    rad
``ramp_time``    duration of the start-up blend                               s
``sigma``        normalised ramp time, ``t / ramp_time``                      -
``w``            blend weight, quintic smoothstep of sigma                    -
``q_ref``        reference joint angles (and ``dq_ref``, ``ddq_ref``)         rad
===============  ===========================================================  =========

Periodicity of the data
-----------------------
The 100 % row does **not** repeat the 0 % row: it differs by -0.37, -0.18 and
-0.22 deg (hip, knee, ankle), because a mean over many strides need not close
exactly. Phases 0 and 1 are the same point of a periodic fit, so the two rows
are merged into one sample at phi = 0, their mean; the fit then sees 50
distinct, equally spaced phases, none counted twice. (Weighted least squares
with half weight on each of the two rows gives the same fit.) Residuals are
still reported against all 51 rows of the file.

Fit
---
Least squares on the 50 phases, with ``n <= 24`` harmonics (2n + 1 unknowns
for 50 samples; at n = 25 the sine column vanishes on the grid). The default
``n = 7`` is the smallest n whose RMS residual against the file is below
0.5 deg for every joint (:func:`select_harmonics`); measured RMS residuals at
n = 7: hip 0.046, knee 0.081, ankle 0.247 deg (n = 6 leaves the ankle at
0.57 deg). The time derivatives of order m are analytic,
``d^m/dt^m cos(omega_k t) = omega_k^m cos(omega_k t + m pi / 2)`` with
``omega_k = 2 pi k / period``.

Scaling
-------
``q_f(t) = scale * g(t / period)``: the whole angle is scaled about zero (the
anatomical neutral of each joint), so ``scale = 0.5`` halves every angle,
its mean included. Time is scaled by ``period`` only.

Start-up from rest
------------------
At t = 0 the exoskeleton is at rest, so the reference holds ``q_f(0)`` and
blends into the periodic trajectory:

    q_ref(t) = q_f(0) + w(t) (q_f(t) - q_f(0)),
    w(t) = S(t / ramp_time),  S(sigma) = 10 sigma^3 - 15 sigma^4 + 6 sigma^5,

with ``w = 0`` for ``t <= 0`` and ``w = 1`` for ``t >= ramp_time``. With
``D = q_f(t) - q_f(0)`` and ``w^(m) = S^(m)(sigma) / ramp_time^m``, the
product rule gives

    dq_ref   = w' D + w dq_f,
    ddq_ref  = w'' D + 2 w' dq_f + w ddq_f,
    dddq_ref = w''' D + 3 w'' dq_f + 3 w' ddq_f + w dddq_f.

S, S', S'' are 0 at sigma = 0 and (1, 0, 0) at sigma = 1, so ``dq_ref`` and
``ddq_ref`` are 0 at t = 0 and the reference is C2 everywhere. ``S'''(0) = 60``
but ``D(0) = 0``, so the jerk is also 0 at t = 0; at ``ramp_time`` the jerk
jumps by ``60 D(ramp_time) / ramp_time^3``, which is zero when ``ramp_time``
is a whole number of periods (as with the defaults). ``ramp_time = 0``
switches the blend off: the periodic trajectory from t = 0 (not at rest).

The reference is evaluated twice from the same coefficients: with numpy
as one CasADi SX ``Function`` (:func:`gait_reference_function`), which the
FMU compiles and :func:`evaluate` and :func:`evaluate_jerk` call from Python.
"""

from __future__ import annotations

import csv
import functools
import io
import math
import numbers
from dataclasses import dataclass
from importlib import resources

import casadi as ca
import numpy as np

from fmu_builder.spec import ParameterCheck
from fmu_builder.step_rule import SAMPLE_TIME

PARAMETER_NAMES = ("scale", "period", "ramp_time")
#: The parameters of the GaitReference FMU, in slot order: those of the reference, then its sample time T.
FMU_PARAMETERS = PARAMETER_NAMES + ("T",)
DATA_FILE = "gait_schwartz2008_free.csv"
MAX_HARMONICS = 24
RESIDUAL_BOUND_DEG = 0.5
DEFAULT_HARMONICS = 7  # = select_harmonics(RESIDUAL_BOUND_DEG), checked by a test

_COLUMNS = ("hip_mean_deg", "knee_mean_deg", "ankle_mean_deg")


@dataclass(frozen=True)
class GaitParameters:
    """Parameters of the gait reference.

    Attributes
    ----------
    scale : float
        Amplitude scale (-) of the gait angles, about zero: ``q_f = scale * g``.
        Any finite value; 1 is the normative gait. The paper scales the gait
        (Example 3) but the factor was not available: 1.0 is ASSUMED.
    period : float
        Gait cycle (stride) duration (s), > 0. ASSUMED 1.2 s, the order of an
        adult stride at comfortable speed (about 100 steps/min); the data are
        phase-normalised, so any period may be chosen.
    harmonics : int
        Number of harmonics n of the Fourier fit (-), 1 <= n <= 24. Fixed when
        a CasADi ``Function`` is built. Default 7, the smallest n whose RMS fit
        residual is below 0.5 deg for every joint (see the module docstring).
    ramp_time : float
        Duration (s) of the start-up blend from rest, >= 0 (0: no blend).
        Default 1.2 s, one gait period (ASSUMED): with the other defaults the
        peak rates and accelerations during the blend stay below those of the
        periodic gait (``test_the_blend_is_gentler_than_the_gait``), and a whole number of periods keeps the jerk
        continuous at its end too.

    ``period``, ``ramp_time`` and ``T`` are checked by the FMU's own :func:`parameter_check`.
    """

    scale: float = 1.0
    period: float = 1.2
    harmonics: int = DEFAULT_HARMONICS
    ramp_time: float = 1.2

    def __post_init__(self) -> None:
        for name in ("scale", "period", "ramp_time"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
                raise ValueError(f"{name} = {value!r}: expected a finite number")
            object.__setattr__(self, name, float(value))
        parameter_check().raise_errors({"scale": self.scale, "period": self.period, "ramp_time": self.ramp_time,
                                        "T": SAMPLE_TIME})
        h = self.harmonics
        if isinstance(h, bool) or not isinstance(h, numbers.Integral) or not 1 <= h <= MAX_HARMONICS:
            raise ValueError(
                f"harmonics = {h!r}: expected an integer with 1 <= harmonics <= {MAX_HARMONICS}"
            )
        object.__setattr__(self, "harmonics", int(h))


@functools.cache
def parameter_check() -> ParameterCheck:
    """The conditions on the GaitReference FMU's parameters (:data:`FMU_PARAMETERS`), which
    :class:`GaitParameters` checks too."""
    return ParameterCheck.of("gait_check", FMU_PARAMETERS, (
        (lambda P: P["period"] <= 0, "period: expected period > 0 (s)"),
        (lambda P: P["ramp_time"] < 0, "ramp_time: expected ramp_time >= 0 (s)"),
        (lambda P: P["T"] <= 0, "T: expected T > 0 (s)"),
    ))


def parameter_vector(params: GaitParameters) -> np.ndarray:
    """The numeric ``p`` of :func:`gait_reference_function`: ``[scale, period, ramp_time]``."""
    return np.array([params.scale, params.period, params.ramp_time])


@dataclass(frozen=True)
class GaitTable:
    """The rows of the data file, as read.

    Attributes
    ----------
    percent : numpy.ndarray
        Percent of the gait cycle (%), shape (rows,).
    angles_deg : numpy.ndarray
        Mean hip, knee, ankle angles (deg), shape (rows, 3).
    header : str
        The file's comment lines (the citation).
    """

    percent: np.ndarray
    angles_deg: np.ndarray
    header: str


@functools.lru_cache(maxsize=1)
def load_gait_table() -> GaitTable:
    """Read the packaged Schwartz et al. (2008) free-speed table."""
    text = resources.files("plant_fmu").joinpath("data", DATA_FILE).read_text(encoding="utf-8")
    header = "\n".join(line for line in text.splitlines() if line.startswith("#"))
    body = "\n".join(line for line in text.splitlines() if line and not line.startswith("#"))
    rows = list(csv.DictReader(io.StringIO(body)))
    percent = np.array([float(r["percent"]) for r in rows])
    angles = np.array([[float(r[c]) for c in _COLUMNS] for r in rows])
    for a in (percent, angles):
        a.setflags(write=False)
    return GaitTable(percent, angles, header)


def _periodic_samples(table: GaitTable) -> tuple[np.ndarray, np.ndarray]:
    """Distinct phases in [0, 1) and their angles (deg), the 0 % and 100 % rows merged."""
    phase = table.percent / 100.0
    angles = table.angles_deg
    if phase[0] != 0.0 or phase[-1] != 1.0:
        raise ValueError("gait table: expected rows from 0 % to 100 % of the cycle")
    # Phases 0 and 1 coincide on a periodic curve: one sample, their mean.
    merged = angles[:-1].copy()
    merged[0] = 0.5 * (angles[0] + angles[-1])
    return phase[:-1], merged


def _design_matrix(phase: np.ndarray, harmonics: int) -> np.ndarray:
    """Columns [1, cos 2 pi phi, sin 2 pi phi, ..., cos 2 pi n phi, sin 2 pi n phi]."""
    theta = 2.0 * np.pi * np.outer(phase, np.arange(1, harmonics + 1))
    columns = np.empty((phase.size, 2 * harmonics + 1))
    columns[:, 0] = 1.0
    columns[:, 1::2] = np.cos(theta)
    columns[:, 2::2] = np.sin(theta)
    return columns


@dataclass(frozen=True)
class FourierFit:
    """Fourier coefficients of the gait angles, in rad, for an unscaled curve g(phi).

    Attributes
    ----------
    c0 : numpy.ndarray
        Mean angle per joint (rad), shape (3,).
    a, b : numpy.ndarray
        Cosine and sine coefficients (rad), shape (n, 3); row k-1 is harmonic k.
    """

    c0: np.ndarray
    a: np.ndarray
    b: np.ndarray

    @property
    def harmonics(self) -> int:
        """Number of harmonics n."""
        return self.a.shape[0]

    @property
    def value_at_zero(self) -> np.ndarray:
        """g(0) = c_0 + sum a_k (rad), shape (3,)."""
        return self.c0 + self.a.sum(axis=0)


@functools.lru_cache(maxsize=None)
def fourier_fit(harmonics: int = DEFAULT_HARMONICS) -> FourierFit:
    """Least-squares periodic fit of the gait table with ``harmonics`` harmonics.

    Parameters
    ----------
    harmonics : int
        Number of harmonics n, 1 <= n <= 24.

    Returns
    -------
    FourierFit
        Coefficients in rad (the table is converted from degrees).
    """
    harmonics = GaitParameters(harmonics=harmonics).harmonics
    phase, angles_deg = _periodic_samples(load_gait_table())
    coeffs, *_ = np.linalg.lstsq(_design_matrix(phase, harmonics), np.deg2rad(angles_deg), rcond=None)
    c0, a, b = coeffs[0], coeffs[1::2], coeffs[2::2]
    for v in (c0, a, b):
        v.setflags(write=False)
    return FourierFit(c0, a, b)


def fit_residual_rms_deg(harmonics: int) -> np.ndarray:
    """RMS of (fit - table) over all rows of the file, per joint (deg), shape (3,)."""
    table = load_gait_table()
    fit = fourier_fit(harmonics)
    coefficients = np.vstack([fit.c0, np.column_stack([fit.a, fit.b]).reshape(-1, 3)])
    fitted = np.rad2deg(_design_matrix(table.percent / 100.0, harmonics) @ coefficients)
    return np.sqrt(np.mean((fitted - table.angles_deg) ** 2, axis=0))


def select_harmonics(bound_deg: float = RESIDUAL_BOUND_DEG) -> int:
    """Smallest n whose RMS fit residual is below ``bound_deg`` for every joint.

    Raises
    ------
    ValueError
        If no n <= 24 meets the bound.
    """
    for n in range(1, MAX_HARMONICS + 1):
        if np.all(fit_residual_rms_deg(n) < bound_deg):
            return n
    raise ValueError(f"bound_deg = {bound_deg!r}: no harmonics <= {MAX_HARMONICS} reaches it")


def evaluate(params: GaitParameters, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reference angles, rates and accelerations, from :func:`gait_reference_function`.

    Parameters
    ----------
    params : GaitParameters
        Scale, period, harmonics and ramp time.
    t : array_like
        Times (s), scalar or shape (N,); before 0 the reference holds q_f(0).

    Returns
    -------
    q, dq, ddq : numpy.ndarray
        q_ref (rad), dq_ref (rad/s), ddq_ref (rad/s^2), each shape (N, 3),
        columns hip, knee, ankle.
    """
    return _evaluate_all(params, t)[:3]


def evaluate_jerk(params: GaitParameters, t) -> np.ndarray:
    """Third derivative dddq_ref (rad/s^3), shape (N, 3), from :func:`gait_reference_function`."""
    return _evaluate_all(params, t)[3]


def _evaluate_all(params: GaitParameters, t) -> tuple[np.ndarray, ...]:
    t = np.atleast_1d(np.asarray(t, dtype=float))
    if t.ndim != 1:
        raise ValueError(f"t: expected a scalar or a 1-D array, got shape {t.shape}")
    batch = gait_reference_function(params).map(t.size)
    outputs = batch(t[None, :], parameter_vector(params))
    return tuple(np.asarray(v).T for v in outputs)


def _series_sx(fit: FourierFit, t, period, order: int):
    """Time derivative of order 0..3 of the unscaled periodic curve g(t / period), one time (SX).

    The phase is wrapped to [0, 1) so that the argument of cos stays small on runs of hours.
    """
    cycles = t / period
    phase = cycles - ca.floor(cycles)
    out = ca.DM(fit.c0) if order == 0 else ca.DM.zeros(3)
    for k in range(1, fit.harmonics + 1):
        theta = 2.0 * np.pi * k * phase
        omega = 2.0 * np.pi * k / period
        c, s = ca.cos(theta), ca.sin(theta)
        a, b = ca.DM(fit.a[k - 1]), ca.DM(fit.b[k - 1])
        if order == 0:
            out = out + c * a + s * b
        elif order == 1:
            out = out + omega * (-s * a + c * b)
        elif order == 2:
            out = out - omega**2 * (c * a + s * b)
        else:
            out = out + omega**3 * (s * a - c * b)
    return out


@functools.lru_cache(maxsize=None)
def gait_reference_function(params: GaitParameters = GaitParameters()) -> ca.Function:
    """CasADi SX reference ``gait(t, p) -> (q_ref, dq_ref, ddq_ref, dddq_ref)``, the one implementation.

    Parameters
    ----------
    params : GaitParameters
        Only its structure is used: ``harmonics`` fixes the Fourier
        coefficients baked into the function as constants. Scale, period and
        ramp time are inputs, ``p = [scale, period, ramp_time]``
        (:func:`parameter_vector`), so an FMU can expose them as parameters.

    Returns
    -------
    casadi.Function
        Inputs ``t`` (s, scalar) and ``p`` (3); outputs ``q_ref`` (rad),
        ``dq_ref`` (rad/s), ``ddq_ref`` (rad/s^2), ``dddq_ref`` (rad/s^3),
        each 3 x 1 (hip, knee, ankle). ``p`` is not validated inside: check it with
        :class:`GaitParameters` before use (period > 0, ramp_time >= 0).
    """
    fit = fourier_fit(params.harmonics)
    t = ca.SX.sym("t")
    p = ca.SX.sym("p", len(PARAMETER_NAMES))
    scale, period, ramp_time = ca.vertsplit(p)
    q_f = [scale * _series_sx(fit, t, period, m) for m in range(4)]
    q_f0 = scale * ca.DM(fit.value_at_zero)
    D = q_f[0] - q_f0

    has_ramp = ramp_time > 0.0
    # The safe divisor keeps the unused branch finite: CasADi evaluates both.
    sigma = t / ca.if_else(has_ramp, ramp_time, 1.0)
    ramping = ca.logic_and(has_ramp, ca.logic_and(sigma > 0.0, sigma < 1.0))
    done = ca.if_else(has_ramp, sigma >= 1.0, t >= 0.0)
    inv_r = 1.0 / ca.if_else(has_ramp, ramp_time, 1.0)
    w = ca.if_else(done, 1.0, ca.if_else(ramping, sigma**3 * (10.0 - 15.0 * sigma + 6.0 * sigma**2), 0.0))
    dw = ca.if_else(ramping, 30.0 * sigma**2 * (1.0 - sigma) ** 2 * inv_r, 0.0)
    ddw = ca.if_else(ramping, 60.0 * sigma * (1.0 - sigma) * (1.0 - 2.0 * sigma) * inv_r**2, 0.0)
    dddw = ca.if_else(ramping, 60.0 * (1.0 - 6.0 * sigma + 6.0 * sigma**2) * inv_r**3, 0.0)

    q = q_f0 + w * D
    dq = dw * D + w * q_f[1]
    ddq = ddw * D + 2.0 * dw * q_f[1] + w * q_f[2]
    dddq = dddw * D + 3.0 * ddw * q_f[1] + 3.0 * dw * q_f[2] + w * q_f[3]
    return ca.Function(
        "gait", [t, p], [q, dq, ddq, dddq], ["t", "p"], ["q_ref", "dq_ref", "ddq_ref", "dddq_ref"]
    )
