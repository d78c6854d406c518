"""Scenario files (TOML): which system to run, how, what to record and where to write it.

Fields (paths relative to the scenario file, except ``output``, relative to the
current folder):

===================  ===========================================================  ==========
field                meaning                                                      default
===================  ===========================================================  ==========
``system``           the ``.ssd`` file                                            required
``stop_time``        end of the run (s)                                           the .ssd's
``step``             macro step h (s)                                             0.001
``start_time``       t_0 (s)                                                      0
``algorithm``        "gauss-seidel" or "jacobi"                                   gauss-seidel
``record``           outputs to record, "component.variable"                      required
``output``           results folder                                               results/<name>
``title``            a line for the figures and tables                            the name
``[parameters]``     "component.variable" = value, over the .ssd's values         none
``[[tracking]]``     per tracked signal: ``name``, ``error``, ``control`` and     none
                     optionally ``reference``, ``output``, ``bound_upper``,
                     ``bound_lower``, ``scale`` (factor for display, e.g. 57.3
                     for rad -> deg) and ``unit`` (display unit)
===================  ===========================================================  ==========

Errors name the file and the field.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # Python 3.10
    import tomli as tomllib

from .errors import ConfigError
from .master import ALGORITHMS, RunOptions
from .system import SystemStructure, read_ssd, rerooted

_FIELDS = {"system", "stop_time", "step", "start_time", "algorithm", "record", "output", "title", "parameters",
           "tracking"}
_TRACKING_FIELDS = {"name", "error", "control", "reference", "output", "bound_upper", "bound_lower", "scale", "unit"}


@dataclass(frozen=True)
class Tracking:
    """One tracked signal, for the metrics and the figures (names are recorded variables)."""

    name: str
    error: str
    control: str
    reference: str | None = None
    output: str | None = None
    bound_upper: str | None = None
    bound_lower: str | None = None
    scale: float = 1.0
    unit: str = ""


@dataclass(frozen=True)
class Scenario:
    """A scenario file, read and checked (the FMUs are checked when the run starts)."""

    path: Path
    name: str
    title: str
    system: SystemStructure
    options: RunOptions
    output: Path
    tracking: tuple[Tracking, ...]


def _number(path: Path, field: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{path}: {field} = {value!r}: expected a finite number")
    return float(value)


def read_scenario(path: Path, output: Path | None = None, fmu_dir: Path | None = None) -> Scenario:
    """Read a scenario file; ``output`` overrides its results folder, and with ``fmu_dir`` every
    component's FMU is taken from that folder (by file name) instead of the .ssd's path."""
    path = Path(path)
    try:
        with open(path, "rb") as handle:
            data = tomllib.load(handle)
    except OSError as error:
        raise ConfigError(f"{path}: cannot be read ({error.strerror or error})") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
        raise ConfigError(f"{path}: not valid TOML ({error})") from None
    unknown = sorted(set(data) - _FIELDS)
    if unknown:
        raise ConfigError(f"{path}: unknown field {unknown[0]!r}: expected one of {sorted(_FIELDS)}")
    if "system" not in data or not isinstance(data["system"], str):
        raise ConfigError(f"{path}: system: expected the path of an .ssd file")
    system = read_ssd(path.parent / data["system"])
    if fmu_dir is not None:
        system = rerooted(system, fmu_dir)
    name = path.stem
    stop_time = data.get("stop_time", system.stop_time)
    if stop_time is None:
        raise ConfigError(f"{path}: stop_time: required (the .ssd has no DefaultExperiment stopTime)")
    stop_time = _number(path, "stop_time", stop_time)
    step = _number(path, "step", data.get("step", RunOptions.step))
    start_time = _number(path, "start_time", data.get("start_time", system.start_time or 0.0))
    if step <= 0:
        raise ConfigError(f"{path}: step = {step!r}: expected step > 0 (s)")
    algorithm = data.get("algorithm", "gauss-seidel")
    if algorithm not in ALGORITHMS:
        raise ConfigError(f"{path}: algorithm = {algorithm!r}: expected one of {ALGORITHMS}")
    record = data.get("record")
    if not isinstance(record, list) or not record or not all(isinstance(r, str) for r in record):
        raise ConfigError(f"{path}: record: expected a non-empty list of 'component.variable' names")
    if len(set(record)) != len(record):
        raise ConfigError(f"{path}: record: {sorted(r for r in set(record) if record.count(r) > 1)[0]!r} repeats")
    parameters = data.get("parameters", {})
    if not isinstance(parameters, dict):
        raise ConfigError(f"{path}: parameters: expected a table of 'component.variable' = value")
    for key, value in parameters.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"{path}: parameters.{key} = {value!r}: expected a finite number")
    options = RunOptions(stop_time=stop_time, step=step, start_time=start_time, algorithm=algorithm,
                         record=tuple(record), parameters=dict(parameters), origin=str(path))
    try:
        options.steps()
    except ValueError as error:
        raise ConfigError(f"{path}: {error}") from None
    tracking = []
    entries = data.get("tracking", [])
    if not isinstance(entries, list):
        raise ConfigError(f"{path}: tracking: expected a list of tables ([[tracking]])")
    for k, entry in enumerate(entries):
        where = f"{path}: tracking[{k}]"
        if not isinstance(entry, dict):
            raise ConfigError(f"{where}: expected a table")
        unknown = sorted(set(entry) - _TRACKING_FIELDS)
        if unknown:
            raise ConfigError(f"{where}: unknown field {unknown[0]!r}: expected one of {sorted(_TRACKING_FIELDS)}")
        for field_name in ("name", "error", "control"):
            if not isinstance(entry.get(field_name), str):
                raise ConfigError(f"{where}: {field_name}: required (a recorded variable name)")
        for field_name in ("reference", "output", "bound_upper", "bound_lower", "unit"):
            if field_name in entry and not isinstance(entry[field_name], str):
                raise ConfigError(f"{where}: {field_name} = {entry[field_name]!r}: expected a string")
        for field_name in ("error", "control", "reference", "output", "bound_upper", "bound_lower"):
            if field_name in entry and entry[field_name] not in record:
                raise ConfigError(f"{where}: {field_name} = {entry[field_name]!r}: not in record")
        if "scale" in entry:
            _number(path, f"tracking[{k}].scale", entry["scale"])
        tracking.append(Tracking(**entry))
    for field_name in ("output", "title"):
        if field_name in data and not isinstance(data[field_name], str):
            raise ConfigError(f"{path}: {field_name} = {data[field_name]!r}: expected a string")
    results = Path(output) if output is not None else Path(data.get("output", Path("results") / name))
    return Scenario(path, name, str(data.get("title", name)), system, options, results, tuple(tracking))
