"""Examples 1-2 as printed: Theorem 1, Example 2's total variation, the reading of Eq. 29-30, the claims and the
paper command."""

from __future__ import annotations

import csv
import math
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from plant_fmu.arx import ArxPlant, rest_input
from orchestration.paper.bench import (EXO_MPC_HORIZONS, MPC_HORIZONS, QUICK_EXO_MPC_HORIZONS,
                                       QUICK_MPC_HORIZONS)
from orchestration.cli import main
from orchestration.paper.docs import BLOCK, PAPER_BLOCKS, block_names
from orchestration.paper.claims import VERDICTS, claims_table
from orchestration.paper.example12_claims import (example12_claims, iae, overshoot, reversals, settling_time,
                                                  sign_changes, total_variation)
from orchestration.paper.examples import (EXAMPLE2_NOMINAL, PLANT, eq29_readings_table, eq29_sign_readings,
                                          paper_runs)
from orchestration.paper.report import simulate_paper_run
from paper_metrics import check_paper_metrics

DOCS = Path(__file__).resolve().parents[1] / "docs"


def blocks(text: str) -> list[str]:
    """The bodies of a page's generated blocks, in order."""
    return [match["body"] for match in BLOCK.finditer(text)]


def row_labels(table: str) -> list[str]:
    """The first cell of every Markdown table row (the run, claim or parameter it is about)."""
    return [line.split("|")[1].strip() for line in table.splitlines() if line.startswith("| ")]


@pytest.fixture(scope="module")
def results():
    return {(r.group, r.label): simulate_paper_run(r) for r in paper_runs()}


def test_theorem1_holds_on_every_run_that_claims_it_and_stays_bounded(results):
    """Within (-delta - chi_lower rho, chi_upper rho + delta) at every sample, delta measured per run.

    The runs of Example 2 with lam = 0 claim it but diverge: there delta grows
    with y and the bound is vacuous; that is asserted too, as found.
    """
    for (group, label), result in results.items():
        if not result.run.claims_theorem1:
            continue
        assert result.theorem1_violations == 0, (group, label)
        if group.startswith("example1"):
            assert result.record.diverged_at is None, (group, label)
            # Exact model: the estimation error is round-off only.
            assert result.delta < 1e-12, (group, label)
            assert result.metrics["inside_fraction"] == 1.0, (group, label)
        else:
            assert result.record.diverged_at is not None, (group, label)


def test_improved_law_stays_in_funnel_under_model_error(results):
    """Not claimed by Theorem 1 (lam > 0 breaks E* = e(k+1)), but what the simulation shows."""
    for lam in ("0.2", "1"):
        result = results[("example2", f"improved OSAC-PPC lambda={lam}")]
        assert result.record.diverged_at is None
        assert result.metrics["inside_fraction"] == 1.0
        assert result.metrics["min_margin"] > 0.0


def test_example2_total_variation(results):
    """Example 2: TV(u) of lam = 1 < lam = 0.2, and Nguyen (lam = 0 in effect) diverges.

    The paper's claim is that the penalty trades response speed for smoothness:
    a larger lam gives a smoother control and a slower response.
    """
    tv = {lam: results[("example2", f"improved OSAC-PPC lambda={lam}")].metrics["TV_u"] for lam in ("0.2", "1")}
    iae_of = {lam: results[("example2", f"improved OSAC-PPC lambda={lam}")].metrics["IAE"] for lam in ("0.2", "1")}
    nguyen = results[("example2", "Nguyen 2017 q=300")]
    assert tv["1"] < tv["0.2"]
    assert iae_of["1"] > iae_of["0.2"], "the smoother law is the slower one"
    assert nguyen.record.diverged_at is not None
    assert nguyen.metrics["TV_u"] > tv["0.2"]


