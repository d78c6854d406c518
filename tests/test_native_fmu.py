"""The native FMU mechanism, through ARXPlant.fmu: validity, numbers, state machine, FMU state, faults."""

from __future__ import annotations

import ctypes
import math

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu
from numpy.testing import assert_allclose

from plant_fmu.arx import ArxModel, ArxPlant
from plant_fmu.arx_fmu import arx_fmu_spec

from fmu_slave import Slave, run_in_libcosim


@pytest.fixture(scope="module")
def arx_fmu(builds):
    return builds.native("ARXPlant")


#: The FMU's default sample time (s): each doStep below is one internal step.
T = arx_fmu_spec().step_size
THIRD_ORDER = ArxModel(a=(-1.2, 0.5, -0.1), b=(0.8, 0.3))


def third_order_parameters():
    params = {"na": 3, "nb": 2, "y_0": 0.25}
    for i in range(4):
        params[f"a[{i + 1}]"] = THIRD_ORDER.a[i] if i < 3 else 9.0  # 9.0 above na must be ignored
        params[f"b[{i + 1}]"] = THIRD_ORDER.b[i] if i < 2 else 9.0
    return params


def test_validates_with_no_problem(arx_fmu):
    assert validate_fmu(str(arx_fmu)) == []


@pytest.mark.plumbing
def test_fmu_equals_python_plant(arx_fmu):
    """Native FMU == the CasADi step from Python, orders chosen by parameter (na=3, nb=2), at rest at y_0."""
    slave = Slave(arx_fmu, parameters=third_order_parameters()).start()
    plant = ArxPlant(THIRD_ORDER, y0=0.25)
    u = np.random.default_rng(3).normal(size=200)
    try:
        for k, u_k in enumerate(u):
            # 1e-12: the same arithmetic in C and through CasADi's virtual machine.
            assert_allclose(slave.get("y"), plant.y, rtol=1e-12, atol=1e-12)
            slave.set("u", u_k)
            slave.slave.doStep(k * T, T)
            plant.step(u_k)
    finally:
        slave.close()


def test_do_step_before_initialization_is_an_error(arx_fmu):
    slave = Slave(arx_fmu)
    with pytest.raises(FMICallException):
        slave.slave.doStep(0.0, T)
    slave.close()


@pytest.mark.parametrize("h", (0.5 * T, 1.5 * T, 0.0, -T, math.nan, math.inf))
def test_step_not_a_whole_number_of_internal_steps_is_rejected(arx_fmu, h):
    slave = Slave(arx_fmu).start()
    with pytest.raises(FMICallException):
        slave.slave.doStep(0.0, h)
    slave.close()


def test_refused_calls_enter_the_error_state_and_reset_recovers(arx_fmu):
    """FMI 2: after fmi2Error only fmi2Reset or fmi2SetFMUstate lead on."""
    slave = Slave(arx_fmu)
    with pytest.raises(FMICallException):
        slave.set("na", 5)  # allowed range 1..4
    with pytest.raises(FMICallException):
        slave.slave.setupExperiment(startTime=0.0)  # the instance is in its error state
    slave.slave.reset()
    slave.start()
    with pytest.raises(FMICallException):
        slave.set("a[1]", 0.3)  # parameters are fixed after initialization
    slave.slave.reset()
    slave.start()
    with pytest.raises(FMICallException):
        slave.slave.setReal([slave.vr["y"]], [1.0])  # outputs cannot be set
    slave.slave.reset()
    slave.start()
    with pytest.raises(FMICallException):
        slave.slave.getReal([999])  # no such value reference
    slave.slave.reset()
    slave.start()
    slave.slave.terminate()
    with pytest.raises(FMICallException):
        slave.slave.doStep(0.0, T)  # terminated
    slave.close()


@pytest.mark.parametrize("t", (math.nan, math.inf, 0.4 * T))
def test_wrong_or_non_finite_time_is_rejected(arx_fmu, t):
    slave = Slave(arx_fmu).start()
    with pytest.raises(FMICallException):
        slave.slave.doStep(t, T)
    slave.close()


