"""The co-simulation master: equal to the monolithic simulation and to libcosim, strict about its input,
deterministic, and honest about Theorem 1 on the exoskeleton."""

from __future__ import annotations

import dataclasses
import json
import tempfile
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from controller_fmu.exo_laws import ExoControllerParameters, ExoMode
from orchestration.cli import main
from orchestration.system import Connection
from orchestration.paper.exo_example import simulate_exo, write_example3_scenarios
from orchestration.errors import RunError
from orchestration.master import RunOptions, simulate
from orchestration.scenario import read_scenario
from orchestration.system import Component, SystemStructure, read_ssd, rerooted, write_ssd
from plant_fmu.arx import ArxPlant
from plant_fmu.gait_reference import GaitParameters, evaluate


SCENARIOS = Path(__file__).resolve().parents[1] / "orchestration" / "scenarios"
JOINTS = (1, 2, 3)


@pytest.fixture(scope="module")
def fmus(native_fmus):
    return native_fmus


def example3(fmus, name, **kwargs):
    return read_scenario(SCENARIOS / f"{name}.toml", fmu_dir=fmus, **kwargs)


def columns(records, base):
    return np.column_stack([records[f"{base}[{i}]"] for i in JOINTS])


@pytest.mark.parametrize("mode, short, seconds", [(ExoMode.PID, "pid", 2.5), (ExoMode.PID_FF, "pid_ff", 2.5),
                                                   (ExoMode.PID_FF_PPC, "pid_ff_ppc", 2.0),
                                                   (ExoMode.MPC_FF_PPC, "mpc_ff_ppc", 2.5)])
def test_gauss_seidel_equals_the_monolithic_simulation(fmus, mode, short, seconds):
    """Example 3 (Table 2) through the FMUs == the CasADi law and plant step in one Python loop, over the
    gait's start ramp (1.2 s) and a stride (1.2 s) after it: every connection and the order of the calls
    show there; the rest of the 10 s repeats the same steps.

    Mode 2 is compared over its first 2 s: its switching term sign(s) turns a round-off difference
    between compiled C and CasADi's virtual machine into a different switch (first seen at 2.16 s), and
    from then on the two runs are different chattering trajectories of the same law."""
    scenario = example3(fmus, f"example3_{short}")
    options = dataclasses.replace(scenario.options, stop_time=seconds)
    records = simulate(scenario.system, options)
    monolithic = simulate_exo(ExoControllerParameters(mode=mode), duration=seconds)
    n = len(monolithic.t)
    assert len(records) == n + 1  # the co-simulation also records t_N
    # 1e-12 rad: the same expressions in C and in CasADi's virtual machine, over 2000-2500 steps.
    # 1e-10 rad in mode 3: the QP solver's C and CasADi's own may round differently (another compiler), and
    # the loop carries it (no QP rejected in either).
    angles = 1e-10 if mode == ExoMode.MPC_FF_PPC else 1e-12
    assert_allclose(columns(records, "plant.q")[:n], monolithic["q"], rtol=0, atol=angles)
    assert_allclose(columns(records, "controller.e")[:n], monolithic["e"], rtol=0, atol=angles)
    # 1e-9 N m: the hip's Kd = 5e4 N m/rad multiplies the angles' 1e-14 rad round-off differences.
    # 1e-6 N m in mode 3: the MPC's gains on those differences (measured 2e-8 N m over 10 s).
    torques = 1e-6 if mode == ExoMode.MPC_FF_PPC else 1e-9
    assert_allclose(columns(records, "controller.tau")[:n], monolithic["tau"], rtol=0, atol=torques)


def _libcosim_run(ssd: Path, fmus: Path, n: int, outputs: list[tuple[str, str]]):
    """Run the .ssd in libcosim (DNV, via libcosimpy) for n steps of 1 ms; outputs after each step."""
    from fmpy import read_model_description
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    from orchestration.paper.bench import libcosim_folder

    log_output_level(CosimLogLevel.ERROR)
    system = read_ssd(ssd)
    folder = libcosim_folder(ssd, fmus, Path(tempfile.mkdtemp()))
    execution = CosimExecution.from_ssp_file(str(folder), step_size=1_000_000)
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer=observer)
    refs = {}
    for component in system.components:
        refs[component.name] = {v.name: v.valueReference
                                for v in read_model_description(str(fmus / component.source.name)).modelVariables}
    rows = []
    for _ in range(n):
        execution.step(1)
        rows.append([observer.last_real_values(execution.slave_index_from_instance_name(c), [refs[c][v]])[0]
                     for c, v in outputs])
    return np.array(rows)


