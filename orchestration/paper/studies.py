"""``ppc-cosim studies``: the shipped sweeps (``orchestration/sweeps/``) and their summary tables.

* Example 3 robustness: the true plant's link masses and inertias, spring stiffnesses and motor-side
  friction each a factor in [0.8, 1.2] of its value (Latin hypercube, 500 samples), PID + FF against
  PID + FF + PPC: the share of samples in which every joint stays inside its funnel at every sample, and
  per joint the distribution of the share inside and of the RMS error (a table and histograms).
* Example 2 map: the improved OSAC-PPC's q by lambda on a grid: the share inside the funnel and TV(u).

Each sweep is resumable (:mod:`orchestration.sweep`): a rerun runs only the samples its table lacks.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..sweep import read_sweep, run_sweep

SWEEPS = Path(__file__).resolve().parent.parent / "sweeps"
#: The robustness sweeps: (controller label, sweep file).
ROBUSTNESS = (("PID + FF", "example3_robustness_pid_ff.toml"), ("PID + FF + PPC", "example3_robustness_pid_ff_ppc.toml"))
MAP = "example2_map.toml"
JOINTS = ("hip", "knee", "ankle")


def _spread(values: np.ndarray, scale: float = 1.0) -> str:
    """Median [5 %, 95 %] of ``values`` times ``scale``."""
    low, median, high = np.percentile(values * scale, [5, 50, 95])
    return f"{median:.3g} [{low:.3g}, {high:.3g}]"


def robustness_table(runs: list[tuple[str, list[dict]]], samples: int) -> str:
    """Markdown: per controller, the samples that ran to the end, the share in which every joint is inside its
    funnel at every sample, and per joint the share inside and the RMS error (median [5 %, 95 %])."""
    lines = ["| controller | ran to the end | every joint inside at every sample (%) | "
             + " | ".join(f"{joint}: inside (%)" for joint in JOINTS) + " | "
             + " | ".join(f"{joint}: RMS error (deg)" for joint in JOINTS) + " |",
             "|" + "---|" * (3 + 2 * len(JOINTS))]
    for label, rows in runs:
        ok = [row for row in rows if row["status"] == "ok"]
        inside = np.array([[row[f"{joint}.inside_fraction"] for joint in JOINTS] for row in ok])
        rms = np.array([[row[f"{joint}.RMS_e"] for joint in JOINTS] for row in ok])
        always = 100.0 * np.mean(np.all(inside == 1.0, axis=1)) if len(ok) else float("nan")
        lines.append(f"| {label} | {len(ok)} of {len(rows)} | {always:.3g} | "
                     + " | ".join(_spread(inside[:, j], 100.0) for j in range(len(JOINTS))) + " | "
                     + " | ".join(_spread(rms[:, j]) for j in range(len(JOINTS))) + " |")
    return (f"Example 3 robustness (`orchestration/sweeps/example3_robustness_*.toml`, `ppc-cosim studies`): "
            f"{samples} samples of the true plant, each of its link masses m, inertias I, spring stiffnesses K "
            "and motor-side viscous and Coulomb friction b_m, tau_cm a factor in [0.8, 1.2] of its value (Latin "
            "hypercube, seed 1); Table 2 controllers, 10 s of gait at 1 ms, Gauss-Seidel. Cells: median [5 %, "
            "95 %] over the samples.\n\n" + "\n".join(lines) + "\n")


def robustness_figure(runs: list[tuple[str, list[dict]]], path: Path) -> Path:
    """``path`` (png): per joint, the distribution over the samples of the RMS error (deg) and of the share of
    the run inside the funnel (%), one histogram per controller on the same bins; samples that did not run to
    the end are left out (the table counts them)."""
    from ..figures import plt, save_figure

    fig, axes = plt.subplots(2, len(JOINTS), figsize=(4.0 * len(JOINTS), 5.6), squeeze=False)
    for row_axes, (metric, scale, label) in zip(axes, (("RMS_e", 1.0, "RMS error (deg)"),
                                                        ("inside_fraction", 100.0, "inside the funnel (%)"))):
        for ax, joint in zip(row_axes, JOINTS):
            samples = [(name, scale * np.array([r[f"{joint}.{metric}"] for r in rows if r["status"] == "ok"]))
                       for name, rows in runs]
            values = np.concatenate([v for _, v in samples])
            bins = np.linspace(values.min(), values.max(), 31) if values.size else 10
            for name, v in samples:
                ax.hist(v, bins=bins, alpha=0.55, label=f"{name} ({v.size})")
            ax.set_xlabel(f"{joint}: {label}", fontsize=8)
            ax.tick_params(labelsize=7)
    axes[0][0].set_ylabel("samples", fontsize=8)
    axes[1][0].set_ylabel("samples", fontsize=8)
    axes[0][0].legend(fontsize=7)
    save_figure(fig, "Example 3: the true plant, each varied value within 20 % of its own", path, dpi=90)
    return path


def map_table(rows: list[dict]) -> str:
    """Markdown: Example 2's q by lambda grid, each cell the share inside the funnel (%) and TV(u)."""
    qs = sorted({row["controller.ppc_q"] for row in rows})
    lambdas = sorted({row["controller.lambda"] for row in rows})
    cell = {(row["controller.ppc_q"], row["controller.lambda"]): row for row in rows}
    lines = ["| q (1/s) \\ lambda | " + " | ".join(f"{lam:.3g}" for lam in lambdas) + " |",
             "|" + "---|" * (len(lambdas) + 1)]
    for q in qs:
        entries = []
        for lam in lambdas:
            row = cell[q, lam]
            entries.append("failed" if row["status"] != "ok" else
                           f"{100 * row['y.inside_fraction']:.4g} / {row['y.TV_u']:.3g}")
        lines.append(f"| {q:.4g} | " + " | ".join(entries) + " |")
    return ("Example 2 map (`orchestration/sweeps/example2_map.toml`, `ppc-cosim studies`): the improved "
            "OSAC-PPC (Eq. 28) on Example 2's step, q by lambda on a grid; each cell the share of samples inside "
            "the funnel (%) / the total variation of u. 100 is a run that never left the funnel.\n\n"
            + "\n".join(lines) + "\n")


def run_studies(fmu_dir: Path | None, out_dir: Path, workers: int | None = None,
                scheduler: str = "local") -> dict[str, str]:
    """Run (or complete) the shipped sweeps into ``out_dir`` and return their tables by block name; the
    robustness histograms go to ``out_dir/example3_robustness.png`` (:func:`robustness_figure`), each sweep's
    own figures into its folder."""
    runs = []
    for label, name in ROBUSTNESS:
        sweep = read_sweep(SWEEPS / name, fmu_dir, out_dir / Path(name).stem)
        runs.append((label, run_sweep(sweep, scheduler, workers)))
    samples = len(runs[0][1])
    robustness_figure(runs, out_dir / "example3_robustness.png")
    grid = read_sweep(SWEEPS / MAP, fmu_dir, out_dir / Path(MAP).stem)
    tables = {"studies_example3.md": robustness_table(runs, samples),
              "studies_example2.md": map_table(run_sweep(grid, scheduler, workers))}
    for block, text in tables.items():
        (out_dir / block).write_text(text, encoding="utf-8")
    return tables
