"""The results folder of a run: samples, metrics, figures and metadata.

Files written into the scenario's output folder:

* ``results.csv``: ``time`` first, one column per recorded variable, 17 significant
  digits (the same run gives the same bytes);
* ``results.mat``: MATLAB level 5 (:mod:`orchestration.matfile`), ``time`` and one variable per recorded name with
  every character other than letters, digits and ``_`` replaced by ``_``
  (``controller.tau[1]`` -> ``controller_tau_1_``), and ``names`` (the original names);
* ``metrics.md`` and ``metrics.json``: per tracked signal RMS and max |e|, IAE,
  total variation of the control, fraction of samples inside the funnel, smallest
  margin (in the tracking entry's display unit);
* ``tracking.png`` (unless figures are turned off): per tracked signal, reference and output, error
  with the funnel, the error over the last tenth of the run, and the control;
* ``metadata.json``: scenario file and text, FMU checksums (SHA-256), package
  versions, wall time (null if not given), and the error if the run stopped on one.
"""

from __future__ import annotations

import hashlib
import json
import math
import platform
import re
from importlib import metadata as package_metadata
from pathlib import Path

import numpy as np

from . import native
from .matfile import write_mat
from .metrics import tracking_metrics
from .scenario import Scenario, Tracking

#: Metrics per tracked signal: (key, description).
METRICS = (("RMS_e", "RMS of e"), ("max_abs_e", "max |e|"), ("IAE", "sum |e| h"), ("TV_u", "total variation of the control"),
           ("inside_fraction", "share of samples inside the funnel"), ("min_margin", "smallest margin to the funnel"))


def matlab_name(name: str) -> str:
    """A MATLAB variable name for a recorded name."""
    cleaned = re.sub(r"[^A-Za-z0-9_]", "_", name)
    return cleaned if cleaned[:1].isalpha() else f"v_{cleaned}"


def signal_metrics(records: np.ndarray, tracking: Tracking, step: float) -> dict[str, float]:
    """:data:`METRICS` of one tracked signal; e-valued metrics in the entry's display unit."""
    bounds = (None, None)
    if tracking.bound_upper and tracking.bound_lower:
        bounds = (records[tracking.bound_upper], records[tracking.bound_lower])
    m = tracking_metrics(records[tracking.error], records[tracking.control], step, *bounds)
    scaled = {key: m[key] * tracking.scale for key in ("RMS_e", "max_abs_e", "IAE", "min_margin")}
    return {"RMS_e": scaled["RMS_e"], "max_abs_e": scaled["max_abs_e"], "IAE": scaled["IAE"], "TV_u": m["TV_u"],
            "inside_fraction": m["inside_fraction"], "min_margin": scaled["min_margin"]}


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _versions() -> dict[str, str]:
    versions = {"python": platform.python_version()}
    for name in ("ppc-cosim", "numpy", "casadi", "fmpy", "scipy", "matplotlib"):
        try:
            versions[name] = package_metadata.version(name)
        except package_metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


def csv_rows(table: np.ndarray) -> bytes:
    """The rows of results.csv: each value "%.17g" (17 significant digits, the double read back exactly; NaN as
    "nan"), comma-separated, a newline after each row. Formatted in C where :mod:`orchestration.native` is built,
    else in Python: the same bytes."""
    rows = native.csv_rows(table)
    if rows is not None:
        return rows
    row_format = ",".join(["%.17g"] * table.shape[1]) + "\n"
    return "".join(row_format % tuple(row) for row in table.tolist()).encode("ascii")


def write_results(scenario: Scenario, records: np.ndarray, wall_time: float | None = None,
                  error: str | None = None, figures: bool = True) -> Path:
    """Write every file of the module docstring into ``scenario.output``; returns the folder.

    ``records`` as :func:`~orchestration.master.simulate` returns them; ``wall_time`` (s), if
    known, and ``error``, the message of a run that stopped on one, go into the metadata.
    ``figures = False`` leaves out ``tracking.png`` (and the import of matplotlib).
    """
    out = scenario.output
    out.mkdir(parents=True, exist_ok=True)
    names = list(records.dtype.names)
    table = np.column_stack([records[n] for n in names]) if len(records) else np.zeros((0, len(names)))
    with open(out / "results.csv", "wb") as handle:
        handle.write((",".join(names) + "\n").encode("utf-8"))
        handle.write(csv_rows(table))
    write_mat(out / "results.mat", {matlab_name(n): records[n] for n in names}, {"names": names})

    metrics = {}
    if len(records):
        metrics = {t.name: {**signal_metrics(records, t, scenario.options.step), "unit": t.unit}
                   for t in scenario.tracking}
    with open(out / "metrics.json", "w", encoding="utf-8") as handle:
        json.dump(metrics, handle, indent=2, allow_nan=True)
    lines = [f"# {scenario.title}", "", f"{len(records)} samples, step {scenario.options.step:g} s, "
             f"{scenario.options.algorithm}." + (f" The run stopped on an error: {error}" if error else ""), "",
             "| signal | " + " | ".join(key for key, _ in METRICS) + " |", "|---" * (len(METRICS) + 1) + "|"]
    for name, values in metrics.items():
        cells = ["n/a" if isinstance(values[k], float) and math.isnan(values[k]) else f"{values[k]:.4g}"
                 for k, _ in METRICS]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    units = sorted({t.unit for t in scenario.tracking if t.unit})
    lines += ["", "RMS_e, max_abs_e, min_margin in the display unit" + (f" ({', '.join(units)})" if units else "")
              + ", IAE in that unit times s, TV_u in the control's unit; a negative margin means the funnel was left."]
    (out / "metrics.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    if figures and scenario.tracking and len(records) > 1:
        from .figures import plot_tracking

        plot_tracking(records, scenario.tracking, scenario.title, out / "tracking.png")

    info = {
        "scenario": str(scenario.path), "scenario_text": scenario.path.read_text(encoding="utf-8"),
        "system": str(scenario.system.path), "algorithm": scenario.options.algorithm,
        "step_s": scenario.options.step, "stop_time_s": scenario.options.stop_time, "samples": len(records),
        "fmus": {c.name: {"file": str(c.source), "sha256": _sha256(c.source)} for c in scenario.system.components},
        "versions": _versions(), "wall_time_s": wall_time, "error": error,
    }
    with open(out / "metadata.json", "w", encoding="utf-8") as handle:
        json.dump(info, handle, indent=2)
    return out
