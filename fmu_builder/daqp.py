"""DAQP's C sources for generated code that calls CasADi's ``daqp`` QP interface.

DAQP (Arnström, Bemporad and Axehill; MIT licence) is a dual active-set QP solver for embedded MPC. CasADi's
``daqp`` plugin is built on DAQP 0.5.1: its bundled headers are that release's (tested), so generated C compiled
with these sources runs the solver that CasADi runs from Python. The sources are not in this repository: they are
taken from the registry's source distribution of ``daqp`` at that version (``pip download``), checked against
:data:`SDIST_SHA256`, and cached.

They are then rewritten mechanically, never by hand: each ``malloc`` / ``free`` becomes ``ppc_daqp_malloc`` /
``ppc_daqp_free`` (``daqp_support.c``, a static arena: a solve takes nothing from the heap), and each file includes
its headers from ``daqp/``. :func:`localize` adapts the generated code that calls it, and :func:`add_daqp_sources`
puts the result, the arena (sized for the model's largest QP) and DAQP's licence beside a model's sources; a C99
compiler then builds them with the model and no options.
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

from .cache import cache_dir
from .errors import BuildError

VERSION = "0.5.1"
#: sha256 of ``daqp-0.5.1.tar.gz``, the registry's source distribution.
SDIST_SHA256 = "2e81a0bfa2f6e36e53c6fcc55d962c5b7f61d93a97909f6350c1fe26ce37af58"
SUPPORT_FILES = tuple(Path(__file__).with_name(name) for name in ("daqp_support.c", "daqp_support.h"))
#: The include line CasADi's generated code has, and the one that finds the headers beside it without options.
GENERATED_INCLUDE = "#include <daqp/api.h>"
LOCAL_INCLUDE = '#include "daqp/api.h"'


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
    return '#include "daqp_support.h"\n' + text


def _stamp() -> str:
    """What a prepared folder was made from: the release, and this module (its rewrite)."""
    return f"daqp {VERSION} {SDIST_SHA256} rewritten by {hashlib.sha256(Path(__file__).read_bytes()).hexdigest()}\n"


def prepared_sources() -> Path:
    """The folder of rewritten sources (``daqp/*.h``, ``daqp_*.c``, ``DAQP_LICENSE``), made on first use and
    again whenever this module's rewrite changes."""
    target = cache_dir() / f"daqp-{VERSION}"  # the checked and rewritten sources
    stamp = target / "complete"
    if stamp.is_file() and stamp.read_text(encoding="utf-8") == _stamp():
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
        (made / "complete").write_text(_stamp(), encoding="utf-8")
        if target.exists():  # a partial folder of an interrupted run
            shutil.rmtree(target)
        os.replace(made, target)
    return target


#: CasADi's scratch for each DAQP call in generated code, and the counters its checkout takes a slot of it with:
#: one per process, made per thread.
STATIC_SCRATCH = "static struct casadi_daqp_data "
THREAD_SCRATCH = "static PPC_THREAD_LOCAL struct casadi_daqp_data "
#: CasADi's call of DAQP's solve, after which the iterations it took are counted (daqp_support.c).
SOLVE_CALL = "daqp_solve(&d->res,&d->work);"
STATIC_SLOTS = re.compile(r"^static int (casadi_f\d+_(?:mem_counter|unused_stack_counter|unused_stack)\b)", re.M)


def localize(text: str) -> str:
    """Generated C that calls DAQP, made to build without options and to share nothing between threads: its
    include finds ``daqp/api.h`` beside it, after the arena's header, and CasADi's static scratch of each DAQP
    call, with the counters that hand out its slots, is per thread (two instances stepped at once on two threads
    otherwise take one slot: the second's QP fails); each solve reports its iterations. Other generated C is
    returned unchanged."""
    if GENERATED_INCLUDE not in text:
        return text
    if SOLVE_CALL not in text:
        raise BuildError(f"generated C calls DAQP, but not as {SOLVE_CALL!r}: its iterations could not be counted")
    text = text.replace(GENERATED_INCLUDE, '#include "daqp_support.h"\n' + LOCAL_INCLUDE)
    text = text.replace(SOLVE_CALL, SOLVE_CALL + "\n  ppc_daqp_count_iterations(d->res.iter);")
    return STATIC_SLOTS.sub(r"static PPC_THREAD_LOCAL int \1", text.replace(STATIC_SCRATCH, THREAD_SCRATCH))


def qp_sizes(generated_text: str) -> list[tuple[int, int]]:
    """(variables n, rows) of each DAQP call in generated C, read from the sparsity patterns its setup names."""
    patterns = {name: [int(v) for v in values.replace("\n", " ").split(",")[:2]] for name, values in
                re.findall(r"static const casadi_int (casadi_s\d+)\[\d+\] =\s*\{([^}]*)\}", generated_text)}
    sizes = []
    for a_name, h_name in re.findall(r"p_qp\.sp_a = (casadi_s\d+);\s*p_qp\.sp_h = (casadi_s\d+);", generated_text):
        sizes.append((patterns[h_name][0], patterns[a_name][0]))
    return sizes


def arena_bytes(n: int, rows: int) -> int:
    """Bytes that DAQP 0.5.1 allocates at most to solve a QP of ``n`` variables with bounds and ``rows`` rows
    (m = n + rows constraints), read from its allocation calls (api.c): doubles 8 m + n (m - n) +
    n (n + 1) / 2 + (n + 1) (n + 2) / 2 + 5 (n + 1) + 3 n and ints m + n + 1, bounded above here; 16 bytes of
    alignment for each of its 30-odd blocks, and its settings."""
    m = n + rows
    return 8 * (8 * m + n * m + (n + 1) ** 2 + 8 * n + 5) + 4 * (m + n + 1) + 30 * 16 + 256


def add_daqp_sources(folder: Path, generated_source: Path) -> list[str]:
    """For generated C that calls DAQP (:func:`localize`-d): copy DAQP's rewritten sources, the arena sized for
    its largest QP and DAQP's licence into ``folder``; returns the C files to compile (names relative to
    ``folder``), none for generated C that does not call DAQP."""
    text = generated_source.read_text(encoding="utf-8")
    if LOCAL_INCLUDE not in text:
        return []
    sizes = qp_sizes(text)
    if not sizes:
        raise BuildError(f"{generated_source.name}: calls DAQP, but no QP's size could be read from it")
    n, rows = max(sizes, key=lambda size: arena_bytes(*size))
    (folder / "daqp_arena_size.h").write_text(
        "/* Written by the build (fmu_builder/daqp.py) for the largest QP of this model: "
        f"{n} variables, {rows} rows. */\n#define PPC_DAQP_ARENA_BYTES {arena_bytes(n, rows)}\n", encoding="utf-8")
    prepared = prepared_sources()
    shutil.copytree(prepared / "daqp", folder / "daqp", dirs_exist_ok=True)
    names = []
    for source in sorted(prepared.glob("daqp_*.c")):
        shutil.copy(source, folder / source.name)
        names.append(source.name)
    shutil.copy(prepared / "DAQP_LICENSE", folder / "DAQP_LICENSE")
    for support in SUPPORT_FILES:
        shutil.copy(support, folder / support.name)
    return names + [SUPPORT_FILES[0].name]
