"""An independent numpy reading of the prescribed-performance funnel and its desired next error.

Written from Zhang et al., Front. Robot. AI 12:1534040 (2025), not from ``controller_fmu.funnel``, so that the
laws' one-step property and their E* can be checked against something other than the laws' own diagnostics:

* Eq. 5-7 solved in closed form (the laws use the recursion):
  ``rho_k = rho_inf + (rho_0 - rho_inf)(1 - kappa)^k`` and ``chi_k = 1 + (chi_0 - 1)(1 - kappa)^k`` for both the
  upper and the lower factor; the funnel is ``-chi_lower_k rho_k < e(k) < chi_upper_k rho_k`` (Eq. 3).
* Eq. 16: ``theta(k) = (chi_lower_k rho_k + e(k)) / (chi_upper_k rho_k - e(k))``; Eq. 15: ``s(k) = theta(k) - 1``.
* Eq. 17-18, with ``Lambda_s = qT``: ``Theta = (1 - qT) theta(k) + qT - Lambda_s sign(s(k))``, the desired theta(k+1).
* Eq. 22-23 solved for the error, on the funnel of k+1:
  ``E*(k+1) = (chi_upper_{k+1} Theta - chi_lower_{k+1}) rho_{k+1} / (Theta + 1)``.
* Nguyen et al. (2017) as the project reads it: the sliding variable is Eq. 13's ``(1/b) ln(a theta)``, the same
  reaching law on it, and Theta its inverse ``e^{b s(k+1)} / a``.

Every function takes numpy arrays and broadcasts, so a joint axis (Example 3) works as a SISO scalar does.
"""

from __future__ import annotations

import numpy as np

from controller_fmu.siso_laws import Law


def funnel_closed_form(kappa, rho_0, rho_inf, chi_upper_0, chi_lower_0, k):
    """(rho_k, chi_upper_k, chi_lower_k) of Eq. 5-7 at sample(s) ``k``, in closed form."""
    decay = (1.0 - np.asarray(kappa, dtype=float)) ** np.asarray(k)
    return (rho_inf + (np.asarray(rho_0, dtype=float) - rho_inf) * decay,
            1.0 + (np.asarray(chi_upper_0, dtype=float) - 1.0) * decay,
            1.0 + (np.asarray(chi_lower_0, dtype=float) - 1.0) * decay)


def error_ratio(e, rho, chi_upper, chi_lower):
    """theta(k) of Eq. 16; the caller's errors must lie strictly inside the funnel (theta > 0)."""
    numerator, denominator = chi_lower * rho + e, chi_upper * rho - e
    assert np.all((numerator > 0) & (denominator > 0)), "the reference covers errors inside the funnel only"
    return numerator / denominator


def desired_ratio(theta, qT, nguyen=False, a=1.0, b=2.0):
    """Theta, the desired theta(k+1), by the reaching law of Eq. 17-18 (Lambda_s = qT) on s = theta - 1, or on
    Nguyen's s = (1/b) ln(a theta) with ``nguyen``."""
    if nguyen:
        s = np.log(a * theta) / b
        return np.exp(b * ((1.0 - qT) * s - qT * np.sign(s))) / a
    return (1.0 - qT) * theta + qT - qT * np.sign(theta - 1.0)


def desired_next_error(e, k, kappa, rho_0, rho_inf, chi_upper_0, chi_lower_0, qT, nguyen=False, a=1.0, b=2.0):
    """E*(k+1) of Eq. 22-23 from the error e(k) at sample k: theta on the funnel of k, E* on the funnel of k+1."""
    funnel = (kappa, rho_0, rho_inf, chi_upper_0, chi_lower_0)
    rho, chi_upper, chi_lower = funnel_closed_form(*funnel, k)
    rho_next, chi_upper_next, chi_lower_next = funnel_closed_form(*funnel, k + 1)
    Theta = desired_ratio(error_ratio(e, rho, chi_upper, chi_lower), qT, nguyen, a, b)
    return (chi_upper_next * Theta - chi_lower_next) * rho_next / (Theta + 1.0)


def siso_desired_next_error(law, params, e, k):
    """E*(k+1) of a SISO law (``SisoLawParameters``) from e(k); 0 for OSAC, which has no nonlinear part."""
    if law is Law.OSAC:
        return 0.0
    f = params.funnel
    return float(desired_next_error(e, k, f.kappa, f.rho_0, f.rho_inf, f.chi_upper_0, f.chi_lower_0,
                                    params.q * params.T, law is Law.NGUYEN2017, params.shape_a, params.shape_b))


def siso_desired_next_errors(law, params, e):
    """E*(k+1) for every sample of the error sequence ``e``, k = 0, 1, ..."""
    return np.array([siso_desired_next_error(law, params, e_k, k) for k, e_k in enumerate(e)])


def exo_desired_next_errors(params, e):
    """E*(k+1) per sample (rows) and joint (columns) of the exoskeleton PPC part (Eq. 34: each joint's own
    funnel, q and T), from the errors ``e`` (n x 3) of samples k = 0, 1, ...; ``params`` an
    ``ExoControllerParameters``."""
    e = np.asarray(e, dtype=float)
    k = np.arange(len(e))[:, None]
    qT = np.array(params.ppc_q) * params.T
    return desired_next_error(e, k, np.array(params.kappa), np.array(params.rho_0), np.array(params.rho_inf),
                              np.array(params.chi_upper_0), np.array(params.chi_lower_0), qT)
