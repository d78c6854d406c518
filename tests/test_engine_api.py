"""The engine's public Python API: one-call runs, a callback that stops a run, inputs from arrays,
the sample-time rule, configuration errors apart from bugs, and the dependency rule."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

import orchestration as o
from orchestration.cli import main

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "orchestration" / "scenarios"
EXAMPLE1 = SCENARIOS / "example1_osac_ppc_q300.toml"
#: The engine's modules: the command line and everything a run needs.
ENGINE = ("orchestration", "orchestration.cli", "orchestration.errors", "orchestration.master",
          "orchestration.metrics", "orchestration.results", "orchestration.runner", "orchestration.scenario",
          "orchestration.system")


def test_importing_the_engine_loads_neither_casadi_nor_matplotlib():
    """The dependency rule: the engine needs numpy and fmpy only; the study and the FMU builds need CasADi."""
    code = ("import sys\n" + "".join(f"import {m}\n" for m in ENGINE)
            + "print(sorted(m for m in ('casadi', 'matplotlib', 'scipy', 'orchestration.paper') if m in sys.modules))")
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert loaded.strip() == "[]"


def test_a_run_without_figures_loads_neither_matplotlib_nor_scipy(native_fmus, tmp_path):
    """``ppc-cosim run --no-figures`` writes every file but the figure, and imports nothing a run does not use:
    no matplotlib, no scipy (the MAT-file is orchestration.matfile's), no CasADi."""
    out = tmp_path / "run"
    code = ("import sys\nfrom orchestration.cli import main\n"
            f"assert main(['run', {str(EXAMPLE1)!r}, '--out', {str(out)!r}, '--fmus', {str(native_fmus)!r}, "
            "'--no-figures']) == 0\n"
            "print(sorted(m for m in ('casadi', 'matplotlib', 'scipy') if m in sys.modules))")
    printed = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert printed.splitlines()[-1] == "[]"
    assert sorted(p.name for p in out.iterdir()) == ["metadata.json", "metrics.json", "metrics.md", "results.csv",
                                                     "results.mat"]
    from scipy.io import loadmat

    from orchestration.results import matlab_name

    mat, csv = loadmat(out / "results.mat"), np.genfromtxt(out / "results.csv", delimiter=",", names=True,
                                                          deletechars="")
    # Exact: the same doubles through scipy's reader of the MAT-file and the 17 digits of the csv.
    for name in csv.dtype.names:
        assert np.array_equal(mat[matlab_name(name)].ravel(), csv[name]), name


def test_the_package_loads_its_names_on_first_use():
    """``import orchestration`` (and so ``ppc-cosim --help``) loads neither numpy nor fmpy; every public
    name then resolves to the engine's object."""
    code = ("import sys, orchestration as o\nprint(sorted(m for m in ('numpy', 'fmpy') if m in sys.modules))\n"
            "print(all(getattr(o, name) is not None for name in o.__all__))")
    printed = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert printed.split("\n")[:2] == ["[]", "True"]
    from orchestration.master import simulate
    assert o.simulate is simulate
    with pytest.raises(AttributeError, match="no attribute 'simulat'"):
        o.simulat


def test_help_loads_nothing_heavy():
    """``ppc-cosim --help`` parses and exits before numpy, fmpy or CasADi are imported."""
    code = ("import sys\nfrom orchestration.cli import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
            "print(sorted(m for m in ('numpy', 'fmpy', 'casadi') if m in sys.modules))")
    printed = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert printed.splitlines()[-1] == "[]"


def test_run_scenario_in_one_call_from_a_fresh_interpreter(native_fmus, tmp_path):
    """``import orchestration as o; o.run_scenario(...)`` writes the results folder with the run's samples."""
    out = tmp_path / "run"
    code = (f"import orchestration as o; run = o.run_scenario({str(EXAMPLE1)!r}, {str(out)!r}, {str(native_fmus)!r}); "
            "print(len(run.records), run.folder)")
    printed = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    scenario = o.read_scenario(EXAMPLE1)
    assert int(printed[0]) == scenario.options.steps() + 1
    assert Path(printed[1]) == out
    rows = np.loadtxt(out / "results.csv", delimiter=",", skiprows=1)
    assert rows.shape == (scenario.options.steps() + 1, 1 + len(scenario.options.record))


def test_run_scenario_returns_what_simulate_returns(native_fmus, tmp_path):
    """The one call is the same run as read_scenario + simulate, to the bit."""
    run = o.run_scenario(EXAMPLE1, fmu_dir=native_fmus, write=False)
    scenario = o.read_scenario(EXAMPLE1, fmu_dir=native_fmus)
    direct = o.simulate(scenario.system, scenario.options)
    assert run.folder is None
    assert run.records.tobytes() == direct.tobytes()


def test_on_step_can_stop_a_run_and_the_fmus_are_released(native_fmus):
    """Called every 5 steps, returning False after step 10 keeps rows t_0..t_10; the same system then runs
    again in full."""
    scenario = o.read_scenario(EXAMPLE1, fmu_dir=native_fmus)
    seen = []

    def stop_after_ten(done, total):
        seen.append((done, total))
        return done < 10

    records = o.simulate(scenario.system, scenario.options, on_step=stop_after_ten, callback_interval=5)
    assert len(records) == 11
    assert seen == [(5, scenario.options.steps()), (10, scenario.options.steps())]
    full = o.simulate(scenario.system, scenario.options)
    assert records.tobytes() == full[:11].tobytes()


def test_on_step_is_called_every_interval_and_after_the_last_step(native_fmus):
    scenario = o.read_scenario(EXAMPLE1, fmu_dir=native_fmus)
    n = scenario.options.steps()
    seen = []
    o.simulate(scenario.system, scenario.options, on_step=lambda done, total: seen.append(done),
               callback_interval=300)
    assert seen == list(range(300, n, 300)) + [n]
    with pytest.raises(o.ConfigError, match=r"callback_interval = 0: expected a whole number of steps >= 1"):
        o.simulate(scenario.system, scenario.options, callback_interval=0)


def _arx_system(native_fmus, T):
    plant = o.Component("plant", (native_fmus / "ARXPlant.fmu").resolve(),
                        {"na": 2, "nb": 1, "a[1]": -1.5, "a[2]": 0.7, "b[1]": 0.4, "T": T})
    return o.SystemStructure("arx", (plant,), ())


def test_inputs_from_arrays_drive_an_unconnected_input(native_fmus):
    """ARXPlant driven by an array u(t), held between rows, against the ARX recursion in numpy (Eq. 1)."""
    T, n = 1e-3, 200
    system = _arx_system(native_fmus, T)
    # Rows every 5 samples, and one row off the sample grid: the value holds until the next row.
    times = np.concatenate([np.arange(0, n * T, 5 * T), [0.1234]])
    order = np.argsort(times, kind="stable")
    inputs = np.zeros(len(times), dtype=[("time", "f8"), ("plant.u", "f8")])
    inputs["time"] = times[order]
    inputs["plant.u"] = np.sin(7.0 * times[order]) + 0.5
    options = o.RunOptions(stop_time=n * T, step=T, record=("plant.y",))
    records = o.simulate(system, options, inputs=inputs)
    t = np.arange(n + 1) * T
    held = np.array([inputs["plant.u"][np.nonzero(inputs["time"] <= tk + 1e-12)[0][-1]] for tk in t])
    y = np.zeros(n + 1)
    for k in range(1, n + 1):  # y(k) = 1.5 y(k-1) - 0.7 y(k-2) + 0.4 u(k-1), at rest before t = 0
        y[k] = 1.5 * y[k - 1] - 0.7 * (y[k - 2] if k >= 2 else 0.0) + 0.4 * held[k - 1]
    # 1e-12: the same recursion in C and numpy, 200 samples of a stable model (round-off only).
    assert_allclose(records["plant.y"], y, rtol=0, atol=1e-12)


@pytest.mark.parametrize("column, fields, message", [
    ("plant.v", None, "expected a Real input of plant"),
    ("plant.T", None, "expected a Real input of plant"),
    ("other.u", None, "no component 'other'"),
    ("plant.u", {"time": [0.001, 0.002]}, "expected a row at or before the start"),
    ("plant.u", {"time": [0.002, 0.001]}, "non-decreasing"),
    ("plant.u", {"plant.u": [np.nan, 0.0]}, "expected finite values"),
])
def test_bad_inputs_are_configuration_errors(native_fmus, column, fields, message):
    system = _arx_system(native_fmus, 1e-3)
    inputs = np.zeros(2, dtype=[("time", "f8"), (column, "f8")])
    inputs["time"] = [0.0, 0.001]
    for name, values in (fields or {}).items():
        inputs[name] = values
    with pytest.raises(o.ConfigError, match=message):
        o.simulate(system, o.RunOptions(stop_time=0.01, record=("plant.y",)), inputs=inputs)


def test_components_that_disagree_on_the_sample_time_are_refused(native_fmus):
    """A controller sampled at 0.5 ms on an ARX model discretized at 1 ms: refused, naming both T."""
    scenario = o.read_scenario(EXAMPLE1, fmu_dir=native_fmus)
    options = o.RunOptions(stop_time=0.01, step=5e-4, record=("plant.y",),
                           parameters={**scenario.options.parameters, "plant.T": 1e-3})
    with pytest.raises(o.ConfigError, match=r"disagree on the sample time \(.*plant\.T = 0\.001 s.*controller\.T = "
                                            r"0\.0005 s"):
        o.check_system(scenario.system, options)


def test_the_command_line_shows_a_bug_with_its_traceback(monkeypatch):
    """A configuration error is one line; anything else (here a ZeroDivisionError) propagates."""
    from orchestration import cli

    def broken(args):
        return 1 / 0

    parser = cli.build_parser()
    monkeypatch.setattr(cli, "build_parser", lambda: parser)
    parser._subparsers._group_actions[0].choices["validate"].set_defaults(handler=broken)
    with pytest.raises(ZeroDivisionError):
        main(["validate", "x.fmu"])


def test_write_results_without_a_wall_time(native_fmus, tmp_path):
    import json

    scenario = o.read_scenario(EXAMPLE1, tmp_path / "r", native_fmus)
    records = o.simulate(scenario.system, o.RunOptions(stop_time=0.005, step=5e-4, record=scenario.options.record,
                                                       parameters=scenario.options.parameters))
    folder = o.write_results(scenario, records)
    assert json.loads((folder / "metadata.json").read_text())["wall_time_s"] is None


def test_the_readme_python_example_runs(native_fmus, tmp_path):
    """The README's Python quickstart, as printed, against the FMUs built for the tests (results in tmp_path)."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    section = readme[readme.index("## Python"):]
    start = section.index("```python\n") + len("```python\n")
    code = section[start:section.index("\n```", start)]
    code = (code.replace('"orchestration/scenarios/', f'"{ROOT}/orchestration/scenarios/')
            .replace('fmu_dir="fmus"', f'fmu_dir="{native_fmus}"').replace('Path("fmus/', f'Path("{native_fmus}/'))
    printed = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert printed.returncode == 0, printed.stderr
    lines = printed.stdout.splitlines()
    assert lines[0].split()[0] == str(o.read_scenario(EXAMPLE1).options.steps() + 1)
    assert (tmp_path / "results" / "example1_osac_ppc_q300" / "results.csv").is_file()
    last_time, last_error = (float(v) for v in lines[1].split())
    assert last_time == pytest.approx(0.05)  # stopped after step 100 by the callback
    assert abs(last_error) < 0.05  # the step at 20 ms is tracked by 50 ms (Example 1 settles within 30 ms)


def test_the_readme_fmu_example_builds_a_working_fmu(tmp_path):
    """The README's 'Adding an FMU' example, as printed: its check speaks in Python as in the FMU,
    and the FMU it builds is the first-order lag it claims (against the recursion in numpy)."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    section = readme[readme.index("## Adding an FMU"):]
    start = section.index("```python\n") + len("```python\n")
    code = section[start:section.index("\n```", start)]
    printed = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert printed.returncode == 0, printed.stderr
    assert printed.stdout.strip() == "['T: expected T > 0 (s)']"
    lag = o.Component("lag", tmp_path / "fmus" / "FirstOrderLag.fmu", {"a": 0.8})
    inputs = np.zeros(2, dtype=[("time", "f8"), ("lag.u", "f8")])
    inputs["time"], inputs["lag.u"] = [0.0, 0.005], [1.0, -2.0]
    records = o.simulate(o.SystemStructure("lag", (lag,), ()), o.RunOptions(stop_time=0.01, record=("lag.x",)),
                         inputs=inputs)
    x = [0.0]
    for k in range(10):
        x.append(0.8 * x[-1] + 0.2 * (1.0 if k < 5 else -2.0))
    assert_allclose(records["lag.x"], x, rtol=0, atol=1e-15)  # the same arithmetic in C and numpy


def test_ppc_cosim_run_loads_no_casadi(native_fmus, tmp_path):
    """The run command is the engine's: it co-simulates and writes results without CasADi."""
    code = (f"import sys\nfrom orchestration.cli import main\n"
            f"assert main(['run', {str(EXAMPLE1)!r}, '--fmus', {str(native_fmus)!r}, '--out', {str(tmp_path)!r}]) == 0\n"
            "print('casadi' in sys.modules)")
    printed = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert printed.splitlines()[-1] == "False"


def test_an_exception_of_on_step_is_not_a_run_error(native_fmus):
    """A bug in the caller's callback keeps its own type and traceback; the FMUs are released all the same."""
    scenario = o.read_scenario(EXAMPLE1, fmu_dir=native_fmus)

    def broken(done, total):
        raise ZeroDivisionError("the callback's own bug")

    with pytest.raises(ZeroDivisionError, match="the callback's own bug"):
        o.simulate(scenario.system, scenario.options, on_step=broken)
    assert len(o.simulate(scenario.system, scenario.options)) == scenario.options.steps() + 1


@pytest.mark.parametrize("change, message", [
    ({"step": 1e-3, "stop_time": 0.01}, r"step = 0\.001 s is not equal to controller\.T = 0\.0005 s"),
    ({"record": ("plant.y", "plant.y")}, r"record: 'plant\.y' repeats"),
    ({"stop_time": float("nan")}, r"stop_time = nan: expected a finite number"),
    ({"algorithm": "newton"}, r"algorithm = 'newton'"),
    ({"parameters": {"controller.kappa": float("inf")}}, r"'kappa' = inf: expected a finite number"),
])
def test_check_system_refuses_before_any_fmu_is_loaded(native_fmus, change, message):
    import dataclasses

    scenario = o.read_scenario(EXAMPLE1, fmu_dir=native_fmus)
    options = dataclasses.replace(scenario.options, **change)
    if "parameters" in change:
        options = dataclasses.replace(options, parameters={**scenario.options.parameters, **change["parameters"]})
    with pytest.raises(o.ConfigError, match=message):
        o.check_system(scenario.system, options)
