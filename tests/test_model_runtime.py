"""The model runtime: one step-size rule in C and Python."""

from __future__ import annotations

import math
import subprocess

import pytest

from fmu_builder import build_fmu
from fmu_builder.step_rule import internal_steps
from plant_fmu.arx_fmu import arx_fmu_spec

MODELS = {"ARXPlant": arx_fmu_spec}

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
def fmus(tmp_path_factory):
    """model name -> (FMU file, its build folder with sources/)."""
    out = tmp_path_factory.mktemp("runtime")
    return {name: (build_fmu(make_spec(), out, out / "build"), out / "build" / name) for name, make_spec in MODELS.items()}


def _step_rule_cases():
    dt = 1e-3
    cases = [(1e-3, dt, False), (2e-3, dt, False), (5e-3, dt, True), (1e-3, dt, True), (0.5e-3, dt, False),
             (1.5e-3, dt, False), (2.5e-3, dt, False), (0.0, dt, False), (-1e-3, dt, False),
             (math.nan, dt, False), (math.inf, dt, False), (-math.inf, dt, False),
             (1e-3, 0.0, False), (1e-3, -1e-3, False), (-1e-3, -1e-3, False), (1e-3, math.nan, False),
             (1e-3, math.inf, False), (1e-300, 5e-324, False), (1e308, 1e-10, False),
             (sum([0.1] * 10), 0.1, False), (0.3, 0.1, False), (0.7, 0.1, False), (1e-3, 0.5e-3, True),
             (1e15 * dt, dt, False), (0.999999e15 * dt, dt, False), ((5e8 + 0.5) * dt, dt, False),
             (0.49999999999999994 * dt, dt, False), (0.5 * dt, dt, False)]
    # Either side of the tolerance, relative to the number of steps.
    for n in (1, 2, 7, 1000, 123456789):
        for relative in (0.9e-9, 1.1e-9):
            for sign in (1, -1):
                cases.append((n * dt * (1 + sign * relative), dt, False))
                cases.append((n * dt * (1 + sign * relative), dt, True))
    return cases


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