def test_time_check_holds_late_in_a_long_run(arx_fmu):
    """At t = 1e6 s a communication point 0.4 ms off is still refused (tolerance scales with dt, not t)."""
    slave = Slave(arx_fmu)
    slave.slave.setupExperiment(startTime=1e6)
    slave.slave.enterInitializationMode()
    slave.slave.exitInitializationMode()
    slave.slave.doStep(1e6, T)
    with pytest.raises(FMICallException):
        slave.slave.doStep(1e6 + T + 0.4 * T, T)
    slave.close()


def test_deserializing_foreign_bytes_is_refused(arx_fmu):
    slave = Slave(arx_fmu).start()
    state = slave.slave.getFMUstate()
    good = slave.slave.serializeFMUstate(state)
    bad = bytes(len(good))
    with pytest.raises(FMICallException):
        slave.slave.deSerializeFMUstate(bad)
    slave.close()


def test_two_instances_are_independent(arx_fmu):
    one, two = Slave(arx_fmu, "one").start(), Slave(arx_fmu, "two").start()
    one.set("u", 1.0)
    two.set("u", -2.0)
    for k in range(5):
        one.slave.doStep(k * T, T)
    two.slave.doStep(0.0, T)
    alone = Slave(arx_fmu, "alone").start()
    alone.set("u", 1.0)
    for k in range(5):
        alone.slave.doStep(k * T, T)
    assert one.get("y") == alone.get("y")
    # From rest, y(1) = b_1 u(0) with the default b_1, Eq. 29's printed 0.4906 (the other terms are exact zeros).
    assert two.get("y") == 0.4906 * -2.0
    for slave in (one, two, alone):
        slave.close()


def test_get_set_state_reproduces_the_continuation_bit_for_bit(arx_fmu):
    slave = Slave(arx_fmu).start()
    u = np.random.default_rng(5).normal(size=40)
    for k in range(20):
        slave.set("u", u[k])
        slave.slave.doStep(k * T, T)
    state = slave.slave.getFMUstate()
    serialized = slave.slave.serializeFMUstate(state)

    def continuation():
        out = []
        for k in range(20, 40):
            slave.set("u", u[k])
            slave.slave.doStep(k * T, T)
            out.append(slave.get("y"))
        return out

    first = continuation()
    slave.slave.setFMUstate(state)
    second = continuation()
    slave.slave.setFMUstate(slave.slave.deSerializeFMUstate(serialized))
    third = continuation()
    assert first == second == third
    slave.slave.freeFMUstate(state)
    slave.close()


@pytest.mark.parametrize("bad", (math.nan, math.inf))
def test_non_finite_input_is_an_error_and_leaves_the_state(arx_fmu, bad):
    slave, reference = Slave(arx_fmu).start(), Slave(arx_fmu, "reference").start()
    for s in (slave, reference):
        s.set("u", 1.0)
        s.slave.doStep(0.0, T)
    slave.set("u", bad)
    with pytest.raises(FMICallException):
        slave.slave.doStep(T, T)
    # The instance is in its error state (outputs still readable) and its state is unchanged.
    assert slave.get("y") == reference.get("y")
    for s in (slave, reference):
        s.close()


@pytest.mark.plumbing
def test_runs_in_libcosim_with_the_same_outputs(arx_fmu):
    """libcosim (DNV, via libcosimpy), an independent engine, gives what fmpy gives."""
    u = np.random.default_rng(11).normal(size=30)
    engine = [row[0] for row in run_in_libcosim(arx_fmu, {"u": u}, ["y"], step=T)]
    slave = Slave(arx_fmu).start()
    ours = []
    for k, u_k in enumerate(u):
        slave.set("u", u_k)
        slave.slave.doStep(k * T, T)
        ours.append(slave.get("y"))
    slave.close()
    # 1e-12: the same binary; only the engine differs.
    assert_allclose(engine, ours, rtol=1e-12, atol=1e-12)


