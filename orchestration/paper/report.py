"""``ppc-cosim paper``: run Examples 1-3, write the figures and the metrics tables, and the
stability table of the exoskeleton controllers."""

from __future__ import annotations

import csv
import dataclasses
import math
import re
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller_fmu.controller import MpcController, SisoController
from controller_fmu.exo_laws import ExoControllerParameters, ExoMode, Feedforward, PpcForm
from controller_fmu.nominal_model import NominalModel
from controller_fmu.mpc_laws import MpcParameters
from controller_fmu.exo_fmu import exo_delayed_fmu_spec, exo_fmu_spec
from controller_fmu.exo_mpc import ExoMpcParameters, default_mpc
from controller_fmu.siso_fmu import FMU_MPC, siso_delayed_fmu_spec, siso_fmu_spec
from controller_fmu.siso_laws import Law
from fmu_builder import FmuSpec
from plant_fmu.arx import ArxPlant
from plant_fmu.sea_fmu import sea_fmu_spec
from plant_fmu.sea_parameters import TRUE_PLANT

from ..errors import RunError
from ..master import RunOptions, simulate
from ..metrics import METRIC_NAMES, tracking_metrics, widened_funnel_violations
from ..results import write_results
from ..scenario import read_scenario
from .claims import claims_summary, claims_table, example3_claims, report_page
from .closed_loop import SisoRun, perturbation_estimation_error, simulate_siso
from .docs import PAPER_BLOCKS, check_docs, update_docs
from .example12_claims import example12_claims
from .examples import (DURATION, EXAMPLE2_NOMINAL, EXAMPLE2_Q, GROUPS, MPC_RUNS, PLANT, T, PaperRun,
                       eq29_readings_table, law_parameters, mpc_run, paper_runs, step_reference, step_run_system)
from .exo_example import EXO_METRICS, ExoRun, exo_metrics, simulate_exo
from .figures import EXO_FIGURES, plot_exo_figure, plot_paper_figure
from .jacobi import jacobi_table
from .stability import exo_stability_table, siso_loop_radius


@dataclass(frozen=True)
class PaperResult:
    """One run with its metrics.

    Attributes
    ----------
    run : PaperRun
        The definition.
    record : SisoRun
        The samples.
    metrics : dict
        :data:`~orchestration.metrics.METRIC_NAMES` (funnel metrics NaN without a funnel).
    delta : float
        Largest |zeta(k+1) - zeta_hat(k+1)| of the run (unit of y).
    theorem1_violations : int or None
        Samples outside (-delta - chi_lower rho, chi_upper rho + delta); None without a funnel.
    loop_radius : float
        Spectral radius of the loop linearized at rest at y = 1 (-), from the FMUs' functions.
    fmu_max_du : float or None
        Largest |u| difference between the run through the FMUs and the monolithic run, over the
        monolithic run's samples (unit of u); None for the sine runs (no constant reference).
    """

    run: PaperRun
    record: SisoRun
    metrics: dict[str, float]
    delta: float
    theorem1_violations: int | None
    loop_radius: float
    fmu_max_du: float | None = None


def simulate_paper_run(run: PaperRun, fmu_dir: Path | None = None) -> PaperResult:
    """Simulate one run and compute its metrics and Theorem 1 check; with ``fmu_dir``, a step run
    also through the FMUs, for the agreement ``fmu_max_du``."""
    controller = SisoController(run.nominal, run.params)
    record = simulate_siso(controller, ArxPlant(run.plant), run.y_ref())
    bounds = (record["bound_upper"], record["bound_lower"]) if run.has_funnel else (None, None)
    metrics = tracking_metrics(record["e"], record["u"], run.params.T, *bounds)
    estimation_error = perturbation_estimation_error(record, run.nominal)
    delta = float(estimation_error.max()) if estimation_error.size else 0.0
    violations = None
    if run.has_funnel:
        violations = widened_funnel_violations(record["e"], record["bound_upper"], record["bound_lower"], delta)
    radius = siso_loop_radius(run.nominal, run.plant, run.params)
    fmu_max_du = None
    if fmu_dir is not None and run.reference == "step":
        fmu_max_du = fmu_agreement(run, record, fmu_dir)
    return PaperResult(run, record, metrics, delta, violations, radius, fmu_max_du)


