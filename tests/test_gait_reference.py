"""Gait reference: fit against the data, periodicity, analytic derivatives, start-up."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from plant_fmu.gait_reference import (
    DEFAULT_HARMONICS,
    MAX_HARMONICS,
    RESIDUAL_BOUND_DEG,
    GaitParameters,
    evaluate,
    evaluate_jerk,
    fit_residual_rms_deg,
    fourier_fit,
    gait_reference_function,
    load_gait_table,
    select_harmonics,
)

PARAMETER_SETS = (
    GaitParameters(),
    GaitParameters(scale=0.6, period=2.0, ramp_time=3.0),
    GaitParameters(scale=1.3, period=0.9, harmonics=12, ramp_time=0.7),
    GaitParameters(ramp_time=0.0),
)


def _all(params, t):
    return (*evaluate(params, t), evaluate_jerk(params, t))


def test_packaged_table_keeps_its_citation_and_grid():
    table = load_gait_table()
    assert "Schwartz" in table.header and "41(8):1639-1650" in table.header
    assert_allclose(table.percent, np.arange(0.0, 100.1, 2.0), rtol=0, atol=0)  # exact grid in the file
    assert table.angles_deg.shape == (51, 3)


def test_default_harmonics_is_the_stated_rule_and_meets_the_bound():
    assert select_harmonics(RESIDUAL_BOUND_DEG) == DEFAULT_HARMONICS
    assert np.all(fit_residual_rms_deg(DEFAULT_HARMONICS) < RESIDUAL_BOUND_DEG)
    assert not np.all(fit_residual_rms_deg(DEFAULT_HARMONICS - 1) < RESIDUAL_BOUND_DEG), "smallest such n"


def test_fit_residual_against_the_file():
    """Independent of the module's own residual helper: rebuild the fit from its coefficients."""
    table = load_gait_table()
    fit = fourier_fit(DEFAULT_HARMONICS)
    phi = table.percent / 100.0
    g = np.tile(fit.c0, (phi.size, 1))
    for k in range(1, fit.harmonics + 1):
        g += np.outer(np.cos(2 * np.pi * k * phi), fit.a[k - 1])
        g += np.outer(np.sin(2 * np.pi * k * phi), fit.b[k - 1])
    rms = np.sqrt(np.mean((np.rad2deg(g) - table.angles_deg) ** 2, axis=0))
    assert np.all(rms < RESIDUAL_BOUND_DEG), rms
    # Same figure as the module reports: two computations of one quantity, round-off apart.
    assert_allclose(rms, fit_residual_rms_deg(DEFAULT_HARMONICS), rtol=1e-12)
    # The reference function (what the FMU compiles) is that fit: period 1 s, no ramp, t = phase.
    q, _, _ = evaluate(GaitParameters(period=1.0, ramp_time=0.0), phi[:-1])
    # 1e-12 rad: the same series summed in another order; angles are O(1) rad.
    assert_allclose(q, g[:-1], rtol=0, atol=1e-12)


@pytest.mark.parametrize("harmonics", (DEFAULT_HARMONICS, MAX_HARMONICS))
def test_end_rows_are_one_phase_merged_not_double_counted(harmonics):
    """On 50 equally spaced phases the least-squares fit is the truncated DFT of those 50 samples.

    The samples are the rows 0 %..98 %, the 0 % one replaced by the mean of the
    0 % and 100 % rows: any other handling of the end rows gives other coefficients.
    """
    table = load_gait_table()
    assert np.any(table.angles_deg[-1] != table.angles_deg[0]), "the file's 100 % row is not a repeat"
    samples = np.deg2rad(table.angles_deg[:-1].copy())
    samples[0] = np.deg2rad(0.5 * (table.angles_deg[0] + table.angles_deg[-1]))
    X = np.fft.rfft(samples, axis=0) / samples.shape[0]
    fit = fourier_fit(harmonics)
    # Orthogonal columns on a uniform grid: lstsq and FFT agree to round-off of ~1 rad values.
    assert_allclose(fit.c0, X[0].real, rtol=0, atol=1e-13)
    assert_allclose(fit.a, 2 * X[1 : harmonics + 1].real, rtol=0, atol=1e-13)
    assert_allclose(fit.b, -2 * X[1 : harmonics + 1].imag, rtol=0, atol=1e-13)


@pytest.mark.parametrize("params", PARAMETER_SETS)
def test_periodic_after_the_ramp(params):
    t = params.ramp_time + np.linspace(0.0, 3.0 * params.period, 301)
    for now, later in zip(_all(params, t), _all(params, t + params.period)):
        scale = np.abs(now).max()
        # Phase wrapping by floor: the two phases differ by round-off of t / period only.
        assert_allclose(later, now, rtol=0, atol=1e-11 * scale)


