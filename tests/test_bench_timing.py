"""The bench's timing of generated C (orchestration/paper/bench.py, step_bench.c): the floor over replays, and
replays that repeat the same steps."""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.testing import assert_allclose

from controller_fmu.controller import MpcController
from controller_fmu.mpc_laws import MpcParameters
from controller_fmu.siso_fmu import FMU_MPC, fmu_parameters, siso_fmu_spec
from controller_fmu.siso_laws import Law
from orchestration.paper.bench import (MPC_BENCH_DU_MAX, MPC_BENCH_U_MAX, BenchBuilds, build_dir_of, replay_floor,
                                       time_generated_step)
from orchestration.paper.closed_loop import simulate_siso
from orchestration.paper.examples import EXAMPLE2_NOMINAL, PLANT, law_parameters
from plant_fmu.arx import ArxPlant


def test_the_floor_leaves_out_what_preempted_one_pass():
    """Three passes over 2000 samples; the second is preempted at 50 samples: the floor is the unpreempted time of
    every sample, whatever pass it came from."""
    rng = np.random.default_rng(0)
    own = rng.uniform(1000.0, 5000.0, 2000)
    passes = np.tile(own, (3, 1)) + rng.uniform(0.0, 50.0, (3, 2000))  # jitter
    passes[1, rng.choice(2000, 50, replace=False)] += 80_000.0
    floor = replay_floor(passes.ravel(), 2000)
    least = np.sort(passes.min(axis=0))
    # Exact: the same order statistics of the same numbers.
    assert_allclose(floor, (least[int(0.999 * 1999)], least[-1]), rtol=0, atol=0)
    assert floor[1] < 5050.0  # no preempted step left
    # A pass that is not whole still counts its samples; fewer than two passes give no floor.
    assert replay_floor(passes.ravel()[:5000], 2000) is not None
    assert replay_floor(passes.ravel()[:3999], 2000) is None


def test_each_pass_of_the_harness_repeats_the_same_steps(tmp_path):
    """Law 4's generated C replays a closed loop's inputs three times: each pass starts from the initial state, so
    its QPs take the same iterations, sample by sample (a pass that went on from the last state would not)."""
    samples = 400
    y_ref = (np.arange(samples + 1) >= 50).astype(float)
    params = dataclasses.replace(law_parameters(Law.OSAC_PPC, 200.0), u_max=MPC_BENCH_U_MAX)
    mpc = MpcParameters(horizon=10, moves=FMU_MPC.moves, weight_increment=1e-3, du_max=MPC_BENCH_DU_MAX)
    record = simulate_siso(MpcController(EXAMPLE2_NOMINAL, params, mpc), ArxPlant(PLANT), y_ref)
    inputs = np.column_stack([record["y_ref"], y_ref[1:len(record["y"]) + 1], record["y"]])
    spec = siso_fmu_spec(MpcParameters(horizon=10, moves=FMU_MPC.moves, max_iter=FMU_MPC.max_iter))
    native = BenchBuilds(tmp_path).native(spec)
    slots = {v.name: v.index for v in spec.variables if v.causality == "parameter"}
    values = {slots[name]: value for name, value in fmu_parameters(EXAMPLE2_NOMINAL, params, mpc).items()}
    timing = time_generated_step(build_dir_of(native), spec.model_name, 3 * len(inputs), values, inputs)
    log = np.loadtxt(build_dir_of(native) / spec.model_name / "step_bench_log.txt", ndmin=2)
    iterations = log[:, 1].reshape(3, len(inputs))
    assert iterations.max() >= 2, "the bounds must make the QPs work"
    assert (iterations[1] == iterations[0]).all() and (iterations[2] == iterations[0]).all()
    assert timing.floor is not None and timing.floor[1] <= timing.maximum