def fmu_agreement(run: PaperRun, record: SisoRun, fmu_dir: Path, mpc: MpcParameters | None = None) -> float:
    """max |u_FMU - u| over the samples both have: the step run through ``ARXPlant`` and
    ``PPCSisoController`` (law 4 with ``mpc``) against the monolithic ``record`` (unit of u)."""
    system = step_run_system(run, fmu_dir, mpc)
    try:
        records = simulate(system, RunOptions(stop_time=system.stop_time, step=run.params.T,
                                              record=("controller.u",)))
    except RunError as error:  # compare what there is (a diverging plant may stop the FMUs)
        records = error.results
    n = min(len(record.t), len(records))
    return float(np.max(np.abs(records["controller.u"][:n] - record["u"][:n]))) if n else math.nan


#: The paper's figures of Examples 1-2: file -> (group, signal, title, enlarged window or None).
PAPER_FIGURES = {
    "figure_01.png": ("example1_step", "y", "Figure 1: Example 1, step, outputs with the funnel", (0.06, 0.066)),
    "figure_02.png": ("example1_step", "u", "Figure 2: Example 1, step, controls", None),
    "figure_03.png": ("example1_osac", "y", "Figure 3: Example 1, step, OSAC alone (rho_0 = rho_inf = 0) and Nguyen",
                      None),
    "figure_04.png": ("example1_sine", "y", "Figure 4: Example 1, sine sin(2e-5 t), outputs", None),
    "figure_05.png": ("example1_sine", "e", "Figure 5: Example 1, sine sin(2e-5 t), errors with the funnel", None),
    "figure_06.png": ("example1_sine", "u", "Figure 6: Example 1, sine sin(2e-5 t), controls", None),
    "figure_07.png": ("example2", "y", "Figure 7: Example 2, step under the Eq. 30 model error, outputs", None),
    "figure_08.png": ("example2", "u", "Figure 8: Example 2, step under the Eq. 30 model error, controls", None),
    # Our variant of Figures 4-6 (not the paper's): a sine that moves within the run.
    "variant_sine_10hz_outputs.png": ("example1_sine_10hz", "y", "Our variant of Figure 4: sine sin(2 pi 10 t), "
                                      "outputs", None),
    "variant_sine_10hz_errors.png": ("example1_sine_10hz", "e", "Our variant of Figure 5: sine sin(2 pi 10 t), "
                                     "errors with the funnel", None),
    "variant_sine_10hz_controls.png": ("example1_sine_10hz", "u", "Our variant of Figure 6: sine sin(2 pi 10 t), "
                                       "controls", None),
}


def write_paper_figures(results: list[PaperResult], out_dir: Path) -> None:
    """The PNGs of :data:`PAPER_FIGURES` into ``out_dir``: the runs of each figure's group that the paper
    draws, the group's funnel drawn with them."""
    for name, (group, signal, title, zoom) in PAPER_FIGURES.items():
        members = [r for r in results if r.run.group == group and r.run.in_figures]
        with_funnel = [r.record for r in members if r.run.has_funnel]
        plot_paper_figure([(r.run.label, r.record) for r in members], signal, title, out_dir / name,
                          funnel_run=with_funnel[0] if with_funnel else None, zoom=zoom)


