"""``ppc-cosim bench``: microseconds per step of the laws and of the FMUs.

* SISO laws: each law through its CasADi ``Function`` on the Example 1 plant in
  closed loop (so the branches taken are those of a real run).
* MPC-PPC (law 4 of the SISO controller), generated C alone, per control step
  (the QP solve, outputs and update) along a closed loop of Example 2, for N = 5, 10, 20.
* Exoskeleton controller, mode 3 (MPC + FF + PPC), generated C alone, the three
  joints together, along a 10 s Example 3 run, for N = 5, 10, 20, 40.
* Exoskeleton controller, per mode: the law's CasADi ``Function`` from Python,
  the native FMU through fmpy, and its generated C alone, on gait inputs.
* Co-simulation: Example 3 (gait, controller, SEA leg; 10 s at 1 ms) through our
  master and through libcosim (libcosimpy) from the same .ssd, native FMUs and
  pythonfmu twins.
* FMUs, per 1 ms communication step: the CasADi update from Python, the
  native FMU through fmpy (set inputs, doStep, get outputs), the generated C
  alone (a C harness, -O2, timing each internal step, outputs then update:
  median and maximum of one internal step times the internal steps per 1 ms),
  and the pythonfmu twin through fmpy (in a process of its own).

Figures are medians (and maxima) over many single steps, each timed alone.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

from controller_fmu.controller import MpcController, SisoController
from controller_fmu.exo_fmu import exo_fmu_spec
from controller_fmu.exo_laws import SLOT_INDEX, ExoControllerParameters, ExoMode, exo_law_function
from controller_fmu.exo_laws import fmu_parameters as exo_fmu_parameters
from controller_fmu.exo_laws import initial_state, parameter_vector
from controller_fmu.exo_mpc import default_mpc
from controller_fmu.mpc_laws import QP_SOLVERS, MpcParameters, solver_options
from controller_fmu.siso_fmu import FMU_MPC, fmu_parameters, siso_fmu_spec
from controller_fmu.siso_laws import Law
from fmu_builder import SAMPLE_TIME, FmuSpec, build_fmu
from fmu_builder.build import OPTIMIZATION_FLAGS
from fmu_builder.codegen import RUNTIME_FILES, model_guid, model_source_name
from fmu_builder.errors import BuildError
from fmu_builder.python_build import build_python_fmu, call_in_fresh_process
from plant_fmu.arx import ArxPlant
from plant_fmu.gait_reference import GaitParameters, evaluate

from ..fmu_catalog import NATIVE_FMUS, PYTHON_FMUS
from .closed_loop import simulate_siso
from .exo_example import DURATION, simulate_exo
from .plant_cost import plant_cost_lines
from .examples import EXAMPLE2_NOMINAL, FUNNEL, PLANT, SINE_VARIANT_HZ, T, law_parameters, sine_reference

COMMUNICATION_STEP = SAMPLE_TIME  #: s

#: The C harness that times one internal step of a model's generated C (compiled against its sources).
STEP_BENCH = Path(__file__).with_name("step_bench.c")


class BenchBuilds:
    """The FMUs and twins one bench run times, each spec built once (by its GUID) under ``root``."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self._made: dict[tuple[str, str], Path] = {}

    def _build(self, kind: str, spec: FmuSpec) -> Path:
        guid = model_guid(spec)  # serializes every Function of the spec: computed once per call
        if (kind, guid) not in self._made:
            folder = self.root / guid.strip("{}")
            self._made[kind, guid] = (build_fmu(spec, folder / "fmus", folder / "build") if kind == "native"
                                      else build_python_fmu(spec, folder / "pythonfmu", folder / "twin"))
        return self._made[kind, guid]

    def native(self, spec: FmuSpec) -> Path:
        """The native FMU of ``spec``; its sources are in ``build_dir_of(fmu)``."""
        return self._build("native", spec)

    def twin(self, spec: FmuSpec) -> Path:
        """The pythonfmu twin of ``spec``."""
        return self._build("twin", spec)


def build_dir_of(native: Path) -> Path:
    """The build folder (``<model>/sources``, ...) of a native FMU from :meth:`BenchBuilds.native`."""
    return native.parents[1] / "build"


class StepTiming(NamedTuple):
    """One internal step of generated C over a run: median, maximum and 99.9th percentile (ns), the most
    iterations one of its QP solves took, the cost of the step against its iterations (:func:`iteration_cost`;
    both None for a model without the QP solver), and the floor: (99.9th percentile, maximum) over the samples
    of each sample's least time in its replays (:func:`replay_floor`; None without two passes over given inputs)."""

    median: float
    maximum: float
    p999: float
    iterations: int | None
    cost: tuple[float, float] | None
    floor: tuple[float, float] | None = None


def replay_floor(times_ns: np.ndarray, samples: int) -> tuple[float, float] | None:
    """(99.9th percentile, maximum) over ``samples`` samples of each one's least time: ``times_ns`` are steps that
    replay the samples in turn, each pass from the initial state (the same work), so the least of a sample's passes
    leaves out what preempted the others. None with fewer than two passes."""
    if samples < 1 or len(times_ns) < 2 * samples:
        return None
    least = np.full(samples, np.inf)
    np.minimum.at(least, np.arange(len(times_ns)) % samples, times_ns)
    ordered = np.sort(least)
    return float(ordered[int(0.999 * (samples - 1))]), float(ordered[-1])


