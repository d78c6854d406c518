"""The exported C library: strict build, libm only, equal to Python, the FMU's very C, a Cortex-M7 object."""

from __future__ import annotations

import dataclasses
import shutil
import subprocess

import numpy as np
import pytest
from numpy.testing import assert_allclose

from controller_fmu.controller import SisoController
from controller_fmu.exo_fmu import exo_fmu_spec
from controller_fmu.exo_laws import ExoMode
from controller_fmu.siso_fmu import fmu_parameters, siso_fmu_spec
from controller_fmu.siso_laws import Law, SisoLawParameters
from fmu_builder.build import WIN64_COMPILER, win64_compiler
from fmu_builder.c_export import export_c_library
from orchestration.paper.closed_loop import simulate_siso
from plant_fmu.arx import EXAMPLE1_PLANT, ArxPlant
from plant_fmu.sea_model import sea_initial_state, sea_step
from test_exo_fmu import TABLE2, gait_rows, leg_at_the_gait_start, measured, python_law
from test_siso_fmu import CASES, COMPARED, MPC, MPC_CASE, closed_loop_in_python

# What the core may take from outside: libm, nothing of libc (no malloc, free, printf, memcpy...).
LIBM = {"exp", "log", "fmin", "fmax", "fabs", "sqrt", "sin", "cos", "tan", "tanh", "floor", "ceil", "pow",
        "atan2", "asin", "acos", "atan", "sinh", "cosh", "log1p", "expm1", "fmod", "round", "trunc", "erf",
        # gcc merges sin and cos of one angle into one call; glibc's and newlib's libm provide it.
        "sincos"}

HARNESS = r"""
#include <stdio.h>
#include <stdlib.h>
#include "ppc_siso.h"
/* Replays y_ref y_ref_next y per line; prints u e rho bound_upper bound_lower tau_e per sample. */
int main(int argc, char **argv) {
    ppc_siso_params params;
    ppc_siso_t c;
    ppc_siso_in in;
    ppc_siso_out out;
    int i, code;
    ppc_siso_default_params(&params);
    for (i = 1; i + 1 < argc; i += 2) {
        double v = atof(argv[i + 1]);
        const char *name = argv[i];
        if (name[0] == 'L') params.law = (int)v;
        else if (name[0] == 'A') params.a[name[1] - '1'] = v;
        else if (name[0] == 'B') params.b[name[1] - '1'] = v;
        else if (name[0] == 'q') params.ppc_q = v;
        else if (name[0] == 'l') params.lambda = v;
        else if (name[0] == 'r') params.rho_0 = v;
        else if (name[0] == 'i') params.rho_inf = v;
        else if (name[0] == 'k') params.kappa = v;
        else if (name[0] == 'T') params.T = v;
        else if (name[0] == 'U') params.chi_upper_0 = v;
        else if (name[0] == 'V') params.chi_lower_0 = v;
        else if (name[0] == 'S') params.shape_a = v;
        else if (name[0] == 's') params.shape_b = v;
        else if (name[0] == 'u') params.u_max = v;
        else if (name[0] == 'D') params.du_max = v;
        else if (name[0] == 'W') params.mpc_weight_increment = v;
        else if (name[0] == 'd') params.input_delay = (int)v;
    }
    code = ppc_siso_init(&c, &params);
    if (code != 0) {
        printf("error %d %s\n", code, ppc_siso_error_message(code));
        return 0;
    }
    while (scanf("%lf %lf %lf", &in.y_ref, &in.y_ref_next, &in.y) == 3) {
        code = ppc_siso_step(&c, &in, &out);
        if (code != 0) {
            printf("error %d %s\n", code, ppc_siso_error_message(code));
            return 0;
        }
        printf("%.17g %.17g %.17g %.17g %.17g %.17g\n", out.u, out.e, out.rho, out.bound_upper, out.bound_lower,
               out.tau_e);
    }
    return 0;
}
"""