def run_paper(out_dir: Path, fmu_dir: Path = Path("fmus"), docs_dir: Path | None = None) -> list[PaperResult]:
    """Simulate every run of Examples 1-3 and write figures and tables into ``out_dir``.

    Examples 1-2 run as monolithic loops (the reference), and their step runs also
    through the FMUs of ``fmu_dir`` (the table's ``fmu_max_du``); their figures are numbered as
    the paper's (:data:`PAPER_FIGURES`), their claims measured in ``claims_examples12.md`` and
    the sign readings of Eq. 29 in ``eq29_readings.md``. Example 3 runs through the FMUs, from
    the shipped scenarios. With ``docs_dir``, the generated blocks of its pages are filled from
    the tables (:mod:`.docs`).
    """
    if docs_dir is not None:
        check_docs(docs_dir, PAPER_BLOCKS)  # before the runs, not after them
    out_dir.mkdir(parents=True, exist_ok=True)
    results = [simulate_paper_run(run, fmu_dir) for run in paper_runs()]
    write_paper_figures(results, out_dir)
    write_tables(results, out_dir)
    siso_claims = example12_claims(results)
    (out_dir / "claims_examples12.md").write_text(
        "Claims of Examples 1-2 (Figures 1-8, Theorem 1) against the runs of `ppc-cosim paper` (monolithic "
        f"loops, T = {T * 1e3:g} ms, {DURATION:g} s; the measures are defined in "
        "`orchestration/paper/example12_claims.py`).\n\n" + claims_table(siso_claims),
        encoding="utf-8")
    (out_dir / "eq29_readings.md").write_text(eq29_readings_table(), encoding="utf-8")
    (out_dir / "stability.md").write_text(exo_stability_table(), encoding="utf-8")
    (out_dir / "mpc.md").write_text(mpc_comparison_table(fmu_dir), encoding="utf-8")
    (out_dir / "mpc_mode3.md").write_text(
        "Mode 3 by horizon N and terminal weight w_t (M = 3, Table 2 and the shipped tuning otherwise; monolithic "
        "loops, 10 s of gait on the true plant). Below the table: how far rounding-sized changes of a weight move "
        "two of its rows.\n\n" + mode3_horizon_table(), encoding="utf-8")
    (out_dir / "jacobi.md").write_text(jacobi_table(fmu_dir, out_dir / "jacobi"), encoding="utf-8")
    (out_dir / "plant.md").write_text(parameter_table(sea_fmu_spec()), encoding="utf-8")
    for name, spec in (("siso_controller.md", siso_fmu_spec()), ("exo_controller.md", exo_fmu_spec()),
                       ("siso_controller_delayed.md", siso_delayed_fmu_spec()),
                       ("exo_controller_delayed.md", exo_delayed_fmu_spec())):
        (out_dir / name).write_text(variable_table(spec), encoding="utf-8")
    exo_claims = example3_claims(dict(run_example3(out_dir, fmu_dir)), ExoControllerParameters().T)
    variants = example3_variants_table()
    (out_dir / "example3_variants.md").write_text(
        "Example 3's variants (monolithic loops, 10 s, Table 2 otherwise): the readings the paper does not "
        "print, to show what the printed choices cost.\n\n" + variants, encoding="utf-8")
    summary = claims_summary([
        (f"Examples 1-2 (monolithic loops, T = {T * 1e3:g} ms; measures in "
         "`orchestration/paper/example12_claims.py`)", siso_claims),
        ("Example 3 (through the FMUs, Table 2, 10 s of gait; measures in `orchestration/paper/claims.py`)",
         exo_claims)], [("Example 3: the readings not taken, for comparison", variants)])
    (out_dir / "claims.md").write_text(summary, encoding="utf-8")
    figures = [(name, title) for name, (_, _, title, _) in PAPER_FIGURES.items()]
    figures += [(f"figure_{number}.png", f"Figure {number}: Example 3, {kind}") for number, kind, _ in EXO_FIGURES]
    (out_dir / "README.md").write_text(report_page(summary, figures), encoding="utf-8")
    if docs_dir is not None:
        update_docs(docs_dir, {name: (out_dir / name).read_text(encoding="utf-8") for name in PAPER_BLOCKS},
                    f"`ppc-cosim paper --docs {docs_dir}`")
    return results


