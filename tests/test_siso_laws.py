"""The SISO PPC laws: the funnel of Eq. 5-7, the one-step property, dead-beat OSAC, and an independent numpy
derivation."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from controller_fmu.controller import SisoController
from controller_fmu.funnel import FunnelParameters
from controller_fmu.siso_laws import Law, SisoLawParameters
from plant_fmu.arx import ArxModel, ArxPlant
from orchestration.paper.closed_loop import simulate_siso
from orchestration.paper.examples import FUNNEL, PLANT, REFERENCES, ZERO_FUNNEL, step_reference
from reference_funnel import funnel_closed_form, siso_desired_next_error, siso_desired_next_errors


def sine_reference():
    """The visible sine of Example 1's variant (10 Hz): the printed sin(2e-5 t) hardly moves in a run."""
    return REFERENCES["sine_10hz"]()


@pytest.mark.parametrize("law", (Law.OSAC_PPC, Law.NGUYEN2017))
@pytest.mark.parametrize("q", (300.0, 200.0, 5.0))
@pytest.mark.parametrize("reference", ("step", "sine", "sine_10hz"))
def test_one_step_property(law, q, reference):
    """Exact model, zeta = 0, Example 1's lopsided funnel (chi_upper_0 = 2 -> 1): the achieved e(k+1) equals the
    law's E*(k+1) at every k, and equals Eq. 22-23 evaluated in numpy on the closed-form funnel of k+1."""
    params = SisoLawParameters(law=law, q=q, funnel=FUNNEL)
    run = simulate_siso(SisoController(PLANT, params), ArxPlant(PLANT), REFERENCES[reference]())
    achieved_next_error = run["e"][1:]
    # 1e-12: values are O(1) and each sample adds a handful of round-offs of 1e-16.
    assert_allclose(achieved_next_error, run["E_star"][:-1], rtol=0, atol=1e-12)
    expected = siso_desired_next_errors(law, params, run["e"][:-1])
    # 1e-12: Eq. 22-23 in numpy on the closed-form funnel (tests/reference_funnel.py); O(1) values.
    assert_allclose(achieved_next_error, expected, rtol=0, atol=1e-12,
                    err_msg="achieved e(k+1) against E*(k+1) of the numpy funnel")


def test_funnel_is_eq5_to_7_in_closed_form_and_both_factors_tend_to_one():
    """rho_k, chi_upper_k rho_k and -chi_lower_k rho_k of the law (through its diagnostics) against the closed
    form, over 2000 samples of Example 1's funnel; chi_upper_0 = 2 and a lower factor 0.5 both end at 1."""
    funnel = FunnelParameters(kappa=0.05, rho_0=10.0, rho_inf=0.5, chi_upper_0=2.0, chi_lower_0=0.5)
    params = SisoLawParameters(law=Law.OSAC_PPC, funnel=funnel)
    run = simulate_siso(SisoController(PLANT, params), ArxPlant(PLANT), np.ones(2001))
    k = np.arange(2000)
    rho, chi_u, chi_l = funnel_closed_form(funnel.kappa, funnel.rho_0, funnel.rho_inf, funnel.chi_upper_0,
                                           funnel.chi_lower_0, k)
    # 1e-12 relative: the recursion and the power differ by a few round-offs per sample, each shrinking.
    assert_allclose(run["rho"], rho, rtol=1e-12, atol=0)
    assert_allclose(run["bound_upper"], chi_u * rho, rtol=1e-12, atol=0)
    assert_allclose(run["bound_lower"], -chi_l * rho, rtol=1e-12, atol=0)
    # After 2000 samples (1 - kappa)^k = 3e-45: both factors are 1 and rho is rho_inf to round-off.
    assert_allclose(run["bound_upper"][-1] / run["rho"][-1], 1.0, rtol=0, atol=1e-15)
    assert_allclose(-run["bound_lower"][-1] / run["rho"][-1], 1.0, rtol=0, atol=1e-15)
    assert_allclose(run["rho"][-1], 0.5, rtol=0, atol=1e-15)
    # Eq. 6, one step: 0.05 + 0.95 * 2 = 1.95 (1e-15: one multiply-add and a division).
    assert_allclose(run["bound_upper"][1] / run["rho"][1], 1.95, rtol=0, atol=1e-15)


