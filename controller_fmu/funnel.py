"""Prescribed-performance funnel and the sliding variables built on it.

The tracking error ``e(k) = y_d(k) - y(k)`` is to stay inside the funnel
``-chi_lower * rho_k < e(k) < chi_upper * rho_k``. This module holds the funnel
parameters and the symbolic (CasADi SX) pieces every PPC law shares: the funnel
itself, the error ratio ``theta``, the transformed error, the sliding variable,
the reaching law and the desired next error ``E*(k+1)``.

Equation numbers are those of Zhang et al., Front. Robot. AI 12:1534040 (2025).

===============  =============================================  =========  ========
symbol           meaning                                        unit       equation
===============  =============================================  =========  ========
``rho``          funnel width rho_k                             of e       5
``kappa``        funnel rate per sample, (0, 1): the share of   -          5-7
                 the way to rho_inf (and to chi = 1) per sample
``rho_0``        initial width rho_0                            of e       5
``rho_inf``      final width rho_inf                            of e       5
``chi_upper``    upper bound factor chi_upper_k, upper bound    -          6
                 chi_upper_k rho_k; starts at chi_upper_0
``chi_lower``    lower bound factor chi_lower_k, lower bound    -          7
                 -chi_lower_k rho_k; starts at chi_lower_0
``theta``        error ratio (chi_lower rho + e)/(chi_upper rho - e)  -    16
``s``            sliding variable theta - 1                     -          15
``tau_e``        transformed error (1/b) ln(a theta)            -          12-13
``a, b``         shape constants of Eq. 12 (a = 1, b = 2:       -          12-13
                 Nguyen et al. 2017)
``q``            reaching-law rate                              1/s        17-18
``T``            sample time                                    s          17-18
``Lambda_s``     switching gain of the reaching law, = q*T      -          18
``Theta``        desired theta(k+1)                             -          22-23
``E_star``       desired next error E*(k+1)                     of e       22-23
===============  =============================================  =========  ========

The equations as printed
------------------------
* Eq. 5-7, one rate ``kappa`` for all three: ``rho_{k+1} = kappa rho_inf + (1 - kappa) rho_k``,
  ``chi_upper_{k+1} = kappa + (1 - kappa) chi_upper_k``, the same for ``chi_lower``; so
  ``rho_k = rho_inf + (rho_0 - rho_inf)(1 - kappa)^k`` and both factors tend to 1 (a
  lopsided funnel at the start becomes symmetric). They are evaluated by the recursion, so
  that no power of k is needed on a target that runs for hours.
* Eq. 12-13: ``Theta(tau) = (chi_upper e^{b tau} - chi_lower a) / (e^{b tau} + a)`` has the
  inverse ``tau = (1/b) ln(a theta)`` with theta of Eq. 16.
* Eq. 15-16: ``s(k) = theta(k) - 1``, ``theta = (chi_lower rho + e)/(chi_upper rho - e)``.
* Eq. 17-18: ``s(k+1) = (1 - qT) s(k) - Lambda_s sign(s(k))`` with ``Lambda_s = qT``, so the
  desired ratio is ``Theta = (1 - qT) theta(k) + qT - Lambda_s sign(s(k))``, positive for
  every positive theta(k): the target never leaves the funnel.
* Eq. 22-23 solved for the error: ``E*(k+1) = (chi_upper_{k+1} Theta - chi_lower_{k+1})
  rho_{k+1} / (Theta + 1)``, inside the funnel of k+1 for every ``Theta > 0``.

Outside the funnel (``theta <= 0`` or a zero denominator, possible under model
error or with a zero-width funnel) the ratio is undefined. The defined
behaviour is: ``theta`` is taken as 1 (the sliding surface), so the law aims at
the funnel's centre line ``E* = rho_{k+1} (chi_upper - chi_lower) / 2``, and
the diagnostic ``outside_funnel`` is 1 when the funnel has positive width.
With ``rho = 0`` this gives ``E* = 0``: the one-step-ahead (OSAC) target, with
no division by zero.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import casadi as ca

from fmu_builder.spec import ParameterCheck

#: The funnel's parameters, as the controller FMUs name them.
FUNNEL_PARAMETERS = ("kappa", "rho_0", "rho_inf", "chi_upper_0", "chi_lower_0")


@dataclass(frozen=True)
class FunnelParameters:
    """Prescribed performance funnel of Eq. 5-7.

    Attributes
    ----------
    kappa : float
        Rate of Eq. 5-7 per sample, in (0, 1): each sample moves rho the share kappa of
        the way to rho_inf, and each bound factor the share kappa of the way to 1.
    rho_0 : float
        Initial width rho_0, in the unit of the tracking error; >= rho_inf.
    rho_inf : float
        Final width rho_inf, in the unit of the tracking error; >= 0.
        ``rho_0 = rho_inf = 0`` gives the zero-width funnel, i.e. OSAC.
    chi_upper_0 : float
        Initial upper bound factor (> 0): the upper bound is ``chi_upper_k * rho_k``.
    chi_lower_0 : float
        Initial lower bound factor (> 0): the lower bound is ``-chi_lower_k * rho_k``.
    """

    kappa: float = 0.05
    rho_0: float = 10.0
    rho_inf: float = 0.5
    chi_upper_0: float = 2.0
    chi_lower_0: float = 1.0

    def __post_init__(self) -> None:
        _require_finite(self, FUNNEL_PARAMETERS)
        parameter_check().raise_errors({name: getattr(self, name) for name in FUNNEL_PARAMETERS})


@functools.cache
def parameter_check() -> ParameterCheck:
    """The funnel's conditions on :data:`FUNNEL_PARAMETERS`, part of the SISO controller FMU's check."""
    return ParameterCheck.of("funnel_check", FUNNEL_PARAMETERS, (
        (lambda P: ca.logic_or(P["kappa"] <= 0, P["kappa"] >= 1), "kappa: expected 0 < kappa < 1"),
        (lambda P: P["rho_inf"] < 0, "rho_inf: expected rho_inf >= 0"),
        (lambda P: P["rho_0"] < P["rho_inf"], "rho_0: expected rho_0 >= rho_inf"),
        (lambda P: P["chi_upper_0"] <= 0, "chi_upper_0: expected chi_upper_0 > 0"),
        (lambda P: P["chi_lower_0"] <= 0, "chi_lower_0: expected chi_lower_0 > 0"),
    ))


def _require_finite(obj: object, names: tuple[str, ...]) -> None:
    """Raise ValueError naming the first field of ``obj`` that is not a finite number."""
    for name in names:
        value = getattr(obj, name)
        if not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"{name} = {value!r}: expected a finite number")


def next_funnel(rho, chi_upper, chi_lower, kappa, rho_inf):
    """The funnel of the next sample, Eq. 5-7.

    Parameters
    ----------
    rho, chi_upper, chi_lower : casadi.SX or float
        The funnel at k: width rho_k (unit of e) and bound factors (-).
    kappa, rho_inf : casadi.SX or float
        Rate per sample (-) and final width (unit of e).

    Returns
    -------
    rho_{k+1}, chi_upper_{k+1}, chi_lower_{k+1}
        ``kappa rho_inf + (1 - kappa) rho_k`` and ``kappa + (1 - kappa) chi_k``.
    """
    return (kappa * rho_inf + (1.0 - kappa) * rho,
            kappa + (1.0 - kappa) * chi_upper,
            kappa + (1.0 - kappa) * chi_lower)


def error_ratio(e, rho, chi_upper, chi_lower):
    """Error ratio theta of Eq. 15 and whether it is defined.

    Returns
    -------
    theta : casadi.SX
        ``(chi_lower rho + e) / (chi_upper rho - e)`` when e is strictly inside
        the funnel, else 1 (the defined fallback, see the module docstring).
    inside : casadi.SX
        1 when ``-chi_lower rho < e < chi_upper rho``, else 0.
    """
    numerator = chi_lower * rho + e
    denominator = chi_upper * rho - e
    inside = ca.logic_and(numerator > 0, denominator > 0)
    # The safe denominator keeps the unused branch finite: CasADi evaluates both.
    safe_denominator = ca.if_else(inside, denominator, 1.0)
    theta = ca.if_else(inside, numerator / safe_denominator, 1.0)
    return theta, inside


def transformed_error(theta, a, b):
    """Transformed error of Eq. 13, ``tau = (1/b) ln(a theta)``, for theta > 0.

    With a = 1, b = 2 and symmetric bounds this is Nguyen et al.'s
    ``0.5 ln((1 + e/rho) / (1 - e/rho)) = artanh(e/rho)``.
    """
    return ca.log(a * theta) / b


def ratio_of_transformed_error(tau, a, b):
    """The error ratio theta whose transformed error (Eq. 13) is ``tau``: ``e^{b tau} / a``."""
    return ca.exp(b * tau) / a


def reaching_law(s, qT):
    """Discrete exponential reaching law of Eq. 17-18 with Lambda_s = qT.

    Returns the desired ``s(k+1) = (1 - qT) s(k) - qT sign(s(k))``.
    """
    return (1.0 - qT) * s - qT * ca.sign(s)


def desired_next_error(Theta, rho_next, chi_upper, chi_lower):
    """Desired next error E*(k+1) of Eq. 22 from the desired ratio Theta > 0."""
    return (chi_upper * Theta - chi_lower) * rho_next / (Theta + 1.0)