def test_jacobi_equals_libcosim_on_the_same_ssd(fmus):
    """Our Jacobi master and libcosim's fixed-step algorithm, both reading the shipped .ssd."""
    outputs = [("plant", f"q[{i}]") for i in JOINTS] + [("controller", f"tau[{i}]") for i in JOINTS]
    n = 2000
    engine = _libcosim_run(SCENARIOS / "example3.ssd", fmus, n, outputs)
    system = rerooted(read_ssd(SCENARIOS / "example3.ssd"), fmus)
    records = simulate(system, RunOptions(stop_time=n * 1e-3, algorithm="jacobi",
                                          record=tuple(f"{c}.{v}" for c, v in outputs)))
    ours = np.column_stack([records[f"{c}.{v}"] for c, v in outputs])[1:]
    # 1e-12 of each signal's range: the same binaries in the same order of calls.
    scale = np.maximum(1.0, np.abs(engine).max(axis=0))
    assert_allclose(ours / scale, engine / scale, rtol=0, atol=1e-12)


def test_jacobi_delays_the_controller_by_one_sample(fmus):
    """With the controller's output exchanged only between steps, the plant sees tau one sample late."""
    scenario = example3(fmus, "example3_pid_ff")
    options = dataclasses.replace(scenario.options, stop_time=0.05)
    gs = simulate(scenario.system, options)
    jacobi = simulate(scenario.system, dataclasses.replace(options, algorithm="jacobi"))
    assert not np.allclose(columns(gs, "plant.q"), columns(jacobi, "plant.q"), rtol=0, atol=1e-12)


def test_funnel_fraction_is_measured_from_the_records(fmus, tmp_path):
    """Theorem 1 on the exoskeleton, checked from the recorded data (what the table reports).

    It does not hold in our reconstruction (docs/reproduction.md says why); the test checks that the
    reported fraction is the one the records give, sample by sample."""
    scenario = example3(fmus, "example3_pid_ff_ppc", output=tmp_path / "ppc")
    assert main(["run", str(scenario.path), "--out", str(tmp_path / "ppc"), "--fmus", str(fmus)]) == 0
    metrics = json.loads((tmp_path / "ppc" / "metrics.json").read_text())
    data = np.genfromtxt(tmp_path / "ppc" / "results.csv", delimiter=",", names=True, deletechars="")
    for i, joint in enumerate(("hip", "knee", "ankle"), start=1):
        e, upper, lower = (data[f"controller.{n}[{i}]"] for n in ("e", "bound_upper", "bound_lower"))
        inside = np.mean((e < upper) & (e > lower))
        # Exact: the same comparison on the same numbers (the csv keeps 17 digits).
        assert metrics[joint]["inside_fraction"] == inside


def test_same_scenario_twice_gives_byte_identical_results(fmus, tmp_path):
    scenario = SCENARIOS / "example3_pid_ff_ppc.toml"
    for run in ("a", "b"):
        assert main(["run", str(scenario), "--out", str(tmp_path / run), "--fmus", str(fmus)]) == 0
    assert (tmp_path / "a" / "results.csv").read_bytes() == (tmp_path / "b" / "results.csv").read_bytes()


