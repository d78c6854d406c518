"""ppc-cosim sweep: the plan of a sweep file, its table, and its runs serially, on a LocalCluster and on a real
Dask scheduler that loses a worker."""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from orchestration.cli import main
from orchestration.sweep import read_sweep, run_sweep

SCENARIOS = Path(__file__).resolve().parents[1] / "orchestration" / "scenarios"
EXAMPLE2 = SCENARIOS / "example2_improved_lambda02.toml"
EXAMPLE1 = SCENARIOS / "example1_osac_ppc_q300.toml"
EXAMPLE3 = SCENARIOS / "example3_pid_ff_ppc.toml"


def sweep_file(folder: Path, body: str, scenario: Path = EXAMPLE2, name: str = "sweep") -> Path:
    path = folder / f"{name}.toml"
    path.write_text(f'scenario = "{scenario}"\noutput = "{folder / (name + "_out")}"\n' + body, encoding="utf-8")
    return path


GRID = ('method = "grid"\n[[parameter]]\nname = "controller.ppc_q"\nvalues = [100.0, 300.0, 600.0]\n'
        '[[parameter]]\nname = "controller.lambda"\nlow = 0.05\nhigh = 1.0\ncount = 3\n')


def without_wall_time(rows: list[dict]) -> list[dict]:
    return [{key: value for key, value in row.items() if key not in ("wall_s", "cosim_s")} for row in rows]


def test_the_grid_is_every_combination_and_random_plans_repeat_with_their_seed(native_fmus, tmp_path):
    grid = read_sweep(sweep_file(tmp_path, GRID), native_fmus)
    assert [(row["controller.ppc_q"], row["controller.lambda"]) for row in grid.plan] == [
        (q, lam) for q in (100.0, 300.0, 600.0) for lam in np.linspace(0.05, 1.0, 3)]
    for method in ("uniform", "latin-hypercube", "sobol"):
        body = (f'method = "{method}"\nsamples = 16\nseed = 7\n[[parameter]]\nname = "controller.ppc_q"\n'
                'low = 100.0\nhigh = 600.0\n')
        plans = [read_sweep(sweep_file(tmp_path, body, name=f"{method}{k}"), native_fmus).plan for k in (1, 2)]
        values = [row["controller.ppc_q"] for row in plans[0]]
        assert plans[0] == plans[1] and len(values) == 16 and min(values) >= 100.0 and max(values) < 600.0
        assert len(set(values)) == 16, method
    # relative: factors of the value the scenario runs with (Example 2's q = 300 in its .ssd).
    body = 'method = "uniform"\nsamples = 8\n[[parameter]]\nname = "controller.ppc_q"\nlow = 0.8\nhigh = 1.2\nrelative = true\n'
    values = [row["controller.ppc_q"] for row in read_sweep(sweep_file(tmp_path, body, name="rel"), native_fmus).plan]
    assert 240.0 <= min(values) and max(values) < 360.0


def test_a_local_cluster_of_two_workers_equals_the_serial_run_bit_for_bit(native_fmus, tmp_path):
    """The same table, row for row (every column but the wall time; the csv keeps 17 digits)."""
    rows = {}
    for scheduler in ("none", "local"):
        sweep = read_sweep(sweep_file(tmp_path, GRID, name=scheduler), native_fmus)
        rows[scheduler] = run_sweep(sweep, scheduler, workers=2, progress=False, figures=scheduler == "none")
        assert (sweep.output / "table.parquet").stat().st_size > 0
    assert len(rows["none"]) == 9 and all(row["status"] == "ok" for row in rows["none"])
    # The summary figures: each metric against each parameter, and the map of the two.
    assert sorted(p.name for p in (tmp_path / "none_out").glob("*.png")) == [
        "controller.lambda.png", "controller.ppc_q.png", "map.png"]
    assert without_wall_time(rows["none"]) == without_wall_time(rows["local"])
    import pyarrow.parquet as pq

    parquet = pq.read_table(tmp_path / "none_out" / "table.parquet").to_pylist()
    # Exact: the csv's 17 digits read back are the doubles the parquet holds.
    assert without_wall_time(parquet) == without_wall_time(rows["none"])