def iteration_cost(times_ns: np.ndarray, iterations: np.ndarray) -> tuple[float, float] | None:
    """(fixed ns, ns per iteration) of a step, fitted (least squares) to the median time of the steps at each
    iteration count that at least 20 steps had: medians, so that preemption does not count. None if fewer than
    two counts qualify."""
    counts = [k for k in np.unique(iterations) if np.sum(iterations == k) >= 20]
    if len(counts) < 2:
        return None
    medians = [float(np.median(times_ns[iterations == k])) for k in counts]
    per_iteration, fixed = np.polyfit(np.array(counts, dtype=float), medians, 1)
    return float(fixed), float(per_iteration)


def time_generated_step(build_dir: Path, model_name: str, steps: int = 20000,
                        parameters: dict[int, float] | None = None,
                        inputs: np.ndarray | None = None) -> StepTiming:
    """The :class:`StepTiming` of one internal step of the generated C: the
    runtime's outputs (the solve stages and output), then its update.

    Compiles ``step_bench.c`` (beside this module) against the sources left in ``build_dir`` by
    :func:`fmu_builder.build.build_fmu` (its OPTIMIZATION_FLAGS, as the FMU) and runs it for ``steps`` internal steps,
    with the start values of the parameters except ``parameters`` (slot in p -> value),
    and the start values of the inputs or, sample by sample and cyclically, the rows of
    ``inputs`` (one row of nu values per sample).
    """
    sources = Path(build_dir) / model_name / "sources"
    harness = Path(build_dir) / model_name / "step_bench"
    model_source = sources / model_source_name(model_name)
    # Compiled once per build (a rebuild of the FMU clears its folder, and the harness with it).
    solver = sorted(sources.glob("daqp_*.c"))  # the QP solver's C, if the model has one
    if not harness.exists():
        compiler = os.environ.get("CC", "cc")
        command = [compiler, *OPTIMIZATION_FLAGS, "-std=c99", "-D_POSIX_C_SOURCE=199309L", "-Wno-unused-function",
                   *(["-DPPC_HAS_DAQP"] if solver else []), f"-I{sources}", "-o", str(harness), str(model_source),
                   str(sources / RUNTIME_FILES[0].name), *map(str, solver), str(STEP_BENCH), "-lm"]
        result = subprocess.run(command, capture_output=True, text=True, check=False)
        if result.returncode != 0:
            raise BuildError(f"compiling the step harness of {model_name} failed:\n{result.stderr}")
    overrides = [str(item) for slot, value in (parameters or {}).items() for item in (slot, repr(float(value)))]
    input_file = "-"
    if inputs is not None:
        input_file = str(Path(build_dir) / model_name / "step_bench_inputs.txt")
        np.savetxt(input_file, np.atleast_2d(inputs), fmt="%.17g")
    pinned = ["taskset", "-c", "0"] if shutil.which("taskset") else []  # one core: no migration mid-run
    step_log = Path(build_dir) / model_name / "step_bench_log.txt"
    # Each step's time (and iterations) for the floor over replayed inputs and the cost of an iteration.
    logging = solver or inputs is not None
    environment = {**os.environ, "PPC_STEP_LOG": str(step_log)} if logging else None
    run = subprocess.run([*pinned, str(harness), str(steps), input_file, *overrides], capture_output=True, text=True,
                         check=False, env=environment)
    if run.returncode != 0:
        raise RuntimeError(f"the step harness of {model_name} failed (exit status {run.returncode}): {run.stderr}")
    fields = run.stdout.split()
    logged = np.loadtxt(step_log, ndmin=2) if logging else None
    floor = None if inputs is None else replay_floor(logged[:, 0], len(np.atleast_2d(inputs)))
    if not solver:
        return StepTiming(float(fields[0]), float(fields[1]), float(fields[2]), None, None, floor)
    return StepTiming(float(fields[0]), float(fields[1]), float(fields[2]), int(fields[4]),
                      iteration_cost(logged[:, 0], logged[:, 1].astype(int)), floor)


def time_law_steps(law: Law, n_steps: int = 5000) -> np.ndarray:
    """Wall time (microseconds) of each of ``n_steps`` controller steps in closed loop."""
    params = law_parameters(law, 200.0, FUNNEL, lam=0.2 if law is Law.IMPROVED_OSAC_PPC else 0.0)
    controller = SisoController(PLANT, params)
    plant = ArxPlant(PLANT)
    y_ref = sine_reference(duration=(n_steps + 1) * T, omega=2.0 * np.pi * SINE_VARIANT_HZ)
    times = np.empty(n_steps)
    for k in range(n_steps):
        start = time.perf_counter_ns()
        result = controller.step(plant.y, y_ref[k], y_ref[k + 1])
        times[k] = (time.perf_counter_ns() - start) / 1000.0
        plant.step(result.u)
    return times


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as handle:
            for line in handle:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown cpu"


