"""SEAExoskeleton.fmu, native and pythonfmu: valid, equal to the CasADi model, and robust."""

from __future__ import annotations

import math
import shutil

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu
from numpy.testing import assert_allclose

import plant_fmu.sea_model as sm
from fmu_builder.python_build import call_in_fresh_process
from plant_fmu.sea_parameters import PARAMETER_NAMES, TRUE_PLANT, fmi_name, parameter_vector

from fmu_slave import Slave, run_in_libcosim

Q_0 = {"q_0[1]": 0.2, "q_0[2]": 0.3, "q_0[3]": 0.1}
TORQUES = [f"tau_cmd[{i}]" for i in (1, 2, 3)]
ANGLES = [f"q[{i}]" for i in (1, 2, 3)]
OUTPUTS = [fmi_name(name) for name in sm.OUTPUT_NAMES]


@pytest.fixture(scope="module")
def fmus(builds):
    return builds.native("SEAExoskeleton"), builds.twin("SEAExoskeleton")


def reference_parameters() -> np.ndarray:
    p = parameter_vector(TRUE_PLANT)
    for name, value in Q_0.items():
        p[PARAMETER_NAMES.index(name.replace("[", "_").rstrip("]"))] = value
    return p


def command(n: int) -> np.ndarray:
    """Gravity torque at q_0 plus 1 and 2.3 Hz sines (N m), per 1 ms step."""
    x0 = np.asarray(sm.sea_initial_state()(reference_parameters())).ravel()
    t = np.arange(n)[:, None] * 1e-3
    return x0[12:15] + np.array([30.0, -25.0, 8.0]) * np.sin(2 * np.pi * t) \
        + np.array([15.0, -12.0, 4.0]) * np.sin(2 * np.pi * 2.3 * t + 1.0)


def run_slave(fmu, tau, name="instance"):
    slave = Slave(fmu, name, Q_0).start()
    out = []
    try:
        for k, row in enumerate(tau):
            out.append([slave.get(o) for o in OUTPUTS])
            for i, value in enumerate(row):
                slave.set(TORQUES[i], value)
            slave.slave.doStep(k * 1e-3, 1e-3)
    finally:
        slave.close()
    return np.array(out)


def test_both_validate_with_no_problem(fmus):
    for fmu in fmus:
        assert validate_fmu(str(fmu)) == []


@pytest.mark.plumbing
def test_native_pythonfmu_and_casadi_agree(fmus):
    """Same input sequence, 0.5 s: the two FMUs and the CasADi step give the same outputs."""
    tau = command(500)
    p = reference_parameters()
    x = np.asarray(sm.sea_initial_state()(p)).ravel()
    expected = []
    for row in tau:
        expected.append(np.asarray(sm.sea_output()(x, row, p)).ravel())
        x = np.asarray(sm.sea_step()(x, row, p)).ravel()
    expected = np.array(expected)
    native = run_slave(fmus[0], tau)
    python = call_in_fresh_process(run_slave, fmus[1], tau, "python")  # one pythonfmu load per process
    scale = np.maximum(1.0, np.abs(expected).max(axis=0))
    # 1e-10 of each signal's range: compiled C and CasADi's virtual machine round differently.
    assert_allclose(native / scale, expected / scale, rtol=0, atol=1e-10)
    assert_allclose(python / scale, expected / scale, rtol=0, atol=1e-10)
    assert np.ptp(expected[:, 0]) > 0.1, "the hip must really move in this test"


@pytest.mark.plumbing
def test_libcosim_gives_the_fmpy_outputs(fmus):
    tau = command(300)
    engine = np.array(run_in_libcosim(fmus[0], {name: tau[:, i] for i, name in enumerate(TORQUES)}, ANGLES,
                                      parameters=Q_0))
    ours = run_slave(fmus[0], np.vstack([tau, tau[-1:]]))[1:, :3]  # outputs after each step
    # 1e-12: the same binary through two engines.
    assert_allclose(engine, ours, rtol=0, atol=1e-12)