def test_a_failing_sample_says_so_and_the_others_complete(native_fmus, tmp_path):
    """A plant made unstable overflows: its row is failed with the FMU's message; the other rows are ok."""
    body = 'method = "grid"\n[[parameter]]\nname = "plant.a[1]"\nvalues = [0.1903, -1e10, 0.2]\n'
    sweep = read_sweep(sweep_file(tmp_path, body, scenario=EXAMPLE1), native_fmus)
    rows = run_sweep(sweep, "none", progress=False, figures=False)
    assert [row["status"] for row in rows] == ["ok", "failed", "ok"]
    assert "step" in rows[1]["message"] and rows[1]["stopped_at_s"] < 0.0995
    assert rows[0]["message"] == "" and np.isfinite(rows[0]["y.IAE"])


def test_an_interrupted_sweep_runs_only_its_missing_samples(native_fmus, tmp_path):
    sweep = read_sweep(sweep_file(tmp_path, GRID), native_fmus)
    full = run_sweep(sweep, "none", progress=False, figures=False)
    table = sweep.output / "table.csv"
    lines = table.read_text().splitlines(keepends=True)
    table.write_text("".join(lines[:5]))  # the header and four rows: as if the run had stopped there
    rerun = run_sweep(sweep, "none", progress=False, figures=False)
    assert [row["sample"] for row in rerun] == list(range(9))
    # The four kept rows are those of the first run, wall time included: they were not run again.
    assert rerun[:4] == full[:4] and without_wall_time(rerun) == without_wall_time(full)
    assert len(table.read_text().splitlines()) == 10
    other = sweep_file(tmp_path, GRID.replace("600.0", "700.0"), name="sweep")  # same output, another plan
    with pytest.raises(Exception, match="was made by another sweep"):
        run_sweep(read_sweep(other, native_fmus), "none", progress=False, figures=False)