def test_improved_law_with_zero_penalty_is_osac_ppc():
    """lam = 0 makes Eq. 28 Eq. 24 again, to round-off."""
    runs = [simulate_siso(SisoController(PLANT, SisoLawParameters(law=law, q=200.0)), ArxPlant(PLANT),
                          sine_reference()) for law in (Law.IMPROVED_OSAC_PPC, Law.OSAC_PPC)]
    # 1e-12: the same arithmetic with b_1 / (b_1^2 + 0) in place of 1 / b_1.
    assert_allclose(runs[0]["u"], runs[1]["u"], rtol=0, atol=1e-12)


def test_osac_is_dead_beat():
    """OSAC on the exact model: e(k) = 0 from k = 1 (one-step-ahead, delay 1), step and sine."""
    for reference in (step_reference(), sine_reference()):
        run = simulate_siso(SisoController(PLANT, SisoLawParameters(law=Law.OSAC)), ArxPlant(PLANT), reference)
        # 1e-12: round-off only; the law cancels the model exactly.
        assert_allclose(run["e"][1:], 0.0, rtol=0, atol=1e-12)


def test_osac_ppc_with_zero_funnel_is_osac():
    """rho_0 = rho_inf = 0 turns OSAC-PPC into OSAC, with no division by zero."""
    ref = step_reference()
    zero = simulate_siso(SisoController(PLANT, SisoLawParameters(law=Law.OSAC_PPC, funnel=ZERO_FUNNEL)),
                         ArxPlant(PLANT), ref)
    osac = simulate_siso(SisoController(PLANT, SisoLawParameters(law=Law.OSAC)), ArxPlant(PLANT), ref)
    assert np.all(np.isfinite(zero["u"]))
    assert not np.any(zero["outside_funnel"]), "a zero-width funnel must not be reported as left"
    # 1e-12: both laws evaluate the same arithmetic; E* is exactly 0 in both.
    assert_allclose(zero["u"], osac["u"], rtol=0, atol=1e-12)
    assert_allclose(zero["E_star"], 0.0, rtol=0, atol=0)


# --- independent derivation: positional form, closed-form funnel, written in plain numpy ---------


def numpy_law(law, model, params, y_hist, u_hist, y_ref, y_ref_next, k):
    """u(k) by the positional form of Eq. 24/28 with zeta_hat(k+1) = zeta(k).

    ``y_hist = [y(k), y(k-1), ...]`` (at least na+1 values), ``u_hist = [u(k-1), u(k-2), ...]``
    (at least nb values). E*(k+1) from the reference funnel (tests/reference_funnel.py).
    """
    a, b = np.array(model.a), np.array(model.b)
    na, nb = len(a), len(b)
    E_star = siso_desired_next_error(law, params, y_ref - y_hist[0], k)
    zeta_k = y_hist[0] + a @ y_hist[1 : na + 1] - b @ u_hist[:nb]
    # y_hat(k+1) = c + b_1 u(k): everything but the b_1 u(k) term.
    c = -a @ y_hist[:na] + b[1:] @ u_hist[: nb - 1] + zeta_k
    target = y_ref_next - E_star
    lam = params.lam
    return (b[0] * (target - c) + lam * u_hist[0]) / (b[0] ** 2 + lam)


def random_stable_arx(rng):
    """A random stable, minimum-phase 3rd-order ARX model: poles and zeros inside |z| < 0.9."""
    pair = rng.uniform(0.3, 0.9) * np.exp(1j * rng.uniform(0.1, np.pi - 0.1))
    poles = [pair, np.conj(pair), rng.uniform(-0.9, 0.9)]
    a_poly = np.real(np.poly(poles))
    b_poly = rng.uniform(0.5, 1.5) * np.poly(rng.uniform(-0.8, 0.8, 2))
    return ArxModel(tuple(a_poly[1:]), tuple(b_poly))


