"""Bad input gets a clear answer, never a NaN control."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from numpy.testing import assert_allclose

from controller_fmu.controller import SisoController
from controller_fmu.funnel import FunnelParameters
from controller_fmu.siso_laws import (DIAGNOSTICS, STATE_INDEX, Law, SisoLawParameters, initial_state, law_function,
                                     parameter_vector)
from plant_fmu.arx import ArxModel, arx_step_function
from orchestration.paper.examples import PLANT


@pytest.mark.parametrize("law", (Law.OSAC, Law.OSAC_PPC, Law.NGUYEN2017))
def test_b1_zero_without_lambda_is_rejected(law):
    with pytest.raises(ValueError, match=re.escape("b[1]: expected b[1] != 0")):
        SisoController(ArxModel((-0.5,), (0.0, 1.0)), SisoLawParameters(law=law))


def test_b1_zero_with_lambda_is_defined_and_holds_the_control():
    """Documented: with b_1 = 0 the improved law's gain b_1/(b_1^2 + lam) is 0, so u stays at u(-1) = 0."""
    controller = SisoController(ArxModel((-0.5,), (0.0, 1.0)),
                                SisoLawParameters(law=Law.IMPROVED_OSAC_PPC, lam=0.5))
    assert [controller.step(0.1 * k, 1.0, 1.0).u for k in range(5)] == [0.0] * 5


@pytest.mark.parametrize("kwargs, message", [
    ({"law": Law.OSAC_PPC, "lam": 0.2}, "lambda: expected lambda = 0 (only law 2, IMPROVED_OSAC_PPC, uses it)"),
    ({"law": 7}, "law = 7"),
])
def test_settings_the_law_ignores_are_rejected(kwargs, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        SisoLawParameters(**kwargs)


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("kappa", 0.0, "0 < kappa < 1"),
        ("kappa", 1.0, "0 < kappa < 1"),
        ("rho_inf", -0.1, "rho_inf >= 0"),
        ("rho_0", 0.01, "rho_0 >= rho_inf"),
        ("chi_upper_0", 0.0, "chi_upper_0 > 0"),
        ("chi_lower_0", -1.0, "chi_lower_0 > 0"),
        ("kappa", math.nan, "finite"),
    ],
)
def test_invalid_funnel_names_parameter_and_range(field, value, message):
    kwargs = {"kappa": 0.05, "rho_0": 1.0, "rho_inf": 0.05, "chi_upper_0": 1.0, "chi_lower_0": 1.0, field: value}
    with pytest.raises(ValueError, match=field) as info:
        FunnelParameters(**kwargs)
    assert message in str(info.value)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"q": 1000.0, "T": 1e-3}, "ppc_q: expected 0 < ppc_q*T < 1"),
        ({"q": -5.0}, "ppc_q: expected 0 < ppc_q*T < 1"),
        ({"q": 0.0}, "ppc_q: expected 0 < ppc_q*T < 1"),
        ({"T": 0.0}, "T: expected T > 0 (s)"),
        ({"lam": -1.0, "law": Law.IMPROVED_OSAC_PPC}, "lambda: expected lambda >= 0"),
        ({"u_max": 0.0}, "u_max: expected u_max > 0"),
        ({"u_max": math.nan}, "u_max = nan: expected a number > 0"),
        ({"shape_a": -1.0}, "shape_a: expected shape_a > 0"),
        ({"shape_b": 0.0}, "shape_b: expected shape_b > 0"),
    ],
)
def test_invalid_law_parameters_name_parameter_and_range(kwargs, message):
    with pytest.raises(ValueError) as info:
        SisoLawParameters(**kwargs)
    assert str(info.value).startswith(message), str(info.value)


@pytest.mark.parametrize("a, b", [((), (1.0,)), ((0.5,), ())])
def test_orders_below_one_are_rejected(a, b):
    with pytest.raises(ValueError, match="order >= 1"):
        ArxModel(a, b)
    with pytest.raises(ValueError, match="na >= 1 and nb >= 1"):
        law_function(Law.OSAC, len(a), len(b))
    with pytest.raises(ValueError, match="na >= 1 and nb >= 1"):
        arx_step_function(len(a), len(b))


def test_non_finite_measurement_from_python_is_an_error():
    controller = SisoController(PLANT, SisoLawParameters())
    with pytest.raises(ValueError, match="input y = nan"):
        controller.step(math.nan, 1.0, 1.0)
    with pytest.raises(ValueError, match="input y_ref_next = inf"):
        controller.step(0.0, 1.0, math.inf)


def _law_call(law, x, w, params=SisoLawParameters()):
    u, x_next, diag = law_function(law, PLANT.na, PLANT.nb)(x, w, parameter_vector(PLANT, params))
    return float(u), np.asarray(x_next).ravel(), dict(zip(DIAGNOSTICS, np.asarray(diag).ravel()))