def time_fmu_steps(fmu: Path, n_steps: int, parameters: dict[str, float] | None = None,
                   inputs: np.ndarray | None = None) -> np.ndarray:
    """Microseconds of each 1 ms step through fmpy: set the inputs, doStep, get the outputs.

    ``parameters`` by FMU name (Integer or Real); ``inputs`` one row per step (all inputs, in
    value-reference order), used cyclically; zeros when None.
    """
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    from ..master import set_start_values

    description = read_model_description(str(fmu))
    input_refs = [v.valueReference for v in description.modelVariables if v.causality == "input"]
    outputs = [v.valueReference for v in description.modelVariables if v.causality == "output"]
    folder = extract(str(fmu))
    slave = FMU2Slave(guid=description.guid, unzipDirectory=folder,
                      modelIdentifier=description.coSimulation.modelIdentifier, instanceName="bench")
    slave.instantiate()
    try:
        slave.setupExperiment(startTime=0.0)
        set_start_values(slave, description, parameters or {})
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        rows = [[0.0] * len(input_refs)] if inputs is None else [list(map(float, row)) for row in inputs]
        times = np.empty(n_steps)
        for k in range(n_steps):
            values = rows[k % len(rows)]
            start = time.perf_counter_ns()
            if input_refs:
                slave.setReal(input_refs, values)
            slave.doStep(k * COMMUNICATION_STEP, COMMUNICATION_STEP)
            slave.getReal(outputs)
            times[k] = (time.perf_counter_ns() - start) / 1000.0
        slave.terminate()
    finally:
        slave.freeInstance()
        shutil.rmtree(folder, ignore_errors=True)
    return times


def time_python_update(spec: FmuSpec, p: np.ndarray, internal_steps: int, n_steps: int) -> np.ndarray:
    """Microseconds of each 1 ms step by calling the spec's CasADi update from Python."""
    x = np.asarray(spec.initial(p)).ravel()
    u = np.zeros(spec.sizes()[1])
    times = np.empty(n_steps)
    for k in range(n_steps):
        start = time.perf_counter_ns()
        for _ in range(internal_steps):
            x = np.asarray(spec.next_state(x, u, p)).ravel()
        times[k] = (time.perf_counter_ns() - start) / 1000.0
    return times


def fmu_bench_lines(n_steps: int, builds: BenchBuilds, with_twins: bool = True) -> list[str]:
    """One row per FMU and way of running it (``with_twins``: the pythonfmu twins too)."""
    lines = [f"FMU step per {COMMUNICATION_STEP * 1e3:g} ms communication step, {n_steps} steps each",
             f"{'model':18s} {'how':22s} {'median_us':>10s} {'max_us':>10s}"]
    for name, make_spec in NATIVE_FMUS.items():
        spec = make_spec()
        starts = np.array(spec.start_values("parameter"))
        parameters = {}
        if spec.exact_step and spec.step_size_parameter is not None:
            # A sampled controller takes one sample per communication step: its T is set to the step.
            parameters[spec.step_size_parameter] = COMMUNICATION_STEP
            starts[spec.step_size_index()] = COMMUNICATION_STEP
        internal = 1 if parameters else round(COMMUNICATION_STEP / spec.step_size)
        rows = [("CasADi from Python", time_python_update(spec, starts, internal, n_steps))]
        native = builds.native(spec)
        rows.append(("native FMU via fmpy", time_fmu_steps(native, n_steps, parameters=parameters)))
        median_ns, max_ns, *_ = time_generated_step(build_dir_of(native), name, 20 * n_steps)
        rows.append(("generated C alone", np.array([median_ns, max_ns]) * internal / 1000.0))
        if with_twins and name in PYTHON_FMUS:
            twin = builds.twin(spec)
            # A process of its own: the pythonfmu runtime loads a model once per process.
            rows.append(("pythonfmu FMU via fmpy", call_in_fresh_process(time_fmu_steps, twin, n_steps,
                                                                         parameters)))
        for how, times in rows:
            median = times[0] if how == "generated C alone" else np.median(times)
            lines.append(f"{name:18s} {how:22s} {median:10.3f} {times.max():10.3f}")
    return lines


def exo_bench_inputs(n: int = 2000) -> np.ndarray:
    """Controller inputs for the benchmark, one row of 18 per sample: the gait reference (from its
    start ramp), a measured link angle 0.5 deg off it and a motor angle 0.2 deg off that, so that every
    branch sees moving values."""
    t = np.arange(n + 1) * COMMUNICATION_STEP
    q, dq, ddq = evaluate(GaitParameters(), t)
    measured = q[:-1] + np.deg2rad(0.5) * np.sin(2 * np.pi * 3.0 * t[:-1, None] + np.arange(3))
    motor = measured + np.deg2rad(0.2) * np.cos(2 * np.pi * 5.0 * t[:-1, None] + np.arange(3))
    return np.hstack([q[:-1], q[1:], dq[1:], ddq[1:], measured, motor])


