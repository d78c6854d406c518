"""PPCSisoController.fmu: valid, equal to the Python laws in closed loop, and strict about its inputs."""

from __future__ import annotations

import math
import dataclasses
from dataclasses import replace

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu
from numpy.testing import assert_allclose

from controller_fmu.controller import MpcController, SisoController
from controller_fmu.mpc_laws import MpcParameters
from controller_fmu.siso_fmu import FMU_MPC, MPC_PPC, fmu_parameters, siso_fmu_spec
from controller_fmu.funnel import FunnelParameters
from controller_fmu.siso_laws import Law, SisoLawParameters
from fmu_builder import build_fmu
from fmu_builder.python_build import call_in_fresh_process
from orchestration.paper.examples import REFERENCES, law_parameters, step_reference
from plant_fmu.arx import ArxPlant, arx_from_recursion

from fmu_slave import Slave, refusal_log, run_in_libcosim, run_steps


@pytest.fixture(scope="module")
def fmus(builds):
    return builds.native("PPCSisoController"), builds.twin("PPCSisoController")


#: Example 1-2's settings typed in as printed (Section 4): Eq. 29's a1, a2, b1, b2 of the recursion with plus
#: signs, T = 0.5 ms, kappa = 0.05, rho_0 = 10, rho_inf = 0.5, chi_lower_0 = 1, chi_upper_0 = 2, a = 1, b = 2.
PRINTED_PLANT = arx_from_recursion((-0.1903, -0.00906), (0.4906, 0.04723))
PRINTED_ESTIMATES = arx_from_recursion((-0.1903 + 0.3, -0.00906 + 0.7), (0.4906 - 0.1, 0.04723 - 0.02))
PRINTED_FUNNEL = FunnelParameters(kappa=0.05, rho_0=10.0, rho_inf=0.5, chi_upper_0=2.0, chi_lower_0=1.0)


def printed(law, q, lam=0.0, funnel=PRINTED_FUNNEL):
    return SisoLawParameters(law=law, q=q, T=0.0005, funnel=funnel, lam=lam, shape_a=1.0, shape_b=2.0)


CASES = [
    (Law.OSAC, printed(Law.OSAC, 300.0), PRINTED_PLANT, PRINTED_PLANT, step_reference()),
    (Law.OSAC_PPC, printed(Law.OSAC_PPC, 300.0), PRINTED_PLANT, PRINTED_PLANT, REFERENCES["sine_10hz"]()),
    (Law.OSAC_PPC, printed(Law.OSAC_PPC, 5.0), PRINTED_PLANT, PRINTED_PLANT, step_reference()),
    (Law.IMPROVED_OSAC_PPC, printed(Law.IMPROVED_OSAC_PPC, 300.0, lam=0.2), PRINTED_ESTIMATES, PRINTED_PLANT,
     step_reference()),
    (Law.IMPROVED_OSAC_PPC, printed(Law.IMPROVED_OSAC_PPC, 300.0, lam=1.0), PRINTED_ESTIMATES, PRINTED_PLANT,
     step_reference()),
    (Law.NGUYEN2017, printed(Law.NGUYEN2017, 300.0), PRINTED_PLANT, PRINTED_PLANT, step_reference()),
    # Shape constants other than the printed ones, so that a and b reach the FMU and the C (tau_e, Nguyen's s).
    (Law.NGUYEN2017, dataclasses.replace(printed(Law.NGUYEN2017, 300.0), shape_a=1.5, shape_b=3.0), PRINTED_PLANT,
     PRINTED_PLANT, REFERENCES["sine_10hz"]()),
]
#: Law 4 with the FMU's horizons, bounds active: Example 2's estimates on the true plant.
MPC = MpcParameters(horizon=FMU_MPC.horizon, moves=FMU_MPC.moves, weight_increment=1e-3, du_max=0.05)
MPC_CASE = (MPC_PPC, replace(printed(Law.OSAC_PPC, 300.0), u_max=1.5), PRINTED_ESTIMATES, PRINTED_PLANT,
            step_reference())
