"""Build a native FMI 2.0 co-simulation FMU from an :class:`~fmu_builder.spec.FmuSpec`.

Steps: CasADi generates C for the three functions; a generated
``model_config.h`` describes sizes and variables; the hand-written
``fmi2_wrapper.c`` and the standard FMI 2 headers (shipped with FMPy) complete
``sources/``; the system C compiler makes ``binaries/linux64/<model>.so``; the
modelDescription and ``documentation/index.html`` are written; all is zipped.
Intermediate files go to a build folder (git-ignored), never edited by hand.
"""

from __future__ import annotations

import hashlib
import html
import math
import os
import shutil
import subprocess
import zipfile
from pathlib import Path
from xml.etree.ElementTree import indent, tostring
from xml.sax.saxutils import quoteattr

import casadi as ca
import fmpy
import numpy as np

from .fmu_xml import model_structure, unit_definitions
from .spec import FmuSpec, FmuVariable

WRAPPER = Path(__file__).with_name("fmi2_wrapper.c")
STEP_BENCH = Path(__file__).with_name("step_bench.c")
FMI2_HEADERS = ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h")
GENERATOR = "fmu_builder (ppc-cosim)"
_KIND = {"parameter": 0, "input": 1, "output": 2}



class BuildError(RuntimeError):
    """Compiling or packaging an FMU failed; the message holds the compiler's output."""

def build_fmu(spec: FmuSpec, out_dir: Path, build_dir: Path) -> Path:
    """Build ``out_dir/<model_name>.fmu``; returns its path.

    Raises
    ------
    RuntimeError
        If the C compiler fails (its output is in the message).
    """
    work = Path(build_dir) / spec.model_name
    if work.exists():
        shutil.rmtree(work)
    sources = work / "sources"
    binaries = work / "binaries" / "linux64"
    documentation = work / "documentation"
    for folder in (sources, binaries, documentation):
        folder.mkdir(parents=True)

    guid = model_guid(spec)
    functions, messages = generate_model_functions(spec, sources)
    (sources / "model_config.h").write_text(model_config_header(spec, guid, functions, messages), encoding="utf-8")
    shutil.copy(WRAPPER, sources / WRAPPER.name)
    headers = Path(fmpy.__file__).parent / "c-code"
    for header in FMI2_HEADERS:
        shutil.copy(headers / header, sources / header)
    _compile(sources / model_source_name(spec.model_name), sources / WRAPPER.name, binaries / f"{spec.model_name}.so")
    (work / "modelDescription.xml").write_text(model_description(spec, guid), encoding="utf-8")
    (documentation / "index.html").write_text(documentation_page(spec), encoding="utf-8")

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    fmu = out_dir / f"{spec.model_name}.fmu"
    with zipfile.ZipFile(fmu, "w", zipfile.ZIP_DEFLATED) as archive:
        for path in sorted(work.rglob("*")):
            if path.is_file():
                # Fixed timestamps keep the archive reproducible.
                info = zipfile.ZipInfo(path.relative_to(work).as_posix(), date_time=(2025, 1, 1, 0, 0, 0))
                info.compress_type = zipfile.ZIP_DEFLATED
                archive.writestr(info, path.read_bytes())
    return fmu