def parameter_table(spec: FmuSpec) -> str:
    """Markdown: every parameter of an FMU with its start value, unit and description."""
    lines = [f"The parameters of `{spec.model_name}.fmu` and their start values (the FMU's own table).", "",
             "| parameter | start | unit | description |", "|---|---|---|---|"]
    lines += [f"| `{v.name}` | {v.start:.6g} | {v.unit or '-'} | {v.description} |"
              for v in spec.variables if v.causality == "parameter"]
    return "\n".join(lines) + "\n"


def variable_table(spec: FmuSpec) -> str:
    """Markdown: every variable of an FMU (inputs, outputs, then parameters) with its unit, start value and
    description; the entries ``name[1]``, ``name[2]``, ... of one causality whose descriptions differ only in
    a ``joint: `` prefix share a row (their starts in order)."""
    def meaning(v):
        return v.description.split(": ", 1)[1] if re.match(r"^(hip|knee|ankle): ", v.description) else v.description

    rows: list[list] = []
    for v in spec.variables:
        base = v.name.split("[")[0]
        last = rows[-1] if rows else None
        if (last is not None and "[" in v.name and last[0] == base and last[1][0].causality == v.causality
                and meaning(last[1][0]) == meaning(v)):
            last[1].append(v)
        else:
            rows.append([base, [v]])
    order = {"input": 0, "output": 1, "parameter": 2}
    lines = [f"The variables of `{spec.model_name}.fmu` (its `documentation/index.html` lists them one by one).",
             "", "| variable | causality | unit | start | description |", "|---|---|---|---|---|"]
    for base, members in sorted(rows, key=lambda row: order[row[1][0].causality]):
        first = members[0]
        label = f"{base}[1..{len(members)}]" if len(members) > 1 else first.name
        start = "" if first.causality == "output" else ", ".join(f"{v.start:.6g}" for v in members)
        description = meaning(first) if len(members) > 1 else first.description
        lines.append(f"| `{label}` | {first.causality} | {first.unit or '-'} | {start} | {description} |")
    return "\n".join(lines) + "\n"


def mpc_comparison_table(fmu_dir: Path | None = None) -> str:
    """Markdown: MPC-PPC against OSAC-PPC and improved OSAC-PPC on the step of Examples 1-2 (Python);
    with ``fmu_dir``, the MPC-PPC run with the FMU's horizons also through the FMUs (``fmu_max_du``)."""
    header = ("| example | law | IAE | TV_u | max abs du | inside_fraction | qp fallbacks | diverged_at_s "
              "| fmu_max_du |")
    lines = ["MPC-PPC (the MPC linear part with the PPC part, `controller_fmu/mpc_laws.py`) against the "
             f"one-step-ahead laws, step of Examples 1-2 as printed (T = {T * 1e3:g} ms, {DURATION:g} s), "
             f"q = {EXAMPLE2_Q:g} for all; MPC-PPC with N = 5, 10, M = {FMU_MPC.moves}, w_du = 1e-3 and "
             "|du| <= 0.05 per sample (ASSUMED tuning). Monolithic runs; "
             f"`fmu_max_du` (named as in `metrics.md`, a difference of u): the run with the FMU's horizons (N = "
             f"{FMU_MPC.horizon}, M = {FMU_MPC.moves}) through ARXPlant + PPCSisoController (law 4), max |u_FMU - u|.",
             "", header, "|---|---|---|---|---|---|---|---|---|"]
    for example, nominal in (("1 (exact model)", PLANT), ("2 (estimates)", EXAMPLE2_NOMINAL)):
        params = law_parameters(Law.OSAC_PPC, EXAMPLE2_Q)
        controllers = [("OSAC-PPC", SisoController(nominal, params), None),
                       ("improved OSAC-PPC lambda=0.2",
                        SisoController(nominal, law_parameters(Law.IMPROVED_OSAC_PPC, EXAMPLE2_Q, lam=0.2)), None)]
        controllers += [(f"MPC-PPC N={m.horizon}", MpcController(nominal, params, m), m) for m in MPC_RUNS]
        for label, controller, mpc in controllers:
            record = simulate_siso(controller, ArxPlant(PLANT), step_reference())
            m = tracking_metrics(record["e"], record["u"], controller.params.T, record["bound_upper"],
                                 record["bound_lower"])
            du = float(np.max(np.abs(np.diff(np.concatenate([[0.0], record["u"]])))))
            fallbacks = int(np.sum(record["qp_fallback"])) if "qp_fallback" in record.signals else "n/a"
            diverged = "" if record.diverged_at is None else f"{record.diverged_at:.3f}"
            agreement = ""
            if fmu_dir is not None and mpc is not None and (mpc.horizon, mpc.moves) == (FMU_MPC.horizon,
                                                                                      FMU_MPC.moves):
                agreement = f"{fmu_agreement(mpc_run(label, nominal), record, fmu_dir, mpc):.3g}"
            lines.append(f"| {example} | {label} | {m['IAE']:.4g} | {m['TV_u']:.4g} | {du:.3g} | "
                         f"{m['inside_fraction']:.3f} | {fallbacks} | {diverged} | {agreement} |")
    return "\n".join(lines) + "\n"