@pytest.mark.parametrize("params", PARAMETER_SETS)
def test_analytic_derivatives_against_central_differences(params):
    # Times inside the ramp and after it, away from t = 0 and t = ramp_time (jerk may jump there).
    t = np.concatenate([
        np.linspace(0.013, params.ramp_time - 0.013, 40) if params.ramp_time > 0.1 else np.empty(0),
        params.ramp_time + np.linspace(0.013, 2.0 * params.period, 60),
    ])
    h = 1e-5
    plus, minus = _all(params, t + h), _all(params, t - h)
    exact = _all(params, t)
    for m in range(3):
        fd = (plus[m] - minus[m]) / (2 * h)
        scale = np.abs(exact[m + 1]).max()
        # O(h^2) truncation plus round-off eps*|x|/h, measured <= 5e-8 of the peak at h = 10 us.
        assert_allclose(fd, exact[m + 1], rtol=0, atol=1e-6 * scale)


@pytest.mark.parametrize("params", PARAMETER_SETS[:3])
def test_rest_at_zero_and_blend_continuity(params):
    q0, dq0, ddq0 = evaluate(params, 0.0)
    fit = fourier_fit(params.harmonics)
    # 1e-15 relative: the held value is q_f(0), the same product scale * value rounded once.
    assert_allclose(q0[0], params.scale * fit.value_at_zero, rtol=1e-15)
    assert_allclose(dq0, 0.0, rtol=0, atol=0)  # w(0) = w'(0) = 0 exactly
    assert_allclose(ddq0, 0.0, rtol=0, atol=0)  # w''(0) = 0 and w'(0) = 0 exactly
    assert_allclose(evaluate_jerk(params, 0.0), 0.0, rtol=0, atol=0)  # D(0) = 0 exactly
    # Before t = 0 the reference holds.
    qn, dqn, ddqn = evaluate(params, np.array([-1.0, -1e-3]))
    assert_allclose(qn, np.vstack([q0, q0]), rtol=0, atol=0)  # w = 0 before t = 0
    eps = 1e-9
    for t_join in (0.0, params.ramp_time):
        left, right = _all(params, t_join - eps), _all(params, t_join + eps)
        for m in range(3):
            scale = np.abs(_all(params, t_join + np.linspace(-0.1, 0.1, 201))[m + 1]).max()
            # C2 join: a jump in q, dq or ddq would exceed 2 eps times the next derivative.
            assert_allclose(right[m], left[m], rtol=0, atol=4 * eps * scale + 1e-14)


def test_jerk_is_continuous_at_a_ramp_of_whole_periods():
    params = GaitParameters()  # ramp_time = period
    eps = 1e-9
    left, right = evaluate_jerk(params, params.ramp_time - eps), evaluate_jerk(params, params.ramp_time + eps)
    # D(ramp_time) = 0, so the w''' jump multiplies zero; what remains is about 2 eps times the snap
    # (O(1e4) rad/s^4 here, so ~1e-5 rad/s^3); 1e-3 is far below the jerk itself, O(1e3) rad/s^3.
    assert_allclose(right, left, rtol=0, atol=1e-3)


def test_scale_multiplies_the_whole_angle_about_zero():
    t = np.linspace(-0.5, 5.0, 200)
    base = evaluate(GaitParameters(), t)
    half = evaluate(GaitParameters(scale=0.5), t)
    for b, s in zip(base, half):
        assert_allclose(s, 0.5 * b, rtol=1e-14, atol=1e-14)  # linear in scale: round-off only


def test_casadi_function_interface():
    f = gait_reference_function(GaitParameters(harmonics=5))
    assert f.name_in() == ["t", "p"] and f.name_out() == ["q_ref", "dq_ref", "ddq_ref", "dddq_ref"]
    assert f.size1_in(1) == 3 and all(f.size1_out(i) == 3 for i in range(4))


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("period", 0.0, "period > 0"),
        ("period", -1.2, "period > 0"),
        ("period", math.inf, "finite"),
        ("scale", math.nan, "finite"),
        ("scale", math.inf, "finite"),
        ("scale", "1", "finite"),
        ("harmonics", 0, "1 <= harmonics <= 24"),
        ("harmonics", 25, "1 <= harmonics <= 24"),
        ("harmonics", 2.5, "integer"),
        ("ramp_time", -0.1, "ramp_time >= 0"),
        ("ramp_time", math.nan, "finite"),
    ],
)
def test_bad_parameters_name_field_and_range(field, value, message):
    with pytest.raises(ValueError, match=field) as info:
        GaitParameters(**{field: value})
    assert message in str(info.value)


def test_the_blend_is_gentler_than_the_gait():
    """With the defaults, the start-up blend's peak rate and acceleration at every joint stay below the
    periodic gait's over the next period (the reason for the default ramp_time)."""
    params = GaitParameters()
    blend = np.linspace(0.0, params.ramp_time, 20001)
    gait = np.linspace(params.ramp_time, params.ramp_time + params.period, 20001)
    for derivative in (1, 2):
        peaks = [np.abs(evaluate(params, t)[derivative]).max(axis=0) for t in (blend, gait)]
        assert np.all(peaks[0] < peaks[1]), (derivative, peaks)