def printed_plant_in_numpy(u, zeta=None):
    """Eq. 29 as read (plus signs), typed from the paper: y(k+1) = a1 y(k) + a2 y(k-1) + b1 u(k) + b2 u(k-1)
    + zeta(k+1), y and u zero before k = 0."""
    a1, a2, b1, b2 = -0.1903, -0.00906, 0.4906, 0.04723
    y = np.zeros(len(u) + 1)
    for k in range(len(u)):
        y_prev, u_prev = (y[k - 1], u[k - 1]) if k >= 1 else (0.0, 0.0)
        y[k + 1] = a1 * y[k] + a2 * y_prev + b1 * u[k] + b2 * u_prev + (0.0 if zeta is None else zeta(y, u, k))
    return y


def test_chosen_reading_true_plant_is_the_estimates_plus_eq30():
    """The ARX plant of Examples 1-2 is Eq. 29 typed in numpy; Example 2's estimates plus Eq. 30's zeta, sample by
    sample, give that same true plant."""
    def eq30(y, u, k):  # zeta(k+1) = -0.3 y(k) - 0.7 y(k-1) + 0.1 u(k) + 0.02 u(k-1), typed from the paper
        y_prev, u_prev = (y[k - 1], u[k - 1]) if k >= 1 else (0.0, 0.0)
        return -0.3 * y[k] - 0.7 * y_prev + 0.1 * u[k] + 0.02 * u_prev

    u = np.random.default_rng(7).normal(size=300)
    y_true = printed_plant_in_numpy(u)
    plant, estimates = ArxPlant(PLANT), ArxPlant(EXAMPLE2_NOMINAL)
    y_plant, y_estimates = [plant.y], [estimates.y]
    for k in range(len(u)):
        y_plant.append(plant.step(u[k]))
        y_estimates.append(estimates.step(u[k], eq30(y_true, u, k)))
    # 1e-12: the same sums grouped differently; |y| stays O(1) for this stable plant.
    assert_allclose(y_plant, y_true, rtol=0, atol=1e-12)
    assert_allclose(y_estimates, y_true, rtol=0, atol=1e-12)
    # The estimates typed in the Eq. 1 convention (a_hat = -(a + offset)): the named conversion did it.
    assert_allclose(EXAMPLE2_NOMINAL.a, (0.1903 - 0.3, 0.00906 - 0.7), rtol=0, atol=1e-15)
    assert_allclose(EXAMPLE2_NOMINAL.b, (0.4906 - 0.1, 0.04723 - 0.02), rtol=0, atol=1e-15)


def test_only_the_all_plus_reading_gives_eq30():
    """Of the four sign readings of Eq. 29's a-terms, only all plus leaves exactly Eq. 30; the poles agree with
    numpy's roots of each reading's characteristic polynomial z^2 - s1 a1 z - s2 a2, typed independently."""
    rows = {row["reading"]: row for row in eq29_sign_readings()}
    assert [name for name, row in rows.items() if row["is_eq30"]] == ["all plus (+a1, +a2)"]
    for name, (s1, s2) in {"as printed (+a1, -a2)": (1, -1), "all plus (+a1, +a2)": (1, 1),
                           "Eq. 1 convention (-a1, -a2)": (-1, -1), "the fourth (-a1, +a2)": (-1, 1)}.items():
        expected = np.sort_complex(np.roots([1.0, -s1 * -0.1903, -s2 * -0.00906]))
        # 1e-12: two roots of a quadratic with O(0.1) coefficients.
        assert_allclose(np.sort_complex(rows[name]["poles"]), expected, rtol=0, atol=1e-12)
    table = eq29_readings_table()
    assert table.count("| yes |") == 1 and table.count("| no |") == 3


def test_example1_error_does_not_depend_on_the_reference(results):
    """Exact model: e(k+1) = E*(k+1) whatever y_d, so the printed sine and our 10 Hz variant give the same error
    (what makes the variant useful: the same errors, an output that visibly tracks)."""
    for q in ("300", "200", "5"):
        printed, variant = (results[(group, f"OSAC-PPC q={q}")].record for group in ("example1_sine",
                                                                                       "example1_sine_10hz"))
        # 1e-12: the same error recursion; the references enter through round-off only.
        assert_allclose(printed["e"], variant["e"], rtol=0, atol=1e-12)
        assert np.ptp(variant["y_ref"]) > 1.9 and np.ptp(printed["y_ref"]) < 1e-5