@pytest.mark.parametrize("law", tuple(Law))
def test_casadi_laws_match_independent_numpy_derivation(law):
    """Incremental CasADi law == positional numpy law on a random stable 3rd-order plant with disturbance."""
    rng = np.random.default_rng(20250304)
    true = random_stable_arx(rng)
    nominal = true.perturbed(tuple(rng.uniform(-0.02, 0.02, 3)), tuple(rng.uniform(-0.02, 0.02, 3)))
    # A lopsided funnel that becomes symmetric (Eq. 6-7), and shape constants other than 1, 2.
    params = SisoLawParameters(law=law, q=200.0, T=1e-3, funnel=FunnelParameters(0.005, 3.0, 0.1, 1.6, 0.7),
                               lam=0.3 if law is Law.IMPROVED_OSAC_PPC else 0.0, shape_a=1.3, shape_b=2.5)
    controller = SisoController(nominal, params)
    n = 600
    t = np.arange(n + 1) * params.T
    y_ref = np.sin(2 * np.pi * 2.0 * t)
    zeta = 0.02 * np.sin(2 * np.pi * 7.0 * t)  # additive disturbance of Eq. 1
    y = np.zeros(n + 1)
    u = np.zeros(n)
    na, nb = true.na, true.nb
    for k in range(n):
        u[k] = controller.step(y[k], y_ref[k], y_ref[k + 1]).u
        y_hist = np.array([y[k - i] if k - i >= 0 else 0.0 for i in range(na + 1)])
        u_hist = np.array([u[k - 1 - j] if k - 1 - j >= 0 else 0.0 for j in range(nb)])
        expected = numpy_law(law, nominal, params, y_hist, u_hist, y_ref[k], y_ref[k + 1], k)
        # 1e-9 relative: the incremental and positional forms round differently; u is O(10).
        assert_allclose(u[k], expected, rtol=1e-9, atol=1e-9, err_msg=f"sample k={k}")
        past_y = np.array([y[k - i] if k - i >= 0 else 0.0 for i in range(na)])
        past_u = np.array([u[k - j] if k - j >= 0 else 0.0 for j in range(nb)])
        y[k + 1] = -np.dot(true.a, past_y) + np.dot(true.b, past_u) + zeta[k + 1]


def test_evaluate_is_repeatable_and_commit_advances():
    """evaluate() changes nothing; commit() advances to the evaluated state."""
    controller = SisoController(PLANT, SisoLawParameters())
    first = controller.evaluate(0.0, 1.0, 1.0)
    again = controller.evaluate(0.0, 1.0, 1.0)
    assert first == again
    controller.commit()
    after = controller.evaluate(0.0, 1.0, 1.0)
    assert after.diagnostics["rho"] < first.diagnostics["rho"], "the funnel shrinks once committed"
    with pytest.raises(RuntimeError, match="commit"):
        controller.commit()
        controller.commit()


@pytest.mark.parametrize("orders", ((1, 1), (1, 3), (3, 1), (4, 4)))
def test_one_step_property_for_any_orders(orders):
    """Orders 1 and mixed orders build and keep the one-step property (state sizes included): the achieved
    e(k+1) equals E*(k+1) of the numpy funnel (Eq. 5-7, 16-18, 22-23), not only the law's own E* diagnostic."""
    na, nb = orders
    rng = np.random.default_rng(na * 10 + nb)
    model = ArxModel(tuple(rng.uniform(-0.2, 0.2, na)), (1.0,) + tuple(rng.uniform(-0.3, 0.3, nb - 1)))
    params = SisoLawParameters(law=Law.OSAC_PPC, q=200.0, funnel=FUNNEL)
    run = simulate_siso(SisoController(model, params), ArxPlant(model), sine_reference())
    # 1e-12: exact model; round-off only.
    assert_allclose(run["e"][1:], run["E_star"][:-1], rtol=0, atol=1e-12)
    # 1e-12: the same equations in numpy on the closed-form funnel; O(1) values.
    assert_allclose(run["e"][1:], siso_desired_next_errors(Law.OSAC_PPC, params, run["e"][:-1]), rtol=0,
                    atol=1e-12, err_msg="achieved e(k+1) against E*(k+1) of the numpy funnel")