EXO_HARNESS = r"""
#include <stdio.h>
#include <stdlib.h>
#include "ppc_exo.h"
/* argv: mode Kp[0..2] Ki[0..2] Kd[0..2] [input_delay]. Replays 18 inputs per line; prints tau e rho
   bound_upper bound_lower (3 each). */
int main(int argc, char **argv) {
    ppc_exo_params params;
    ppc_exo_t c;
    ppc_exo_in in;
    ppc_exo_out out;
    int i, code;
    ppc_exo_default_params(&params);
    if (argc >= 11) {
        if (argc == 12) params.input_delay = atoi(argv[11]);
        params.mode = atoi(argv[1]);
        for (i = 0; i < 3; ++i) {
            params.Kp[i] = atof(argv[2 + i]);
            params.Ki[i] = atof(argv[5 + i]);
            params.Kd[i] = atof(argv[8 + i]);
        }
    }
    code = ppc_exo_init(&c, &params);
    if (code != 0) {
        printf("error %d %s\n", code, ppc_exo_error_message(code));
        return 0;
    }
    for (;;) {
        double *fields[6] = {in.q_ref, in.q_ref_next, in.dq_ref_next, in.ddq_ref_next, in.q, in.theta_m};
        const double *results[5];
        int f, j;
        for (f = 0; f < 6; ++f)
            for (j = 0; j < 3; ++j)
                if (scanf("%lf", &fields[f][j]) != 1) return 0;
        code = ppc_exo_step(&c, &in, &out);
        if (code != 0) {
            printf("error %d %s\n", code, ppc_exo_error_message(code));
            return 0;
        }
        results[0] = out.tau; results[1] = out.e; results[2] = out.rho;
        results[3] = out.bound_upper; results[4] = out.bound_lower;
        for (f = 0; f < 5; ++f)
            for (j = 0; j < 3; ++j) printf("%.17g ", results[f][j]);
        printf("\n");
    }
}
"""

#: model name -> (spec, C prefix, test harness)
LIBRARIES = {"PPCSisoController": (siso_fmu_spec, "ppc_siso", HARNESS),
             "PPCExoController": (exo_fmu_spec, "ppc_exo", EXO_HARNESS)}


@pytest.fixture(scope="module")
def libraries(tmp_path_factory):
    """Each controller's library, built with the strict flags (any warning fails), and its harness."""
    root = tmp_path_factory.mktemp("export")
    folders = {}
    for model, (make_spec, prefix, harness) in LIBRARIES.items():
        folder = root / prefix
        export_c_library(make_spec(), prefix, folder)
        result = subprocess.run(["make", "-C", str(folder)], capture_output=True, text=True)
        assert result.returncode == 0, result.stdout + result.stderr
        (folder / "harness.c").write_text(harness)
        subprocess.run(["cc", "-std=c99", "-O2", "-o", str(folder / "harness"), str(folder / "harness.c"),
                        str(folder / f"lib{prefix}.a"), "-lm"], check=True)
        folders[model] = folder
    return folders


@pytest.fixture(scope="module")
def library(libraries):
    return libraries["PPCSisoController"]


def _foreign_symbols(objects, nm="nm"):
    """The symbols the objects take from outside themselves and libm: what the core would need of a C library."""
    def names(*options):
        found = set()
        for obj in objects:
            found |= {line.split()[-1] for line in subprocess.run([nm, *options, str(obj)], capture_output=True,
                                                                   text=True, check=True).stdout.splitlines()
                      if line.strip()}
        return found
    # __aeabi_* are the ARM compiler's own run-time helpers (libgcc), e.g. __aeabi_d2lz for the double to
    # 64-bit integer conversions of the QP solver's index arithmetic: part of the compiler, not a library.
    # _GLOBAL_OFFSET_TABLE_ is the linker's own (position-independent code refers to it).
    return {s for s in names("-u") - names("--defined-only") if not s.startswith("__aeabi_")} - LIBM \
        - {"_GLOBAL_OFFSET_TABLE_"}


def _core_objects(folder, model, suffix):
    """The core's objects (the model, the runtime, the API and the QP solver's, if it has one) built with suffix
    ``.o``, ``.m7.o`` or ``.w64.o``."""
    named = [folder / f"{stem}{suffix}" for stem in (f"{model}_functions", "model_runtime", LIBRARIES[model][1])]
    solver = [obj for obj in sorted(folder.glob(f"daqp_*{suffix}")) if obj.name.count(".") == suffix.count(".")]
    return named + solver


