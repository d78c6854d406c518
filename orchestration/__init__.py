"""A fixed-step co-simulation engine over FMI 2.0 co-simulation FMUs.

The engine needs only numpy and fmpy; the paper's study (:mod:`orchestration.paper`) builds on
it and is never imported by it. The names below load on first use, so that ``import
orchestration`` and the command line's ``--help`` stay fast.

>>> import orchestration as o
>>> run = o.run_scenario("orchestration/scenarios/example3_pid_ff_ppc.toml", fmu_dir="fmus")  # doctest: +SKIP
>>> run.records["controller.tau[1]"]  # doctest: +SKIP
"""

from __future__ import annotations

import importlib

#: Public name -> the engine module that defines it.
_HOMES = {
    "ConfigError": "errors", "RunError": "errors",
    "RunOptions": "master", "StepCallback": "master", "check_system": "master", "simulate": "master",
    "write_results": "results",
    "ScenarioRun": "runner", "run_scenario": "runner",
    "Scenario": "scenario", "Tracking": "scenario", "read_scenario": "scenario",
    "Component": "system", "Connection": "system", "SystemStructure": "system", "read_ssd": "system",
    "write_ssd": "system",
}

__all__ = sorted(_HOMES)


def __getattr__(name: str):
    if name not in _HOMES:
        raise AttributeError(f"module 'orchestration' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{_HOMES[name]}", __name__), name)
    globals()[name] = value  # once loaded, an ordinary attribute
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