#: Example 3's scenarios: (controller label, scenario file name).
EXAMPLE3 = (("PID", "example3_pid"), ("PID + FF", "example3_pid_ff"), ("PID + FF + PPC", "example3_pid_ff_ppc"),
            ("MPC + FF + PPC", "example3_mpc_ff_ppc"))
SCENARIO_DIR = Path(__file__).resolve().parent.parent / "scenarios"


def _exo_run(records: np.ndarray, diverged_at: float | None) -> ExoRun:
    """The records of an Example 3 scenario as an :class:`ExoRun` (per joint, 3 columns each)."""
    sources = {"q_ref": "gait.q_ref", "q": "plant.q", "tau": "controller.tau", "e": "controller.e",
               "bound_upper": "controller.bound_upper", "bound_lower": "controller.bound_lower",
               "tau_ff": "controller.tau_ff", "outside_funnel": "controller.outside_funnel"}
    signals = {name: np.column_stack([records[f"{base}[{i}]"] for i in (1, 2, 3)]) for name, base in sources.items()}
    return ExoRun(records["time"], signals, diverged_at)


def true_plant_as_nominal() -> NominalModel:
    """The true plant as the controller's nominal model: its links, rotors and gears, and the joint's
    friction lumped on the link side (bearing plus drive: Eq. 31 has one tau_f per joint)."""
    links, joints = TRUE_PLANT.links, TRUE_PLANT.joints
    return NominalModel(l=links.l, c=links.c, m=links.m, I=links.I, m_r=links.m_r, g=links.g, N=joints.N,
                        J_m=joints.J_m, b_q=tuple(np.add(joints.b_q, joints.b_m)),
                        tau_cq=tuple(np.add(joints.tau_cq, joints.tau_cm)), v_s=joints.v_s,
                        coupling=TRUE_PLANT.coupling)