@pytest.mark.parametrize("law", tuple(Law))
@pytest.mark.parametrize("bad", (math.nan, math.inf, -math.inf))
def test_non_finite_measurement_in_the_law_holds_last_control(law, bad):
    """The CasADi law (what the FMU and C run) holds u(k-1) and flags it."""
    params = SisoLawParameters(law=law, lam=0.2 if law is Law.IMPROVED_OSAC_PPC else 0.0)
    x = initial_state(PLANT.na, PLANT.nb, params.funnel)
    u1, x, _ = _law_call(law, x, [0.0, 1.0, 1.0], params)
    u2, x_held, diag = _law_call(law, x, [bad, 1.0, 1.0], params)
    assert u2 == u1
    assert diag["measurement_hold"] == 1.0
    assert np.all(np.isfinite(x_held)) and all(math.isfinite(v) for v in diag.values())
    # The next valid sample continues from the held state without NaN.
    u3, _, diag3 = _law_call(law, x_held, [0.1, 1.0, 1.0], params)
    assert math.isfinite(u3) and diag3["measurement_hold"] == 0.0


@pytest.mark.parametrize("law", (Law.OSAC_PPC, Law.IMPROVED_OSAC_PPC, Law.NGUYEN2017))
@pytest.mark.parametrize("e", (1.5, 5.0, -0.5, -7.0))
def test_error_outside_funnel_targets_centre_and_is_reported(law, e):
    """theta <= 0 or a zero denominator: documented fallback theta = 1, flagged in the diagnostics."""
    # Asymmetric bounds, so that the centre line (chi_upper - chi_lower) rho / 2 is not the OSAC target 0.
    funnel = FunnelParameters(kappa=0.1, rho_0=1.0, rho_inf=0.1, chi_upper_0=1.5, chi_lower_0=0.5)
    params = SisoLawParameters(law=law, funnel=funnel, lam=0.2 if law is Law.IMPROVED_OSAC_PPC else 0.0)
    x = initial_state(PLANT.na, PLANT.nb, funnel)
    u, _, diag = _law_call(law, x, [1.0 - e, 1.0, 1.0], params)
    assert math.isfinite(u)
    assert diag["outside_funnel"] == 1.0
    assert diag["theta"] == 1.0
    # The centre line of the funnel at k+1 (Eq. 5-7 once): rho_1 = 0.1 + 0.9 (1 - 0.1), chi_1 = 0.1 + 0.9 chi_0.
    rho_next, chi_upper_next, chi_lower_next = 0.1 + 0.9 * (1.0 - 0.1), 0.1 + 0.9 * 1.5, 0.1 + 0.9 * 0.5
    centre = rho_next * (chi_upper_next - chi_lower_next) / 2
    assert centre > 0.3
    # 1e-15: E* = rho (chi_u - chi_l)/2 up to round-off of O(1) terms.
    assert_allclose(diag["E_star"], centre, rtol=0, atol=1e-15)


def test_error_on_the_bound_is_outside():
    """e = chi_upper rho exactly makes the denominator zero: the fallback, not a division."""
    funnel = FunnelParameters(kappa=0.1, rho_0=1.0, rho_inf=0.1, chi_upper_0=1.0)
    x = initial_state(PLANT.na, PLANT.nb, funnel)
    u, _, diag = _law_call(Law.OSAC_PPC, x, [0.0, 1.0, 1.0], SisoLawParameters(funnel=funnel))
    assert math.isfinite(u) and diag["outside_funnel"] == 1.0


def test_saturation_bounds_u_and_the_history_keeps_the_saturated_value():
    """|u| <= u_max, and u(k-1) of the incremental form is the applied (saturated) value: no windup."""
    from orchestration.paper.closed_loop import simulate_siso
    from orchestration.paper.examples import step_reference
    from plant_fmu.arx import ArxPlant

    controller = SisoController(PLANT, SisoLawParameters(law=Law.OSAC_PPC, u_max=0.05))
    run = simulate_siso(controller, ArxPlant(PLANT), step_reference())
    assert np.max(np.abs(run["u"])) <= 0.05
    assert np.any(np.abs(run["u"]) == 0.05), "the bound must be active in this run"
    assert controller.state[STATE_INDEX["u_prev"]] == run["u"][-1]  # the committed u(k-1) is what was applied
    assert np.all(run["u"][-20:] == 0.05), "held at the bound at the end of the run"
    # Without windup the loop settles: the plant's static gain (b1 + b2) / (1 - a1 - a2) of Eq. 29 as printed
    # (0.448) needs u = 2.2 > u_max, so the error stays at the saturated steady state 1 - gain * 0.05.
    gain = (0.4906 + 0.04723) / (1.0 + 0.1903 + 0.00906)
    # 1e-12: the plant's poles (|z| = 0.095) have settled to round-off after 20 samples at the held input.
    assert_allclose(run["e"][-1], 1.0 - gain * 0.05, rtol=0, atol=1e-12)