def exo_bench_lines(n_steps: int, builds: BenchBuilds) -> list[str]:
    """PPCExoController per mode: the law from Python, the native FMU via fmpy, the generated C alone,
    each over ``n_steps`` control steps."""
    inputs = exo_bench_inputs()
    lines = [f"PPCExoController per control step, {n_steps} steps each; "
             "inputs: the gait with a measured angle 0.5 deg off",
             f"{'mode':12s} {'how':22s} {'median_us':>10s} {'max_us':>10s}"]
    law = exo_law_function()
    spec = exo_fmu_spec()
    native = builds.native(spec)
    for mode in (ExoMode.PID, ExoMode.PID_FF, ExoMode.PID_FF_PPC):  # mode 3 has rows of its own
        params = ExoControllerParameters(mode=mode)
        p, x = parameter_vector(params), initial_state(params)
        times = np.empty(n_steps)
        for k in range(n_steps):
            start = time.perf_counter_ns()
            _, x, _ = law(x, inputs[k % len(inputs)], p)
            times[k] = (time.perf_counter_ns() - start) / 1000.0
        rows = [("CasADi from Python", np.median(times), times.max())]
        fmu_times = time_fmu_steps(native, n_steps, {"mode": int(mode)}, inputs)
        rows.append(("native FMU via fmpy", np.median(fmu_times), fmu_times.max()))
        median_ns, max_ns, *_ = time_generated_step(build_dir_of(native), spec.model_name, n_steps,
                                                   {SLOT_INDEX["mode"]: int(mode)}, inputs)
        rows.append(("generated C alone", median_ns / 1000.0, max_ns / 1000.0))
        lines += [f"{mode.name:12s} {how:22s} {median:10.3f} {maximum:10.3f}" for how, median, maximum in rows]
    return lines


def time_spec_in_c(spec: FmuSpec, values: dict[str, float], inputs: np.ndarray,
                   builds: BenchBuilds, steps: int | None = None) -> StepTiming:
    """The :class:`StepTiming` of ``spec``'s generated C, in microseconds, with the parameter ``values`` (by FMU
    name), over ``steps`` steps (default: the rows of ``inputs`` once each; more replay them cyclically)."""
    native = builds.native(spec)
    slots = {v.name: v.index for v in spec.variables if v.causality == "parameter"}
    timing = time_generated_step(build_dir_of(native), spec.model_name, steps or len(inputs),
                                 {slots[name]: value for name, value in values.items()}, inputs)
    cost = None if timing.cost is None else (timing.cost[0] / 1000.0, timing.cost[1] / 1000.0)
    floor = None if timing.floor is None else (timing.floor[0] / 1000.0, timing.floor[1] / 1000.0)
    return StepTiming(timing.median / 1000.0, timing.maximum / 1000.0, timing.p999 / 1000.0, timing.iterations,
                      cost, floor)


def _worst_case_cells(timing: StepTiming, cap: int) -> str:
    """The floor's 99.9th percentile and maximum (:func:`replay_floor`), us per iteration, and the step's time
    predicted at its most iterations and at the cap (fixed + per iteration times the count); n/a where missing."""
    floor = (f"{'n/a':>13s} {'n/a':>11s}" if timing.floor is None
             else f"{timing.floor[0]:13.3f} {timing.floor[1]:11.3f}")
    if timing.cost is None:
        return f"{floor} {'n/a':>9s} {'n/a':>10s} {'n/a':>10s}"
    fixed, per_iteration = timing.cost
    return (f"{floor} {per_iteration:9.3f} {fixed + per_iteration * timing.iterations:10.2f} "
            f"{fixed + per_iteration * cap:10.2f}")


#: Steps each MPC's generated C is timed over (its closed loop's inputs replayed cyclically).
BENCH_MPC_STEPS = 100_000
#: Horizons N timed for MPC-PPC, each with the FMU's control horizon M.
MPC_HORIZONS = (5, 10, 20)
#: The MPC-PPC run timed: Example 2's estimates controlling the true plant, |u| <= 0.3, |du| <= 0.05,
#: w_du = 1e-3 (the bounds active: the QP works), a reference stepping between 0 and 1 every second, 5 s
#: (10 000 samples of Examples 1-2's T = 0.5 ms).
MPC_BENCH_U_MAX, MPC_BENCH_DU_MAX, MPC_BENCH_SECONDS = 0.3, 0.05, 5.0