#: Example 3's variants, not the paper's defaults (monolithic runs): (label, controller parameters).
EXAMPLE3_VARIANTS = (
    ("PID + FF, feed-forward along the reference", ExoControllerParameters(mode=ExoMode.PID_FF,
                                                                           feedforward=Feedforward.REFERENCE)),
    ("PID + FF + PPC, feed-forward along the reference",
     ExoControllerParameters(mode=ExoMode.PID_FF_PPC, feedforward=Feedforward.REFERENCE)),
    ("PID + FF + PPC, +E* (the sign opposite to Eq. 26)",
     ExoControllerParameters(mode=ExoMode.PID_FF_PPC, ppc_form=PpcForm.OPPOSITE_SIGN)),
    ("PID + FF + PPC, the PID's target moved by E*", ExoControllerParameters(mode=ExoMode.PID_FF_PPC,
                                                                             ppc_form=PpcForm.TARGET_SHIFT)),
    ("PID + FF, the true plant as the nominal model", ExoControllerParameters(mode=ExoMode.PID_FF,
                                                                              nominal=true_plant_as_nominal())),
    ("PID + FF, the true plant as the nominal model, feed-forward along the reference",
     ExoControllerParameters(mode=ExoMode.PID_FF, nominal=true_plant_as_nominal(),
                             feedforward=Feedforward.REFERENCE)),
    ("PID + FF + PPC, the true plant as the nominal model, feed-forward along the reference",
     ExoControllerParameters(mode=ExoMode.PID_FF_PPC, nominal=true_plant_as_nominal(),
                             feedforward=Feedforward.REFERENCE)),
)


def example3_variants_table() -> str:
    """Markdown: the :data:`EXAMPLE3_VARIANTS`, 10 s each on the true plant (monolithic loops), per joint
    the RMS error and the share of samples inside the funnel."""
    lines = ["| variant (not the paper's default) | RMS error hip, knee, ankle (deg) | inside the funnel "
             "hip, knee, ankle (%) | diverged at (s) |", "|---|---|---|---|"]
    for label, params in EXAMPLE3_VARIANTS:
        run = simulate_exo(params)
        metrics = exo_metrics(run, params.T)
        rms = ", ".join(f"{m['RMS_e']:.3g}" for m in metrics)
        inside = ", ".join(f"{100 * m['inside_fraction']:.4g}" for m in metrics)
        diverged = "" if run.diverged_at is None else f"{run.diverged_at:.3f}"
        lines.append(f"| {label} | {rms} | {inside} | {diverged} |")
    return "\n".join(lines) + "\n"


#: Mode 3's horizon and terminal cost, (N, w_t at every joint): the shipped one (N = 10 with the cost-to-go),
#: the same horizon without it, and the former default (N = 40 without it).
MODE3_HORIZONS = ((10, 1.0), (10, 0.0), (5, 1.0), (20, 1.0), (40, 0.0), (40, 1.0))
#: Relative changes of w_du that show how far rounding-sized differences move mode 3's metrics, and the rows of
#: :data:`MODE3_HORIZONS` they are applied to (the shipped one and the former default).
MODE3_NUDGES, MODE3_NUDGED = (-1e-12, 1e-12, 1e-10, 1e-8), ((10, 1.0), (40, 0.0))


def mode3_horizon_table() -> str:
    """Markdown: mode 3 (Table 2, the shipped MPC otherwise) at each of :data:`MODE3_HORIZONS`, 10 s on the true
    plant (monolithic loops), per joint the RMS error, the largest error, the share inside the funnel and the
    samples whose QP solution was rejected; below it, :func:`_mode3_nudged_line` for each of :data:`MODE3_NUDGED`."""
    lines = ["| N | terminal weight w_t | RMS error hip, knee, ankle (deg) | max error (deg) | inside the funnel "
             "(%) | QP fallbacks | diverged at (s) |", "|---|---|---|---|---|---|---|"]
    params = ExoControllerParameters(mode=ExoMode.MPC_FF_PPC)
    unmoved = {}
    for horizon, weight in MODE3_HORIZONS:
        mpc = _mode3_mpc(horizon, weight)
        run = simulate_exo(params, mpc=mpc)
        metrics = exo_metrics(run, params.T)
        unmoved[horizon, weight] = (metrics, run)
        shipped = " (shipped)" if mpc == default_mpc() else ""
        diverged = "" if run.diverged_at is None else f"{run.diverged_at:.3f}"
        rms, worst = (", ".join(f"{m[name]:.3g}" for m in metrics) for name in ("RMS_e", "max_abs_e"))
        inside = ", ".join(f"{100 * m['inside_fraction']:.4g}" for m in metrics)
        fallbacks = ", ".join(str(int(v)) for v in run["qp_fallback"].sum(axis=0))
        lines.append(f"| {horizon}{shipped} | {weight:g} | {rms} | {worst} | {inside} | {fallbacks} | {diverged} |")
    nudged = "".join(_mode3_nudged_line(params, row, unmoved[row]) for row in MODE3_NUDGED)
    return "\n".join(lines) + "\n\n" + nudged