def time_generated_step(build_dir: Path, model_name: str, steps: int = 20000,
                        parameters: dict[int, float] | None = None,
                        inputs: np.ndarray | None = None) -> tuple[float, float, float]:
    """(median, max, 99.9th percentile) nanoseconds of one internal step of the generated C: the solve
    stage, the outputs, then the update.

    Compiles ``step_bench.c`` against the sources left in ``build_dir`` by
    :func:`build_fmu` (-O2, as the FMU) and runs it for ``steps`` internal steps,
    with the start values of the parameters except ``parameters`` (slot in p -> value),
    and the start values of the inputs or, sample by sample and cyclically, the rows of
    ``inputs`` (one row of nu values per sample).
    """
    sources = Path(build_dir) / model_name / "sources"
    harness = Path(build_dir) / model_name / "step_bench"
    model_source = sources / model_source_name(model_name)
    compiler = os.environ.get("CC", "cc")
    command = [compiler, "-O2", "-std=c99", "-D_POSIX_C_SOURCE=199309L", "-Wno-unused-function",
               f"-I{sources}", "-o", str(harness), str(model_source), str(STEP_BENCH), "-lm"]
    result = subprocess.run(command, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        raise BuildError(f"compiling the step harness of {model_name} failed:\n{result.stderr}")
    overrides = [str(item) for slot, value in (parameters or {}).items() for item in (slot, repr(float(value)))]
    input_file = "-"
    if inputs is not None:
        input_file = str(Path(build_dir) / model_name / "step_bench_inputs.txt")
        np.savetxt(input_file, np.atleast_2d(inputs), fmt="%.17g")
    output = subprocess.run([str(harness), str(steps), input_file, *overrides], capture_output=True, text=True,
                            check=True).stdout
    median, maximum, p999, _ = output.split()
    return float(median), float(maximum), float(p999)


def model_guid(spec: FmuSpec) -> str:
    """A GUID that changes whenever anything of the spec changes (functions, variables, timing, names)."""
    digest = hashlib.sha256()
    for function in (spec.update, spec.output, spec.initial, spec.checks()[0], *spec.solve_stages()):
        digest.update(function.serialize().encode())
    for name in ("model_name", "description", "step_size", "exact_step", "feedthrough", "output_variability",
                 "variables", "documentation", "step_size_parameter", "check_messages", "warning_outputs"):
        digest.update(repr(getattr(spec, name)).encode())
    h = digest.hexdigest()
    return f"{{{h[:8]}-{h[8:12]}-{h[12:16]}-{h[16:20]}-{h[20:32]}}}"


def _renamed(function: ca.Function, name: str) -> ca.Function:
    """The same function under a model-unique C name (its body is inlined for SX)."""
    symbols = function.sx_in() if function.is_a("SXFunction") else function.mx_in()
    return ca.Function(name, symbols, function.call(symbols), function.name_in(), function.name_out())


def model_source_name(model_name: str) -> str:
    """File name of the model's generated C; per model, so that CasADi's internal names
    (prefixed with the file name) never collide when two models are linked together."""
    return f"{model_name}_functions.c"


def generate_model_functions(spec: FmuSpec, folder: Path) -> tuple[dict[str, ca.Function], tuple[str, ...]]:
    """Write ``folder/<model>_functions.c``, the CasADi C of the spec's functions under model-unique names.

    The same file serves the FMU and the exported C library. Returns the renamed
    functions by role (update, output, initial, check, solve0, solve1, ...) and the check messages.
    """
    check, messages = spec.checks()
    roles = {"update": spec.update, "output": spec.output, "initial": spec.initial, "check": check}
    roles.update({f"solve{k}": stage for k, stage in enumerate(spec.solve_stages())})
    functions = {role: _renamed(function, f"{spec.model_name}_{role}") for role, function in roles.items()}
    _generate_casadi_code(functions.values(), Path(folder) / model_source_name(spec.model_name))
    return functions, messages


def _generate_casadi_code(functions, path: Path) -> None:
    generator = ca.CodeGenerator(path.name, {"with_header": False, "casadi_real": "double",
                                             "casadi_int": "long long int"})
    for function in functions:
        generator.add(function)
    generator.generate(str(path.parent) + os.sep)
    text = path.read_text(encoding="utf-8")
    header = (
        f"/* Generated by CasADi {ca.__version__} through {GENERATOR}; do not edit. */\n"
        "/* CasADi keeps one signature for every generated function, so some parameters go unused. */\n"
        "#if defined(__GNUC__)\n#pragma GCC diagnostic ignored \"-Wunused-parameter\"\n#endif\n"
    )
    path.write_text(header + text, encoding="utf-8")


def work_sizes(functions) -> dict[str, int]:
    """CasADi work-array sizes (arg, res, iw, w) that serve every one of ``functions``."""
    return {kind: max(getattr(f, f"sz_{kind}")() for f in functions) for kind in ("arg", "res", "iw", "w")}


def c_double(value: float) -> str:
    """A double as a C literal (HUGE_VAL for infinities)."""
    if math.isinf(value):
        return "HUGE_VAL" if value > 0 else "-HUGE_VAL"
    return repr(float(value))


def c_string(text: str) -> str:
    """A string as a C literal."""
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def model_config_header(spec: FmuSpec, guid: str, functions: dict[str, ca.Function], messages) -> str:
    """The generated ``model_config.h``: sizes, variable tables, checks, function names."""
    nx, nu, np_, ny = spec.sizes()
    sz = work_sizes(functions.values())
    variables = spec.variables

    def table(ctype: str, name: str, values) -> str:
        return f"static const {ctype} {name}[] = {{{', '.join(values)}}};"

    lines = [
        f"/* Generated by {GENERATOR} for {spec.model_name}; do not edit. */",
        "#ifndef MODEL_CONFIG_H",
        "#define MODEL_CONFIG_H",
        "#include <math.h>",
        f'#define MODEL_GUID "{guid}"',
        f"#define MODEL_NX {nx}",
        f"#define MODEL_NU {nu}",
        f"#define MODEL_NP {np_}",
        f"#define MODEL_NY {ny}",
        f"#define MODEL_NS {spec.solution_size()}",
        f"#define MODEL_SZ_ARG {sz['arg']}",
        f"#define MODEL_SZ_RES {sz['res']}",
        f"#define MODEL_SZ_IW {sz['iw']}",
        f"#define MODEL_SZ_W {sz['w']}",
        f"#define MODEL_STEP_SIZE {spec.step_size!r}",
        f"#define MODEL_EXACT_STEP {1 if spec.exact_step else 0}",
        f"#define MODEL_STEP_PARAMETER {spec.step_size_index()}",
        f"#define MODEL_N_CHECKS {len(messages)}",
        table("char *const", "CHECK_MESSAGE", [c_string(m) for m in messages]),
        f"#define MODEL_N_WARNINGS {len(spec.warning_outputs)}",
        table("int", "WARNING_SLOT", [str(slot) for slot, _ in spec.warning_slots()] or ["0"]),
        table("char *const", "WARNING_MESSAGE", [c_string(m) for _, m in spec.warning_slots()] or ['""']),
        f"#define MODEL_N_VARS {len(variables)}",
        table("int", "VAR_KIND", [str(_KIND[v.causality]) for v in variables]),
        table("int", "VAR_INDEX", [str(v.index) for v in variables]),
        table("int", "VAR_IS_INTEGER", ["1" if v.type == "Integer" else "0" for v in variables]),
        table("char *const", "VAR_NAME", [c_string(v.name) for v in variables]),
        table("double", "VAR_START", [c_double(v.start) for v in variables]),
        table("double", "VAR_MIN", [c_double(v.minimum) for v in variables]),
        table("double", "VAR_MAX", [c_double(v.maximum) for v in variables]),
    ]
    for role, function in functions.items():
        name = function.name()
        lines.append(f"int {name}(const double** arg, double** res, long long int* iw, double* w, int mem);")
        lines.append(f"#define MODEL_{role.upper()} {name}")
    stages = spec.solve_stages()
    offsets = np.cumsum([0] + [stage.size1_out(0) for stage in stages])
    lines += [f"#define MODEL_N_SOLVES {len(stages)}",
              "static int (*const MODEL_SOLVES[])(const double **, double **, long long int *, double *, int) = {"
              + ", ".join(functions[f"solve{k}"].name() for k in range(len(stages))) + "};",
              table("int", "MODEL_SOLVE_OFFSET", [str(int(v)) for v in offsets[:-1]]),
              table("int", "MODEL_SOLVE_SIZE", [str(stage.size1_out(0)) for stage in stages])]
    lines.append("#endif")
    return "\n".join(lines) + "\n"


def _compile(model_source: Path, wrapper: Path, library: Path) -> None:
    compiler = os.environ.get("CC", "cc")
    # Hidden by default: only the fmi2 functions (FMI2_Export) leave the library.
    command = [compiler, "-O2", "-fPIC", "-shared", "-std=c99", "-Wall", "-Wno-unused-function",
               "-fvisibility=hidden", "-o", str(library), str(model_source), str(wrapper), "-lm"]
    try:
        result = subprocess.run(command, capture_output=True, text=True, check=False)
    except FileNotFoundError as error:
        raise BuildError(f"C compiler {compiler!r} not found (set CC or install gcc)") from error
    if result.returncode != 0:
        raise BuildError(f"compiling {library.name} failed:\n{result.stderr}")


def _variable_xml(v: FmuVariable, vr: int, output_variability: str) -> str:
    attrs = [f"name={quoteattr(v.name)}", f'valueReference="{vr}"', f"description={quoteattr(v.description)}",
             f'causality="{v.causality}"']
    if v.causality == "parameter":
        attrs += ['variability="fixed"', 'initial="exact"']
    elif v.causality == "input":
        attrs.append('variability="continuous"' if v.type == "Real" else 'variability="discrete"')
    else:
        attrs += [f'variability="{output_variability}"', 'initial="calculated"']
    element = [f"<{v.type}"]
    if v.type == "Real" and v.unit:
        element.append(f"unit={quoteattr(v.unit)}")
    if math.isfinite(v.minimum):
        element.append(f'min="{_number(v.minimum, v.type)}"')
    if math.isfinite(v.maximum):
        element.append(f'max="{_number(v.maximum, v.type)}"')
    if v.causality != "output":
        element.append(f'start="{_number(v.start, v.type)}"')
    return f"    <ScalarVariable {' '.join(attrs)}>\n      {' '.join(element)}/>\n    </ScalarVariable>"


def _number(value: float, type_: str) -> str:
    return str(int(value)) if type_ == "Integer" else repr(float(value))


def model_description(spec: FmuSpec, guid: str) -> str:
    """modelDescription.xml (FMI 2.0, co-simulation)."""
    variables = spec.variables

    def fragment(element) -> str:
        if element is None:
            return ""
        indent(element, space="  ", level=1)
        return "\n  " + tostring(element, encoding="unicode").rstrip()

    units = fragment(unit_definitions(v.unit for v in variables if v.type == "Real"))
    structure = fragment(model_structure([(v.causality, v.index) for v in variables], spec.output_dependencies()))
    variable_xml = "\n".join(_variable_xml(v, vr, spec.output_variability) for vr, v in enumerate(variables))
    variable_steps = "false" if spec.exact_step else "true"
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<!-- Generated by {GENERATOR}; do not edit. -->
<fmiModelDescription fmiVersion="2.0" modelName={quoteattr(spec.model_name)} guid="{guid}"
  description={quoteattr(spec.description)} generationTool="{GENERATOR}"
  variableNamingConvention="structured" numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="{spec.model_name}" canHandleVariableCommunicationStepSize="{variable_steps}"
    canGetAndSetFMUstate="true" canSerializeFMUstate="true" canNotUseMemoryManagementFunctions="false"
    canInterpolateInputs="false" maxOutputDerivativeOrder="0" providesDirectionalDerivative="false">
    <SourceFiles>
      <File name="{model_source_name(spec.model_name)}"/>
      <File name="{WRAPPER.name}"/>
    </SourceFiles>
  </CoSimulation>{units}
  <LogCategories>
    <Category name="logStatusError" description="errors, illegal calls, bad inputs"/>
    <Category name="logStatusWarning" description="warnings"/>
  </LogCategories>
  <DefaultExperiment startTime="0" stepSize="{spec.step_size!r}"/>
  <ModelVariables>
{variable_xml}
  </ModelVariables>{structure}
</fmiModelDescription>
"""


def documentation_page(spec: FmuSpec) -> str:
    """documentation/index.html: the timing contract and a table of every variable."""
    step_rule = ("must equal" if spec.exact_step else "must be a whole multiple of")
    step_text = (f"the parameter <code>{html.escape(spec.step_size_parameter)}</code> (default {spec.step_size!r} s)"
                 if spec.step_size_parameter else f"{spec.step_size!r} s")
    rows = "\n".join(
        f"<tr><td><code>{html.escape(v.name)}</code></td><td>{v.causality}</td><td>{v.type}</td>"
        f"<td>{html.escape(v.unit or '-')}</td>"
        f"<td>{'' if v.causality == 'output' else html.escape(_number(v.start, v.type))}</td>"
        f"<td>{html.escape(v.description)}</td></tr>" for v in spec.variables)
    feed = ("Outputs depend directly on the inputs of the same instant (declared in ModelStructure): "
            "set the inputs of t_k, read the outputs, then call fmi2DoStep(t_k, h)."
            if spec.feedthrough else
            "Outputs depend on the state only: read them at t_k, set the inputs, call fmi2DoStep(t_k, h).")
    return f"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>{html.escape(spec.model_name)}</title></head>
<body>
<h1>{html.escape(spec.model_name)}</h1>
<p>{html.escape(spec.description)}</p>
<h2>Timing</h2>
<p>FMI 2.0 co-simulation, native binary, no run-time dependencies. Internal step {step_text};
the communication step h {step_rule} it, else fmi2DoStep returns fmi2Error with a logged message.
Inputs are held constant over a step. {feed}
Parameters are fixed: set them before fmi2ExitInitializationMode. A NaN or infinite input makes fmi2DoStep
return fmi2Error with the state unchanged.</p>
{spec.documentation}
<h2>Variables</h2>
<table border="1" cellpadding="3">
<tr><th>name</th><th>causality</th><th>type</th><th>unit</th><th>start</th><th>description</th></tr>
{rows}
</table>
</body></html>
"""
