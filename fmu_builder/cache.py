"""Where the project keeps what it builds once per machine rather than per build: the orchestrator's compiled C
loops and the QP solver's checked sources. Standard library only (the co-simulation engine imports it).

``$PPC_COSIM_CACHE`` if set, else ``$XDG_CACHE_HOME/ppc-cosim``, else ``~/.cache/ppc-cosim``.
"""

from __future__ import annotations

import os
from pathlib import Path


def cache_dir() -> Path:
    """The cache folder (not created here)."""
    if os.environ.get("PPC_COSIM_CACHE"):
        return Path(os.environ["PPC_COSIM_CACHE"])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "ppc-cosim"