@pytest.mark.parametrize("model", list(LIBRARIES))
def test_the_core_uses_nothing_but_libm(libraries, model):
    """(The fixture already built it with -Werror: any warning would have failed.) The QP solver's objects are
    part of the core: they too may take nothing but libm."""
    objects = _core_objects(libraries[model], model, ".o")
    assert len(objects) == 3 + 8  # the QP solver's seven files and its arena
    assert not _foreign_symbols(objects)


@pytest.mark.parametrize("model", list(LIBRARIES))
def test_example_loop_runs_at_the_sample_time(libraries, model):
    result = subprocess.run([str(libraries[model] / "example_loop"), "50"], capture_output=True, text=True,
                            timeout=10)
    period_ns = round(LIBRARIES[model][0]().step_size * 1e9)  # the default T: 0.5 ms (SISO), 1 ms (exoskeleton)
    assert result.returncode == 0 and f"50 samples at {period_ns} ns" in result.stdout, result.stdout


@pytest.mark.parametrize("model", list(LIBRARIES))
@pytest.mark.plumbing
def test_same_generated_c_as_the_fmu(libraries, model, builds):
    name = f"{model}_functions.c"
    fmu_source = (builds.native_build(model) / "sources" / name).read_bytes()
    assert (libraries[model] / name).read_bytes() == fmu_source


def _harness_arguments(law, params, nominal, mpc=None):
    values = fmu_parameters(nominal, params, mpc)
    arguments = ["L", str(values["law"]), "q", repr(values["ppc_q"]), "l", repr(values["lambda"]),
                 "r", repr(values["rho_0"]), "i", repr(values["rho_inf"]), "k", repr(values["kappa"]),
                 "u", repr(values["u_max"]), "T", repr(values["T"]), "U", repr(values["chi_upper_0"]),
                 "V", repr(values["chi_lower_0"]), "S", repr(values["shape_a"]), "s", repr(values["shape_b"])]
    if mpc is not None:
        arguments += ["D", repr(values["du_max"]), "W", repr(values["mpc_weight_increment"])]
    for i in range(1, 5):
        arguments += [f"A{i}", repr(values[f"a[{i}]"]), f"B{i}", repr(values[f"b[{i}]"])]
    return arguments


@pytest.mark.parametrize("case", CASES + [MPC_CASE],
                         ids=[f"{c[0].name}-{i}" for i, c in enumerate(CASES)] + ["MPC_PPC"])
@pytest.mark.plumbing
def test_exported_library_equals_python_along_a_closed_loop(library, case):
    """The Python closed loop's inputs replayed into the C library give the Python outputs."""
    law, params, nominal, plant_model, y_ref = case
    mpc = MPC if case is MPC_CASE else None
    expected = closed_loop_in_python(params, nominal, plant_model, y_ref, mpc)[:, :len(COMPARED)]
    # The measured y of each sample, exactly as the plant gave it: the plant replayed with the same u.
    plant, y = ArxPlant(plant_model), []
    for u in expected[:, 0]:
        y.append(plant.y)
        plant.step(u)
    lines = "\n".join(f"{float(y_ref[k])!r} {float(y_ref[k + 1])!r} {float(y[k])!r}" for k in range(len(y)))
    output = subprocess.run([str(library / "harness"), *_harness_arguments(law, params, nominal, mpc)], input=lines,
                            capture_output=True, text=True, check=True).stdout
    got = np.loadtxt(output.splitlines())
    scale = np.maximum(1.0, np.abs(expected).max(axis=0))
    # 1e-12 of each signal's range: the same expressions compiled. 1e-9 for law 4: its QP is solved by
    # our C build of DAQP against CasADi's own DAQP.
    assert_allclose(got / scale, expected / scale, rtol=0, atol=1e-12 if mpc is None else 1e-9)


