"""Where the SEA plant's step spends its time, and how far it is from the floor its model sets.

The generated C of one RK4 substep (``SEAExoskeleton_update``, 4 per 1 ms step) is compiled as the FMU is, and its
machine code read with ``objdump``: the libm calls it makes (by name) and its floating-point instructions. Each
libm function is timed alone (``libm_bench.c``). The model itself needs, per evaluation of its dynamics (4 per
substep), the sine and cosine of the three absolute link angles (3 ``sincos``) and the smoothed Coulomb friction
of the three links and the three motors (6 ``tanh``); per substep the current loop's exact lag needs
exp(-h/2 / T_c) and exp(-h / T_c) (2 ``exp``). Those calls at their measured cost are a floor below which no
arithmetic of this model goes: the bench compares the measured substep with it.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from collections import Counter
from pathlib import Path

from fmu_builder.build import OPTIMIZATION_FLAGS
from fmu_builder.codegen import model_source_name

LIBM_BENCH = Path(__file__).with_name("libm_bench.c")
#: libm calls one RK4 substep of the model needs: 4 evaluations x (3 sincos + 6 tanh), and 2 exp.
MODEL_NEEDS = {"sincos": 12, "sin": 0, "cos": 0, "tanh": 24, "exp": 2}
#: x86-64 scalar and packed double-precision arithmetic (a packed one does two operations).
ARITHMETIC = {"addsd": 1, "subsd": 1, "mulsd": 1, "divsd": 1, "sqrtsd": 1, "addpd": 2, "subpd": 2, "mulpd": 2,
              "divpd": 2, "sqrtpd": 2}


def substep_machine_code(sources: Path, model_name: str, work: Path) -> tuple[Counter, int]:
    """(libm calls by name, double-precision arithmetic operations) of the model's update function, compiled with
    the FMUs' flags; counted in its machine code, where the compiler has merged what it could."""
    compiler = os.environ.get("CC", "cc")
    work.mkdir(parents=True, exist_ok=True)
    obj = work / f"{model_name}_functions.o"
    subprocess.run([compiler, *OPTIMIZATION_FLAGS, "-fPIC", "-std=c99", "-c", "-o", str(obj),
                    str(sources / model_source_name(model_name))], check=True, capture_output=True)
    listing = subprocess.run(["objdump", "-dr", "--no-show-raw-insn", str(obj)], check=True, capture_output=True,
                             text=True).stdout
    body = re.search(rf"<{model_name}_update>:\n(.*?)(?:\n\n|\Z)", listing, re.S)
    if body is None:
        raise RuntimeError(f"{obj}: no function {model_name}_update in its machine code")
    calls = Counter(re.findall(r"R_X86_64_PLT32\s+(\w+)-0x4", body[1]))
    operations = sum(ARITHMETIC.get(line.split()[1], 0) for line in body[1].splitlines() if len(line.split()) > 1)
    return calls, operations


def libm_costs(work: Path) -> dict[str, float]:
    """Nanoseconds per call of each libm function of :data:`MODEL_NEEDS`, timed alone (``libm_bench.c``)."""
    compiler = os.environ.get("CC", "cc")
    program = work / "libm_bench"
    subprocess.run([compiler, *OPTIMIZATION_FLAGS, "-std=c99", "-o", str(program), str(LIBM_BENCH), "-lm"],
                   check=True, capture_output=True)
    lines = subprocess.run([str(program)], check=True, capture_output=True, text=True).stdout.split("\n")
    return {name: float(ns) for name, ns in (line.split() for line in lines if line)}


def plant_cost_lines(sources: Path, model_name: str, substep_ns: float, work: Path) -> list[str]:
    """The table: per libm function its calls in the substep, what the model needs, the cost of each; the
    arithmetic operations; the floor (the needed calls) against ``substep_ns``, the measured substep (median)."""
    if shutil.which("objdump") is None:
        return [f"{model_name} substep: not measured here (objdump, of binutils, is not installed)"]
    calls, operations = substep_machine_code(sources, model_name, work)
    costs = libm_costs(work)
    lines = [f"{model_name}: one RK4 substep (4 per 1 ms step) of the generated C ({' '.join(OPTIMIZATION_FLAGS)}), "
             "its libm calls and arithmetic against what the model needs",
             f"{'part':22s} {'calls':>6s} {'needed':>7s} {'ns_each':>8s} {'ns_calls':>9s} {'ns_needed':>10s}"]
    spent = needed = 0.0
    for name, need in MODEL_NEEDS.items():
        made = calls.get(name, 0)
        spent += made * costs[name]
        needed += need * costs[name]
        lines.append(f"{name:22s} {made:6d} {need:7d} {costs[name]:8.2f} {made * costs[name]:9.1f} "
                     f"{need * costs[name]:10.1f}")
    others = sorted(set(calls) - set(MODEL_NEEDS))
    if others:
        lines.append(f"{'other calls':22s} {sum(calls[n] for n in others):6d}  ({', '.join(others)})")
    lines += [f"{'arithmetic operations':22s} {operations:6d}",
              f"{'substep, measured':22s} {'':6s} {'':7s} {'':8s} {substep_ns:9.1f}",
              f"{'libm share':22s} {'':6s} {'':7s} {'':8s} {100 * spent / substep_ns:8.1f}% "
              f"{100 * needed / substep_ns:9.1f}%",
              f"{'measured / floor':22s} {'':6s} {'':7s} {'':8s} {substep_ns / needed:9.2f}"]
    return lines
