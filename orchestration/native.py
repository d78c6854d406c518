"""The orchestrator's two hot loops compiled to C, so that a run costs its FMUs' work and not the interpreter's:

* ``step_loop.c``, the master's inner loop: the same calls as the Python loop of :mod:`orchestration.master`, in
  the same order, on the same buffers, so both give the same bits (tested);
* ``csv_rows.c``, the rows of results.csv: the same bytes as the Python formatting of
  :mod:`orchestration.results` (tested).

The library is compiled once per source and compiler, with the C compiler of ``CC`` (default ``cc``), into
``$PPC_COSIM_CACHE`` (default ``$XDG_CACHE_HOME/ppc-cosim``, else ``~/.cache/ppc-cosim``); a Dask worker on
another machine compiles its own. Without a compiler :func:`load` returns None and both loops run in Python
(slower, the same results).
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import platform
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from fmu_builder.cache import cache_dir

SOURCES = tuple(Path(__file__).with_name(name) for name in ("step_loop.c", "csv_rows.c"))

#: The kinds of operation of ``step_loop.c``.
COPY, SET_REAL, GET_REAL, DO_STEP = 0, 1, 2, 3


class StepOp(ctypes.Structure):
    """One prepared call (``step_op`` of step_loop.c): COPY moves ``count`` bytes from ``source`` to
    ``values``; SET_REAL / GET_REAL pass ``count`` values of ``refs`` from / into ``values``; DO_STEP steps
    ``component`` from the loop's t_k over h."""

    _fields_ = [("kind", ctypes.c_int), ("function", ctypes.c_void_p), ("component", ctypes.c_void_p),
                ("refs", ctypes.c_void_p), ("count", ctypes.c_size_t), ("values", ctypes.c_void_p),
                ("source", ctypes.c_void_p)]


class StepLoop(ctypes.Structure):
    """The whole loop (``step_loop`` of step_loop.c): the calls before and after recording, t_0 and h (s), the
    schedule of inputs from arrays, the output buffer recorded at each t_k and the table it is recorded into."""

    _fields_ = [("before", ctypes.POINTER(StepOp)), ("n_before", ctypes.c_size_t),
                ("after", ctypes.POINTER(StepOp)), ("n_after", ctypes.c_size_t),
                ("t0", ctypes.c_double), ("h", ctypes.c_double),
                ("schedule", ctypes.c_void_p), ("schedule_width", ctypes.c_size_t),
                ("step_inputs", ctypes.c_void_p), ("outputs", ctypes.c_void_p), ("row_length", ctypes.c_size_t),
                ("table", ctypes.c_void_p), ("times", ctypes.c_void_p)]


def op_array(ops: list[StepOp]) -> ctypes.Array:
    """The operations as a C array (at least one element, so that an empty list is a valid pointer)."""
    array = (StepOp * max(len(ops), 1))()
    for i, op in enumerate(ops):
        array[i] = op
    return array


def _compile(compiler: str, target: Path) -> bool:
    """Compile the library into ``target`` (atomically: workers of one machine may race); False if it cannot."""
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent) as folder:
        built = Path(folder) / target.name
        command = [compiler, "-O2", "-std=c99", "-shared", "-fPIC", "-ffp-contract=off", "-o", str(built),
                   *map(str, SOURCES)]
        try:
            subprocess.run(command, check=True, capture_output=True)
        except (OSError, subprocess.CalledProcessError):
            return False
        os.replace(built, target)
    return True


@functools.lru_cache(maxsize=None)
def load() -> ctypes.CDLL | None:
    """The compiled library, its functions typed; None where no C compiler can build it."""
    compiler = os.environ.get("CC", "cc")
    key = hashlib.sha256(b"".join(source.read_bytes() for source in SOURCES)
                         + f"{compiler} {platform.machine()}".encode()).hexdigest()[:16]
    target = cache_dir() / f"ppc-cosim-native-{key}.so"
    try:
        if not target.is_file() and not _compile(compiler, target):
            return None
        library = ctypes.CDLL(str(target))
    except OSError:
        return None
    library.ppc_run_ops.argtypes = [ctypes.POINTER(StepOp), ctypes.c_size_t, ctypes.c_double, ctypes.c_double,
                                    ctypes.POINTER(ctypes.c_int)]
    library.ppc_run_ops.restype = ctypes.c_long
    library.ppc_run_steps.argtypes = [ctypes.POINTER(StepLoop), ctypes.c_long, ctypes.c_long, ctypes.c_long,
                                      ctypes.POINTER(ctypes.c_long), ctypes.POINTER(ctypes.c_int)]
    library.ppc_run_steps.restype = ctypes.c_long
    library.ppc_csv_capacity.argtypes = [ctypes.c_size_t, ctypes.c_size_t]
    library.ppc_csv_capacity.restype = ctypes.c_size_t
    library.ppc_format_csv.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_size_t, ctypes.c_char_p]
    library.ppc_format_csv.restype = ctypes.c_size_t
    return library


def csv_rows(table: np.ndarray) -> bytes | None:
    """The rows of ``table`` (2-D doubles) as results.csv has them, each value "%.17g"; None without the library."""
    library = load()
    if library is None:
        return None
    table = np.ascontiguousarray(table, dtype=np.float64)
    rows, columns = table.shape
    text = ctypes.create_string_buffer(library.ppc_csv_capacity(rows, columns))
    size = library.ppc_format_csv(table.ctypes.data, rows, columns, text)
    return text.raw[:size]