def test_claims_are_measured_from_the_runs(results):
    """The claims table's numbers are the runs' (recomputed here in numpy), and every verdict is one of three."""
    claims = example12_claims(list(results.values()))
    assert len(claims) == 9 and all(c.verdict in VERDICTS for c in claims)
    by_figure = {c.figures: c for c in claims}
    step = {label: results[("example1_step", label)].record for label in ("OSAC-PPC q=300", "Nguyen 2017 q=300")}
    # IAE over [0, 0.02] s: the first 40 samples of T = 0.5 ms.
    for label, record in step.items():
        assert f"{5e-4 * np.sum(np.abs(record['e'][:40])):.4g}" in by_figure["Fig. 1"].measured, label
    osac = results[("example1_osac", "OSAC (rho_0=rho_inf=0)")].record
    assert np.max(osac["y"] - 1.0) <= 1e-12 and by_figure["Fig. 3"].verdict == "holds"
    # The funnel claim's smallest margin, from the closed-form funnel of Eq. 5-7 (not the recorded bounds).
    k = np.arange(200)
    rho = 0.5 + 9.5 * 0.95 ** k
    margins = []
    for group in ("example1_step", "example1_sine"):
        for label in ("OSAC-PPC q=300", "OSAC-PPC q=200", "OSAC-PPC q=5", "Nguyen 2017 q=300"):
            e = results[(group, label)].record["e"]
            margins.append(np.min(np.minimum((1.0 + 0.95 ** k) * rho - e, e + rho)))
    assert f"smallest margin {min(margins):.4g}" in by_figure["Fig. 1, 4-5"].measured
    assert by_figure["Fig. 1, 4-5"].verdict == ("holds" if min(margins) > 0 else "fails")
    assert "| figures |" in claims_table(claims)


def test_claim_measures_on_known_signals():
    t = np.arange(6) * 5e-4

    class Run:
        def __init__(self, **signals):
            self.signals, self.t = signals, t

        def __getitem__(self, name):
            return self.signals[name]

    run = Run(e=np.array([1.0, -0.5, 0.2, 0.01, -0.02, 0.0]), u=np.array([1.0, 3.0, 2.0, 2.0, 2.0, 2.0]),
              y=np.array([0.0, 1.5, 0.8, 0.99, 1.02, 1.0]), y_ref=np.ones(6))
    assert settling_time(run, 0.05) == t[3]
    assert sign_changes(run["e"]) == 3 and sign_changes(run["e"], 0.03) == 2  # the exact 0 has no sign
    assert total_variation(run) == 1.0 + 2.0 + 1.0
    assert_allclose(iae(run, (0.0, 1e-3)), 5e-4 * 1.5, rtol=1e-15)  # samples at 0 and 0.5 ms
    assert_allclose(overshoot(run), 0.5, rtol=1e-15)
    assert reversals(run["y"], t, 1.0) == 3  # up, down, up, up, down: three turns


