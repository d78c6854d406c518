"""Export the generated C of an FmuSpec as a self-contained C99 library for a real-time target.

``export_c_library(spec, prefix, out_dir)`` writes

* ``<model>_functions.c``: the CasADi C of the spec's functions, the very file
  the FMU compiles, with its ``model_config.h``;
* ``model_runtime.c``, ``model_runtime.h``, ``model_data.h``: the model runtime, the
  evaluation protocol and parameter checks the FMU runs too;
* ``<prefix>.h`` / ``<prefix>.c``: a thin API over the runtime: a parameter struct (with the
  FMU's start values as defaults), input and output structs, and an instance
  struct holding the state and the work arrays; ``<prefix>_init`` checks the
  parameters (finite, ranges and cross-parameter conditions, as the FMU does),
  ``<prefix>_evaluate`` computes the outputs from the inputs and the state,
  ``<prefix>_step`` evaluates them and commits the state. Each returns 0 or an
  error code for ``<prefix>_error_message``, which the caller must handle (a failed
  output evaluation leaves every output NaN). No heap, no globals, no OS calls,
  nothing from libc but libm. Array fields are 0-based in C: ``a[0]`` is the FMU's ``a[1]``.
* ``example_loop.c``: a 1 kHz loop (POSIX ``clock_nanosleep``) whose fieldbus
  read and write are two marked functions;
* ``Makefile``: the library, the example, a Cortex-M7 object of the core, and the library for win64.

Unlike the FMU, the library does not refuse a NaN or infinite input: it leaves that to the
model (the project's two controllers hold their last control and set the output
``measurement_hold``, which is what a real-time target needs).
"""

from __future__ import annotations

import math
import re
from pathlib import Path

from .daqp import add_daqp_sources
from .codegen import (GENERATOR, RUNTIME_FILES, c_double, c_string, copy_runtime, generate_model_functions,
                      model_config_header, model_guid, model_source_name, work_sizes)
from .spec import FmuSpec, FmuVariable

# No loop may become a memcpy/memset call: the core must need nothing of libc. Nothing reads errno, so libm calls
# may be treated as pure and merged (-fno-math-errno).
STRICT_FLAGS = "-std=c99 -Wall -Wextra -Wpedantic -Werror -O2 -fno-math-errno -fno-tree-loop-distribute-patterns"
CORTEX_M7_FLAGS = "-mcpu=cortex-m7 -mfpu=fpv5-d16 -mfloat-abi=hard -mthumb"


def _groups(variables: list[FmuVariable]) -> list[tuple[str, list[FmuVariable]]]:
    """Variables grouped by base name: ``a[1]..a[4]`` become one array field ``a``."""
    groups: dict[str, list[FmuVariable]] = {}
    for v in variables:
        groups.setdefault(re.sub(r"\[[0-9]+\]$", "", v.name), []).append(v)
    return list(groups.items())


def _field(base: str, members: list[FmuVariable]) -> str:
    ctype = "int" if members[0].type == "Integer" else "double"
    unit = f" ({members[0].unit})" if members[0].unit else ""
    comment = members[0].description.replace("*/", "* /")
    size = f"[{len(members)}]" if len(members) > 1 or members[0].name.endswith("]") else ""
    if size:
        # "hip: gain", "knee: gain", ... -> "gain": one comment for the array.
        tails = {m.description.partition(": ")[2] for m in members}
        if len(members) > 1 and len(tails) == 1 and "" not in tails:
            comment = tails.pop().replace("*/", "* /")
        first, last = (m.name[len(base):] for m in (members[0], members[-1]))  # "[2]", "[3]"
        comment = f"[0..{len(members) - 1}] = FMU {base}{first[:-1]}..{last[1:]}: " + comment
    return f"    {ctype} {base}{size}; /* {comment}{unit} */"


def _access(base: str, members: list[FmuVariable], v: FmuVariable) -> str:
    if len(members) > 1 or members[0].name.endswith("]"):
        return f"{base}[{members.index(v)}]"
    return base