def qp_solver_lines(seconds: float = MPC_BENCH_SECONDS, random_count: int = 5000) -> list[str]:
    """The MPC's QPs solved by DAQP (the FMUs' solver) and by qrqp (the one it replaced), from Python, against
    quadprog: closed loops of law 4 (the square wave of :func:`mpc_bench_lines`, N = 10 and 20, ``seconds``
    long) and of mode 3 (Example 3, ``seconds``), and ``random_count`` random QPs of each shape (N = 10 and 40,
    M = 3) (:mod:`.qp_corpus`)."""
    from . import qp_corpus

    try:
        import qpsolvers  # noqa: F401  (the reference solver, a test dependency)
    except ImportError:
        return ["QP solvers: not measured here (qpsolvers and quadprog, of the test dependencies, are not installed)"]
    samples = round(seconds / T)
    y_ref = (np.arange(samples + 1) // round(1.0 / T) % 2 == 0).astype(float)
    qps = []
    for horizon in (10, 20):
        mpc = MpcParameters(horizon=horizon, moves=FMU_MPC.moves, weight_increment=1e-3, du_max=MPC_BENCH_DU_MAX)
        qps += qp_corpus.closed_loop_qps(mpc, y_ref, u_max=MPC_BENCH_U_MAX)
    qps += qp_corpus.exo_closed_loop_qps(seconds)
    closed = len(qps)
    qps += qp_corpus.random_qps(random_count, 10, 3, seed=1) + qp_corpus.random_qps(random_count, 40, 3, seed=2)
    # Each solver as the law builds it (mpc_laws.solver_options).
    solvers = {f"{solver}, max_iter {FMU_MPC.max_iter}": (solver, solver_options(solver, FMU_MPC.max_iter))
               for solver in ("qrqp", "daqp")}
    return ([f"QP solvers on {len(qps)} QPs of the MPC (M = {FMU_MPC.moves}): {closed} of closed loops (law 4, "
             f"N = 10 and 20; mode 3's three joints over {seconds:g} s of Example 3), {len(qps) - closed} random; "
             "against quadprog"] + qp_corpus.solver_table(qps, solvers))


def mpc_bench_lines(builds: BenchBuilds, horizons: tuple[int, ...] = MPC_HORIZONS,
                    seconds: float = MPC_BENCH_SECONDS, steps: int = BENCH_MPC_STEPS) -> list[str]:
    """Generated C of law 4 alone, per control step: median, 99.9th percentile and maximum over ``steps`` steps
    replaying a closed loop of ``seconds`` (s), and the most iterations of one QP."""
    samples = round(seconds / T)
    y_ref = (np.arange(samples + 1) // round(1.0 / T) % 2 == 0).astype(float)
    params = dataclasses.replace(law_parameters(Law.OSAC_PPC, 200.0), u_max=MPC_BENCH_U_MAX)
    lines = [f"MPC-PPC (SISO law 4), generated C alone, per control step (solve, outputs, update) over a "
             f"{seconds:g} s closed loop ({samples} samples): Example 2's estimates on the true plant, "
             f"|u| <= {MPC_BENCH_U_MAX:g}, |du| <= {MPC_BENCH_DU_MAX:g}, M = {FMU_MPC.moves}, each solver capped at "
             f"{FMU_MPC.max_iter} iterations (DAQP, the FMUs'; qrqp, the one it replaced); timed over {steps} steps "
             "(the loop's inputs replayed cyclically), pinned to one core where taskset is found; max_iter: the "
             "most iterations of one QP (DAQP's count); floor_p99.9, floor_max: over the samples, each one's least "
             "time in its replays (every pass repeats the loop from the initial state: what preempted one pass is "
             "left out), us; us_iter: the step's time per iteration (a line through the median time at each count), "
             "and the step's time it predicts at max_iter and at the cap",
             f"{'horizon N':10s} {'solver':7s} {'median_us':>10s} {'p99.9_us':>10s} {'max_us':>10s} "
             f"{'qp_fallbacks':>13s} {'max_iter':>9s} {'floor_p99.9':>13s} {'floor_max':>11s} {'us_iter':>9s} "
             f"{'at_max_us':>10s} {'at_cap_us':>10s}"]
    for horizon in horizons:
        for solver in QP_SOLVERS:
            mpc = MpcParameters(horizon=horizon, moves=FMU_MPC.moves, weight_increment=1e-3,
                                du_max=MPC_BENCH_DU_MAX, max_iter=FMU_MPC.max_iter, qp_solver=solver)
            # The controller's inputs of the closed loop, replayed into the C: the same samples, in order.
            record = simulate_siso(MpcController(EXAMPLE2_NOMINAL, params, mpc), ArxPlant(PLANT), y_ref)
            inputs = np.column_stack([record["y_ref"], y_ref[1:len(record["y"]) + 1], record["y"]])
            spec = siso_fmu_spec(MpcParameters(horizon=horizon, moves=FMU_MPC.moves, max_iter=FMU_MPC.max_iter,
                                               qp_solver=solver))
            timing = time_spec_in_c(spec, fmu_parameters(EXAMPLE2_NOMINAL, params, mpc), inputs, builds, steps)
            lines.append(f"{horizon:<10d} {solver:7s} {timing.median:10.3f} {timing.p999:10.3f} "
                         f"{timing.maximum:10.3f} {int(np.sum(record['qp_fallback'])):13d} "
                         f"{'n/a' if timing.iterations is None else timing.iterations:>9} "
                         f"{_worst_case_cells(timing, FMU_MPC.max_iter)}")
    return lines


#: Horizons N timed for the exoskeleton's mode 3 (the three joints together), with its control horizon M.
EXO_MPC_HORIZONS = (5, 10, 20, 40)


def exo_mpc_bench_lines(builds: BenchBuilds, horizons: tuple[int, ...] = EXO_MPC_HORIZONS,
                        seconds: float = DURATION, steps: int = BENCH_MPC_STEPS) -> list[str]:
    """Generated C of mode 3 alone (three joints), per control step: median, 99.9th percentile and
    maximum over ``seconds`` (s) of Example 3 (10 s unless told).

    The inputs are those of the monolithic Example 3 run with Table 2 and the default MPC
    (N = 10 with its terminal cost), replayed sample by sample into each horizon's C: the same gait
    and leg states."""
    params = ExoControllerParameters(mode=ExoMode.MPC_FF_PPC)
    run = simulate_exo(params, seconds)
    q_ref_next, dq_ref_next, ddq_ref_next = evaluate(GaitParameters(), run.t + params.T)
    inputs = np.hstack([run["q_ref"], q_ref_next, dq_ref_next, ddq_ref_next, run["q"], run["theta_m"]])
    tuning = default_mpc()
    lines = [f"PPCExoController mode 3 (MPC + FF + PPC, three joints), generated C alone, per control step "
             f"(solve, outputs, update) over {len(inputs) * params.T:g} s of Example 3 (Table 2; the inputs "
             f"of the N = {tuning.horizon} run), M = {tuning.moves}, each solver capped at {tuning.max_iter} "
             f"iterations; timed over {steps} steps (the inputs replayed cyclically), pinned as above; qp_fallbacks "
             "(all joints) in the closed loop of that N and solver; columns as above",
             f"{'horizon N':10s} {'solver':7s} {'median_us':>10s} {'p99.9_us':>10s} {'max_us':>10s} "
             f"{'qp_fallbacks':>13s} {'max_iter':>9s} {'floor_p99.9':>13s} {'floor_max':>11s} {'us_iter':>9s} "
             f"{'at_max_us':>10s} {'at_cap_us':>10s}"]
    for horizon in horizons:
        for solver in QP_SOLVERS:
            mpc = dataclasses.replace(tuning, horizon=horizon, qp_solver=solver)
            timing = time_spec_in_c(exo_fmu_spec(mpc=mpc), exo_fmu_parameters(params), inputs, builds, steps)
            # In the closed loop of this N and solver (Python, the same law), not the replayed inputs.
            fallbacks = int(simulate_exo(params, seconds, mpc=mpc)["qp_fallback"].sum())
            lines.append(f"{horizon:<10d} {solver:7s} {timing.median:10.3f} {timing.p999:10.3f} "
                         f"{timing.maximum:10.3f} {fallbacks:13d} "
                         f"{'n/a' if timing.iterations is None else timing.iterations:>9} "
                         f"{_worst_case_cells(timing, tuning.max_iter)}")
    return lines


COSIM_SCENARIO = "example3_pid_ff_ppc"  #: the Example 3 system timed by the co-simulation rows
NATIVE_REPEATS = 5  #: runs per engine with the native FMUs (one with the slow pythonfmu twins)


def libcosim_folder(ssd: Path, fmu_dir: Path, work: Path) -> Path:
    """A folder holding the .ssd as ``SystemStructure.ssd`` (what libcosim reads), with absolute FMU
    paths into ``fmu_dir`` (libcosim resolves relative ones from its own folder)."""
    from ..system import read_ssd, rerooted, write_ssd

    folder = work / "libcosim"
    write_ssd(rerooted(read_ssd(ssd), fmu_dir), folder / "SystemStructure.ssd", absolute_sources=True)
    return folder


def time_cosimulation(engine: str, fmu_dir: Path, work: Path) -> tuple[float, float, int]:
    """(load and initialize, run) wall times (s) of the Example 3 scenario through ``engine``
    ("ours" or "libcosim"), and its number of steps.

    Both load, initialize and run the same FMUs from the same .ssd; ours also records the
    scenario's 24 outputs at every step, libcosim records nothing. Our run time is taken
    between the first progress callback and the last, libcosim's around its step call.
    """
    from ..master import simulate
    from .report import SCENARIO_DIR
    from ..scenario import read_scenario

    scenario = read_scenario(SCENARIO_DIR / f"{COSIM_SCENARIO}.toml", work / "results", fmu_dir)
    n = scenario.options.steps()
    start = time.perf_counter()
    if engine == "ours":
        marks = {}

        def progress(done: int, total: int) -> None:
            marks[done] = time.perf_counter()

        simulate(scenario.system, scenario.options, progress)
        # The first callback's steps (CALLBACK_INTERVAL) are counted with the loading; the run's time per step
        # is that of the steps after them.
        first = min(marks)
        return marks[first] - start, (marks[n] - marks[first]) * n / (n - first), n
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level

    log_output_level(CosimLogLevel.ERROR)
    folder = libcosim_folder(scenario.system.path, fmu_dir, work)
    execution = CosimExecution.from_ssp_file(str(folder), step_size=round(scenario.options.step * 1e9))
    execution.step(1)  # initializes
    loaded = time.perf_counter()
    execution.step(n - 1)  # the scenario's mode is the .ssd's (2): nothing to override
    return loaded - start, (time.perf_counter() - loaded) * n / (n - 1), n


def cosim_bench_lines(builds: BenchBuilds, repeats: int = NATIVE_REPEATS, with_twins: bool = True) -> list[str]:
    """Example 3 (10 s, 1 ms) through our master and libcosim, native FMUs (``repeats`` runs each) and,
    ``with_twins``, the pythonfmu twins (one run each)."""
    lines = [f"Co-simulation of {COSIM_SCENARIO} (3 FMUs, 10 s at 1 ms); native: median of {repeats} runs",
             f"{'FMUs':10s} {'master':22s} {'load_s':>8s} {'run_s':>8s} {'us_per_step':>12s} {'x_real_time':>12s}"]
    with tempfile.TemporaryDirectory() as folder:
        work = Path(folder)
        native, twins = work / "fmus", work / "fmus" / "pythonfmu"
        for name in ("GaitReference", "PPCExoController", "SEAExoskeleton"):
            spec = NATIVE_FMUS[name]()
            # The scenario finds its FMUs by name in one folder.
            native.mkdir(parents=True, exist_ok=True)
            shutil.copy2(builds.native(spec), native)
            if with_twins:
                twins.mkdir(parents=True, exist_ok=True)
                shutil.copy2(builds.twin(spec), twins)
        kinds = [("native", native, repeats)] + ([("pythonfmu", twins, 1)] if with_twins else [])
        for label, fmus, runs_per_engine in kinds:
            # Each run in a process of its own: the pythonfmu runtime loads a model once per process.
            # The median of the repeats, for the noise of a shared machine.
            runs = {}
            for engine in ("ours", "libcosim"):
                samples = [call_in_fresh_process(time_cosimulation, engine, fmus, work / label)
                           for _ in range(runs_per_engine)]
                runs[engine] = tuple(float(np.median([sample[j] for sample in samples])) for j in range(2)) + \
                    (samples[0][2],)
            for engine, master in (("ours", "ppc-cosim Gauss-Seidel"), ("libcosim", "libcosim (libcosimpy)")):
                load, run, n = runs[engine]
                lines.append(f"{label:10s} {master:22s} {load:8.3f} {run:8.3f} {run / n * 1e6:12.2f} "
                             f"{n * 1e-3 / run:12.1f}")
            lines.append(f"{label:10s} {'run ratio libcosim/ours':22s} {runs['libcosim'][1] / runs['ours'][1]:8.2f}")
            if label == "native":
                lines += _overhead_lines(builds, runs)
        lines += [""] + end_to_end_lines(native, work / "end_to_end", repeats)
        lines += [""] + sweep_lines(native, work / "sweeps", 4 if repeats == 1 else 48)
    return lines


def sweep_lines(fmu_dir: Path, work: Path, samples: int) -> list[str]:
    """Sweep throughput: ``samples`` Example 3 runs (10 s each, the hip's Kp varied) on a LocalCluster of 1 and
    of 2 workers, started afresh for each. Samples per second over the whole sweep (the cluster's start
    included) and once it runs (between the first and the last row written: (samples - 1) rows in that time);
    the speed-up from the latter; the median time of a sample on its worker against that of its co-simulation."""
    from ..sweep import read_sweep, run_sweep

    scenario = Path(__file__).resolve().parent.parent / "scenarios" / f"{COSIM_SCENARIO}.toml"
    lines = [f"Sweep of {samples} {COSIM_SCENARIO} runs (ppc-cosim sweep, LocalCluster)",
             f"{'workers':8s} {'total_s':>8s} {'all_per_s':>10s} {'running_per_s':>14s} {'speed_up':>9s} "
             f"{'sample_s':>9s} {'cosim_s':>8s} {'sample/cosim':>13s}"]
    rates = {}
    for workers in (1, 2):
        work.mkdir(parents=True, exist_ok=True)
        path = work / f"bench_{workers}.toml"
        path.write_text(f'scenario = "{scenario}"\nmethod = "uniform"\nsamples = {samples}\n'
                        f'output = "{work / f"out_{workers}"}"\n[[parameter]]\nname = "controller.Kp[1]"\n'
                        'low = 250.0\nhigh = 350.0\n', encoding="utf-8")
        written = []
        start = time.perf_counter()
        rows = run_sweep(read_sweep(path, fmu_dir), "local", workers,
                         progress=lambda done, total: written.append(time.perf_counter()), figures=False)
        total = time.perf_counter() - start
        rates[workers] = (len(written) - 1) / (written[-1] - written[0])
        sample, cosim = (float(np.median([row[key] for row in rows])) for key in ("wall_s", "cosim_s"))
        lines.append(f"{workers:<8d} {total:8.2f} {samples / total:10.2f} {rates[workers]:14.2f} "
                     f"{rates[workers] / rates[1]:9.2f} {sample:9.3f} {cosim:8.3f} {sample / cosim:13.2f}")
    return lines


def sea_cost_lines(builds: BenchBuilds) -> list[str]:
    """The SEA plant's substep against the libm calls its model needs (:mod:`.plant_cost`)."""
    spec = NATIVE_FMUS["SEAExoskeleton"]()
    build = build_dir_of(builds.native(spec))
    median_ns = time_generated_step(build, spec.model_name, 20000).median
    return plant_cost_lines(build / spec.model_name / "sources", spec.model_name, median_ns, build / "cost")


def _fmu_c_us_per_step(builds: BenchBuilds, name: str) -> float:
    """The generated C of FMU ``name`` per communication step (us, median), as the FMU table times it."""
    spec = NATIVE_FMUS[name]()
    sampled = spec.exact_step and spec.step_size_parameter is not None
    internal = 1 if sampled else round(COMMUNICATION_STEP / spec.step_size)
    overrides = {spec.step_size_index(): COMMUNICATION_STEP} if sampled else None
    median_ns = time_generated_step(build_dir_of(builds.native(spec)), name, 20000, parameters=overrides).median
    return median_ns * internal / 1000.0


def _overhead_lines(builds: BenchBuilds, runs: dict) -> list[str]:
    """Each master's time per macro step beyond the three FMUs' own generated C (their sum, timed alone)."""
    fmus = sum(_fmu_c_us_per_step(builds, name) for name in ("GaitReference", "PPCExoController", "SEAExoskeleton"))
    lines = [f"{'native':10s} {'FMUs generated C':22s} {'':8s} {'':8s} {fmus:12.2f}"]
    for engine, master in (("ours", "ppc-cosim overhead"), ("libcosim", "libcosim overhead")):
        _, run, n = runs[engine]
        lines.append(f"{'native':10s} {master:22s} {'':8s} {'':8s} {run / n * 1e6 - fmus:12.2f}")
    return lines


def end_to_end_lines(fmu_dir: Path, work: Path, repeats: int) -> list[str]:
    """``ppc-cosim run`` of the Example 3 scenario as a user starts it (a fresh interpreter), with and without
    its figure: the median wall time of ``repeats`` runs and its ratio to the run's own co-simulation time
    (the ``wall_time_s`` of its metadata)."""
    scenario = Path(__file__).resolve().parent.parent / "scenarios" / f"{COSIM_SCENARIO}.toml"
    lines = [f"End-to-end `ppc-cosim run` of {COSIM_SCENARIO} (a new process each; median of {repeats} runs)",
             f"{'figures':10s} {'wall_s':>8s} {'cosim_s':>8s} {'wall/cosim':>11s}"]
    for label, flags in (("with", []), ("without", ["--no-figures"])):
        walls, cosims = [], []
        for k in range(repeats):
            out = work / f"{label}_{k}"
            start = time.perf_counter()
            subprocess.run([sys.executable, "-m", "orchestration.cli", "run", str(scenario), "--out", str(out),
                            "--fmus", str(fmu_dir), *flags], check=True, capture_output=True)
            walls.append(time.perf_counter() - start)
            cosims.append(json.loads((out / "metadata.json").read_text())["wall_time_s"])
        wall, cosim = float(np.median(walls)), float(np.median(cosims))
        lines.append(f"{label:10s} {wall:8.3f} {cosim:8.3f} {wall / cosim:11.1f}")
    return lines


#: The short form (``quick``): one horizon per MPC over a shorter closed loop, the native co-simulation
#: once, no pythonfmu twins (neither timed alone nor co-simulated).
QUICK_MPC_HORIZONS, QUICK_EXO_MPC_HORIZONS, QUICK_MPC_SECONDS, QUICK_MPC_STEPS = (5,), (5,), 0.5, 2000


def run_bench(n_steps: int = 5000, quick: bool = False) -> str:
    """The benchmark table as text (also printed by the CLI); ``quick``: its short form, the same
    tables with fewer rows (:data:`QUICK_MPC_HORIZONS`, ...), for a check that the bench runs."""
    lines = [
        f"SISO law step from Python (CasADi Function call + shell), {n_steps} steps each",
        f"machine: {platform.machine()}, {_cpu_name()}, {os.cpu_count()} cores, Python {platform.python_version()}",
        f"{'law':20s} {'median_us':>10s} {'p90_us':>10s} {'max_us':>10s}",
    ]
    for law in Law:
        times = time_law_steps(law, n_steps)
        lines.append(f"{law.name:20s} {np.median(times):10.2f} {np.percentile(times, 90):10.2f} {times.max():10.2f}")
    with tempfile.TemporaryDirectory() as folder:
        builds = BenchBuilds(Path(folder))
        lines.append("")
        lines += exo_bench_lines(20 * n_steps, builds)  # 100 000 steps at the default 5000
        lines.append("")
        lines += (mpc_bench_lines(builds, QUICK_MPC_HORIZONS, QUICK_MPC_SECONDS, QUICK_MPC_STEPS) if quick
                  else mpc_bench_lines(builds))
        lines.append("")
        lines += qp_solver_lines(QUICK_MPC_SECONDS, 200) if quick else qp_solver_lines()
        lines.append("")
        lines += (exo_mpc_bench_lines(builds, QUICK_EXO_MPC_HORIZONS, QUICK_MPC_SECONDS, QUICK_MPC_STEPS) if quick
                  else exo_mpc_bench_lines(builds))
        lines.append("")
        lines += fmu_bench_lines(n_steps, builds, with_twins=not quick)
        lines.append("")
        lines += sea_cost_lines(builds)
        lines.append("")
        lines += cosim_bench_lines(builds, 1, with_twins=False) if quick else cosim_bench_lines(builds)
    return "\n".join(lines)
