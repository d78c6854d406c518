"""Linearized loops from the FMUs' functions: an exact result, the Example 2 divergence explained, and
the exoskeleton controllers of Example 3 stable on the true SEA plant."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from controller_fmu.exo_laws import ExoControllerParameters, ExoMode, parameter_vector
from controller_fmu.siso_laws import Law
from orchestration.paper.coupling import couple
from orchestration.system import Connection
from orchestration.paper.examples import PLANT, law_parameters, paper_runs
from orchestration.paper.report import simulate_paper_run
from orchestration.paper.stability import (PRINTED_MODES, exo_analysis, exo_loop, operating_points, plant_variants,
                                           radii, siso_loop_radius)


def test_osac_on_the_exact_model_has_the_plant_zero_as_its_slowest_mode():
    """OSAC inverts B(z^-1): the output is dead-beat, the input keeps the zero of B, here -b_2/b_1 = -0.5."""
    radius = siso_loop_radius(PLANT, PLANT, law_parameters(Law.OSAC, 300.0))
    zero = abs(np.roots(PLANT.b)).max()
    # 1e-12: a simple eigenvalue of an O(1) 16x16 matrix; round-off of the eigen-solve only.
    assert_allclose(radius, zero, rtol=0, atol=1e-12)


@pytest.mark.parametrize("law", (Law.OSAC_PPC, Law.NGUYEN2017))
@pytest.mark.parametrize("q", (300.0, 200.0, 5.0))
def test_ppc_on_the_exact_model_settles_at_the_reaching_law_rate(law, q):
    """Smooth part at rest (sign differentiated as 0): E*(k+1) = (1 - qT) e(k), the slowest mode is 1 - qT."""
    params = law_parameters(law, q)
    radius = siso_loop_radius(PLANT, PLANT, params)
    # 1e-12: a simple eigenvalue of an O(1) matrix; round-off of the eigen-solve only.
    assert_allclose(radius, 1.0 - q * params.T, rtol=0, atol=1e-12)


def test_a_sampled_controller_takes_its_parameter_T_as_its_step():
    """couple() reads the controller's internal step from its parameter T and refuses h != T."""
    from controller_fmu.siso_fmu import siso_fmu_spec
    from controller_fmu.siso_laws import STATE_INDEX
    from orchestration.paper.stability import parameter_values

    spec = siso_fmu_spec(mpc=None)  # couple() composes SX functions: laws 0-3
    p = parameter_values(spec, {"T": 2e-3, "ppc_q": 100.0})
    with pytest.raises(ValueError, match="not equal to its internal step 0.002"):
        couple({"controller": spec}, [], {"controller": p}, 1e-3)
    system = couple({"controller": spec}, [], {"controller": p}, 2e-3)
    x0 = np.asarray(spec.initial(p)).ravel()  # rho_0 = 10, chi_upper_0 = 2, chi_lower_0 = 1 (Example 1)
    x1 = np.asarray(system.step(x0, [1.0, 1.0, 0.0])).ravel()
    # One update per macro step: the funnel moves once (Eq. 5-6), rho_1 = kappa rho_inf + (1 - kappa) rho_0 and
    # chi_upper_1 = kappa + (1 - kappa) chi_upper_0 with the printed kappa = 0.05. 1e-15: one multiply-add.
    assert_allclose(x1[STATE_INDEX["rho"]], 0.05 * 0.5 + 0.95 * 10.0, rtol=0, atol=1e-15)
    assert_allclose(x1[STATE_INDEX["chi_upper"]], 0.05 + 0.95 * 2.0, rtol=0, atol=1e-15)


def test_example2_divergence_is_the_funnel_left_not_the_linear_loop():
    """Linearized at rest, the funnel laws of Example 2 contract (radius < 1) while OSAC alone on the
    estimates does not; the lambda = 0 runs diverge after the error leaves the funnel, where the law
    aims at the funnel's centre line and is OSAC on the wrong model again. Those that settle stay inside."""
    from orchestration.paper.examples import EXAMPLE2_NOMINAL, ZERO_FUNNEL

    assert siso_loop_radius(EXAMPLE2_NOMINAL, PLANT, law_parameters(Law.OSAC_PPC, 300.0, ZERO_FUNNEL)) > 1.0
    for run in paper_runs():
        if run.group != "example2":
            continue
        radius = siso_loop_radius(run.nominal, run.plant, run.params)
        record = simulate_paper_run(run).record
        assert radius < 1.0, (run.label, radius)
        outside = np.flatnonzero(record["outside_funnel"])
        if record.diverged_at is None:
            assert outside.size == 0, run.label
        else:
            assert outside.size > 0 and outside[0] * run.params.T < record.diverged_at, run.label


def test_an_algebraic_loop_between_feedthrough_components_is_refused():
    from controller_fmu.siso_fmu import siso_fmu_spec

    spec = siso_fmu_spec(mpc=None)  # couple() composes SX functions: laws 0-3
    with pytest.raises(ValueError, match="algebraic loop"):
        couple({"a": spec, "b": spec}, [Connection("a", "u", "b", "y"), Connection("b", "u", "a", "y")],
               {"a": np.array(spec.start_values("parameter")), "b": np.array(spec.start_values("parameter"))},
               1e-3)


# --- the exoskeleton controllers of Example 3 on the true SEA plant ----------------------------------


@pytest.fixture(scope="module")
def printed_radii():
    return radii()


def test_every_printed_controller_is_stable_on_the_true_plant(printed_radii):
    """The paper ran Table 2's gains on its hardware: on the true plant every loop (modes 0-2) is
    stable at standing and at the gait points, held and moving."""
    assert set(printed_radii) == {(mode, point) for mode in PRINTED_MODES for point in operating_points()}
    for (mode, point), (radius, per_joint) in printed_radii.items():
        assert not np.any(np.isnan(per_joint)), f"{mode.name}, {point}: every joint carries modes"
        # 1e-14: the loop's radius is the largest per-joint one, taken through two reductions.
        assert_allclose(radius, per_joint.max(), rtol=1e-14)
        assert radius < 1.0, f"{mode.name}, {point}: spectral radius {radius:.6f}"


def test_the_analysis_tells_a_stable_plant_from_an_unstable_one():
    """Not a check that always passes: with the springs of [A] (272.25 N.m/rad) the printed PID
    leaves the hip unstable at the gait point in motion, as the stability table reports."""
    soft = plant_variants()["springs of [A], 272.25 N.m/rad, at every joint"]
    q, v = operating_points()["gait 60% moving"]
    radius, per_joint = exo_analysis(ExoControllerParameters(mode=ExoMode.PID), q, soft, velocity=v)
    assert radius > 1.0 and int(np.argmax(per_joint)) == 0, (radius, per_joint)


@pytest.mark.parametrize("mode_name", ("PID", "PID_FF"))
def test_the_nonlinear_loop_settles(mode_name):
    """Not only the linearization: 1e-3 rad on the hip, standing, decays to below a tenth in 10 s
    (the slowest loop mode of these controllers standing, radius at most 0.9996 per sample,
    shrinks by e^-4 in 10 000 samples)."""
    params = ExoControllerParameters(mode=ExoMode[mode_name])
    system, x_op, e_op, p_plant = exo_loop(params, np.zeros(3))
    x0 = x_op.copy()
    x0[0] += 1e-3  # hip angle
    n = 10_000
    states = np.asarray(system.step.mapaccum(n)(x0, np.tile(e_op[:, None], (1, n)), p_plant,
                                               parameter_vector(params)))
    hip = np.abs(states[0] - x_op[0])
    assert hip[-1000:].max() < 1e-4, hip[-1000:].max()