NATIVE = ("ARXPlant", "GaitReference", "SEAExoskeleton", "PPCSisoController", "PPCExoController")


def started_with_stop_time(fmu, stop_steps: int):
    """An initialized instance whose experiment stops after ``stop_steps`` default steps; (slave, step)."""
    slave = Slave(fmu)
    step = float(slave.description.defaultExperiment.stepSize)
    slave.slave.setupExperiment(startTime=0.0, stopTime=stop_steps * step)
    slave.slave.enterInitializationMode()
    slave.slave.exitInitializationMode()
    return slave, step


@pytest.mark.parametrize("name", NATIVE)
def test_a_step_past_stop_time_is_an_error(builds, name):
    """FMI 2: with stopTime defined, a step that would end after it returns fmi2Error (and the error is
    sticky); steps up to stopTime itself succeed."""
    slave, step = started_with_stop_time(builds.native(name), 3)
    for k in range(3):
        slave.slave.doStep(k * step, step)
    with pytest.raises(FMICallException):
        slave.slave.doStep(3 * step, step)
    with pytest.raises(FMICallException):
        slave.slave.terminate()  # fine after a step, refused in the error state: only reset or setFMUstate lead on
    slave.close()


@pytest.mark.parametrize("stop", (-1e-3, math.nan, math.inf))
def test_a_stop_time_before_the_start_or_not_finite_is_refused(builds, stop):
    slave = Slave(builds.native("ARXPlant"))
    with pytest.raises(FMICallException):
        slave.slave.setupExperiment(startTime=0.0, stopTime=stop)
    slave.close()


NOT_PROVIDED = {  # function -> its arguments after the instance (all null: the call is refused before use)
    "fmi2CancelStep": (),
    "fmi2GetDirectionalDerivative": (None, 0, None, 0, None, None),
    "fmi2SetRealInputDerivatives": (None, 0, None, None),
    "fmi2GetRealOutputDerivatives": (None, 0, None, None),
}


@pytest.mark.parametrize("name", NATIVE)
@pytest.mark.parametrize("function", sorted(NOT_PROVIDED))
def test_a_function_not_provided_returns_an_error_that_sticks(builds, name, function):
    """fmi2Error puts the instance in the error state whatever returned it: the next doStep, which would
    succeed otherwise, is refused too, and fmi2Reset leads on."""
    slave, step = started_with_stop_time(builds.native(name), 10)
    call = getattr(slave.slave.dll, function)
    call.restype = ctypes.c_int
    assert call(ctypes.c_void_p(slave.slave.component), *NOT_PROVIDED[function]) == 3  # fmi2Error
    with pytest.raises(FMICallException):
        slave.slave.doStep(0.0, step)
    slave.slave.reset()
    slave.start()
    slave.slave.doStep(0.0, step)
    slave.close()


@pytest.mark.parametrize("name", NATIVE)
def test_a_step_of_a_million_internal_steps_is_refused_at_once(builds, name, capsys):
    """One doStep runs its internal steps synchronously and cannot be cancelled: 1e6 internal steps or more
    are refused before any is taken, saying why (before, ARXPlant took 25 s for 1e9 and SEAExoskeleton ran on)."""
    slave = Slave(builds.native(name)).start()
    dt = float(slave.description.defaultExperiment.stepSize)
    with pytest.raises(FMICallException):
        slave.slave.doStep(0.0, 1e9 * dt)
    assert "one doStep takes fewer than 1000000" in capsys.readouterr().out
    slave.close()


def test_the_largest_step_is_taken(arx_fmu):
    """999 999 internal steps in one doStep: accepted (ARXPlant takes them in well under a second)."""
    slave = Slave(arx_fmu).start()
    slave.slave.doStep(0.0, 999_999 * T)
    slave.close()