def export_c_library(spec: FmuSpec, prefix: str, out_dir: Path) -> list[Path]:
    """Write the library for ``spec`` into ``out_dir``; returns the files written."""
    if not re.match(r"^[a-z_][a-z0-9_]*$", prefix):
        raise ValueError(f"prefix {prefix!r}: expected a lower-case C identifier")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    functions, messages = generate_model_functions(spec, out_dir)
    config = model_config_header(spec, model_guid(spec), functions, messages, library_prefix=prefix)
    (out_dir / "model_config.h").write_text(config, encoding="utf-8")
    copy_runtime(out_dir)
    groups = {c: _groups([v for v in spec.variables if v.causality == c]) for c in ("parameter", "input", "output")}
    (out_dir / f"{prefix}.h").write_text(_api_header(spec, prefix, groups, work_sizes(functions.values()),
                                                     len(messages)), encoding="utf-8")
    (out_dir / f"{prefix}.c").write_text(_api_source(spec, prefix, groups, messages), encoding="utf-8")
    (out_dir / "example_loop.c").write_text(_example(prefix, groups, spec.step_size_parameter), encoding="utf-8")
    model_source = model_source_name(spec.model_name)
    solver_sources = add_daqp_sources(out_dir, out_dir / model_source)
    (out_dir / "Makefile").write_text(_makefile(prefix, model_source, solver_sources), encoding="utf-8")
    solver_files = [out_dir / name for name in solver_sources]
    if solver_sources:
        solver_files += [out_dir / "daqp_support.h", out_dir / "daqp_arena_size.h", out_dir / "DAQP_LICENSE",
                         *sorted((out_dir / "daqp").glob("*.h"))]
    return [out_dir / name for name in (model_source, "model_config.h", *(f.name for f in RUNTIME_FILES),
                                        f"{prefix}.h", f"{prefix}.c", "example_loop.c", "Makefile")] + solver_files


def _api_header(spec: FmuSpec, prefix: str, groups: dict, sz: dict[str, int], n_checks: int) -> str:
    """``<prefix>.h``: the parameter, input and output structs, the instance and the four functions."""
    nx, nu, np_, ny = spec.sizes()
    upper = prefix.upper()
    data_sizes = ", ".join(str(n) for n in (nx, nu, np_, ny, spec.solution_size(), n_checks, sz["arg"],
                                            sz["res"], sz["iw"], sz["w"]))
    header = [
        f"/* Generated by {GENERATOR} for {spec.model_name}; do not edit. */",
        f"/* {spec.description} */",
        f"#ifndef {upper}_H",
        f"#define {upper}_H",
        "",
        '#include "model_data.h"',
        "",
        "#ifdef __cplusplus",
        'extern "C" {',
        "#endif",
        "",
        f"#define {upper}_NX {nx}",
        f"#define {upper}_DEFAULT_STEP_SIZE {spec.step_size!r} /* s, the default sample time */",
        "",
        "/* Parameters, with the FMU's start values as defaults (" + prefix + "_default_params). */",
        "typedef struct {",
        *[_field(base, members) for base, members in groups["parameter"]],
        f"}} {prefix}_params;",
        "",
        "typedef struct {",
        *[_field(base, members) for base, members in groups["input"]],
        f"}} {prefix}_in;",
        "",
        "typedef struct {",
        *[_field(base, members) for base, members in groups["output"]],
        f"}} {prefix}_out;",
        "",
        "/* One controller instance: state, parameters and work arrays, laid out by the model runtime",
        "   (model_data.h) and used only through the functions below; no heap, no globals. */",
        "typedef struct {",
        f"    MODEL_DATA_FIELDS({data_sizes})",
        f"}} {prefix}_t;",
        "",
        f"void {prefix}_default_params({prefix}_params *params);",
        "/* 0 on success; else an error code for " + prefix + "_error_message (the instance is unusable). */",
        f"int {prefix}_init({prefix}_t *c, const {prefix}_params *params);",
        f"const char *{prefix}_error_message(int code);",
        "/* Outputs from the inputs and the current state; the state is not changed.",
        "   0, or an error code: the output function failed and every output is NaN. */",
        f"int {prefix}_evaluate({prefix}_t *c, const {prefix}_in *in, {prefix}_out *out);",
        "/* Outputs, then commit the state: call once per sample. 0, or the error code of the first",
        "   failure: of the outputs (every output NaN; the state still advances) or of the update",
        "   (the state is left as it was). */",
        f"int {prefix}_step({prefix}_t *c, const {prefix}_in *in, {prefix}_out *out);",
        "",
        "#ifdef __cplusplus",
        "}",
        "#endif",
        "#endif",
    ]
    return "\n".join(header) + "\n"