def test_results_folder_has_every_file(fmus, tmp_path):
    from scipy.io import loadmat

    assert main(["run", str(SCENARIOS / "example3_pid.toml"), "--out", str(tmp_path), "--fmus",
                 str(fmus)]) == 0
    for name in ("results.csv", "results.mat", "metrics.md", "metrics.json", "tracking.png", "metadata.json"):
        assert (tmp_path / name).stat().st_size > 0, name
    mat = loadmat(tmp_path / "results.mat")
    csv = np.genfromtxt(tmp_path / "results.csv", delimiter=",", names=True, deletechars="")
    # Exact: the same doubles through two file formats (17 digits in the csv).
    assert np.array_equal(mat["controller_tau_1_"].ravel(), csv["controller.tau[1]"])
    assert "controller.tau[1]" in [str(n.item() if n.size == 1 else n).strip() for n in mat["names"].ravel()]
    info = json.loads((tmp_path / "metadata.json").read_text())
    assert len(info["fmus"]["plant"]["sha256"]) == 64 and info["versions"]["casadi"] and info["wall_time_s"] > 0


def test_shipped_example3_scenarios_are_what_the_generator_writes(tmp_path):
    """The shipped Example 3 files are those the code writes: Table 2, the gait's first posture, the wiring."""
    for path in write_example3_scenarios(tmp_path):
        assert path.read_text() == (SCENARIOS / path.name).read_text(), path.name
    system = read_ssd(SCENARIOS / "example3.ssd")
    controller, plant = system.component("controller").parameters, system.component("plant").parameters
    assert [controller[f"Kp[{i}]"] for i in JOINTS] == [300.0, 300.0, 400.0]  # Table 2
    assert [controller[f"rho_inf[{i}]"] for i in JOINTS] == [0.05, 0.05, 0.03]
    # 1e-15 rad: the posture written with 17 digits.
    assert_allclose([plant[f"q_0[{i}]"] for i in JOINTS], evaluate(GaitParameters(), 0.0)[0][0], rtol=0, atol=1e-15)
    assert Connection("plant", "theta_m[2]", "controller", "theta_m[2]") in system.connections


def test_ssd_round_trip(tmp_path):
    system = read_ssd(SCENARIOS / "example3.ssd")
    write_ssd(system, tmp_path / "copy.ssd")
    again = read_ssd(tmp_path / "copy.ssd")
    assert again.components == system.components and again.connections == system.connections
    assert (again.start_time, again.stop_time) == (0.0, 10.0)


# --- bad input ----------------------------------------------------------------------------------------


def _system_file(tmp_path, fmus, connections, parameters=None):
    components = (Component("gait", fmus / "GaitReference.fmu"),
                  Component("controller", fmus / "PPCExoController.fmu", parameters or {}),
                  Component("plant", fmus / "SEAExoskeleton.fmu"))
    path = tmp_path / "system.ssd"
    write_ssd(SystemStructure("bad", components, tuple(connections)), path)
    return path


