"""The model runtime: one step-size rule in C and Python, and source FMUs that link into one binary."""

from __future__ import annotations

import ctypes
import math
import subprocess

import numpy as np
import pytest
from fmpy import read_model_description
from numpy.testing import assert_array_equal

from fmu_builder.step_rule import internal_steps

from fmu_slave import run_steps

#: The models whose sources are linked together here.
MODELS = ("ARXPlant", "PPCSisoController")

STEP_RULE_MAIN = r"""
#include <stdio.h>
#include <stdlib.h>
#include "model_runtime.h"
/* Reads "h dt exact" per line; prints the runtime's number of internal steps (0: refused). */
int main(void) {
    char h[64], dt[64];
    int exact;
    while (scanf("%63s %63s %d", h, dt, &exact) == 3)
        printf("%lld\n", model_internal_steps(strtod(h, NULL), strtod(dt, NULL), exact));
    return 0;
}
"""


@pytest.fixture(scope="module")
def fmus(builds):
    """model name -> (FMU file, its build folder with sources/)."""
    return {name: (builds.native(name), builds.native_build(name)) for name in MODELS}


def _step_rule_cases():
    dt = 1e-3
    cases = [(1e-3, dt, False), (2e-3, dt, False), (5e-3, dt, True), (1e-3, dt, True), (0.5e-3, dt, False),
             (1.5e-3, dt, False), (2.5e-3, dt, False), (0.0, dt, False), (-1e-3, dt, False),
             (math.nan, dt, False), (math.inf, dt, False), (-math.inf, dt, False),
             (1e-3, 0.0, False), (1e-3, -1e-3, False), (-1e-3, -1e-3, False), (1e-3, math.nan, False),
             (1e-3, math.inf, False), (1e-300, 5e-324, False), (1e308, 1e-10, False),
             (sum([0.1] * 10), 0.1, False), (0.3, 0.1, False), (0.7, 0.1, False), (1e-3, 0.5e-3, True),
             (1e15 * dt, dt, False), (1e6 * dt, dt, False), (999_999 * dt, dt, False), ((5e5 + 0.5) * dt, dt, False),
             (0.49999999999999994 * dt, dt, False), (0.5 * dt, dt, False)]
    # Either side of the tolerance, relative to the number of steps.
    for n in (1, 2, 7, 1000, 999_983):
        for relative in (0.9e-9, 1.1e-9):
            for sign in (1, -1):
                cases.append((n * dt * (1 + sign * relative), dt, False))
                cases.append((n * dt * (1 + sign * relative), dt, True))
    return cases


@pytest.mark.plumbing
def test_the_c_and_python_step_rules_agree(fmus, tmp_path):
    sources = fmus["ARXPlant"][1] / "sources"
    (tmp_path / "rule.c").write_text(STEP_RULE_MAIN)
    program = tmp_path / "rule"
    subprocess.run(["cc", "-std=c99", "-O2", f"-I{sources}", "-o", str(program), str(tmp_path / "rule.c"),
                    str(sources / "model_runtime.c"), str(sources / "ARXPlant_functions.c"), "-lm"], check=True)
    cases = _step_rule_cases()
    lines = "\n".join(f"{h!r} {dt!r} {int(exact)}" for h, dt, exact in cases)
    got = [int(v) for v in subprocess.run([str(program)], input=lines, capture_output=True, text=True,
                                          check=True).stdout.split()]
    expected = [internal_steps(h, dt, exact) for h, dt, exact in cases]
    assert got == expected
    # The rule itself, on a few of them.
    assert expected[:8] == [1, 2, 0, 1, 0, 0, 0, 0]
    assert internal_steps(sum([0.1] * 10), 0.1, False) == 10
    assert internal_steps(7e-3 * (1 + 0.9e-9), 1e-3, False) == 7 and internal_steps(7e-3 * (1 + 1.1e-9), 1e-3, False) == 0


class _Callbacks(ctypes.Structure):
    _fields_ = [("logger", ctypes.c_void_p), ("allocateMemory", ctypes.c_void_p), ("freeMemory", ctypes.c_void_p),
                ("stepFinished", ctypes.c_void_p), ("componentEnvironment", ctypes.c_void_p)]