def _api_source(spec: FmuSpec, prefix: str, groups: dict, messages: tuple[str, ...]) -> str:
    """``<prefix>.c``: the defaults, the error messages, and init, evaluate and step over the runtime."""

    def assign(causality: str, target: str, source: str, to_vector: bool) -> list[str]:
        lines = []
        for base, members in groups[causality]:
            for v in members:
                field = f"{source}->{_access(base, members, v)}"
                slot = f"{target}[{v.index}]"
                lines.append(f"    {slot} = (double){field};" if to_vector else f"    {field} = {slot};")
        return lines

    defaults = []
    for base, members in groups["parameter"]:
        for v in members:
            value = str(int(v.start)) if v.type == "Integer" else c_double(v.start)
            defaults.append(f"    params->{_access(base, members, v)} = {value};")
    errors = _ErrorCodes(spec.variables, messages)
    source = [
        f"/* Generated by {GENERATOR} for {spec.model_name}; do not edit. */",
        f'#include "{prefix}.h"',
        '#include "model_runtime.h"',
        "",
        f"static const char *const {prefix}_messages[] = {{{', '.join(c_string(m) for m in errors.messages)}}};",
        "",
        *errors.c_function(f"{prefix}_code"),
        "",
        f"void {prefix}_default_params({prefix}_params *params) {{",
        *defaults,
        "}",
        "",
        f"const char *{prefix}_error_message(int code) {{",
        f"    if (code < 0 || code >= (int)(sizeof {prefix}_messages / sizeof {prefix}_messages[0])) return \"unknown\";",
        f"    return {prefix}_messages[code];",
        "}",
        "",
        f"int {prefix}_init({prefix}_t *c, const {prefix}_params *params) {{",
        "    int which = 0;",
        "    ModelStatus status;",
        *assign("parameter", "c->p", "params", True),
        "    status = model_check_parameters(c, &which);",
        "    if (status == MODEL_OK) status = model_initial_state(c, &which);",
        f"    return {prefix}_code(status, which);",
        "}",
        "",
        f"int {prefix}_evaluate({prefix}_t *c, const {prefix}_in *in, {prefix}_out *out) {{",
        "    ModelStatus status;",
        *assign("input", "c->u", "in", True),
        "    model_changed(c);",
        "    status = model_outputs(c);",
        *assign("output", "c->y", "out", False),
        f"    return {prefix}_code(status, 0);",
        "}",
        "",
        f"int {prefix}_step({prefix}_t *c, const {prefix}_in *in, {prefix}_out *out) {{",
        f"    int code = {prefix}_evaluate(c, in, out);",
        "    ModelStatus status = model_update(c);",
        f"    return code != 0 ? code : {prefix}_code(status, 0);",
        "}",
    ]
    return "\n".join(source) + "\n"



