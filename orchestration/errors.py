"""The two kinds of error the engine raises on purpose.

Anything else that escapes the engine is a bug and keeps its traceback.
"""

from __future__ import annotations

import numpy as np


class ConfigError(ValueError):
    """Bad input: a scenario or system file, a run option, a name, a parameter value, or an FMU
    that refuses its start values. The message names the file, field or variable at fault and
    what was expected."""


class RunError(RuntimeError):
    """An FMU call failed during a run; ``results`` holds the samples recorded before it
    (a structured array with ``time`` and the recorded names)."""

    def __init__(self, message: str, results: np.ndarray) -> None:
        super().__init__(message)
        self.results = results
