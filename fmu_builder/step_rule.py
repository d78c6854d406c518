"""The step-size rule: how many internal steps of size dt make a communication step h; the default sample time.

The same rule as ``model_internal_steps`` of the C runtime (``model_runtime.c``), operation for
operation, so that the native FMU, its pythonfmu twin and the Python tools accept the same steps.
Shipped inside each pythonfmu twin (next to ``casadi_slave.py``), so it imports nothing from the project.
"""

from __future__ import annotations

import math

#: The default sample time (s): the 1 kHz of the paper's exoskeleton, every FMU's unless the paper prints another.
SAMPLE_TIME = 1e-3
#: Largest accepted |h/dt - n|, relative to n: room for h and dt rounded as decimals and for h summed
#: from many steps, far below any real mismatch.
STEP_TOLERANCE = 1e-9
#: Internal steps in one communication step must be fewer: a step runs them synchronously (it cannot be
#: cancelled), so it must return in bounded time.
MAX_STEPS = 1e6


def internal_steps(h: float, dt: float, exact: bool) -> int:
    """The number n >= 1 of internal steps ``dt`` (s) in the communication step ``h`` (s), or 0 if h is
    not a whole number of them (exactly one if ``exact``), or h or dt is not a positive finite number."""
    if not (dt > 0.0 and math.isfinite(dt)):
        return 0
    steps = h / dt
    if not (0.5 <= steps < MAX_STEPS):  # written so that NaN fails
        return 0
    n = math.floor(steps + 0.5)
    if abs(steps - n) > STEP_TOLERANCE * n or (exact and n != 1):
        return 0
    return n