class _ErrorCodes:
    """The library's error codes: 0 for none, then one per check condition, per parameter that must be
    finite and per bounded parameter (in value-reference order), then the failures of a generated function."""

    def __init__(self, variables, messages) -> None:
        self.messages = ["no error", *messages]
        self.not_finite = [0] * len(variables)  # by value reference; 0: not a parameter
        self.out_of_range = [0] * len(variables)  # by value reference; 0: not a bounded parameter
        for vr, v in enumerate(variables):
            if v.causality == "parameter":
                self.not_finite[vr] = self._add(f"{v.name}: expected a finite number")
        for vr, v in enumerate(variables):
            if v.causality == "parameter" and (math.isfinite(v.minimum) or math.isfinite(v.maximum)):
                self.out_of_range[vr] = self._add(f"{v.name}: expected {_c_range(v)}")
        self.internal = self._add("internal: a generated function failed")
        self.initial_not_finite = self._add("the initial state is not finite")
        self.output_failed = self._add("the output function failed: every output is NaN")
        self.update_failed = self._add("the update function failed: the state is left as it was")

    def _add(self, message: str) -> int:
        self.messages.append(message)
        return len(self.messages) - 1

    def c_function(self, name: str) -> list[str]:
        """C of ``static int name(ModelStatus status, int which)``: the code of a runtime status."""
        return [
            "/* The error code of a runtime status; `which` picks the condition or parameter at fault. */",
            f"static int {name}(ModelStatus status, int which) {{",
            f"    static const int not_finite[] = {{{', '.join(map(str, self.not_finite))}}};",
            f"    static const int out_of_range[] = {{{', '.join(map(str, self.out_of_range))}}};",
            "    switch (status) {",
            "        case MODEL_OK: return 0;",
            "        case MODEL_CHECK_VIOLATED: return 1 + which;",
            "        case MODEL_PARAMETER_NOT_FINITE: return not_finite[which];",
            "        case MODEL_PARAMETER_OUT_OF_RANGE: return out_of_range[which];",
            f"        case MODEL_INITIAL_NOT_FINITE: return {self.initial_not_finite};",
            f"        case MODEL_OUTPUT_FAILED: return {self.output_failed};",
            f"        case MODEL_UPDATE_FAILED: return {self.update_failed};",
            f"        default: return {self.internal}; /* the check or the initial function failed */",
            "    }",
            "}",
        ]


def _c_range(v: FmuVariable) -> str:
    low = f"{v.minimum:g} <= " if math.isfinite(v.minimum) else ""
    high = f" <= {v.maximum:g}" if math.isfinite(v.maximum) else ""
    return f"{low}{v.name}{high}"


def _example(prefix: str, groups, step_field: str | None) -> str:
    inputs = ", ".join(base for base, _ in groups["input"])
    outputs = ", ".join(base for base, _ in groups["output"])
    period = f"params.{step_field}" if step_field else f"{prefix.upper()}_DEFAULT_STEP_SIZE"
    return f"""/* Generated by {GENERATOR}; do not edit. Example real-time loop around {prefix}. */
#define _POSIX_C_SOURCE 200809L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "{prefix}.h"

/* ===== FIELDBUS: replace these two functions with the target's I/O (inputs: {inputs}). ===== */
static int fieldbus_read({prefix}_in *in, long k) {{
    (void)in;
    (void)k;
    return 0; /* fill *in from the sensors and the reference here */
}}

/* ===== FIELDBUS: send the outputs ({outputs}) to the drives here. ===== */
static int fieldbus_write(const {prefix}_out *out) {{
    (void)out;
    return 0;
}}

static void advance(struct timespec *t, long ns) {{
    t->tv_nsec += ns;
    while (t->tv_nsec >= 1000000000L) {{
        t->tv_nsec -= 1000000000L;
        t->tv_sec += 1;
    }}
}}

static int later(const struct timespec *a, const struct timespec *b) {{
    return a->tv_sec > b->tv_sec || (a->tv_sec == b->tv_sec && a->tv_nsec > b->tv_nsec);
}}

int main(int argc, char **argv) {{
    {prefix}_params params;
    {prefix}_t controller;
    {prefix}_in in = {{0}};
    {prefix}_out out;
    struct timespec next, now;
    long k, overruns = 0, samples = argc > 1 ? atol(argv[1]) : 1000;
    long period_ns;
    int code;

    {prefix}_default_params(&params);
    code = {prefix}_init(&controller, &params);
    if (code != 0) {{
        fprintf(stderr, "init: %s\\n", {prefix}_error_message(code));
        return 1;
    }}
    period_ns = (long)({period} * 1e9 + 0.5); /* the sample time the controller was built for */
    clock_gettime(CLOCK_MONOTONIC, &next);
    for (k = 0; k < samples; k++) {{
        if (fieldbus_read(&in, k) != 0) return 2;
        code = {prefix}_step(&controller, &in, &out);
        if (code != 0) {{ /* bring the drives to a safe stop here */
            fprintf(stderr, "sample %ld: %s\\n", k, {prefix}_error_message(code));
            return 4;
        }}
        if (fieldbus_write(&out) != 0) return 3;
        advance(&next, period_ns);
        clock_gettime(CLOCK_MONOTONIC, &now);
        if (later(&now, &next)) overruns++; /* the sample took longer than the period */
        while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &next, NULL) != 0) {{
        }} /* resumed after a signal */
    }}
    printf("%ld samples at %ld ns, %ld overruns\\n", samples, period_ns, overruns);
    return 0;
}}
"""