#: The outputs compared, in order (the MPC's qp_fallback after them).
COMPARED = ("u", "e", "rho", "bound_upper", "bound_lower", "tau_e")


def closed_loop_through_fmu(fmu, law, params, nominal, plant_model, y_ref, mpc=None):
    """The FMU as controller of the Python ARX plant, Gauss-Seidel: read u(k) from the inputs of t_k.
    Rows: :data:`COMPARED` (and qp_fallback with ``mpc``)."""
    slave = Slave(fmu, "controller", fmu_parameters(nominal, params, mpc)).start()
    plant = ArxPlant(plant_model)
    names = COMPARED + (() if mpc is None else ("qp_fallback",))
    rows = []
    try:
        for k in range(len(y_ref) - 1):
            for name, value in (("y_ref", y_ref[k]), ("y_ref_next", y_ref[k + 1]), ("y", plant.y)):
                slave.set(name, value)
            rows.append([slave.get(n) for n in names])
            slave.slave.doStep(k * params.T, params.T)
            plant.step(rows[-1][0])
    finally:
        slave.close()
    return np.array(rows)


def closed_loop_in_python(params, nominal, plant_model, y_ref, mpc=None):
    controller = SisoController(nominal, params) if mpc is None else MpcController(nominal, params, mpc)
    plant = ArxPlant(plant_model)
    rows = []
    for k in range(len(y_ref) - 1):
        result = controller.step(plant.y, y_ref[k], y_ref[k + 1])
        d = result.diagnostics
        rows.append([result.u] + [d[name] for name in COMPARED[1:]] + ([] if mpc is None else [d["qp_fallback"]]))
        plant.step(result.u)
    return np.array(rows)


def test_both_validate_with_no_problem(fmus):
    for fmu in fmus:
        assert validate_fmu(str(fmu)) == []


@pytest.mark.parametrize("case", CASES, ids=[f"{c[0].name}-{i}" for i, c in enumerate(CASES)])
@pytest.mark.plumbing
def test_native_fmu_equals_the_python_law_in_closed_loop(fmus, case):
    law, params, nominal, plant_model, y_ref = case
    expected = closed_loop_in_python(params, nominal, plant_model, y_ref)
    got = closed_loop_through_fmu(fmus[0], law, params, nominal, plant_model, y_ref)
    # 1e-12 of each signal's range: the same CasADi expressions in compiled C; u reaches O(10).
    scale = np.maximum(1.0, np.abs(expected).max(axis=0))
    assert_allclose(got / scale, expected / scale, rtol=0, atol=1e-12)


@pytest.mark.plumbing
def test_native_fmu_law_4_equals_the_python_mpc_in_closed_loop(fmus):
    law, params, nominal, plant_model, y_ref = MPC_CASE
    expected = closed_loop_in_python(params, nominal, plant_model, y_ref, MPC)
    got = closed_loop_through_fmu(fmus[0], law, params, nominal, plant_model, y_ref, MPC)
    # 1e-9 of each signal's range: the same QP solved by our C build of DAQP and by
    # CasADi's own DAQP (equal to the last bit here; a compiler that contracts a*b+c into one rounding
    # would change the last bits, which the closed loop carries on).
    scale = np.maximum(1.0, np.abs(expected).max(axis=0))
    assert_allclose(got / scale, expected / scale, rtol=0, atol=1e-9)
    u = got[:, 0]
    assert np.abs(u).max() <= params.u_max and np.abs(np.diff(np.r_[0.0, u])).max() <= MPC.du_max * (1 + 1e-12)
    assert np.abs(u).max() > 0.99 * params.u_max  # the bound is active somewhere, not just met