def test_paper_command_writes_figures_and_tables(tmp_path, native_fmus):
    """`ppc-cosim paper` writes every figure and table in its format, and its key metrics (Examples 1-2 per
    run, Example 3 per controller and joint) are the pinned ones of tests/data/paper_metrics.json, at the
    tolerances of tests/paper_metrics.py (regenerate with `make pin-metrics`)."""
    docs = tmp_path / "docs_copy"
    shutil.copytree(DOCS, docs)
    assert main(["paper", "--out", str(tmp_path), "--fmus", str(native_fmus), "--docs", str(docs)]) == 0
    figures = [f"figure_{n:02d}.png" for n in range(1, 9)] + [f"variant_sine_10hz_{s}.png" for s in
                                                              ("outputs", "errors", "controls")]
    for name in figures + [f"figure_{n}.png" for n in range(11, 15)]:
        png = tmp_path / name
        assert png.stat().st_size > 10_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    assert sorted(p.name for p in tmp_path.glob("figure_0*.png")) == figures[:8]
    with open(tmp_path / "metrics.csv") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == len(paper_runs())
    assert {"IAE", "ISE", "RMS_e", "max_abs_e", "TV_u", "inside_fraction", "min_margin"} <= set(rows[0])
    assert (tmp_path / "metrics.md").read_text().count("\n| ") == len(rows) + 1
    claims = (tmp_path / "claims_examples12.md").read_text()
    assert claims.count("\n| ") == 1 + 9 and claims.count("**holds**") + claims.count("**fails**") == 9
    assert (tmp_path / "eq29_readings.md").read_text().count("| yes |") == 1
    stability = (tmp_path / "stability.md").read_text()
    # The table of 3 controllers x 5 operating points and the table of plant variants, each with its header row.
    assert stability.count("\n| ") == (1 + 15) + (1 + 7)
    assert "| PID | standing |" in stability and "| PID_FF | standing |" in stability
    assert "every controller is stable at every point" in stability and "| true plant |" in stability
    with open(tmp_path / "example3.csv") as handle:
        example3 = list(csv.DictReader(handle))
    assert len(example3) == 4 * 3  # controllers x joints
    assert all(0.0 <= float(row["inside_fraction"]) <= 1.0 for row in example3)
    # Example 3 with Table 2 through the FMUs: every controller bounded over the 10 s.
    assert all(row["diverged_at_s"] == "" for row in example3)
    # The report: one verdict per claim, the funnel claim's verdict as the records give it.
    report = (tmp_path / "README.md").read_text()
    verdicts = [line.rsplit("|", 2)[-2].strip() for line in report.splitlines()
                if line.startswith("| ") and line.rstrip().endswith("** |")]
    assert len(verdicts) == 9 + 6 and set(verdicts) <= {"**holds**", "**fails**", "**cannot be measured here**"}
    ppc_inside = [float(row["inside_fraction"]) for row in example3 if row["controller"] == "PID + FF + PPC"]
    funnel_row = next(line for line in report.splitlines() if "keeps every joint's error inside its funnel" in line)
    assert funnel_row.endswith("**holds** |" if min(ppc_inside) == 1.0 else "**fails** |"), funnel_row
    assert (tmp_path / "example3_variants.md").read_text().count("\n| ") == 1 + 7
    # Every step run of Examples 1-2 (T = 0.5 ms) through the FMUs: the same numbers as the monolithic loop.
    steps = [row for row in rows if row["fmu_max_du"] != "n/a (sine)"]
    assert len(steps) == 10 and all(float(row["fmu_max_du"]) <= 1e-12 for row in steps)
    assert (tmp_path / "example3_pid_ff_ppc" / "results.csv").exists()
    mpc = (tmp_path / "mpc.md").read_text()
    assert mpc.count("| MPC-PPC N=") == 4 and mpc.count("\n| ") == 1 + 8  # header and 2 x 4 runs
    # The N = 10 runs through the FMU's law 4: our C build of DAQP against CasADi's own, 1e-9 of |u| ~ 1.
    agreements = [line.split("|")[-2].strip() for line in mpc.splitlines() if "| MPC-PPC N=10 |" in line]
    assert len(agreements) == 2 and all(float(a) <= 1e-9 for a in agreements)
    # The docs' tables are this version's: each block filled from this run has the committed page's rows
    # (same runs, controllers, joints and claims; the numbers are regenerated by `make docs`).
    for page in DOCS.glob("*.md"):
        committed, fresh = page.read_text(), (docs / page.name).read_text()
        assert block_names(fresh) == block_names(committed)
        for name, old, new in zip(block_names(committed), blocks(committed), blocks(fresh)):
            if name in PAPER_BLOCKS:
                assert row_labels(new) == row_labels(old), f"{page.name}: block {name} is stale: run make docs"
    # The numbers themselves, not only their formats: the same run against the pinned values.
    check_paper_metrics(tmp_path)


