"""PPCExoController.fmu: valid, equal to the Python law on the SEA leg, independent, strict about its inputs."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu
from numpy.testing import assert_allclose

from controller_fmu.exo_fmu import exo_fmu_spec
from controller_fmu.exo_laws import ExoControllerParameters, ExoMode, exo_law_function, fmu_parameters
from controller_fmu import exo_mpc
from controller_fmu.exo_mpc import ExoMpcController, default_mpc
from controller_fmu.exo_laws import initial_state, parameter_vector
from fmu_builder import build_fmu
from fmu_builder.python_build import call_in_fresh_process
from plant_fmu.gait_reference import GaitParameters, evaluate
from plant_fmu.sea_model import sea_initial_state, sea_step
from plant_fmu.sea_parameters import TRUE_PLANT, parameter_vector as plant_vector

from fmu_slave import Slave, refusal_log, run_in_libcosim, run_steps

JOINTS = (1, 2, 3)
INPUT_BASES = ("q_ref", "q_ref_next", "dq_ref_next", "ddq_ref_next", "q", "theta_m")
OUTPUT_NAMES = [f"{base}[{i}]" for base in ("tau", "e", "rho", "bound_upper", "bound_lower") for i in JOINTS]
#: Table 2 of the paper, the controller's defaults.
TABLE2 = ExoControllerParameters()


@pytest.fixture(scope="module")
def fmus(builds):
    return builds.native("PPCExoController"), builds.twin("PPCExoController")


def gait_rows(n):
    """Reference rows [q_ref(k), q_ref(k+1), dq_ref(k+1), ddq_ref(k+1)] of the gait with its start ramp."""
    t = np.arange(n + 1) * 1e-3
    q, dq, ddq = evaluate(GaitParameters(), t)
    return np.hstack([q[:-1], q[1:], dq[1:], ddq[1:]])


def leg_at_the_gait_start():
    """The true leg's parameters, at rest at the reference's first posture."""
    q_0 = evaluate(GaitParameters(), np.zeros(1))[0][0]
    return plant_vector(dataclasses.replace(TRUE_PLANT, q_0=tuple(float(v) for v in q_0)))


def measured(reference, x_plant):
    """The controller's input row: the reference rows, then the leg's link and motor angles."""
    return np.concatenate([reference, x_plant[:3], x_plant[6:9]])


def python_law(params):
    """One sample of the controller from Python: ``step(w) -> (tau, diag)``, the state kept inside."""
    if params.mode == ExoMode.MPC_FF_PPC:
        return ExoMpcController(params).step
    law, p, state = exo_law_function(), parameter_vector(params), [initial_state(params)]

    def step(w):
        tau, state[0], diag = law(state[0], w, p)
        return np.asarray(tau).ravel(), np.asarray(diag).ravel()
    return step


def closed_loop_in_python(params, n):
    """The CasADi law and the plant's CasADi step in one plain loop: tau, e, rho, bounds per sample."""
    step = python_law(params)
    p_plant = leg_at_the_gait_start()
    x_plant = np.asarray(sea_initial_state()(p_plant)).ravel()
    rows = []
    for reference in gait_rows(n):
        tau, diag = step(measured(reference, x_plant))
        rows.append(np.concatenate([tau, diag[:12]]))
        x_plant = np.asarray(sea_step()(x_plant, tau, p_plant)).ravel()
    return np.array(rows)


def closed_loop_through_fmu(fmu, params, n):
    """The FMU as controller of the Python plant, Gauss-Seidel: tau(k) read from the inputs of t_k."""
    slave = Slave(fmu, "controller", fmu_parameters(params)).start()
    p_plant = leg_at_the_gait_start()
    x_plant = np.asarray(sea_initial_state()(p_plant)).ravel()
    rows = []
    try:
        for k, reference in enumerate(gait_rows(n)):
            values = measured(reference, x_plant)
            for block, base in enumerate(INPUT_BASES):
                for i in JOINTS:
                    slave.set(f"{base}[{i}]", values[3 * block + i - 1])
            rows.append([slave.get(name) for name in OUTPUT_NAMES])
            slave.slave.doStep(k * 1e-3, 1e-3)
            x_plant = np.asarray(sea_step()(x_plant, rows[-1][:3], p_plant)).ravel()
    finally:
        slave.close()
    return np.array(rows)


def test_both_validate_with_no_problem(fmus):
    for fmu in fmus:
        assert validate_fmu(str(fmu)) == []


@pytest.mark.parametrize("mode", list(ExoMode), ids=lambda m: m.name)
@pytest.mark.plumbing
def test_native_fmu_equals_the_python_law_on_the_sea_leg(fmus, mode):
    params = dataclasses.replace(TABLE2, mode=mode)
    expected = closed_loop_in_python(params, 400)
    got = closed_loop_through_fmu(fmus[0], params, 400)
    # 1e-12 of each signal's range: the same CasADi expressions in compiled C; tau reaches O(10) N.m.
    # 1e-9 in mode 3: its QPs are solved by our C build of DAQP against CasADi's own DAQP.
    scale = np.maximum(1.0, np.abs(expected).max(axis=0))
    assert_allclose(got / scale, expected / scale, rtol=0, atol=1e-9 if mode == ExoMode.MPC_FF_PPC else 1e-12)


