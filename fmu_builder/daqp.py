"""DAQP's C sources for generated code that calls CasADi's ``daqp`` QP interface.

DAQP (Arnström, Bemporad and Axehill; MIT licence) is a dual active-set QP solver for embedded MPC. CasADi's
``daqp`` plugin is built on DAQP 0.5.1: its bundled headers are that release's (tested), so generated C compiled
with these sources runs the solver that CasADi runs from Python. The sources are not in this repository: they are
taken from the registry's source distribution of ``daqp`` at that version (``pip download``), checked against
:data:`SDIST_SHA256`, and cached.

They are then rewritten mechanically, never by hand: each ``malloc`` / ``free`` becomes ``ppc_daqp_malloc`` /
``ppc_daqp_free`` (``daqp_arena.c``, a static arena: a solve takes nothing from the heap), and each file includes
its headers from ``daqp/``. :func:`add_daqp_sources` puts the result, the arena and DAQP's licence beside a model's
sources; a C99 compiler then builds them with the model and no options.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

from .errors import BuildError

VERSION = "0.5.1"
#: sha256 of ``daqp-0.5.1.tar.gz``, the registry's source distribution.
SDIST_SHA256 = "2e81a0bfa2f6e36e53c6fcc55d962c5b7f61d93a97909f6350c1fe26ce37af58"
ARENA_FILES = tuple(Path(__file__).with_name(name) for name in ("daqp_arena.c", "daqp_arena.h"))
#: The include line CasADi's generated code has, and the one that finds the headers beside it without options.
GENERATED_INCLUDE = "#include <daqp/api.h>"
LOCAL_INCLUDE = '#include "daqp/api.h"'


def cache_dir() -> Path:
    """Where the checked and rewritten sources are kept: ``$PPC_COSIM_CACHE`` (default
    ``$XDG_CACHE_HOME/ppc-cosim``, else ``~/.cache/ppc-cosim``), ``daqp-<VERSION>``."""
    if os.environ.get("PPC_COSIM_CACHE"):
        base = Path(os.environ["PPC_COSIM_CACHE"])
    else:
        base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "ppc-cosim"
    return base / f"daqp-{VERSION}"


def _download(folder: Path) -> Path:
    """The source distribution, downloaded into ``folder`` and checked; BuildError if it cannot be had."""
    command = [sys.executable, "-m", "pip", "download", f"daqp=={VERSION}", "--no-binary", ":all:", "--no-deps",
               "--quiet", "--dest", str(folder)]
    result = subprocess.run(command, capture_output=True, text=True, check=False)
    archive = folder / f"daqp-{VERSION}.tar.gz"
    if result.returncode != 0 or not archive.is_file():
        raise BuildError(f"could not download DAQP {VERSION}'s source distribution (pip download daqp=={VERSION}): "
                         f"{result.stderr.strip()[-400:]}")
    digest = hashlib.sha256(archive.read_bytes()).hexdigest()
    if digest != SDIST_SHA256:
        raise BuildError(f"{archive.name}: sha256 {digest}, expected {SDIST_SHA256}")
    return archive


def rewrite(text: str) -> str:
    """One DAQP C file, rewritten to allocate from the arena and to include its headers from ``daqp/``."""
    text = re.sub(r"\bmalloc\s*\(", "ppc_daqp_malloc(", text)
    text = re.sub(r"\bfree\s*\(", "ppc_daqp_free(", text)
    if re.search(r"\b(calloc|realloc)\s*\(", text):
        raise BuildError("DAQP's sources call calloc or realloc, which the arena does not serve")
    text = re.sub(r'#include "(\w+\.h)"', r'#include "daqp/\1"', text)
    return '#include "daqp_arena.h"\n' + text


def prepared_sources() -> Path:
    """The folder of rewritten sources (``daqp/*.h``, ``daqp_*.c``, ``DAQP_LICENSE``), made on first use."""
    target = cache_dir()
    if (target / "complete").is_file():
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent) as scratch:
        work = Path(scratch)
        with tarfile.open(_download(work)) as archive:
            if hasattr(tarfile, "data_filter"):  # Python >= 3.10.12: refuse links and paths out of the folder
                archive.extractall(work, filter="data")
            else:  # the archive's hash is checked already
                archive.extractall(work)
        root = work / f"daqp-{VERSION}"
        made = work / "made"
        (made / "daqp").mkdir(parents=True)
        for header in sorted((root / "csrc" / "include").glob("*.h")):
            shutil.copy(header, made / "daqp" / header.name)
        for source in sorted((root / "csrc" / "src").glob("*.c")):
            (made / f"daqp_{source.name}").write_text(rewrite(source.read_text(encoding="utf-8")), encoding="utf-8")
        shutil.copy(root / "LICENSE", made / "DAQP_LICENSE")
        (made / "complete").write_text(f"daqp {VERSION} {SDIST_SHA256}\n", encoding="utf-8")
        if target.exists():  # a partial folder of an interrupted run
            shutil.rmtree(target)
        os.replace(made, target)
    return target


def uses_daqp(generated_source: Path) -> bool:
    """Whether a generated C file calls DAQP (after :func:`localize_include`, or before)."""
    text = generated_source.read_text(encoding="utf-8")
    return GENERATED_INCLUDE in text or LOCAL_INCLUDE in text


def localize_include(text: str) -> str:
    """CasADi's include of DAQP's API, made to find ``daqp/api.h`` beside the generated file."""
    return text.replace(GENERATED_INCLUDE, LOCAL_INCLUDE)


def add_daqp_sources(folder: Path) -> list[str]:
    """Copy DAQP's rewritten sources, the arena and DAQP's licence into ``folder``; returns the C files to compile
    (names relative to ``folder``)."""
    prepared = prepared_sources()
    shutil.copytree(prepared / "daqp", folder / "daqp", dirs_exist_ok=True)
    names = []
    for source in sorted(prepared.glob("daqp_*.c")):
        shutil.copy(source, folder / source.name)
        names.append(source.name)
    shutil.copy(prepared / "DAQP_LICENSE", folder / "DAQP_LICENSE")
    for arena in ARENA_FILES:
        shutil.copy(arena, folder / arena.name)
    return names + [ARENA_FILES[0].name]
