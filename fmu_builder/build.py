"""Build a native FMI 2.0 co-simulation FMU from an :class:`~fmu_builder.spec.FmuSpec`: the packaging.

Steps: :mod:`fmu_builder.codegen` writes the CasADi C of the functions and ``model_config.h``; the
model runtime, the hand-written ``fmi2_wrapper.c`` and the standard FMI 2 headers (shipped with FMPy)
complete ``sources/``; the system C compiler makes ``binaries/linux64/<model>.so`` and, where Debian's
mingw-w64 cross compiler is installed (:func:`win64_compiler`), ``binaries/win64/<model>.dll`` from the same
sources;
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

from .codegen import (RUNTIME_FILES, copy_runtime, generate_model_functions, model_config_header, model_guid,
                      model_source_name)
from .model_description import documentation_page, model_description
from .daqp import add_daqp_sources
from .errors import BuildError
from .spec import FmuSpec

WRAPPER = Path(__file__).with_name("fmi2_wrapper.c")
#: Debian's mingw-w64 cross compiler for win64 (package gcc-mingw-w64-x86-64); MINGW_CC names another.
WIN64_COMPILER = "x86_64-w64-mingw32-gcc"
FMI2_HEADERS = ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h")
#: How the generated C is optimized, in the FMUs and in the harnesses that time it. -fno-math-errno: no code
#: of ours reads errno, so the compiler may treat libm's functions as pure and merge repeated calls (the SEA
#: plant's substep calls exp 2 times instead of 5); the values are libm's, unchanged.
OPTIMIZATION_FLAGS = ("-O2", "-fno-math-errno")


def build_fmu(spec: FmuSpec, out_dir: Path, build_dir: Path) -> Path:
    """Build ``out_dir/<model_name>.fmu``; returns its path.

    Raises
    ------
    BuildError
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
    source_files = source_file_names(spec.model_name) + add_daqp_sources(sources,
                                                                         sources / model_source_name(spec.model_name))
    _compile([sources / name for name in source_files], binaries / f"{spec.model_name}.so")
    cross = win64_compiler()
    if cross is not None:
        (work / "binaries" / "win64").mkdir()
        _compile([sources / name for name in source_files], work / "binaries" / "win64" / f"{spec.model_name}.dll",
                 cross, windows=True)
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


def source_file_names(model_name: str) -> list[str]:
    """The C files in an FMU's ``sources/`` that make its binary (its SourceFiles)."""
    return [model_source_name(model_name), RUNTIME_FILES[0].name, WRAPPER.name]


def win64_compiler() -> str | None:
    """The path of the mingw-w64 compiler for win64 binaries (``MINGW_CC``, else :data:`WIN64_COMPILER`), or
    None if it is not installed: the FMUs then carry linux64 binaries only."""
    return shutil.which(os.environ.get("MINGW_CC", WIN64_COMPILER))


def _compile(sources: list[Path], library: Path, compiler: str | None = None, windows: bool = False) -> None:
    compiler = compiler or os.environ.get("CC", "cc")
    # Hidden by default: only the fmi2 functions (FMI2_Export) leave the library. In a DLL, STATIC_LINKED keeps
    # CasADi's functions from being dllexport too; static libgcc keeps the imports to KERNEL32 and msvcrt; with
    # no link time and no image base derived from the output path, the same sources give the same bytes in any
    # folder; -s drops the C run time's debug sections.
    platform = (["-DSTATIC_LINKED", "-static-libgcc", "-s", "-Wl,--no-insert-timestamp",
                 "-Wl,--disable-auto-image-base"] if windows else ["-fPIC", "-fvisibility=hidden"])
    command = [compiler, *OPTIMIZATION_FLAGS, *platform, "-shared", "-std=c99", "-Wall", "-Wno-unused-function",
               "-o", str(library), *map(str, sources), "-lm"]
    try:
        result = subprocess.run(command, capture_output=True, text=True, check=False)
    except FileNotFoundError as error:
        raise BuildError(f"C compiler {compiler!r} not found (set CC or install gcc)") from error
    if result.returncode != 0:
        raise BuildError(f"compiling {library.name} failed:\n{result.stderr}")