@pytest.mark.plumbing
def test_the_exported_siso_library_predicts_through_its_input_delay(library):
    """input_delay = 2 in the C parameter struct: the library replays the Python loop whose control reaches
    the plant two samples late (Example 1's plant, OSAC-PPC, a ramp reference)."""
    params = SisoLawParameters(law=Law.OSAC_PPC, q=300.0, input_delay=2)
    y_ref = 1.0 + 2e-3 * np.clip(np.arange(301) - 100, 0, 100)
    run = simulate_siso(SisoController(EXAMPLE1_PLANT, params), ArxPlant(EXAMPLE1_PLANT), y_ref, transport_delay=2)
    lines = "\n".join(f"{float(y_ref[k])!r} {float(y_ref[k + 1])!r} {float(run['y'][k])!r}" for k in range(len(run.t)))
    arguments = _harness_arguments(Law.OSAC_PPC, params, EXAMPLE1_PLANT) + ["d", "2"]
    output = subprocess.run([str(library / "harness"), *arguments], input=lines, capture_output=True, text=True,
                            check=True).stdout
    got = np.loadtxt(output.splitlines())
    expected = np.column_stack([run[name] for name in ("u", "e", "rho", "bound_upper", "bound_lower", "tau_e")])
    scale = np.maximum(1.0, np.abs(expected).max(axis=0))
    # 1e-12 of each signal's range: the same expressions compiled.
    assert_allclose(got / scale, expected / scale, rtol=0, atol=1e-12)


@pytest.mark.plumbing
def test_the_win64_library_under_wine_equals_the_native_one(library, wine):
    """make win64 builds the library with mingw-w64 (with the strict flags); the harness linked against it, run
    under wine on a closed loop's inputs, gives the native library's outputs to round-off."""
    cross = win64_compiler()
    if cross is None:
        pytest.skip(f"{WIN64_COMPILER} is not installed (Debian package gcc-mingw-w64-x86-64)")
    wine_command, environment = wine
    result = subprocess.run(["make", "-C", str(library), "win64", f"WIN64_CC={cross}"], capture_output=True,
                            text=True)
    assert result.returncode == 0, result.stdout + result.stderr
    subprocess.run([cross, "-std=c99", "-O2", "-o", str(library / "harness.exe"), str(library / "harness.c"),
                    str(library / "libppc_siso.win64.a"), "-lm"], check=True)
    law, params, nominal, plant_model, y_ref = CASES[0]
    expected = closed_loop_in_python(params, nominal, plant_model, y_ref)[:, :len(COMPARED)]
    plant, y = ArxPlant(plant_model), []
    for u in expected[:, 0]:
        y.append(plant.y)
        plant.step(u)
    lines = "\n".join(f"{float(y_ref[k])!r} {float(y_ref[k + 1])!r} {float(y[k])!r}" for k in range(len(y)))
    arguments = _harness_arguments(law, params, nominal)
    native = subprocess.run([str(library / "harness"), *arguments], input=lines, capture_output=True, text=True,
                            check=True).stdout
    windows = subprocess.run([wine_command, str(library / "harness.exe"), *arguments], input=lines,
                             capture_output=True, text=True, env=environment, timeout=300)
    assert windows.returncode == 0, windows.stderr[-3000:]
    got, want = np.loadtxt(windows.stdout.splitlines()), np.loadtxt(native.splitlines())
    assert want.shape == (len(y), 6)
    # 1e-12 of each signal's range (at least 1): one C source through two compilers and two libms.
    scale = np.maximum(1.0, np.ptp(want, axis=0))
    assert_allclose(got / scale, want / scale, rtol=0, atol=1e-12)


def test_init_refuses_bad_parameters_naming_them(library):
    for arguments, name in ((["k", "1.0"], "kappa"), (["B1", "0"], "b[1]"), (["L", "7"], "law"),
                            (["r", "0.01", "i", "0.05"], "rho_0"), (["k", "nan"], "kappa")):
        output = subprocess.run([str(library / "harness"), *arguments], input="", capture_output=True,
                                text=True, check=True).stdout
        assert output.startswith("error") and f" {name}: " in output and "expected" in output, output


