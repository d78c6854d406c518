"""A fixed-step co-simulation engine over FMI 2.0 co-simulation FMUs.

Importing the engine needs only numpy and fmpy; the paper's study (:mod:`orchestration.paper`)
builds on it and is never imported by it.

>>> import orchestration as o
>>> run = o.run_scenario("orchestration/scenarios/example3_pid_ff_ppc.toml", fmu_dir="fmus")  # doctest: +SKIP
>>> run.records["controller.tau[1]"]  # doctest: +SKIP
"""

from .errors import ConfigError, RunError
from .master import RunOptions, StepCallback, check_system, simulate
from .results import write_results
from .runner import ScenarioRun, run_scenario
from .scenario import Scenario, Tracking, read_scenario
from .system import Component, Connection, SystemStructure, read_ssd, write_ssd

__all__ = [
    "Component", "ConfigError", "Connection", "RunError", "RunOptions", "Scenario", "ScenarioRun", "StepCallback",
    "SystemStructure", "Tracking", "check_system", "read_scenario", "read_ssd", "run_scenario", "simulate",
    "write_results", "write_ssd",
]