def _check_bench_table(out: str, mpc_horizons: tuple[int, ...], exo_horizons: tuple[int, ...],
                       cosim_kinds: tuple[str, ...]) -> None:
    """The table's rows: one per law, per MPC horizon, per co-simulation engine; every time positive and
    ordered (median <= 99.9th percentile <= maximum)."""
    laws = {"OSAC", "OSAC_PPC", "IMPROVED_OSAC_PPC", "NGUYEN2017"}
    rows = [line.split() for line in out.splitlines()]
    law_rows = {row[0]: row[1:] for row in rows if row and row[0] in laws}
    assert set(law_rows) == laws
    for figures in law_rows.values():
        assert len(figures) == 3 and all(float(v) > 0 for v in figures)
    start = next(i for i, row in enumerate(rows) if row[:1] == ["MPC-PPC"]) + 2
    mpc_rows = rows[start:start + 2 * len(mpc_horizons)]
    assert [(int(row[0]), row[1]) for row in mpc_rows] == [(n, s) for n in mpc_horizons for s in ("daqp", "qrqp")]
    # median <= 99.9th percentile <= maximum; fallbacks counted over the samples of the run.
    samples = int(re.search(r"\((\d+) samples\)", out)[1])
    assert all(0 < float(row[2]) <= float(row[3]) <= float(row[4]) and 0 <= int(row[5]) <= samples
               for row in mpc_rows)
    # The most iterations of one QP, counted in DAQP's generated C: at least one per solve, within the cap.
    assert all(1 <= int(row[6]) <= 100 for row in mpc_rows if row[1] == "daqp")
    start = next(i for i, row in enumerate(rows) if row[:3] == ["PPCExoController", "mode", "3"]) + 2
    exo_rows = rows[start:start + 2 * len(exo_horizons)]
    assert [(int(row[0]), row[1]) for row in exo_rows] == [(n, s) for n in exo_horizons for s in ("daqp", "qrqp")]
    assert all(0 < float(row[2]) <= float(row[3]) <= float(row[4]) and int(row[5]) >= 0 for row in exo_rows)
    assert all(1 <= int(row[6]) <= 100 for row in exo_rows if row[1] == "daqp")
    # The floor (each sample's least time over its replays): n/a without two passes, else at most the maximum.
    for row in mpc_rows + exo_rows:
        assert row[7:9] == ["n/a", "n/a"] or 0 < float(row[7]) <= float(row[8]) <= float(row[4]), row
    cosim = [row for row in rows if row[:1] in (["native"], ["pythonfmu"])]
    # ours, libcosim, their ratio; for the native FMUs also the FMUs' own C and each master's overhead
    assert [row[0] for row in cosim] == [kind for kind in cosim_kinds for _ in range(6 if kind == "native" else 3)]
    # Times are positive; an overhead (a run's time per step minus the FMUs' C timed alone) is a difference of two
    # measurements, which noise may bring below 0.
    assert all(float(row[-1]) > 0 if row[-2] != "overhead" else math.isfinite(float(row[-1])) for row in cosim)
    end_to_end = [row for row in rows if row[:1] in (["with"], ["without"])]
    assert [row[0] for row in end_to_end] == ["with", "without"] and all(float(v) > 0 for row in end_to_end
                                                                       for v in row[1:])
    solvers = [row for row in rows if row[:1] in (["qrqp,"], ["daqp,"])]
    assert [row[0] for row in solvers] == ["qrqp,", "daqp,"] and all(int(v) >= 0 for row in solvers
                                                                   for v in row[-5:-2])
    floor = [row for row in rows if row[:3] == ["measured", "/", "floor"]]
    assert len(floor) == 1 and float(floor[0][3]) > 0  # a ratio of two timings: its value is the bench's to show
    sweeps = [row for row in rows if len(row) == 8 and row[0] in ("1", "2")]
    assert [row[0] for row in sweeps] == ["1", "2"] and all(float(v) > 0 for row in sweeps for v in row[1:])


