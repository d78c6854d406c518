"""The pythonfmu twin of a native FMU: same variables, same numbers, same faults."""

from __future__ import annotations

import math

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu
from numpy.testing import assert_allclose

from fmu_builder.python_build import call_in_fresh_process

from fmu_slave import Slave, run_steps


@pytest.fixture(scope="module")
def twins(builds):
    return builds.native("ARXPlant"), builds.twin("ARXPlant")


@pytest.mark.plumbing
def test_twin_validates_and_has_the_same_variables(twins):
    native, python = twins
    assert validate_fmu(str(python)) == []
    fields = ("name", "valueReference", "description", "causality", "variability", "initial", "type", "unit",
              "min", "max")

    def describe(fmu):
        model = read_model_description(str(fmu))
        variables = [tuple(getattr(v, f) for f in fields) + (None if v.start is None else float(v.start),)
                     for v in model.modelVariables]
        outputs = [(u.variable.name, sorted(d.name for d in u.dependencies)) for u in model.outputs]
        return variables, outputs, sorted(u.name for u in model.unitDefinitions)

    assert describe(native) == describe(python)


@pytest.mark.plumbing
def test_twin_gives_the_same_numbers(twins):
    params = {"na": 3, "nb": 2, "a[1]": -1.1, "a[2]": 0.4, "a[3]": -0.05, "b[1]": 0.7, "b[2]": 0.2, "y_0": 0.1}
    inputs = {"u": np.random.default_rng(2).normal(size=100)}
    native = run_steps(twins[0], inputs, ["y"], params)
    python = call_in_fresh_process(run_steps, twins[1], inputs, ["y"], params)  # one pythonfmu load per process
    # 1e-12: the same CasADi expressions, compiled C against CasADi's virtual machine.
    assert_allclose(python, native, rtol=1e-12, atol=1e-12)


def state_and_faults(fmu):
    """Get/set state, a NaN input and a bad step on one instance (run in a process of its own)."""
    slave = Slave(fmu, "python").start()
    slave.set("u", 1.0)
    slave.slave.doStep(0.0, 1e-3)
    state = slave.slave.getFMUstate()
    slave.slave.doStep(1e-3, 1e-3)
    after = slave.get("y")
    slave.slave.setFMUstate(state)
    slave.slave.doStep(1e-3, 1e-3)
    assert slave.get("y") == after
    before = slave.get("y")
    slave.set("u", math.nan)
    with pytest.raises(FMICallException):
        slave.slave.doStep(2e-3, 1e-3)
    assert slave.get("y") == before
    with pytest.raises(FMICallException):
        slave.slave.doStep(2e-3, 0.5e-3)
    slave.close()
    return True


def test_twin_state_and_faults(twins):
    assert call_in_fresh_process(state_and_faults, twins[1])
