"""GaitReference.fmu: valid, equal to the numpy reference, with its one-step preview; bad parameters refused."""

from __future__ import annotations

import numpy as np
import pytest
from fmpy import simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu
from numpy.testing import assert_allclose

from plant_fmu.gait_fmu import gait_fmu_spec
from plant_fmu.gait_reference import GaitParameters, evaluate

from fmu_slave import Slave, run_in_libcosim, run_steps


@pytest.fixture(scope="module")
def gait_fmu(builds):
    return builds.native("GaitReference")


def test_validates_with_no_problem(gait_fmu):
    assert validate_fmu(str(gait_fmu)) == []


def test_outputs_and_preview_equal_the_numpy_reference(gait_fmu):
    params = GaitParameters(scale=0.8, period=1.1, ramp_time=1.1)
    result = simulate_fmu(str(gait_fmu), stop_time=3.0, step_size=1e-3, output_interval=1e-3,
                          start_values={"scale": 0.8, "period": 1.1, "ramp_time": 1.1},
                          output=[f"{s}[{i}]" for s in ("q_ref", "q_ref_next", "dq_ref_next", "ddq_ref_next")
                                  for i in (1, 2, 3)])
    t = result["time"]
    q, _, _ = evaluate(params, t)
    q_next, dq_next, ddq_next = evaluate(params, t + 1e-3)
    for i in range(3):
        # 1e-12 absolute: the same formula in C and numpy; ddq reaches ~90 rad/s^2, hence its looser 1e-11.
        assert_allclose(result[f"q_ref[{i + 1}]"], q[:, i], rtol=0, atol=1e-12)
        assert_allclose(result[f"q_ref_next[{i + 1}]"], q_next[:, i], rtol=0, atol=1e-12)
        assert_allclose(result[f"dq_ref_next[{i + 1}]"], dq_next[:, i], rtol=0, atol=1e-12)
        assert_allclose(result[f"ddq_ref_next[{i + 1}]"], ddq_next[:, i], rtol=0, atol=1e-11)


@pytest.mark.parametrize("name, value", (("period", 0.0), ("ramp_time", -1.0), ("scale", np.nan)))
def test_bad_parameter_is_refused_at_initialization(gait_fmu, name, value):
    slave = Slave(gait_fmu, parameters={name: value})
    with pytest.raises(FMICallException):
        slave.start()
    slave.close()


@pytest.mark.plumbing
def test_libcosim_gives_the_fmpy_outputs(gait_fmu):
    outputs = ["q_ref[1]", "q_ref_next[2]", "ddq_ref_next[3]"]
    engine = np.array(run_in_libcosim(gait_fmu, {}, outputs, steps=500))
    ours = run_steps(gait_fmu, {}, outputs, steps=500)[1:]
    # 1e-12: the same binary through two engines.
    assert_allclose(engine, ours, rtol=0, atol=1e-12)


@pytest.mark.plumbing
def test_pythonfmu_twin_gives_the_same_reference(gait_fmu, builds):
    from fmu_builder.python_build import call_in_fresh_process

    twin = builds.twin("GaitReference")
    assert validate_fmu(str(twin)) == []
    outputs = ["q_ref[1]", "q_ref_next[2]", "dq_ref_next[3]", "ddq_ref_next[1]"]
    native = run_steps(gait_fmu, {}, outputs, steps=300)
    python = call_in_fresh_process(run_steps, twin, {}, outputs, None, 1e-3, 300)  # one load per process
    # 1e-11 absolute: C against CasADi's virtual machine; accelerations reach ~90 rad/s^2.
    assert_allclose(python, native, rtol=0, atol=1e-11)


def test_parameter_errors_are_the_fmu_texts_and_the_python_ones():
    """FmuSpec.parameter_errors: every refusal, in the words of fmi2ExitInitializationMode; GaitParameters
    raises the same message for the same condition."""
    spec = gait_fmu_spec()
    assert spec.parameter_errors({}) == []
    assert spec.parameter_errors({"period": 0.0, "T": -1.0}) == ["period: expected period > 0 (s)",
                                                                 "T: expected T > 0 (s)"]
    assert spec.parameter_errors({"scale": float("nan")}) == ["parameter scale = nan: expected a finite number"]
    with pytest.raises(ValueError, match=r"^period: expected period > 0 \(s\)$"):
        GaitParameters(period=0.0)


def test_the_preview_step_is_the_parameter_T_the_last_value_reference():
    spec = gait_fmu_spec()
    assert spec.step_size_parameter == "T" and spec.value_reference("T") == len(spec.variables) - 1
    assert [spec.value_reference(name) for name in ("scale", "period", "ramp_time", "q_ref[1]")] == [0, 1, 2, 3]