@pytest.mark.parametrize("model", list(LIBRARIES))
def test_core_cross_compiles_for_cortex_m7(libraries, model):
    if shutil.which("arm-none-eabi-gcc") is None:
        pytest.skip("arm-none-eabi-gcc is not installed (Debian package gcc-arm-none-eabi)")
    folder = libraries[model]
    result = subprocess.run(["make", "-C", str(folder), "cortex-m7"], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr
    objects = _core_objects(folder, model, ".m7.o")
    for obj in objects:
        header = obj.read_bytes()[:20]
        assert header[:4] == b"\x7fELF" and header[18] == 40, obj  # e_machine 40: ARM
    assert not _foreign_symbols(objects, "arm-none-eabi-nm")


@pytest.mark.parametrize("mode, delay", [(mode, 0) for mode in ExoMode] + [(ExoMode.PID_FF_PPC, 1)],
                         ids=lambda v: v.name if isinstance(v, ExoMode) else f"d{v}")
@pytest.mark.plumbing
def test_exported_exo_library_equals_python_on_the_sea_leg(libraries, mode, delay):
    """The Python closed loop's inputs (gait, SEA leg) replayed into the C library give the Python outputs;
    with input_delay = 1 the leg receives each torque one sample late (tau_0 = 0 first)."""
    params = dataclasses.replace(TABLE2, mode=mode, input_delay=delay)
    step = python_law(params)
    in_flight = [np.zeros(3)] * delay
    p_plant = leg_at_the_gait_start()
    x_plant = np.asarray(sea_initial_state()(p_plant)).ravel()
    lines, expected = [], []
    for reference in gait_rows(400):
        w = measured(reference, x_plant)
        tau, diag = step(w)
        expected.append(np.concatenate([tau, diag[:12]]))
        lines.append(" ".join(repr(float(v)) for v in w))
        in_flight.append(tau)
        x_plant = np.asarray(sea_step()(x_plant, in_flight.pop(0), p_plant)).ravel()
    arguments = [str(int(mode))] + [repr(v) for v in params.Kp + params.Ki + params.Kd] + (
        [str(delay)] if delay else [])
    output = subprocess.run([str(libraries["PPCExoController"] / "harness"), *arguments], input="\n".join(lines),
                            capture_output=True, text=True, check=True).stdout
    got, expected = np.loadtxt(output.splitlines()), np.array(expected)
    scale = np.maximum(1.0, np.abs(expected).max(axis=0))
    # 1e-12 of each signal's range: the same expressions compiled; inputs passed as 17-digit decimals.
    # 1e-9 in mode 3: its QPs are solved by our C build of DAQP against CasADi's own DAQP.
    assert_allclose(got / scale, expected / scale, rtol=0, atol=1e-9 if mode == ExoMode.MPC_FF_PPC else 1e-12)


def test_exo_init_refuses_bad_parameters_naming_them(libraries):
    gains = ["300"] * 3 + ["3"] * 3
    for arguments, name in ((["7"] + gains + ["0", "0", "0"], "mode"), (["0"] + gains + ["0", "-1", "0"], "Kd[2]")):
        output = subprocess.run([str(libraries["PPCExoController"] / "harness"), *arguments], input="",
                                capture_output=True, text=True, check=True).stdout
        assert output.startswith("error") and f" {name}: " in output and "expected" in output, output


def test_export_takes_the_mpc_horizons_and_refuses_bad_ones(tmp_path, capsys):
    from orchestration.cli import main

    assert main(["export-c", str(tmp_path / "ok"), "--mpc-horizon", "20", "--mpc-moves", "2"]) == 0
    defaults = (tmp_path / "ok" / "ppc_siso" / "ppc_siso.c").read_text()
    assert "params->mpc_horizon = 20;" in defaults and "params->mpc_moves = 2;" in defaults
    capsys.readouterr()
    assert main(["export-c", str(tmp_path / "bad"), "--mpc-horizon", "2", "--mpc-moves", "3"]) == 1
    assert "moves = 3: expected an integer in 1..horizon = 2" in capsys.readouterr().err
