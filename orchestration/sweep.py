"""Sweeps: one scenario run many times with parameters varied, each sample one co-simulation on a Dask worker.

A sweep file (TOML; paths relative to it, ``output`` relative to the current folder):

================  ================================================================  ===================
field             meaning                                                           default
================  ================================================================  ===================
``scenario``      the scenario file whose runs are varied                           required
``method``        ``grid`` (every combination), or seeded random samples:           ``grid``
                  ``uniform``, ``normal``, ``latin-hypercube``, ``sobol``
``samples``       number of random samples (not with ``grid``), >= 1                required if random
``seed``          seed of the random samples                                        0
``output``        the sweep's folder: ``table.csv``, ``table.parquet``, figures,    results/<name>
                  ``samples/``
``keep_results``  also write each sample's results folder into ``samples/``        false
``stop_time``     replaces the scenario's (s)                                       the scenario's
``[[parameter]]`` ``name`` ("component.variable", any FMU parameter), and either     at least one
                  ``values`` (grid), or ``low`` and ``high`` (with ``count`` for a
                  grid), or ``mean`` and ``std`` (``normal``); ``relative = true``
                  makes them factors of the value the scenario runs with
================  ================================================================  ===================

The table has a row per sample: ``sample``, each parameter's value, per tracked signal of the scenario its
metrics (``<signal>.RMS_e``, ... as in the results folder's ``metrics.json``), ``status`` (``ok`` or
``failed``), ``message`` (the FMU's, for a failed one), ``stopped_at_s`` (the last time recorded),
``cosim_s`` (the co-simulation's wall time) and ``wall_s`` (the sample's on its worker, files included).
Rows are appended to ``table.csv`` as samples finish, so an interrupted sweep keeps them and its rerun runs
only the samples missing there; with ``keep_results`` each sample's results folder (no figure) comes back
from its worker with its row and is written into ``samples/<sample>/``; ``table.parquet`` (pyarrow) is written when the sweep ends, sorted
by sample. Every value in the csv has 17 digits: the same sweep gives the same table, serially or on any
number of workers (but for the two wall times).

Each sample runs :func:`run_sample` on a Dask worker (``distributed``): an embedded ``LocalCluster`` with one
worker process per core by default, an existing scheduler by address, or no Dask at all (``none``: serially,
in this process). The scenario, its system and its FMUs travel to the workers as bytes, once per worker
(no shared disk is assumed); a worker writes them into a folder of its own and extracts each FMU once.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import itertools
import math
import os
import sys
import tempfile
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

if sys.version_info >= (3, 11):
    import tomllib
else:  # Python 3.10
    import tomli as tomllib

import numpy as np

from .errors import ConfigError, RunError
from .master import ProgressBar, check_system, simulate, start_values
from .scenario import read_scenario

METHODS = ("grid", "uniform", "normal", "latin-hypercube", "sobol")
_FIELDS = {"scenario", "method", "samples", "seed", "output", "keep_results", "stop_time", "parameter"}
_PARAMETER_FIELDS = {"name", "values", "low", "high", "count", "mean", "std", "relative"}
#: The metrics of each tracked signal, in the table's column order (those of the results folder).
METRIC_NAMES = ("RMS_e", "max_abs_e", "IAE", "TV_u", "inside_fraction", "min_margin")


@dataclass(frozen=True)
class SweepParameter:
    """One varied parameter: ``values`` for a grid, or a range (``low``, ``high``) or a normal law
    (``mean``, ``std``); with ``relative`` those are factors of the value the scenario runs with."""

    name: str
    values: tuple[float, ...] = ()
    low: float | None = None
    high: float | None = None
    mean: float | None = None
    std: float | None = None
    relative: bool = False


@dataclass(frozen=True)
class Sweep:
    """A read sweep file: its path, scenario, method, parameters and the rows they make (:attr:`plan`)."""

    path: Path
    scenario: Path
    method: str
    parameters: tuple[SweepParameter, ...]
    plan: tuple[dict[str, float], ...]
    output: Path
    keep_results: bool
    stop_time: float | None
    fmu_dir: Path | None


def _fail(path: Path, field: str, expected: str) -> ConfigError:
    return ConfigError(f"{path}: {field}: expected {expected}")


def _finite(path: Path, field: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise _fail(path, field, f"a finite number, got {value!r}")
    return float(value)


def _parameter(path: Path, index: int, entry, method: str) -> tuple[SweepParameter, int | None]:
    """One ``[[parameter]]`` entry and its grid count (None if it gives ``values`` or is random)."""
    where = f"parameter[{index}]"
    if not isinstance(entry, dict):
        raise _fail(path, where, "a table")
    unknown = sorted(set(entry) - _PARAMETER_FIELDS)
    if unknown:
        raise _fail(path, f"{where}.{unknown[0]}", f"one of {sorted(_PARAMETER_FIELDS)} (unknown field)")
    name = entry.get("name")
    if not isinstance(name, str) or "." not in name:
        raise _fail(path, f"{where}.name", "'component.variable'")
    relative = entry.get("relative", False)
    if not isinstance(relative, bool):
        raise _fail(path, f"{where}.relative", "true or false")
    if "values" in entry:
        values = entry["values"]
        if method != "grid":
            raise _fail(path, f"{where}.values", f"low and high (or mean and std) with method {method!r}")
        if not isinstance(values, list) or not values:
            raise _fail(path, f"{where}.values", "a non-empty list of numbers")
        return SweepParameter(name, tuple(_finite(path, f"{where}.values", v) for v in values),
                              relative=relative), None
    if method == "normal":
        mean, std = (_finite(path, f"{where}.{key}", entry.get(key)) for key in ("mean", "std"))
        if std <= 0:
            raise _fail(path, f"{where}.std", f"std > 0, got {std!r}")
        return SweepParameter(name, mean=mean, std=std, relative=relative), None
    low, high = (_finite(path, f"{where}.{key}", entry.get(key)) for key in ("low", "high"))
    if not low < high:
        raise _fail(path, f"{where}.low", f"low < high (an empty range), got [{low!r}, {high!r}]")
    count = None
    if method == "grid":
        count = entry.get("count")
        if isinstance(count, bool) or not isinstance(count, int) or count < 2:
            raise _fail(path, f"{where}.count", f"a whole number >= 2 of grid points, got {count!r}")
    return SweepParameter(name, low=low, high=high, relative=relative), count


def _unit_samples(method: str, n: int, dimensions: int, seed: int) -> np.ndarray:
    """``n`` points in [0, 1)^d (or standard normal for ``normal``), reproducible from ``seed``."""
    if method == "uniform":
        return np.random.default_rng(seed).random((n, dimensions))
    if method == "normal":
        return np.random.default_rng(seed).standard_normal((n, dimensions))
    from scipy.stats import qmc

    engine = (qmc.LatinHypercube(d=dimensions, seed=seed) if method == "latin-hypercube"
              else qmc.Sobol(d=dimensions, scramble=True, seed=seed))
    return engine.random(n)


def _plan(method: str, parameters: list[SweepParameter], counts: list[int | None], samples: int | None, seed: int,
          nominal: dict[str, float]) -> tuple[dict[str, float], ...]:
    """The parameter values of every sample, in order."""
    def scaled(p: SweepParameter, x: float) -> float:
        return x * nominal[p.name] if p.relative else x

    if method == "grid":
        axes = [p.values if count is None else tuple(np.linspace(p.low, p.high, count))
                for p, count in zip(parameters, counts)]
        return tuple({p.name: scaled(p, float(x)) for p, x in zip(parameters, point)}
                     for point in itertools.product(*axes))
    unit = _unit_samples(method, samples, len(parameters), seed)
    rows = []
    for point in unit:
        row = {}
        for p, u in zip(parameters, point):
            x = p.mean + p.std * u if method == "normal" else p.low + (p.high - p.low) * u
            row[p.name] = scaled(p, float(x))
        rows.append(row)
    return tuple(rows)


def read_sweep(path: str | Path, fmu_dir: str | Path | None = None, output: str | Path | None = None) -> Sweep:
    """Read and check a sweep file (module docstring); ``fmu_dir`` and ``output`` as for a scenario.

    Raises :class:`ConfigError` naming the file and the field: an unknown field or parameter, an empty range,
    an unknown method, a sample count below 1, a scenario that does not read.
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as error:
        raise ConfigError(f"{path}: cannot read the sweep file ({error.strerror})") from None
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"{path}: not valid TOML ({error})") from None
    unknown = sorted(set(data) - _FIELDS)
    if unknown:
        raise _fail(path, unknown[0], f"one of {sorted(_FIELDS)} (unknown field)")
    if not isinstance(data.get("scenario"), str):
        raise _fail(path, "scenario", "the path of a scenario file")
    method = data.get("method", "grid")
    if method not in METHODS:
        raise _fail(path, "method", f"one of {list(METHODS)}, got {method!r}")
    samples = data.get("samples")
    if method == "grid":
        if samples is not None:
            raise _fail(path, "samples", "no sample count with method 'grid' (its points make the samples)")
    elif isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
        raise _fail(path, "samples", f"a whole number >= 1 of samples, got {samples!r}")
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise _fail(path, "seed", f"a whole number >= 0, got {seed!r}")
    keep = data.get("keep_results", False)
    if not isinstance(keep, bool):
        raise _fail(path, "keep_results", "true or false")
    stop_time = None if "stop_time" not in data else _finite(path, "stop_time", data["stop_time"])
    entries = data.get("parameter")
    if not isinstance(entries, list) or not entries:
        raise _fail(path, "parameter", "at least one [[parameter]] table")
    read = [_parameter(path, i, entry, method) for i, entry in enumerate(entries)]
    parameters, counts = [p for p, _ in read], [c for _, c in read]
    names = [p.name for p in parameters]
    if len(set(names)) != len(names):
        raise _fail(path, "parameter", f"each parameter once, got {names}")

    scenario_path = (path.parent / data["scenario"]).resolve()
    try:
        scenario = read_scenario(scenario_path, None, None if fmu_dir is None else Path(fmu_dir))
    except ConfigError as error:
        raise ConfigError(f"{path}: scenario: {error}") from None
    options = scenario.options
    # Every varied name must be a parameter the system takes (checked as the master will, on the nominal run).
    values = start_values(scenario.system, options)
    for p in parameters:
        component = p.name.partition(".")[0]
        if component not in values:
            raise _fail(path, f"parameter.{p.name}", f"a component of {scenario.system.path} "
                        f"({sorted(values)}), not {component!r}")
    trial = {**(options.parameters or {}), **{p.name: 1.0 for p in parameters}}
    try:
        check_system(scenario.system, dataclasses.replace(options, parameters=trial))
    except ConfigError as error:
        raise ConfigError(f"{path}: parameter: {error}") from None
    nominal = _nominal_values(scenario, values, [p.name for p in parameters if p.relative])
    plan = _plan(method, parameters, counts, samples, seed, nominal)
    out = Path(output) if output is not None else Path(data.get("output", f"results/{path.stem}"))
    return Sweep(path, scenario_path, method, tuple(parameters), plan, out, keep, stop_time,
                 None if fmu_dir is None else Path(fmu_dir))