def test_state_machine_and_faults(fmus):
    native = fmus[0]
    unstarted = Slave(native, "unstarted")
    with pytest.raises(FMICallException):
        unstarted.slave.doStep(0.0, 1e-3)
    unstarted.close()

    slave = Slave(native, "one", Q_0).start()
    other = Slave(native, "two").start()
    alone = Slave(native, "alone").start()
    for k in range(50):
        slave.set("tau_cmd[1]", 5.0)
        slave.slave.doStep(k * 1e-3, 1e-3)
        for s in (other, alone):
            s.set("tau_cmd[2]", -1.0)
            s.slave.doStep(k * 1e-3, 1e-3)
    assert [other.get(o) for o in OUTPUTS] == [alone.get(o) for o in OUTPUTS], \
        "a second instance is not disturbed by the first"
    alone.close()

    state = slave.slave.getFMUstate()
    continuation = []
    for attempt in range(2):
        values = []
        for k in range(50, 80):
            slave.slave.doStep(k * 1e-3, 1e-3)
            values.append([slave.get(o) for o in OUTPUTS])
        continuation.append(values)
        slave.slave.setFMUstate(state)
    assert continuation[0] == continuation[1], "get/set FMU state reproduces the continuation bit for bit"

    before = [slave.get(o) for o in OUTPUTS]
    for bad in (math.nan, math.inf):
        slave.set("tau_cmd[2]", bad)
        with pytest.raises(FMICallException):
            slave.slave.doStep(50e-3, 1e-3)
        assert [slave.get(o) for o in OUTPUTS] == before, "a rejected step leaves the state as it was"
        slave.slave.setFMUstate(state)
    slave.slave.freeFMUstate(state)
    slave.close()
    other.close()


def test_communication_step_must_be_whole_substeps(fmus):
    slave = Slave(fmus[0], "steps").start()
    slave.slave.doStep(0.0, 0.5e-3)  # two substeps of 0.25 ms
    with pytest.raises(FMICallException):
        slave.slave.doStep(0.5e-3, 0.3e-3)
    slave.close()


@pytest.mark.plumbing
def test_pythonfmu_twin_runs_in_libcosim(fmus):
    """The pythonfmu twin in libcosim equals the native FMU in libcosim (own process: one load each)."""
    tau = command(100)
    inputs = {name: tau[:, i] for i, name in enumerate(TORQUES)}
    native = np.array(run_in_libcosim(fmus[0], inputs, ANGLES, parameters=Q_0))
    python = np.array(call_in_fresh_process(run_in_libcosim, fmus[1], inputs, ANGLES, 1e-3, Q_0))
    # 1e-10 rad: C against CasADi's virtual machine, as above.
    assert_allclose(python, native, rtol=0, atol=1e-10)


@pytest.mark.parametrize("name, value", (("K[1]", 0.0), ("v_s", 0.0), ("T_c", -1e-3), ("q_0[2]", 4.0),
                                         ("m[1]", math.nan)))
def test_bad_parameter_is_refused_at_initialization(fmus, name, value):
    slave = Slave(fmus[0], "bad", {name: value})
    with pytest.raises(FMICallException):
        slave.start()
    slave.close()


def test_coupling_is_an_integer_switch(fmus):
    slave = Slave(fmus[0], "switch")
    with pytest.raises(FMICallException):
        slave.set("coupling", 2)
    slave.close()


@pytest.mark.skipif(shutil.which("objdump") is None, reason="objdump (binutils) is not installed")
def test_the_substep_calls_libm_no_more_than_the_bench_says_and_the_model_needs(builds, tmp_path):
    """The machine code of the FMU's substep, compiled with the FMUs' flags: the friction's tanh and the angles'
    sines at least as often as the model needs them (fewer would mean a lost term), the lag's exp exactly twice
    (5 without -fno-math-errno: the flag is in effect), and the bench's table reads the same counts."""
    from orchestration.paper.plant_cost import MODEL_NEEDS, plant_cost_lines, substep_machine_code

    sources = builds.native_build("SEAExoskeleton") / "sources"
    calls, operations = substep_machine_code(sources, "SEAExoskeleton", tmp_path)
    assert calls["tanh"] >= MODEL_NEEDS["tanh"] and calls["exp"] == MODEL_NEEDS["exp"]
    # A sincos gives both; a lone sin or cos one of them: 12 angles need 12 of each.
    assert calls["sincos"] + calls["sin"] >= 12 and calls["sincos"] + calls["cos"] >= 12
    assert 1000 < operations < 10000, operations
    table = plant_cost_lines(sources, "SEAExoskeleton", 1000.0, tmp_path)
    rows = {line.split()[0]: line.split()[1:] for line in table[2:]}
    assert int(rows["tanh"][0]) == calls["tanh"] and int(rows["arithmetic"][1]) == operations