def _scenario_file(tmp_path, ssd, **fields):
    lines = [f'system = "{ssd.name}"', 'record = ["plant.q[1]"]'] + [f"{k} = {v}" for k, v in fields.items()]
    if "stop_time" not in fields:
        lines.append("stop_time = 0.01")
    path = tmp_path / "scenario.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("connection, message", [
    (Connection("gait", "q_ref[1]", "nowhere", "q_ref[1]"), "no component 'nowhere'"),
    (Connection("gait", "no_such[1]", "controller", "q_ref[1]"), "gait has no variable 'no_such[1]'"),
    (Connection("gait", "q_ref[1]", "controller", "rho[1]"), "has causality 'output': expected input"),
    (Connection("controller", "q[1]", "plant", "tau_cmd[1]"), "has causality 'input': expected output"),
    (Connection("gait", "q_ref[1]", "plant", "tau_cmd[1]"), "units 'rad' -> 'N.m'"),
    (Connection("gait", "dq_ref_next[1]", "controller", "q[1]"), "units 'rad/s' -> 'rad'"),
])
def test_bad_connections_give_one_line_naming_the_file(fmus, tmp_path, capsys, connection, message):
    ssd = _system_file(tmp_path, fmus, [connection])
    assert main(["run", str(_scenario_file(tmp_path, ssd)), "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert str(ssd) in err and message in err, err


@pytest.mark.parametrize("fields, message", [
    ({"step": "0.0"}, "step = 0.0: expected step > 0"),
    ({"step": "-0.001"}, "step = -0.001: expected step > 0"),
    ({"stop_time": "0.0105"}, "stop_time = 0.0105: expected start_time + a whole number"),
    ({"algorithm": '"euler"'}, "algorithm = 'euler'"),
    ({"output_folder": '"x"'}, "unknown field 'output_folder'"),
])
def test_bad_scenario_fields_give_one_line_naming_the_file_and_field(fmus, tmp_path, capsys, fields, message):
    ssd = _system_file(tmp_path, fmus, [])
    scenario = _scenario_file(tmp_path, ssd, **fields)
    assert main(["run", str(scenario), "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(scenario) in err and message in err, err


def test_unknown_fmu_and_unknown_parameter_are_named(fmus, tmp_path, capsys):
    ssd = tmp_path / "system.ssd"
    write_ssd(SystemStructure("bad", (Component("plant", tmp_path / "Missing.fmu"),), ()), ssd)
    assert main(["run", str(_scenario_file(tmp_path, ssd)), "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err
    assert "component 'plant': FMU" in err and "Missing.fmu not found" in err, err
    ssd = _system_file(tmp_path, fmus, [], {"kappa[9]": 0.5})
    assert main(["run", str(_scenario_file(tmp_path, ssd)), "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err
    assert "component 'controller': no variable 'kappa[9]' to set" in err, err


def test_an_fmu_error_mid_run_stops_and_keeps_the_results(fmus, tmp_path, capsys):
    """An ARX plant y(k) = 3 y(k-1) overflows: its own fmi2DoStep refuses the non-finite state (fmi2Error)."""
    components = (Component("plant", fmus / "ARXPlant.fmu", {"na": 1, "nb": 1, "a[1]": -3.0, "b[1]": 0.0,
                                                               "y_0": 1.0, "T": 1e-3}),
                  Component("controller", fmus / "PPCSisoController.fmu", {"T": 1e-3}))
    ssd = tmp_path / "overflow.ssd"
    write_ssd(SystemStructure("overflow", components, (Connection("plant", "y", "controller", "y"),)), ssd)
    (tmp_path / "overflow.toml").write_text('system = "overflow.ssd"\nstop_time = 1.0\n'
                                            'record = ["plant.y", "controller.u"]\n')
    assert main(["run", str(tmp_path / "overflow.toml"), "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err
    assert "the run stopped at t = 0.646 s (step 646)" in err and "plant: fmi2DoStep returned status 3" in err, err
    data = np.genfromtxt(tmp_path / "out" / "results.csv", delimiter=",", names=True, deletechars="")
    # 3^k passes the largest double at k = 647: the step from t_646 fails; rows t_0 .. t_646 are kept.
    assert len(data) == 647 and np.all(np.isfinite(data["plant.y"]))
    info = json.loads((tmp_path / "out" / "metadata.json").read_text())
    assert info["error"] and info["samples"] == len(data)


def test_a_failed_run_raises_with_the_rows_so_far(fmus):
    components = (Component("plant", fmus / "ARXPlant.fmu", {"na": 1, "nb": 1, "a[1]": -3.0, "b[1]": 0.0,
                                                               "y_0": 1.0, "T": 1e-3}),
                  Component("controller", fmus / "PPCSisoController.fmu", {"T": 1e-3}))
    system = SystemStructure("overflow", components, (Connection("plant", "y", "controller", "y"),))
    with pytest.raises(RunError) as error:
        simulate(system, RunOptions(stop_time=1.0, record=("plant.y",)))
    rows = error.value.results
    assert len(rows) == 647 and "step 646" in str(error.value)
    # 1e-15: y(k) = 3^k, each step one exact-to-rounding multiplication.
    assert_allclose(rows["plant.y"][:10], 3.0 ** np.arange(10), rtol=1e-15)


@pytest.mark.parametrize("name", ["example1_osac_ppc_q300", "example2_improved_lambda02", "example2_mpc_ppc_n10",
                                  "example1_osac_ppc_q300_delayed", "example2_improved_lambda02_delayed"])
def test_shipped_siso_scenarios_equal_the_python_runs(fmus, name):
    """Examples 1-2 as printed (T = 0.5 ms, the scenario's step) through ARXPlant and PPCSisoController ==
    the monolithic Python run; law 4's QP bounds held. The ``_delayed`` ones (held outputs, input_delay = 1,
    Jacobi) == the Python run with the control one sample late: the FMU's u at t_k is the run's u(k-1)."""
    from controller_fmu.controller import MpcController, SisoController
    from orchestration.paper.closed_loop import simulate_siso
    from orchestration.paper.examples import shipped_scenarios

    run, mpc, _ = shipped_scenarios()[name]
    delay = run.params.input_delay
    scenario = read_scenario(SCENARIOS / f"{name}.toml", fmu_dir=fmus)
    assert scenario.options.step == run.params.T == 5e-4
    assert scenario.options.algorithm == ("jacobi" if delay else "gauss-seidel")
    records = simulate(scenario.system, scenario.options)
    controller = SisoController(run.nominal, run.params) if mpc is None else MpcController(run.nominal, run.params, mpc)
    python = simulate_siso(controller, ArxPlant(run.plant), run.y_ref(), transport_delay=delay)
    assert len(records) == len(python.t)
    # What the FMU shows at t_k: u(k), or with the hold u(k-1) (u(-1) = 0).
    u, tau_e = (np.r_[np.zeros(delay), python[name][:len(python.t) - delay]] for name in ("u", "tau_e"))
    scale = max(1.0, np.abs(python["u"]).max())
    # 1e-12 of the control's range: the same expressions compiled (in fact equal to the last bit); 1e-9 for law 4:
    # our C build of DAQP against CasADi's own DAQP.
    tolerance = 1e-12 if mpc is None else 1e-9
    assert_allclose(records["controller.u"] / scale, u / scale, rtol=0, atol=tolerance)
    assert_allclose(records["plant.y"], python["y"], rtol=0, atol=tolerance * scale)
    # Eq. 13's transformed error (a = 1, b = 2 as printed), an O(1) output: the same expressions compiled.
    assert_allclose(records["controller.tau_e"], tau_e, rtol=0, atol=tolerance)
    if mpc is not None:
        assert_allclose(records["controller.qp_fallback"], python["qp_fallback"], rtol=0, atol=0)
        assert not records["controller.qp_fallback"].any()  # the shipped MPC scenario needs no fallback
        assert np.abs(np.diff(np.r_[0.0, records["controller.u"]])).max() <= mpc.du_max * (1 + 1e-12)


def test_shipped_siso_scenarios_are_what_the_examples_write(tmp_path):
    """The shipped .ssd and .toml of Examples 1-2 are what write_step_scenario makes of the runs today."""
    from orchestration.paper.examples import shipped_scenarios, write_step_scenario

    fmu_dir = SCENARIOS.parents[1] / "fmus"
    for name, (run, mpc, title) in shipped_scenarios().items():
        ssd, toml = write_step_scenario(name, run, title, tmp_path, fmu_dir, mpc)
        # The FMU sources are relative to each file's folder: compared once resolved.
        assert dataclasses.replace(read_ssd(ssd), path=None) == dataclasses.replace(read_ssd(SCENARIOS / ssd.name), path=None), name
        assert toml.read_text() == (SCENARIOS / toml.name).read_text(), name


@pytest.mark.parametrize("line, message", [
    ('tracking = 5', "tracking: expected a list of tables"),
    ('output = 5', "output = 5: expected a string"),
    ('[[tracking]]\nname = "y"\nerror = "plant.q[1]"\ncontrol = "plant.q[1]"\nunit = 5', "unit = 5: expected a string"),
    ('[parameters]\n"controller.nope" = 1', "parameters.controller.nope: no variable 'nope' to set"),
    ('[parameters]\nnodot = 1', "parameters: 'nodot': expected 'component.variable'"),
    ('[parameters]\n"controller.q[1]" = 1.0', "is connected and also given a value"),
    ('[parameters]\n"controller.mode" = 1.5', "'mode' is Integer: expected a whole number"),
])
def test_bad_scenario_values_are_named_with_the_scenario_file(fmus, tmp_path, capsys, line, message):
    ssd = _system_file(tmp_path, fmus, [Connection("plant", "q[1]", "controller", "q[1]")])
    scenario = _scenario_file(tmp_path, ssd)
    scenario.write_text(scenario.read_text().replace('record = ["plant.q[1]"]\n', "") .replace(
        "stop_time = 0.01\n", "") + 'record = ["plant.q[1]"]\nstop_time = 0.01\n' + line + "\n")
    assert main(["run", str(scenario), "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(scenario) in err and message in err, err


def test_a_refused_start_value_is_a_one_line_configuration_error(fmus, tmp_path, capsys):
    ssd = _system_file(tmp_path, fmus, [], {"T": -1.0})
    assert main(["run", str(_scenario_file(tmp_path, ssd)), "--out", str(tmp_path / "out")]) == 1
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert len(err.splitlines()) == 1 and "component 'controller' refused its start values" in err, err
    assert "fmi2Terminate" not in captured.out + captured.err  # an instance in error is only freed
    assert not (tmp_path / "out").exists()  # nothing ran: no results folder


def test_example3_mpc_run_keeps_its_bounds_and_the_funnel(fmus):
    """The shipped mode-3 scenario (Table 2, 10 s): |tau| <= tau_max and |dtau| <= dtau_max at every
    sample, no QP rejected, and the error strictly inside the funnel at every sample of every joint."""
    from controller_fmu.exo_mpc import default_mpc

    scenario = example3(fmus, "example3_mpc_ff_ppc")
    records = simulate(scenario.system, scenario.options)
    tau = columns(records, "controller.tau")[:-1]
    tau_max, rate = np.array(ExoControllerParameters().tau_max), np.array(default_mpc().dtau_max)
    # 1e-12 relative: the applied torque is clipped to the bounds, exact up to one subtraction.
    assert np.all(np.abs(tau) <= tau_max * (1 + 1e-12))
    # The first sample's torque is measured from tau_0 + tau_ff(0) (exo_mpc): its step is not checked here.
    assert np.all(np.abs(np.diff(tau, axis=0)) <= rate * (1 + 1e-12))
    assert not columns(records, "controller.qp_fallback").any()
    assert not columns(records, "controller.outside_funnel")[:-1].any()


def test_the_figure_draws_each_line_from_its_pixel_envelope():
    """A line thinned to its pixel columns keeps, in each column, the samples of its smallest and largest value
    (so a one-sample spike stays drawn), in time order; a short line is kept whole."""
    from orchestration.figures import envelope

    t = np.arange(100_001) * 1e-4
    y = np.sin(2 * np.pi * t)
    y[54_321] = 7.0  # a spike of one sample
    thin_t, thin_y = envelope(t, y, bins=500)
    assert len(thin_t) <= 1000 and np.all(np.diff(thin_t) > 0)
    assert thin_y.max() == 7.0 and thin_y.min() == y.min()
    # Every column's extremes are kept exactly (the same samples, not averages).
    edges = np.linspace(0, len(t), 501).astype(int)
    for start, stop in zip(edges[:-1], edges[1:]):
        kept = thin_y[(thin_t >= t[start]) & (thin_t <= t[stop - 1])]
        assert kept.max() == y[start:stop].max() and kept.min() == y[start:stop].min()
    short_t, short_y = envelope(t[:900], y[:900], bins=500)
    assert np.array_equal(short_t, t[:900]) and np.array_equal(short_y, y[:900])


def _both_loops(monkeypatch, run):
    """``run()`` with the orchestrator's C library (the master's loop, the CSV rows), then without it (both in
    Python); (C result, Python result)."""
    from orchestration import native

    assert native.load() is not None, "the C library could not be built: a C compiler (CC, default cc) is needed"
    in_c = run()
    with monkeypatch.context() as patch:
        patch.setattr(native, "load", lambda: None)
        in_python = run()
    return in_c, in_python


@pytest.mark.plumbing
@pytest.mark.parametrize("name, algorithm, seconds", [("example3_pid_ff_ppc", "gauss-seidel", 1.0),
                                                      ("example3_pid_ff", "jacobi", 1.0),
                                                      ("example1_osac_ppc_q300_delayed", "jacobi", None),
                                                      ("example2_improved_lambda02", "gauss-seidel", None)])
def test_the_loop_in_c_makes_the_same_calls_as_the_loop_in_python(fmus, monkeypatch, name, algorithm, seconds):
    """Bit for bit: the same calls in the same order on the same buffers (a reordered or skipped call, a wrong
    buffer offset or a t_k rounded otherwise in C would show), stopped by a callback or not."""
    scenario = example3(fmus, name)
    options = dataclasses.replace(scenario.options, algorithm=algorithm,
                                  stop_time=seconds if seconds is not None else scenario.options.stop_time)
    in_c, in_python = _both_loops(monkeypatch, lambda: simulate(scenario.system, options))
    assert in_c.dtype == in_python.dtype and in_c.tobytes() == in_python.tobytes()
    stop = lambda done, total: done < 70  # noqa: E731
    in_c, in_python = _both_loops(monkeypatch, lambda: simulate(scenario.system, options, stop, callback_interval=7))
    assert len(in_c) == 71 and in_c.tobytes() == in_python.tobytes()


@pytest.mark.plumbing
def test_the_loop_in_c_fails_where_the_loop_in_python_fails(fmus, monkeypatch):
    """The overflowing ARX plant of the tests above: the same message and the same rows from both loops."""
    components = (Component("plant", fmus / "ARXPlant.fmu", {"na": 1, "nb": 1, "a[1]": -3.0, "b[1]": 0.0,
                                                               "y_0": 1.0, "T": 1e-3}),
                  Component("controller", fmus / "PPCSisoController.fmu", {"T": 1e-3}))
    system = SystemStructure("overflow", components, (Connection("plant", "y", "controller", "y"),))

    def failure():
        with pytest.raises(RunError) as error:
            simulate(system, RunOptions(stop_time=1.0, record=("plant.y", "controller.u")))
        return str(error.value), error.value.results

    (c_message, c_rows), (py_message, py_rows) = _both_loops(monkeypatch, failure)
    assert c_message == py_message and "step 646" in c_message
    assert len(c_rows) == 647 and c_rows.tobytes() == py_rows.tobytes()


def test_without_a_c_compiler_the_loop_is_not_built(monkeypatch, tmp_path):
    from orchestration import native

    monkeypatch.setenv("CC", str(tmp_path / "no-such-compiler"))
    monkeypatch.setenv("PPC_COSIM_CACHE", str(tmp_path / "cache"))
    native.load.cache_clear()
    try:
        assert native.load() is None
    finally:
        monkeypatch.undo()
        native.load.cache_clear()
    assert native.load() is not None


def test_the_csv_rows_in_c_are_the_bytes_of_the_python_formatting(monkeypatch):
    """Doubles of every magnitude, subnormals, signed zeros, infinities and NaNs of both signs: "%.17g" from
    glibc and from Python must agree byte for byte (a wrong precision, a "-nan" or a lost separator would show),
    and each value must read back exactly."""
    from orchestration.results import csv_rows

    rng = np.random.default_rng(7)
    bits = rng.integers(0, 2**63, size=20000, dtype=np.int64)
    bits[::2] |= np.int64(-2**63)  # half of them negative
    table = bits.view(np.float64)
    special = np.array([0.0, -0.0, np.inf, -np.inf, np.nan, -np.nan, 5e-324, -5e-324, 2.2250738585072014e-308,
                        1.7976931348623157e308, 1e16, 1e15, 123456.0, 0.1, 1e-5, 1e-4, 3.0, -1.5])
    table = np.concatenate([table, special, rng.normal(size=1982) * 10.0 ** rng.integers(-30, 30, size=1982)])
    table = table.reshape(-1, 8)
    in_c, in_python = _both_loops(monkeypatch, lambda: csv_rows(table))
    assert in_c == in_python
    back = np.array([[float(v) for v in line.split(",")] for line in in_c.decode().splitlines()])
    finite = np.isfinite(table)
    assert back.shape == table.shape and np.array_equal(back[finite], table[finite])
    assert np.array_equal(np.isnan(back), np.isnan(table))