def _nominal_values(scenario, values: dict, names: list[str]) -> dict[str, float]:
    """The value each of ``names`` runs with: the scenario's or its .ssd's, else the FMU's start value."""
    from fmpy import read_model_description

    nominal = {}
    for name in names:
        component, _, variable = name.partition(".")
        if variable in values[component]:
            nominal[name] = float(values[component][variable])
            continue
        source = scenario.system.component(component).source
        starts = {v.name: v.start for v in read_model_description(str(source)).modelVariables}
        nominal[name] = float(starts[variable])
    return nominal


# --- what travels to the workers ---------------------------------------------------------------------

def bundle(sweep: Sweep) -> dict[str, bytes]:
    """The files a worker needs, by relative path: the scenario, its system and its FMUs (``fmus/``)."""
    scenario = read_scenario(sweep.scenario, None, sweep.fmu_dir)
    files = {"scenario.toml": sweep.scenario.read_bytes(), scenario.system.path.name: scenario.system.path.read_bytes()}
    for component in scenario.system.components:
        files[f"fmus/{Path(component.source).name}"] = Path(component.source).read_bytes()
    return files


_UNPACKED: dict[str, tuple[Path, dict[Path, Path]]] = {}  # per process: bundle digest -> (folder, FMUs extracted)


def _materialized(files: dict[str, bytes]) -> tuple[Path, dict[Path, Path]]:
    """This process's copy of ``files`` and its extracted FMUs, made on first use."""
    digest = hashlib.sha256(b"".join(hashlib.sha256(k.encode() + v).digest() for k, v in sorted(files.items())))
    key = digest.hexdigest()
    if key not in _UNPACKED:
        from fmpy import extract

        folder = Path(tempfile.mkdtemp(prefix="ppc-sweep-"))
        for name, data in files.items():
            (folder / name).parent.mkdir(parents=True, exist_ok=True)
            (folder / name).write_bytes(data)
        unpacked = {}
        for fmu in sorted((folder / "fmus").glob("*.fmu")):
            unpacked[fmu] = Path(extract(str(fmu), unzipdir=str(folder / "unpacked" / fmu.stem)))
        _UNPACKED[key] = (folder, unpacked)
    return _UNPACKED[key]