def _run_prefixed(library, fmu, inputs, outputs, step):
    """``run_steps`` through the fmi2 functions ``<model>_fmi2...`` of ``library``, called directly."""
    description = read_model_description(str(fmu))
    model = description.coSimulation.modelIdentifier
    vr = {v.name: v.valueReference for v in description.modelVariables}

    def function(name, restype, *argtypes):
        f = getattr(library, f"{model}_{name}")
        f.restype, f.argtypes = restype, argtypes
        return f

    c = ctypes.c_void_p
    instantiate = function("fmi2Instantiate", c, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p,
                           ctypes.POINTER(_Callbacks), ctypes.c_int, ctypes.c_int)
    setup = function("fmi2SetupExperiment", ctypes.c_int, c, ctypes.c_int, ctypes.c_double, ctypes.c_double,
                     ctypes.c_int, ctypes.c_double)
    enter = function("fmi2EnterInitializationMode", ctypes.c_int, c)
    exit_ = function("fmi2ExitInitializationMode", ctypes.c_int, c)
    references = ctypes.POINTER(ctypes.c_uint)
    values = ctypes.POINTER(ctypes.c_double)
    set_real = function("fmi2SetReal", ctypes.c_int, c, references, ctypes.c_size_t, values)
    get_real = function("fmi2GetReal", ctypes.c_int, c, references, ctypes.c_size_t, values)
    do_step = function("fmi2DoStep", ctypes.c_int, c, ctypes.c_double, ctypes.c_double, ctypes.c_int)
    free = function("fmi2FreeInstance", None, c)

    libc = ctypes.CDLL(None)
    callbacks = _Callbacks(None, ctypes.cast(libc.calloc, c), ctypes.cast(libc.free, c), None, None)
    instance = instantiate(b"prefixed", 1, description.guid.encode(), b"", ctypes.byref(callbacks), 0, 0)
    assert instance, f"{model}_fmi2Instantiate refused"

    def read():
        refs = (ctypes.c_uint * len(outputs))(*(vr[o] for o in outputs))
        buffer = (ctypes.c_double * len(outputs))()
        assert get_real(instance, refs, len(outputs), buffer) == 0
        return list(buffer)

    try:
        assert setup(instance, 0, 0.0, 0.0, 0, 0.0) == 0
        assert enter(instance) == 0 and exit_(instance) == 0
        rows = [read()]
        for k in range(len(next(iter(inputs.values())))):
            refs = (ctypes.c_uint * len(inputs))(*(vr[name] for name in inputs))
            buffer = (ctypes.c_double * len(inputs))(*(float(v[k]) for v in inputs.values()))
            assert set_real(instance, refs, len(inputs), buffer) == 0
            assert do_step(instance, k * step, step, 1) == 0
            rows.append(read())
    finally:
        free(instance)
    return np.array(rows)


@pytest.mark.plumbing
def test_two_source_fmus_with_prefixes_link_into_one_binary(fmus, tmp_path):
    """Each FMU's SourceFiles compiled with FMI2_FUNCTION_PREFIX=<model>_ and linked together (no symbol
    hidden, so any shared one fails the link): each model runs as its own packaged FMU does."""
    objects = []
    for name, (fmu, build) in fmus.items():
        description = read_model_description(str(fmu))
        (files,) = [s.sourceFiles for c in description.buildConfigurations for s in c.sourceFileSets]
        for file in files:
            obj = tmp_path / f"{name}_{file}.o"
            subprocess.run(["cc", "-std=c99", "-O2", "-fPIC", f"-DFMI2_FUNCTION_PREFIX={name}_",
                            f"-I{build / 'sources'}", "-c", str(build / "sources" / file), "-o", str(obj)], check=True)
            objects.append(str(obj))
    shared = tmp_path / "both.so"
    subprocess.run(["cc", "-shared", "-o", str(shared), *objects, "-lm"], check=True)
    exported = subprocess.run(["nm", "-D", "--defined-only", str(shared)], capture_output=True, text=True,
                              check=True).stdout.split()
    assert not [s for s in exported if s.startswith("fmi2")]  # every fmi2 function carries its prefix
    library = ctypes.CDLL(str(shared))

    u = np.random.default_rng(5).normal(size=20)
    plant = {"u": u}
    controller = {"y_ref": np.ones(20), "y_ref_next": np.ones(20), "y": np.cumsum(u) * 0.1}
    for name, inputs, outputs, step in (("ARXPlant", plant, ["y"], 1e-3),
                                        ("PPCSisoController", controller, ["u", "e", "rho"], 0.5e-3)):
        fmu = fmus[name][0]
        # Bit for bit: the same C, compiled with the same optimization.
        assert_array_equal(_run_prefixed(library, fmu, inputs, outputs, step),
                           run_steps(fmu, inputs, outputs, step=step))