def test_law_4_without_bounds_takes_the_fmu_stand_in_for_none(fmus):
    """u_max and du_max at the FMU's 1e30 ("none") against the Python law with infinite bounds (Example 1's
    exact model: unbounded, MPC-PPC on Example 2's estimates leaves the funnel and grows without limit)."""
    law, params, _, plant_model, y_ref = MPC_CASE
    nominal = plant_model
    params, mpc = replace(params, u_max=math.inf), replace(MPC, du_max=math.inf)
    assert fmu_parameters(nominal, params, mpc)["du_max"] == 1e30
    expected = closed_loop_in_python(params, nominal, plant_model, y_ref[:201], mpc)
    got = closed_loop_through_fmu(fmus[0], law, params, nominal, plant_model, y_ref[:201], mpc)
    assert np.abs(expected[:, 0]).max() > 0.1  # the law acts
    # 1e-9 of each signal's range: as above; the bounds, 1e30 or inf, are never active.
    scale = np.maximum(1.0, np.abs(expected).max(axis=0))
    assert_allclose(got / scale, expected / scale, rtol=0, atol=1e-9)


def test_law_4_falls_back_and_logs_when_the_qp_is_rejected(tmp_path, capsys):
    """Built with the solver capped at one iteration, the QP is rejected at some samples: qp_fallback is 1
    there, each is logged, the bounds hold, and the FMU still equals the Python law."""
    capped = MpcParameters(horizon=FMU_MPC.horizon, moves=FMU_MPC.moves, max_iter=1)
    fmu = build_fmu(siso_fmu_spec(capped), tmp_path, tmp_path / "build")
    law, params, nominal, plant_model, y_ref = MPC_CASE
    mpc = replace(MPC, max_iter=1)
    capsys.readouterr()
    got = closed_loop_through_fmu(fmu, law, params, nominal, plant_model, y_ref[:201], mpc)
    log = capsys.readouterr().out  # fmpy's logger prints the FMU's messages
    expected = closed_loop_in_python(params, nominal, plant_model, y_ref[:201], mpc)
    fallback = len(COMPARED)
    fallbacks = int(got[:, fallback].sum())
    assert fallbacks > 0
    assert_allclose(got[:, fallback], expected[:, fallback], rtol=0, atol=0)  # the same samples fall back
    assert log.count("the QP solution of law 4 was rejected") == fallbacks
    u = got[:, 0]
    assert np.abs(u).max() <= params.u_max and np.abs(np.diff(np.r_[0.0, u])).max() <= mpc.du_max * (1 + 1e-12)
    # 1e-9 of each signal's range: as in the law-4 comparison above.
    scale = np.maximum(1.0, np.abs(expected).max(axis=0))
    assert_allclose(got / scale, expected / scale, rtol=0, atol=1e-9)


@pytest.mark.parametrize("case, mpc", [(case, None) for case in CASES] + [(MPC_CASE, MPC)],
                         ids=[f"{c[0].name}-{i}" for i, c in enumerate(CASES)] + ["MPC_PPC"])
@pytest.mark.plumbing
def test_pythonfmu_twin_equals_the_python_law(fmus, case, mpc):
    law, params, nominal, plant_model, y_ref = case
    expected = closed_loop_in_python(params, nominal, plant_model, y_ref[:301], mpc)
    got = call_in_fresh_process(closed_loop_through_fmu, fmus[1], law, params, nominal, plant_model, y_ref[:301],
                                mpc)
    # 1e-12 of each signal's range: CasADi's virtual machine against itself.
    scale = np.maximum(1.0, np.abs(expected).max(axis=0))
    assert_allclose(got / scale, expected / scale, rtol=0, atol=1e-12)


@pytest.mark.plumbing
def test_runs_in_libcosim_like_through_fmpy(fmus):
    rng = np.random.default_rng(4)
    inputs = {"y_ref": np.ones(200), "y_ref_next": np.ones(200), "y": rng.uniform(0.0, 1.0, 200)}
    outputs = ["u", "e", "rho"]
    engine = np.array(run_in_libcosim(fmus[0], inputs, outputs, step=5e-4))
    ours = run_steps(fmus[0], inputs, outputs, step=5e-4)[1:]
    # 1e-12: the same binary through two engines.
    assert_allclose(engine, ours, rtol=0, atol=1e-12)