def _mode3_mpc(horizon: int, weight: float) -> ExoMpcParameters:
    """The shipped MPC at N = ``horizon`` with w_t = ``weight`` at every joint."""
    return dataclasses.replace(default_mpc(), horizon=horizon, mpc_weight_terminal=(weight,) * 3)


def _mode3_nudged_line(params: ExoControllerParameters, row: tuple[int, float], unmoved: tuple) -> str:
    """Mode 3 at ``row`` (N, w_t) with w_du moved by each of :data:`MODE3_NUDGES`: the range of its metrics per joint,
    over those runs and the ``unmoved`` one ((metrics, run) from the table)."""
    mpc = _mode3_mpc(*row)
    results = [unmoved]
    for nudge in MODE3_NUDGES:
        weights = tuple(w * (1 + nudge) for w in mpc.mpc_weight_increment)
        run = simulate_exo(params, mpc=dataclasses.replace(mpc, mpc_weight_increment=weights))
        results.append((exo_metrics(run, params.T), run))

    def spread(name: str, scale: float = 1.0) -> str:
        return ", ".join(f"{min(scale * m[j][name] for m, _ in results):.3g}-"
                         f"{max(scale * m[j][name] for m, _ in results):.3g}" for j in range(3))

    nudges = ", ".join(f"{v:+g}" for v in MODE3_NUDGES)
    fallbacks = sum(int(run["qp_fallback"].sum()) for _, run in results)
    diverged = sum(run.diverged_at is not None for _, run in results)
    return (f"- N = {row[0]}, w_t = {row[1]:g}, with w_du moved by {nudges} (relative; {len(results)} runs with the "
            f"unmoved one): RMS {spread('RMS_e')} deg, max {spread('max_abs_e')} deg, inside "
            f"{spread('inside_fraction', 100)} %; fallbacks {fallbacks}, diverged runs {diverged}.\n")


def run_example3(out_dir: Path, fmu_dir: Path = Path("fmus")) -> list[tuple[str, ExoRun]]:
    """Example 3 through the FMUs: every shipped scenario (Table 2, each controller), each with its
    results folder in ``out_dir``, Figures 11-14 and the table ``example3.md``/``.csv``."""
    runs = []
    for label, name in EXAMPLE3:
        scenario = read_scenario(SCENARIO_DIR / f"{name}.toml", out_dir / name, fmu_dir)
        start = time.perf_counter()
        try:
            records, error, diverged_at = simulate(scenario.system, scenario.options), None, None
        except RunError as failure:
            records, error = failure.results, str(failure)
            diverged_at = float(records["time"][-1]) if len(records) else 0.0
        write_results(scenario, records, time.perf_counter() - start, error)
        runs.append((label, scenario.options.step, _exo_run(records, diverged_at)))
    for label, _, run in runs:
        if len(run.t) < 2:  # nothing to plot or measure
            raise RunError(f"Example 3, {label}: the run stopped at its start", np.zeros(0))
    # The paper's Figures 11-14 compare its three controllers; mode 3 has a table row of its own.
    members = [(label, run) for label, _, run in runs if label != "MPC + FF + PPC"]
    for figure, _, _ in EXO_FIGURES:
        plot_exo_figure(members, figure, out_dir / f"figure_{figure}.png")
    columns = ("controller", "joint") + tuple(name for name, _ in EXO_METRICS) + ("diverged_at_s",)
    rows = []
    for label, step, run in runs:
        for joint, metrics in zip(("hip", "knee", "ankle"), exo_metrics(run, step)):
            row = {"controller": label, "joint": joint,
                   "diverged_at_s": "" if run.diverged_at is None else f"{run.diverged_at:.3f}"}
            row.update({name: f"{metrics[name]:.4g}" for name, _ in EXO_METRICS})
            rows.append(row)
    with open(out_dir / "example3.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=columns, lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
    units = ", ".join(f"{name} in {unit}" for name, unit in EXO_METRICS if unit != "-")
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(row[c] for c in columns) + " |" for row in rows]
    (out_dir / "example3.md").write_text(
        f"Example 3 through the FMUs (`ppc-cosim paper`, Gauss-Seidel, 1 ms), 10 s of gait, Table 2. Units: "
        f"{units}; inside_fraction: share of samples strictly inside the funnel; a run stopped by an FMU error "
        "covers the samples before it.\n\n" + "\n".join(lines) + "\n", encoding="utf-8")
    return [(label, run) for label, _, run in runs]