def _makefile(prefix: str, model_source: str, solver_sources: list[str]) -> str:
    solver = " ".join(solver_sources)
    return f"""# Generated by {GENERATOR}; do not edit.
# make: lib{prefix}.a and the example loop; make cortex-m7: the core as Cortex-M7 objects;
# make win64: lib{prefix}.win64.a, the library for win64 with mingw-w64 (Debian's gcc-mingw-w64-x86-64).
# STRICT always applies; add your own options in CFLAGS. fpv5-d16 is the double-precision FPU of
# the Cortex-M7; a single-precision part takes -mfpu=fpv5-sp-d16 (doubles then run in software).
# SOLVER: the QP solver's C (DAQP, its licence in DAQP_LICENSE), if the model has one; its files leave parameters
# unused when not profiling. The Cortex-M7 build is single-threaded (PPC_DAQP_SINGLE_THREAD: no thread-local
# storage).
CC ?= cc
STRICT = {STRICT_FLAGS}
CFLAGS ?=
ARM_CC ?= arm-none-eabi-gcc
ARM_FLAGS = {CORTEX_M7_FLAGS}
WIN64_CC ?= x86_64-w64-mingw32-gcc
WIN64_AR ?= x86_64-w64-mingw32-ar
CORE = {model_source} model_runtime.c {prefix}.c $(SOLVER)
SOLVER = {solver}
HEADERS = {prefix}.h model_config.h model_runtime.h model_data.h

all: lib{prefix}.a example_loop

lib{prefix}.a: $(CORE:.c=.o)
\tar rcs $@ $^

%.o: %.c $(HEADERS)
\t$(CC) $(STRICT) $(CFLAGS) -c $< -o $@

daqp_%.o: daqp_%.c
\t$(CC) $(STRICT) -Wno-unused-parameter $(CFLAGS) -c $< -o $@

example_loop: example_loop.c lib{prefix}.a
\t$(CC) $(STRICT) $(CFLAGS) example_loop.c lib{prefix}.a -lm -o $@

cortex-m7: $(CORE:.c=.m7.o)

win64: lib{prefix}.win64.a

lib{prefix}.win64.a: $(CORE:.c=.w64.o)
\t$(WIN64_AR) rcs $@ $^

%.w64.o: %.c $(HEADERS)
\t$(WIN64_CC) $(STRICT) $(CFLAGS) -c $< -o $@

daqp_%.w64.o: daqp_%.c
\t$(WIN64_CC) $(STRICT) -Wno-unused-parameter $(CFLAGS) -c $< -o $@

%.m7.o: %.c $(HEADERS)
\t$(ARM_CC) $(STRICT) $(ARM_FLAGS) -DPPC_DAQP_SINGLE_THREAD -c $< -o $@

daqp_%.m7.o: daqp_%.c
\t$(ARM_CC) $(STRICT) -Wno-unused-parameter $(ARM_FLAGS) -DPPC_DAQP_SINGLE_THREAD -c $< -o $@

clean:
\trm -f *.o lib{prefix}.a lib{prefix}.win64.a example_loop

.PHONY: all cortex-m7 win64 clean
"""