@pytest.mark.parametrize("parameters, name", [
    ({"kappa": 1.0}, "kappa"),
    ({"rho_0": 0.01, "rho_inf": 0.05}, "rho_0"),
    ({"chi_lower_0": 0.0}, "chi_lower_0"),
    ({"b[1]": 0.0}, "b[1]"),
    ({"lambda": 0.2, "law": 1}, "lambda"),
    ({"ppc_q": 2000.0}, "ppc_q"),
    ({"T": -1e-3}, "T"),
    ({"shape_a": 0.0}, "shape_a"),
    ({"shape_b": -2.0}, "shape_b"),
])
def test_invalid_parameters_are_refused_naming_the_parameter(fmus, parameters, name, capsys):
    log = refusal_log(fmus[0], parameters, capsys)
    assert f"fmi2ExitInitializationMode: {name}: " in log and "expected" in log, log


def test_orders_outside_one_to_four_are_refused(fmus):
    slave = Slave(fmus[0], "orders")
    with pytest.raises(FMICallException):
        slave.set("na", 5)
    slave.close()


def test_step_must_equal_T_and_T_is_a_parameter(fmus):
    slave = Slave(fmus[0], "timing", {"T": 2e-3, "ppc_q": 100.0}).start()
    with pytest.raises(FMICallException):
        slave.slave.doStep(0.0, 1e-3)
    slave.close()
    slave = Slave(fmus[0], "timing2", {"T": 2e-3, "ppc_q": 100.0}).start()
    slave.slave.doStep(0.0, 2e-3)
    slave.slave.doStep(2e-3, 2e-3)
    slave.close()


def test_non_finite_input_is_refused_and_outputs_stay_finite(fmus):
    slave = Slave(fmus[0], "nan").start()
    for name, value in (("y_ref", 1.0), ("y_ref_next", 1.0), ("y", 0.2)):
        slave.set(name, value)
    u_applied = slave.get("u")
    slave.slave.doStep(0.0, 5e-4)
    rho_before = slave.get("rho")
    slave.set("y", math.nan)
    # Read before the step, the outputs come from the law's hold: finite, u(k-1) kept, flagged.
    assert all(math.isfinite(slave.get(n)) for n in ("u", "e", "rho", "bound_upper", "bound_lower"))
    assert slave.get("u") == u_applied and slave.get("measurement_hold") == 1.0
    with pytest.raises(FMICallException):
        slave.slave.doStep(5e-4, 5e-4)
    # The refused step left the state: the funnel did not shrink and u is still the held one.
    assert slave.get("rho") == rho_before and slave.get("u") == u_applied
    slave.close()


def test_leaving_the_funnel_is_reported(fmus):
    slave = Slave(fmus[0], "outside", {"rho_0": 0.5, "rho_inf": 0.05}).start()
    slave.set("y_ref", 1.0)
    slave.set("y_ref_next", 1.0)
    slave.set("y", -0.5)  # e = 1.5 > chi_upper_0 rho_0 = 2 * 0.5
    assert slave.get("outside_funnel") == 1.0
    assert math.isfinite(slave.get("u"))
    slave.close()


def test_twin_declares_what_the_pythonfmu_runtime_can_do(fmus):
    from fmpy import read_model_description

    native, twin = (read_model_description(str(f)) for f in fmus)
    assert twin.coSimulation.canBeInstantiatedOnlyOncePerProcess  # upstream runtime limit
    assert not twin.coSimulation.canHandleVariableCommunicationStepSize  # h must equal T
    assert not native.coSimulation.canHandleVariableCommunicationStepSize
    deps = {m: {u.variable.name: sorted(d.name for d in u.dependencies) for u in m.outputs} for m in (native, twin)}
    assert deps[native] == deps[twin]
    assert deps[native]["u"] == ["y", "y_ref", "y_ref_next"] and deps[native]["rho"] == []


