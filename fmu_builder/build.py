"""Build a native FMI 2.0 co-simulation FMU from an :class:`~fmu_builder.spec.FmuSpec`: the packaging.

Steps: :mod:`fmu_builder.codegen` writes the CasADi C of the functions and ``model_config.h``; the
model runtime, the hand-written ``fmi2_wrapper.c`` and the standard FMI 2 headers (shipped with FMPy)
complete ``sources/``; the system C compiler makes ``binaries/linux64/<model>.so``;
:mod:`fmu_builder.model_description` writes the modelDescription and ``documentation/index.html``;
all is zipped. Intermediate files go to a build folder (git-ignored), never edited by hand.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import zipfile
from pathlib import Path

import fmpy
import numpy as np

from .codegen import (RUNTIME_FILES, copy_runtime, generate_model_functions, model_config_header, model_guid,
                      model_source_name)
from .model_description import documentation_page, model_description
from .spec import FmuSpec

WRAPPER = Path(__file__).with_name("fmi2_wrapper.c")
STEP_BENCH = Path(__file__).with_name("step_bench.c")
FMI2_HEADERS = ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h")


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
    copy_runtime(sources)
    shutil.copy(WRAPPER, sources / WRAPPER.name)
    headers = Path(fmpy.__file__).parent / "c-code"
    for header in FMI2_HEADERS:
        shutil.copy(headers / header, sources / header)
    source_files = source_file_names(spec.model_name)
    _compile([sources / name for name in source_files], binaries / f"{spec.model_name}.so")
    (work / "modelDescription.xml").write_text(model_description(spec, guid, source_files), encoding="utf-8")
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
    """(median, max, 99.9th percentile) nanoseconds of one internal step of the generated C: the
    runtime's outputs (the solve stages and output), then its update.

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
               f"-I{sources}", "-o", str(harness), str(model_source), str(sources / RUNTIME_FILES[0].name),
               str(STEP_BENCH), "-lm"]
    result = subprocess.run(command, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        raise BuildError(f"compiling the step harness of {model_name} failed:\n{result.stderr}")
    overrides = [str(item) for slot, value in (parameters or {}).items() for item in (slot, repr(float(value)))]
    input_file = "-"
    if inputs is not None:
        input_file = str(Path(build_dir) / model_name / "step_bench_inputs.txt")
        np.savetxt(input_file, np.atleast_2d(inputs), fmt="%.17g")
    run = subprocess.run([str(harness), str(steps), input_file, *overrides], capture_output=True, text=True,
                         check=False)
    if run.returncode != 0:
        raise RuntimeError(f"the step harness of {model_name} failed (exit status {run.returncode}): {run.stderr}")
    median, maximum, p999, _ = run.stdout.split()
    return float(median), float(maximum), float(p999)


def source_file_names(model_name: str) -> list[str]:
    """The C files in an FMU's ``sources/`` that make its binary (its SourceFiles)."""
    return [model_source_name(model_name), RUNTIME_FILES[0].name, WRAPPER.name]


def _compile(sources: list[Path], library: Path) -> None:
    compiler = os.environ.get("CC", "cc")
    # Hidden by default: only the fmi2 functions (FMI2_Export) leave the library.
    command = [compiler, "-O2", "-fPIC", "-shared", "-std=c99", "-Wall", "-Wno-unused-function",
               "-fvisibility=hidden", "-o", str(library), *map(str, sources), "-lm"]
    try:
        result = subprocess.run(command, capture_output=True, text=True, check=False)
    except FileNotFoundError as error:
        raise BuildError(f"C compiler {compiler!r} not found (set CC or install gcc)") from error
    if result.returncode != 0:
        raise BuildError(f"compiling {library.name} failed:\n{result.stderr}")