COLUMNS = ("group", "figures", "run") + METRIC_NAMES + ("delta", "theorem1", "loop_radius", "diverged_at_s",
                                                      "fmu_max_du")


def _row(result: PaperResult, exact: bool) -> dict[str, str]:
    """The table row of one run; ``exact``: the metrics in full (17 digits, for the csv), else to 4 digits."""
    row = {"group": result.run.group, "figures": GROUPS[result.run.group][0], "run": result.run.label}
    for name in METRIC_NAMES:
        value = result.metrics[name]
        row[name] = "n/a" if math.isnan(value) else (repr(float(value)) if exact else f"{value:.4g}")
    row["delta"] = f"{result.delta:.3g}"
    if result.theorem1_violations is None:
        row["theorem1"] = "n/a (no funnel)"
    elif result.record.diverged_at is not None:
        row["theorem1"] = "vacuous (diverged: delta grows with y)"
    elif result.theorem1_violations == 0:
        row["theorem1"] = "holds"
    else:
        row["theorem1"] = f"violated at {result.theorem1_violations} samples"
    if not result.run.claims_theorem1 and result.run.has_funnel:
        row["theorem1"] += " (not claimed)"
    row["loop_radius"] = f"{result.loop_radius:.4g}"
    diverged = result.record.diverged_at
    row["diverged_at_s"] = "" if diverged is None else (repr(float(diverged)) if exact else f"{diverged:.3f}")
    row["fmu_max_du"] = "n/a (sine)" if result.fmu_max_du is None else f"{result.fmu_max_du:.2g}"
    return row


def write_tables(results: list[PaperResult], out_dir: Path) -> None:
    """``metrics.csv`` (the metrics in full) and ``metrics.md`` (to 4 digits) with one row per run."""
    with open(out_dir / "metrics.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=COLUMNS, lineterminator="\n")
        writer.writeheader()
        writer.writerows(_row(r, exact=True) for r in results)
    rows = [_row(r, exact=False) for r in results]
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(row[c] for c in COLUMNS) + " |" for row in rows]
    (out_dir / "metrics.md").write_text(
        f"Metrics of Examples 1-2 (`ppc-cosim paper`; T = {T * 1e3:g} ms, {DURATION:g} s). Units: e and delta in units of y, "
        "IAE in y*s, ISE in y^2*s, TV_u in units of u. Metrics of a diverged run cover "
        "the samples before divergence. loop_radius: spectral radius of the loop linearized at rest "
        "at y = 1 (the funnel's own mode left out). fmu_max_du: largest |u| difference between the run through "
        "the FMUs (ARXPlant, PPCSisoController) and this monolithic run.\n\n" + "\n".join(lines) + "\n"
    )