@pytest.mark.parametrize("orders", ((1, 1), (3, 1), (1, 3), (4, 4)))
def test_every_order_through_one_binary(fmus, orders):
    """Coefficients above na, nb are masked: a random plant of each order, FMU == Python."""
    from plant_fmu.arx import ArxModel

    na, nb = orders
    rng = np.random.default_rng(10 * na + nb)
    model = ArxModel(tuple(rng.uniform(-0.2, 0.2, na)), (1.0,) + tuple(rng.uniform(-0.3, 0.3, nb - 1)))
    params = law_parameters(Law.OSAC_PPC, 300.0)
    y_ref = REFERENCES["sine_10hz"]()
    expected = closed_loop_in_python(params, model, model, y_ref)
    got = closed_loop_through_fmu(fmus[0], Law.OSAC_PPC, params, model, model, y_ref)
    scale = np.maximum(1.0, np.abs(expected).max(axis=0))
    # 1e-12 of each signal's range: compiled C of the same expressions; masked terms are exact zeros.
    assert_allclose(got / scale, expected / scale, rtol=0, atol=1e-12)


def test_a_step_of_two_samples_is_refused(fmus):
    slave = Slave(fmus[0], "double").start()
    with pytest.raises(FMICallException):
        slave.slave.doStep(0.0, 1e-3)  # a whole multiple of T = 0.5 ms, but a sampled law takes exactly T
    slave.close()


@pytest.mark.parametrize("parameters, name", [
    ({"u_max": 0.0}, "u_max"), ({"chi_upper_0": -1.0}, "chi_upper_0"), ({"rho_inf": -0.1}, "rho_inf"),
    ({"lambda": -0.5, "law": 2}, "lambda"), ({"kappa": math.nan}, "kappa"),
])
def test_more_invalid_parameters(fmus, parameters, name, capsys):
    slave = Slave(fmus[0], "bad2", parameters)
    with pytest.raises(FMICallException):
        slave.start()
    slave.close()
    log = capsys.readouterr().out
    assert f": {name}: " in log or f"parameter {name} = " in log, log


def test_law_4_instances_stepped_at_once_on_two_threads_equal_one_alone(fmus):
    """The QP solver's scratch (CasADi's slots and DAQP's arena) is per thread: two instances stepping law 4 at
    the same time, each on its own thread, give the bits of one instance stepping alone. (With one scratch per
    process the second thread's QP found no free slot and failed: a fallback at t = 0.)"""
    import threading

    native, _ = fmus

    def run(results, tag):
        slave = Slave(native, tag, {"law": MPC_PPC, "u_max": 0.3, "du_max": 0.02}).start()
        y, rows = 0.0, []
        try:
            for k in range(3000):
                reference = 1.0 if (k // 500) % 2 == 0 else -1.0
                for name, value in (("y", y), ("y_ref", reference), ("y_ref_next", reference)):
                    slave.set(name, value)
                slave.slave.doStep(k * 5e-4, 5e-4)
                rows.append([slave.get("u"), slave.get("qp_fallback")])
                y = 0.8 * y + 0.3 * rows[-1][0]  # a stable first-order plant, in the test
        finally:
            slave.close()
        results[tag] = np.array(rows)

    alone = {}
    run(alone, "alone")
    together = {}
    threads = [threading.Thread(target=run, args=(together, tag)) for tag in ("first", "second")]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert not alone["alone"][:, 1].any() and np.abs(alone["alone"][:, 0]).max() > 0.1  # law 4 at work
    for tag in ("first", "second"):
        assert together[tag].tobytes() == alone["alone"].tobytes(), tag