def test_bench_in_its_short_form(capsys):
    """What make test runs of the bench: every table, one horizon per MPC, the native co-simulation once."""
    assert main(["bench", "--steps", "20", "--quick"]) == 0
    _check_bench_table(capsys.readouterr().out, QUICK_MPC_HORIZONS, QUICK_EXO_MPC_HORIZONS, ("native",))


@pytest.mark.slow
def test_bench_in_its_full_form(capsys):
    """The whole bench (make bench): every horizon, the twins' co-simulation too."""
    assert main(["bench", "--steps", "20"]) == 0
    _check_bench_table(capsys.readouterr().out, MPC_HORIZONS, EXO_MPC_HORIZONS, ("native", "pythonfmu"))


def test_the_short_bench_cannot_fill_the_docs(capsys):
    assert main(["bench", "--quick", "--docs", "docs"]) == 1
    assert "the docs take the full form of the bench" in capsys.readouterr().err


def test_plant_starts_at_rest_at_y0():
    """Past inputs at A(1) y0 / B(1): held there, the plant stays at y0."""
    plant = ArxPlant(PLANT, y0=0.7)
    u_rest = rest_input(PLANT, 0.7)
    outputs = [plant.step(u_rest) for _ in range(50)]
    # 1e-12: a fixed point of the recursion, round-off only.
    assert_allclose(outputs, 0.7, rtol=0, atol=1e-12)


def test_build_command_with_relative_folders(tmp_path, monkeypatch, capsys):
    """`ppc-cosim build` as the main job runs it: relative output and build folders."""
    monkeypatch.chdir(tmp_path)
    assert main(["build", "--out", "fmus", "--build-dir", "build/fmu"]) == 0
    built = sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.glob("fmus/**/*.fmu"))
    models = ["ARXPlant", "GaitReference", "PPCExoController", "PPCSisoController", "SEAExoskeleton"]
    native = sorted(models + ["PPCExoControllerDelayed", "PPCSisoControllerDelayed"])
    assert built == [f"fmus/{m}.fmu" for m in native] + [f"fmus/pythonfmu/{m}.fmu" for m in models]
    assert main(["export-c", "export"]) == 0
    assert (tmp_path / "export" / "ppc_siso" / "ppc_siso.h").exists()
    assert (tmp_path / "export" / "ppc_exo" / "ppc_exo.h").exists()


def test_example3_refuses_a_duration_that_is_not_whole_samples():
    from controller_fmu.exo_laws import ExoControllerParameters
    from orchestration.paper.exo_example import simulate_exo

    with pytest.raises(ValueError, match="duration = 0.0105"):
        simulate_exo(ExoControllerParameters(), duration=0.0105)


def test_example3_funnel_claim_follows_the_samples():
    """The funnel claim of Example 3 is measured sample by sample: one sample on a bound fails it."""
    from orchestration.paper.claims import example3_claims
    from orchestration.paper.exo_example import ExoRun

    t = np.arange(5) * 1e-3
    inside = {"q_ref": np.zeros((5, 3)), "q": np.zeros((5, 3)), "tau": np.ones((5, 3)), "e": np.zeros((5, 3)),
              "bound_upper": np.full((5, 3), 0.1), "bound_lower": np.full((5, 3), -0.1)}
    good = ExoRun(t, inside, None)
    touching = dict(inside, e=inside["e"].copy())
    touching["e"][3, 1] = 0.1  # on the upper bound: not strictly inside
    runs = {"PID": ExoRun(t, dict(inside, e=np.full((5, 3), 0.05)), None), "PID + FF": good,
            "PID + FF + PPC": good}
    verdict = {c.claim: c.verdict for c in example3_claims(runs, 1e-3)}
    funnel = "PID + FF + PPC keeps every joint's error inside its funnel at every sample."
    assert verdict[funnel] == "holds"
    verdict = {c.claim: c.verdict for c in example3_claims(dict(runs, **{"PID + FF + PPC": ExoRun(t, touching, None)}), 1e-3)}
    assert verdict[funnel] == "fails"