@pytest.mark.parametrize("mode", [ExoMode.PID_FF_PPC, ExoMode.MPC_FF_PPC], ids=lambda m: m.name)
@pytest.mark.plumbing
def test_pythonfmu_twin_equals_the_python_law(fmus, mode):
    params = dataclasses.replace(TABLE2, mode=mode)
    expected = closed_loop_in_python(params, 150)
    got = call_in_fresh_process(closed_loop_through_fmu, fmus[1], params, 150)
    # 1e-12 of each signal's range: CasADi's virtual machine against itself.
    scale = np.maximum(1.0, np.abs(expected).max(axis=0))
    assert_allclose(got / scale, expected / scale, rtol=0, atol=1e-12)


def test_twin_has_the_same_interface(fmus):
    native, twin = (read_model_description(str(f)) for f in fmus)
    def rows(model):
        # Start values to 14 digits: pythonfmu writes them with fewer digits than repr.
        return [(v.name, v.causality, v.type, v.unit, v.min, v.max,
                 None if v.start is None else float(f"{float(v.start):.14g}")) for v in model.modelVariables]

    assert rows(native) == rows(twin)
    deps = {u.variable.name: sorted(d.name for d in u.dependencies) for u in native.outputs}
    # The feed-forward at the measured state couples the joints through both encoders.
    assert {"q[1]", "q[2]", "theta_m[3]"} <= set(deps["tau[1]"])
    assert deps["rho[1]"] == [] and {"q[1]", "q_ref[1]"} <= set(deps["e[1]"])


def _random_inputs(n, seed):
    rng = np.random.default_rng(seed)
    return {f"{base}[{i}]": rng.normal(scale=0.05, size=n) for base in INPUT_BASES for i in JOINTS}


@pytest.mark.plumbing
def test_runs_in_libcosim_like_through_fmpy(fmus):
    inputs = _random_inputs(200, 4)
    outputs = ["tau[1]", "tau[2]", "tau[3]", "rho[1]", "e[3]"]
    engine = np.array(run_in_libcosim(fmus[0], inputs, outputs))
    ours = run_steps(fmus[0], inputs, outputs)[1:]
    # 1e-12: the same binary through two engines.
    assert_allclose(engine, ours, rtol=0, atol=1e-12)


def test_two_instances_are_independent(fmus):
    a, b = _random_inputs(30, 1), _random_inputs(30, 2)
    alone = run_steps(fmus[0], a, ["tau[1]", "tau[3]"])
    one, two = Slave(fmus[0], "one").start(), Slave(fmus[0], "two").start()
    rows = [[one.get("tau[1]"), one.get("tau[3]")]]
    for k in range(30):
        for slave, inputs in ((one, a), (two, b)):
            for name, values in inputs.items():
                slave.set(name, values[k])
            slave.slave.doStep(k * 1e-3, 1e-3)
        rows.append([one.get("tau[1]"), one.get("tau[3]")])
    one.close()
    two.close()
    assert np.array_equal(np.array(rows), alone)


def test_get_set_state_reproduces_the_continuation_bit_for_bit(fmus):
    inputs = _random_inputs(40, 5)
    slave = Slave(fmus[0]).start()

    def advance(ks):
        out = []
        for k in ks:
            for name, values in inputs.items():
                slave.set(name, values[k])
            slave.slave.doStep(k * 1e-3, 1e-3)
            out.append([slave.get(n) for n in OUTPUT_NAMES])
        return out

    advance(range(20))
    state = slave.slave.getFMUstate()
    serialized = slave.slave.serializeFMUstate(state)
    first = advance(range(20, 40))
    slave.slave.setFMUstate(state)
    second = advance(range(20, 40))
    slave.slave.setFMUstate(slave.slave.deSerializeFMUstate(serialized))
    third = advance(range(20, 40))
    assert first == second == third
    slave.slave.freeFMUstate(state)
    slave.close()


@pytest.mark.parametrize("parameters, name", [
    ({"kappa[2]": 1.0}, "kappa[2]"),
    ({"rho_0[1]": 0.01, "rho_inf[1]": 0.05}, "rho_0[1]"),
    ({"chi_upper_0[3]": 0.0}, "chi_upper_0[3]"),
    ({"ppc_q[1]": 1500.0}, "ppc_q[1]"),
    ({"Kd[2]": -1.0}, "Kd[2]"),
    ({"tau_max[1]": 0.0}, "tau_max[1]"),
    ({"T": -1e-3}, "T"),
])
def test_invalid_parameters_are_refused_naming_the_parameter(fmus, parameters, name, capsys):
    log = refusal_log(fmus[0], parameters, capsys)
    assert f"fmi2ExitInitializationMode: {name}: " in log and "expected" in log, log