def run_sample(files: dict[str, bytes], index: int, values: dict[str, float], stop_time: float | None,
               keep: bool = False) -> tuple[dict, dict[str, bytes]]:
    """One sample: the scenario of ``files`` with ``values`` over its parameters; (its table row (module
    docstring), the files of its results folder by name if ``keep``, else none). A failed FMU call makes a
    ``failed`` row with the message and the metrics of the samples before it."""
    from .results import signal_metrics, write_results

    begun = time.perf_counter()
    folder, unpacked = _materialized(files)
    scenario = read_scenario(folder / "scenario.toml", None, folder / "fmus")
    options = dataclasses.replace(scenario.options, parameters={**(scenario.options.parameters or {}), **values},
                                  **({} if stop_time is None else {"stop_time": stop_time}))
    start = time.perf_counter()
    status, message = "ok", ""
    try:
        records = simulate(scenario.system, options, unpacked=unpacked)
    except RunError as error:
        records, status, message = error.results, "failed", str(error)
    except ConfigError as error:  # an FMU that refuses the sample's values when it is initialized
        records, status, message = np.zeros(0, dtype=[("time", "f8")]), "failed", str(error)
    cosim = time.perf_counter() - start
    row = {"sample": index, **values}
    for tracking in scenario.tracking:
        with np.errstate(over="ignore", invalid="ignore"):  # a diverged run's metrics are inf or nan, as they are
            metrics = (signal_metrics(records, tracking, options.step) if len(records) > 1
                       else dict.fromkeys(METRIC_NAMES, math.nan))
        row.update({f"{tracking.name}.{name}": float(metrics[name]) for name in METRIC_NAMES})
    row.update({"status": status, "message": message,
                "stopped_at_s": float(records["time"][-1]) if len(records) else math.nan, "cosim_s": cosim})
    results = {}
    if keep and len(records):
        with tempfile.TemporaryDirectory() as out:
            write_results(dataclasses.replace(scenario, options=options, output=Path(out)), records, cosim,
                          message or None, figures=False)
            results = {p.name: p.read_bytes() for p in sorted(Path(out).iterdir())}
    row["wall_s"] = time.perf_counter() - begun
    return row, results


