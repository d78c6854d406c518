"""MATLAB level 5 MAT-files of column vectors and a list of names, written with the standard library and numpy.

The results folder needs nothing more, and importing scipy's writer costs more than writing the file. The
layout is the MAT-File Format's (MathWorks): a 128-byte header, then one matrix element per variable (array
flags, dimensions, name, the doubles, each padded to 8 bytes). The elements are not compressed: a run's
doubles barely compress (1.4 of 2.0 MB for Example 3) and zlib took longer than the rest of the file. MATLAB,
Octave and ``scipy.io.loadmat`` read it.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

# Data types and array classes of the format.
_INT8, _INT32, _UINT16, _UINT32, _DOUBLE, _MATRIX = 1, 5, 4, 6, 9, 14
_CELL_CLASS, _CHAR_CLASS, _DOUBLE_CLASS = 1, 4, 6


def _element(data_type: int, payload: bytes) -> bytes:
    """A data element: its tag (type, byte count) and the payload padded to a multiple of 8 bytes."""
    return struct.pack("<II", data_type, len(payload)) + payload + b"\0" * (-len(payload) % 8)


def _matrix(name: str, array_class: int, shape: tuple[int, int], data: bytes) -> bytes:
    """A matrix element of ``array_class`` (data already as its elements)."""
    return _element(_MATRIX, _element(_UINT32, struct.pack("<II", array_class, 0))
                    + _element(_INT32, struct.pack("<ii", *shape))
                    + _element(_INT8, name.encode("ascii")) + data)


def _text(value: str) -> bytes:
    """A 1-by-n char matrix without a name (a cell's entry)."""
    units = value.encode("utf-16-le")
    return _matrix("", _CHAR_CLASS, (1, len(units) // 2), _element(_UINT16, units))


def write_mat(path: Path, columns: Mapping[str, np.ndarray], texts: Mapping[str, Sequence[str]] | None = None) -> None:
    """Write ``columns`` (name -> 1-D doubles, each an n-by-1 variable) and ``texts`` (name -> strings, each a
    1-by-m cell of char rows) to ``path``. Names must be MATLAB identifiers (ASCII, at most 63 characters)."""
    header = b"MATLAB 5.0 MAT-file, written by ppc-cosim".ljust(116) + b"\0" * 8 + struct.pack("<H", 0x0100) + b"IM"
    with open(path, "wb") as handle:
        handle.write(header)
        for name, values in columns.items():
            values = np.ascontiguousarray(values, dtype="<f8").ravel()
            matrix = _matrix(name, _DOUBLE_CLASS, (len(values), 1), _element(_DOUBLE, values.tobytes()))
            handle.write(matrix)
        for name, strings in (texts or {}).items():
            handle.write(_matrix(name, _CELL_CLASS, (1, len(strings)), b"".join(map(_text, strings))))