@pytest.mark.parametrize("parameters", [{"mode": 4}, {"nominal_N[2]": 0.0}, {"nominal_J_m[1]": -1e-5}, {"nominal_coupling": 2}, {"mpc_horizon": 5},
                                        {"dtau_max[2]": 0.0}])
def test_out_of_range_parameters_are_refused(fmus, parameters):
    slave = Slave(fmus[0], "range", parameters)
    with pytest.raises(FMICallException):  # when set, or at the latest at fmi2ExitInitializationMode
        slave.start()
    slave.close()


def test_step_must_equal_T(fmus):
    slave = Slave(fmus[0], "timing").start()
    with pytest.raises(FMICallException):
        slave.slave.doStep(0.0, 2e-3)
    slave.close()


@pytest.mark.parametrize("bad", (math.nan, math.inf))
def test_non_finite_input_is_refused_and_outputs_stay_finite(fmus, bad):
    slave = Slave(fmus[0], "nan").start()
    for name, values in _random_inputs(1, 9).items():
        slave.set(name, values[0])
    tau_applied = [slave.get(f"tau[{i}]") for i in JOINTS]
    slave.slave.doStep(0.0, 1e-3)
    rho_before = slave.get("rho[1]")
    slave.set("q[2]", bad)
    assert all(math.isfinite(slave.get(n)) for n in OUTPUT_NAMES)
    assert slave.get("measurement_hold") == 1.0
    with pytest.raises(FMICallException):
        slave.slave.doStep(1e-3, 1e-3)
    # The refused step left the state: the funnel did not shrink, the torque is the held one.
    assert slave.get("rho[1]") == rho_before
    assert [slave.get(f"tau[{i}]") for i in JOINTS] == tau_applied
    slave.close()


def test_leaving_the_funnel_is_reported(fmus):
    slave = Slave(fmus[0], "outside").start()
    slave.set("q_ref[2]", 2.5)  # e = 2.5 rad > rho_0 = 2 rad (Table 2)
    assert slave.get("outside_funnel[2]") == 1.0 and slave.get("outside_funnel[1]") == 0.0
    assert math.isfinite(slave.get("tau[2]"))
    slave.close()


def test_documentation_lists_every_variable(fmus):
    import zipfile

    with zipfile.ZipFile(fmus[0]) as archive:
        page = archive.read("documentation/index.html").decode()
    for v in read_model_description(str(fmus[0])).modelVariables:
        assert f"<code>{v.name}</code>" in page, v.name


@pytest.mark.plumbing
def test_mode_3_falls_back_joint_by_joint_like_python(tmp_path, capsys):
    """Built with the solver capped at two iterations, mode 3 rejects some QPs: the native FMU falls back at the
    same joints and samples as the Python law (one joint's failed QP leaves the others' alone), logs each
    fallback, keeps the torque bounds, and gives the same torques."""
    capped = dataclasses.replace(default_mpc(), max_iter=2)
    fmu = build_fmu(exo_fmu_spec(mpc=capped), tmp_path, tmp_path / "build")
    params = dataclasses.replace(TABLE2, mode=ExoMode.MPC_FF_PPC)
    controller = ExoMpcController(params, capped)
    p_plant = leg_at_the_gait_start()
    x_plant = np.asarray(sea_initial_state()(p_plant)).ravel()
    slave = Slave(fmu, "capped", fmu_parameters(params)).start()
    expected, got = [], []
    capsys.readouterr()
    try:
        for k, reference in enumerate(gait_rows(200)):
            w = measured(reference, x_plant)
            tau, diag = controller.step(w)
            expected.append(np.concatenate([tau, exo_mpc.diagnostic(diag, "qp_fallback")]))
            for block, base in enumerate(INPUT_BASES):
                for i in JOINTS:
                    slave.set(f"{base}[{i}]", w[3 * block + i - 1])
            got.append([slave.get(f"{name}[{i}]") for name in ("tau", "qp_fallback") for i in JOINTS])
            slave.slave.doStep(k * 1e-3, 1e-3)
            x_plant = np.asarray(sea_step()(x_plant, tau, p_plant)).ravel()
    finally:
        slave.close()
    log = capsys.readouterr().out  # fmpy's logger prints the FMU's messages
    expected, got = np.array(expected), np.array(got)
    fallbacks = expected[:, 3:].sum(axis=0)
    assert fallbacks.sum() > 0 and (fallbacks < len(expected)).any()  # some fall back, not all
    assert_allclose(got[:, 3:], expected[:, 3:], rtol=0, atol=0)  # the same joints at the same samples
    assert log.count("the QP solution of mode 3 was rejected") == int(fallbacks.sum())
    # 1e-9 of the torque's range: our C build of DAQP against CasADi's own, as in the closed-loop test.
    scale = max(1.0, np.abs(expected[:, :3]).max())
    assert_allclose(got[:, :3] / scale, expected[:, :3] / scale, rtol=0, atol=1e-9)
    assert np.all(np.abs(got[:, :3]) <= np.array(params.tau_max) * (1 + 1e-12))