# --- the table ------------------------------------------------------------------------------------------

def _cell(value) -> str:
    return f"{value:.17g}" if isinstance(value, float) else str(value)


def read_table(path: Path) -> list[dict]:
    """The rows of a sweep's ``table.csv`` (numbers as floats, ``sample`` as int)."""
    if not path.is_file():
        return []
    rows = []
    with open(path, newline="", encoding="utf-8") as handle:
        for row in csv.DictReader(handle):
            rows.append({key: (int(value) if key == "sample" else value if key in ("status", "message")
                               else float(value)) for key, value in row.items()})
    return rows


def _check_resumed(sweep: Sweep, done: list[dict], table: Path) -> None:
    """A table from an earlier run of this sweep: its rows' parameter values must be this plan's."""
    for row in done:
        index = row["sample"]
        planned = sweep.plan[index] if 0 <= index < len(sweep.plan) else None
        if planned is None or any(_cell(float(row[name])) != _cell(value) for name, value in planned.items()):
            raise ConfigError(f"{table}: sample {index} was made by another sweep (its parameters differ from "
                              f"{sweep.path}'s): remove the table or choose another output")


def run_sweep(sweep: Sweep, scheduler: str = "local", workers: int | None = None,
              progress: bool | Callable[[int, int], None] = True, figures: bool = True) -> list[dict]:
    """Run the samples of ``sweep`` missing from its table; returns every row, sorted by sample.

    ``scheduler``: ``local`` (an embedded LocalCluster of ``workers`` processes, default one per core),
    ``none`` (serially in this process), or a Dask scheduler's address (``tcp://host:8786``). ``progress``: a
    progress bar on stderr, or ``progress(done, total)`` called as each row is written. With ``figures``, the
    summary figures of :func:`orchestration.sweep_figures.plot_sweep` in its folder.
    """
    sweep.output.mkdir(parents=True, exist_ok=True)
    table = sweep.output / "table.csv"
    done = read_table(table)
    _check_resumed(sweep, done, table)
    finished = {row["sample"] for row in done}
    todo = [i for i in range(len(sweep.plan)) if i not in finished]
    columns = None if not done else list(done[0])
    files = bundle(sweep)
    bar = progress if callable(progress) else ProgressBar(sweep.path.stem, delay=0.0 if progress else math.inf)
    count = len(finished)

    with open(table, "a", newline="", encoding="utf-8") as handle:
        writer = None

        def record(result: tuple[dict, dict[str, bytes]]) -> None:
            nonlocal writer, columns, count
            row, results = result
            if results:  # the sample's folder first: a row in the table means its folder is complete
                folder = sweep.output / "samples" / f"{row['sample']:06d}"
                folder.mkdir(parents=True, exist_ok=True)
                for name, data in results.items():
                    (folder / name).write_bytes(data)
            if writer is None:
                columns = columns or list(row)
                writer = csv.writer(handle, lineterminator="\n")
                if not done:
                    writer.writerow(columns)
            writer.writerow([_cell(row[c]) for c in columns])
            handle.flush()
            done.append(row)
            count += 1
            bar(count, len(sweep.plan))

        if scheduler == "none":
            for index in todo:
                record(run_sample(files, index, sweep.plan[index], sweep.stop_time, sweep.keep_results))
        elif todo:  # a complete table starts no cluster
            _run_on_dask(files, sweep, todo, record, scheduler, workers)
    rows = sorted(read_table(table), key=lambda row: row["sample"])
    _write_parquet(rows, sweep.output / "table.parquet")
    if figures and rows:
        from .sweep_figures import plot_sweep

        plot_sweep(rows, [p.name for p in sweep.parameters], sweep.output, sweep.path.stem)
    return rows


def _run_on_dask(files, sweep: Sweep, todo: list[int], record, scheduler: str, workers: int | None) -> None:
    from distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler == "local":
        cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1, processes=True,
                               dashboard_address=":0")  # any free port: several clusters may run
        client = Client(cluster)
    else:
        try:
            client = Client(scheduler, timeout=30)
        except (OSError, TimeoutError) as error:
            raise ConfigError(f"--scheduler {scheduler}: no Dask scheduler answers there ({error})") from None
    try:
        shared = client.scatter(files, broadcast=True, hash=False)
        token = uuid.uuid4().hex  # keys of this run only, on a scheduler others may share
        futures = [client.submit(run_sample, shared, index, sweep.plan[index], sweep.stop_time, sweep.keep_results,
                                 key=f"sample-{index}-{token}", pure=False) for index in todo]
        for future in as_completed(futures):
            record(future.result())
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _write_parquet(rows: list[dict], path: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    pq.write_table(pa.Table.from_pylist(rows), path)