@pytest.mark.parametrize("body, message", [
    ('[[parameter]]\nname = "controller.nope"\nvalues = [1.0]\n', "parameter: .*no variable 'nope'"),
    ('[[parameter]]\nname = "gain.x"\nvalues = [1.0]\n', r"parameter.gain.x: expected a component"),
    ('method = "uniform"\nsamples = 4\n[[parameter]]\nname = "controller.ppc_q"\nlow = 3.0\nhigh = 3.0\n',
     r"parameter\[0\].low: expected low < high \(an empty range\)"),
    ('method = "beta"\n[[parameter]]\nname = "controller.ppc_q"\nvalues = [1.0]\n', "method: expected one of"),
    ('method = "sobol"\nsamples = 0\n[[parameter]]\nname = "controller.ppc_q"\nlow = 1.0\nhigh = 2.0\n',
     "samples: expected a whole number >= 1"),
    ('[[parameter]]\nname = "controller.ppc_q"\nvalues = []\n', r"parameter\[0\].values: expected a non-empty list"),
    ('bogus = 1\n[[parameter]]\nname = "controller.ppc_q"\nvalues = [1.0]\n', "bogus: expected one of"),
])
def test_a_bad_sweep_file_is_one_line_naming_the_file_and_field(native_fmus, tmp_path, capsys, body, message):
    import re

    path = sweep_file(tmp_path, body)
    assert main(["sweep", str(path), "--fmus", str(native_fmus), "--scheduler", "none"]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(path) in err and re.search(message, err), err
    assert not (tmp_path / "sweep_out").exists()  # refused before anything ran


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_real_scheduler_that_loses_a_worker_mid_sweep_completes_every_sample_once(native_fmus, tmp_path):
    """`dask scheduler` and two `dask worker` processes on localhost; the sweep goes through --scheduler; one
    worker is killed once a few rows are in: the sweep ends with every sample once, none lost, none twice."""
    dask = Path(sys.executable).parent / "dask"
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    scheduler = subprocess.Popen([str(dask), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                                  "--dashboard-address", ":0"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    workers = [subprocess.Popen([str(dask), "worker", address, "--nworkers", "1", "--nthreads", "1",
                                 "--dashboard-address", ":0", "--no-nanny"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for _ in range(2)]
    try:
        from distributed import Client

        with Client(address, timeout=60) as client:
            client.wait_for_workers(2, timeout=60)
        body = ('method = "uniform"\nsamples = 24\nseed = 3\n[[parameter]]\nname = "controller.Kp[1]"\n'
                'low = 250.0\nhigh = 350.0\n')
        sweep = read_sweep(sweep_file(tmp_path, body, scenario=EXAMPLE3), native_fmus)
        result = {}
        runner = threading.Thread(target=lambda: result.update(
            rows=run_sweep(sweep, address, progress=False, figures=False)))
        runner.start()
        table = sweep.output / "table.csv"
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and (not table.exists() or len(table.read_text().splitlines()) < 4):
            time.sleep(0.02)
        rows_at_kill = len(table.read_text().splitlines()) - 1
        workers[0].kill()
        runner.join(timeout=300)
        assert not runner.is_alive()
        rows = result["rows"]
        assert rows_at_kill < 24  # the worker died with samples still to run
        assert [row["sample"] for row in rows] == list(range(24))  # each once: none lost, none twice
        assert all(row["status"] == "ok" for row in rows)
        # The lost worker's samples ran elsewhere to the same numbers the serial run gives.
        serial = run_sweep(read_sweep(sweep_file(tmp_path, body, scenario=EXAMPLE3, name="serial"), native_fmus),
                           "none", progress=False, figures=False)
        assert without_wall_time(rows) == without_wall_time(serial)
    finally:
        for process in workers + [scheduler]:
            process.kill()
            process.wait()


def test_the_shipped_studies_read_and_their_tables_count_as_stated(native_fmus, tmp_path):
    """The three shipped sweep files read (500 Latin-hypercube samples of 15 plant values within 20 %, a 12 x 11
    grid), and the robustness table's "every joint inside at every sample" is the share of rows whose three
    inside fractions are all 1."""
    from orchestration.paper.studies import MAP, ROBUSTNESS, SWEEPS, map_table, robustness_figure, robustness_table

    for _, name in ROBUSTNESS:
        sweep = read_sweep(SWEEPS / name, native_fmus)
        assert len(sweep.plan) == 500 and len(sweep.parameters) == 15
        first = sweep.plan[0]
        assert read_sweep(SWEEPS / name, native_fmus).plan == sweep.plan  # seeded: the same plan again
        assert all(p.relative and (p.low, p.high) == (0.8, 1.2) for p in sweep.parameters)
        assert 0.8 * 1000.0 <= first["plant.K[1]"] < 1.2 * 1000.0  # around the true plant's spring
    assert len(read_sweep(SWEEPS / MAP, native_fmus).plan) == 12 * 11

    def row(inside, status="ok"):
        r = {"status": status}
        for joint, value in zip(("hip", "knee", "ankle"), inside):
            r.update({f"{joint}.inside_fraction": value, f"{joint}.RMS_e": 1.0})
        return r
    rows = [row((1.0, 1.0, 1.0)), row((1.0, 0.99, 1.0)), row((1.0, 1.0, 1.0)), row((0.5, 0.5, 0.5), "failed")]
    table = robustness_table([("X", rows)], 4)
    # Of the three that ran to the end, two never left the funnel at any joint.
    assert "| X | 3 of 4 | 66.7 |" in table
    grid = [{"controller.ppc_q": q, "controller.lambda": lam, "status": "ok", "y.inside_fraction": 1.0, "y.TV_u": 2.0}
            for q in (100.0, 200.0) for lam in (0.0, 1.0)]
    assert map_table(grid).count("100 / 2") == 4
    for r, rms in zip(rows, (1.0, 2.0, 3.0, 4.0)):
        r["hip.RMS_e"] = rms
    figure = robustness_figure([("X", rows), ("Y", rows[:2])], tmp_path / "robustness.png")
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_kept_results_come_back_from_the_workers(native_fmus, tmp_path):
    """keep_results: each sample's results folder, written on its worker, is in samples/<sample>/ of the sweep's
    folder (no shared disk), and its metrics are the row's."""
    import json

    body = 'keep_results = true\nmethod = "grid"\n[[parameter]]\nname = "controller.ppc_q"\nvalues = [100.0, 600.0]\n'
    sweep = read_sweep(sweep_file(tmp_path, body), native_fmus)
    rows = run_sweep(sweep, "local", workers=2, progress=False, figures=False)
    for row in rows:
        folder = sweep.output / "samples" / f"{row['sample']:06d}"
        assert sorted(p.name for p in folder.iterdir()) == ["metadata.json", "metrics.json", "metrics.md",
                                                            "results.csv", "results.mat"]
        metrics = json.loads((folder / "metrics.json").read_text())["y"]
        # Exact: the same doubles (json keeps 17 digits, so does the csv).
        assert metrics["IAE"] == row["y.IAE"] and metrics["inside_fraction"] == row["y.inside_fraction"]
