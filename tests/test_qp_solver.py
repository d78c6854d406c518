"""The MPC's QP solver chosen by measurement: DAQP, against an independent solver (quadprog, through qpsolvers) on
the QPs of closed loops and on random QPs of the same shapes; our C build of DAQP (sources from the registry at the
version CasADi runs, allocating from a static arena) against CasADi's own DAQP."""

from __future__ import annotations

import ctypes
import math
import subprocess
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from controller_fmu.mpc_laws import MpcParameters, solver_options
from fmu_builder import daqp
from fmu_builder.errors import BuildError
from orchestration.paper import qp_corpus
from orchestration.paper.examples import MPC_RUNS, T, step_reference

OBJECTIVE_TOLERANCE, VIOLATION_TOLERANCE = qp_corpus.OBJECTIVE_TOLERANCE, qp_corpus.VIOLATION_TOLERANCE
DAQP_OPTIONS = solver_options("daqp", MpcParameters().max_iter)  # DAQP as the law builds it


def _square_wave(seconds: float) -> np.ndarray:
    samples = round(seconds / T)
    return (np.arange(samples + 1) // round(1.0 / T) % 2 == 0).astype(float)


def _corpus(closed_loop_seconds: float, random_count: int) -> list[qp_corpus.Qp]:
    """Example 2's MPC-PPC runs of the report (N = 5, 10; its step), the bench's square wave with |u| <= 0.3 and
    |du| <= 0.05 (N = 10, 20), the joints' QPs of Example 3's mode 3 (the shipped scenario's MPC, along the gait),
    and random QPs of the shapes N = 10 (the FMUs') and N = 40, M = 3, two thirds with a terminal cost."""
    qps = qp_corpus.exo_closed_loop_qps(closed_loop_seconds)
    for mpc in MPC_RUNS:
        qps += qp_corpus.closed_loop_qps(mpc, step_reference(), u_max=math.inf)
    for horizon in (10, 20):
        mpc = MpcParameters(horizon=horizon, moves=3, weight_increment=1e-3, du_max=0.05)
        qps += qp_corpus.closed_loop_qps(mpc, _square_wave(closed_loop_seconds), u_max=0.3)
    qps += qp_corpus.random_qps(random_count, 10, 3, seed=1) + qp_corpus.random_qps(random_count, 40, 3, seed=2)
    return qps


def _check_against_reference(qps, solutions) -> None:
    reference = qp_corpus.reference_solutions(qps)
    judged = np.array([qp_corpus.judge(qp, x, x_ref) for qp, x, x_ref in zip(qps, solutions, reference)])
    worst = np.argmax(judged[:, 0]), np.argmax(judged[:, 1])
    assert judged[:, 0].max() <= OBJECTIVE_TOLERANCE, f"QP {worst[0]}: objective gap {judged[worst[0], 0]:.3g}"
    assert judged[:, 1].max() <= VIOLATION_TOLERANCE, f"QP {worst[1]}: violation {judged[worst[1], 1]:.3g}"


@pytest.fixture(scope="module")
def corpus():
    pytest.importorskip("qpsolvers")
    pytest.importorskip("quadprog")
    return _corpus(1.0, 1500)


def test_daqp_solves_every_qp_of_the_corpus_as_quadprog_does(corpus):
    """Every QP (about 9 000: closed loops and random ones) reported solved, at quadprog's objective and within
    its bounds. A solver that stops early, drops a row or misjudges a bound fails it."""
    results = qp_corpus.solve_with_casadi(corpus, "daqp", DAQP_OPTIONS)
    assert all(ok for _, ok in results), f"{sum(not ok for _, ok in results)} QPs not solved"
    _check_against_reference(corpus, [x for x, _ in results])


def test_the_acceptance_test_accepts_every_daqp_solution_of_random_qps():
    """The law's own acceptance test (KKT to 1e-6, bounds, multipliers on active bounds) on DAQP's raw solution of
    2000 random QPs of the MPC FMU's shape: none rejected, so the fallback is left for failures, not for
    solutions. A solver whose multipliers had the wrong sign convention, or a scaling bug, would be rejected."""
    from controller_fmu.mpc_laws import qp_result_function, qp_solve_function

    solve, judge = qp_solve_function(10, 3, 100), qp_result_function(10, 3)
    rejected = [k for k, args in enumerate(qp_corpus.random_qp_inputs(2000, 10, 3, seed=4))
                if float(judge(*args, solve(*args))[1]) != 1.0]
    assert not rejected, f"{len(rejected)} rejected, first {rejected[:5]}"


@pytest.mark.slow
def test_daqp_solves_ten_thousand_closed_loop_and_random_qps_as_quadprog_does():
    pytest.importorskip("qpsolvers")
    pytest.importorskip("quadprog")
    qps = _corpus(5.0, 5000)
    assert len(qps) >= 40000
    results = qp_corpus.solve_with_casadi(qps, "daqp", DAQP_OPTIONS)
    assert all(ok for _, ok in results)
    _check_against_reference(qps, [x for x, _ in results])


def test_the_daqp_sources_are_the_release_casadi_runs():
    """The headers of the fetched release equal those CasADi ships with its daqp plugin, file for file (CasADi adds
    codegen.h, which the release does not have): C and Python run one solver."""
    try:
        prepared = daqp.prepared_sources()
    except BuildError as error:
        pytest.skip(f"DAQP's sources could not be had: {error}")
    bundled = Path(ca.__file__).parent / "include" / "daqp"
    ours = sorted(p.name for p in (prepared / "daqp").glob("*.h"))
    assert ours == sorted(p.name for p in bundled.glob("*.h") if p.name != "codegen.h")
    for name in ours:
        assert (prepared / "daqp" / name).read_bytes() == (bundled / name).read_bytes(), name
    for source in prepared.glob("daqp_*.c"):
        text = source.read_text()
        assert "malloc(" not in text.replace("ppc_daqp_malloc(", "") and " free(" not in text, source.name


def _c_solver(folder: Path, n: int, m: int):
    """CasADi's daqp conic for (n variables, m rows) as generated C, compiled with our DAQP sources and arena;
    (the CasADi function through the compiled library, CasADi's own, the library)."""
    sparsity = {"h": ca.Sparsity.dense(n, n), "a": ca.Sparsity.dense(m, n)}
    solver = ca.conic("qp", "daqp", sparsity, DAQP_OPTIONS)
    symbols = [ca.MX.sym(name, *shape) for name, shape in
               (("h", (n, n)), ("g", (n, 1)), ("a", (m, n)), ("lba", (m, 1)), ("uba", (m, 1)), ("lbx", (n, 1)),
                ("ubx", (n, 1)))]
    result = solver(**dict(zip(("h", "g", "a", "lba", "uba", "lbx", "ubx"), symbols)))
    function = ca.Function("qp_daqp", symbols, [result["x"]])
    generated = folder / "qp_daqp.c"
    generator = ca.CodeGenerator(generated.name, {"with_header": False})
    generator.add(function)
    generator.generate(str(folder) + "/")
    generated.write_text(daqp.localize(generated.read_text()))
    assert daqp.qp_sizes(generated.read_text()) == [(n, m)]
    sources = daqp.add_daqp_sources(folder, generated)
    library = folder / "libqp_daqp.so"
    subprocess.run(["cc", "-O2", "-fno-math-errno", "-fPIC", "-shared", "-std=c99", "-o", str(library),
                    str(generated), *[str(folder / name) for name in sources], "-lm"], check=True, cwd=folder)
    handle = ctypes.CDLL(str(library))
    for name in ("ppc_daqp_arena_peak", "ppc_daqp_arena_blocks"):
        getattr(handle, name).restype = ctypes.c_size_t
    handle.ppc_daqp_max_iterations.restype = ctypes.c_int
    return ca.external("qp_daqp", str(library)), function, handle


@pytest.mark.plumbing
def test_our_c_build_of_daqp_is_casadis_solver_bit_for_bit(corpus, tmp_path):
    """The generated C with our rewritten sources gives CasADi's own DAQP's solution, bit for bit, on the corpus's
    QPs of the MPC's shape; no block of the arena is left in use after a solve, and it never overflowed."""
    try:
        in_c, in_python, library = _c_solver(tmp_path, 3, 2)
    except BuildError as error:
        pytest.skip(f"DAQP's sources could not be had: {error}")
    qps = [qp for qp in corpus if qp.h.shape == (3, 3) and qp.a.shape == (2, 3)]
    assert len(qps) > 4000
    for k, qp in enumerate(qps):
        args = [qp.h, qp.g, qp.a, qp.lba, qp.uba, qp.lbx, qp.ubx]
        c, py = np.array(in_c(*args)).ravel(), np.array(in_python(*args)).ravel()
        assert c.tobytes() == py.tobytes(), f"QP {k}: C {c} against CasADi's {py}"
        assert library.ppc_daqp_arena_blocks() == 0
    assert not library.ppc_daqp_arena_overflowed() and 0 < library.ppc_daqp_arena_peak() <= daqp.arena_bytes(3, 2)
    # Each solve reports its iterations: a 3-variable QP with 5 two-sided constraints takes a few, far below the cap.
    assert 1 <= library.ppc_daqp_max_iterations() <= 20


def test_the_arena_holds_the_largest_siso_qp(tmp_path):
    """M = 50 (the SISO MPC's largest control horizon): 50 variables and 49 rows, in an arena sized by the build's
    bound, solved as quadprog solves them."""
    pytest.importorskip("qpsolvers")
    pytest.importorskip("quadprog")
    try:
        in_c, in_python, library = _c_solver(tmp_path, 50, 49)
    except BuildError as error:
        pytest.skip(f"DAQP's sources could not be had: {error}")
    rng = np.random.default_rng(3)
    for _ in range(20):
        root = rng.normal(size=(50, 50))
        a = np.tril(np.ones((49, 50)), 1)[:, :50]  # running sums, as the law's rows are
        qp = qp_corpus.Qp(root @ root.T + 50 * np.eye(50), rng.normal(size=50) * 10, a, -np.ones(49), np.ones(49),
                          -0.2 * np.ones(50), 0.2 * np.ones(50), np.zeros(50))
        x = np.array(in_c(qp.h, qp.g, qp.a, qp.lba, qp.uba, qp.lbx, qp.ubx)).ravel()
        gap, violation = qp_corpus.judge(qp, x, qp_corpus.reference_solutions([qp])[0])
        assert gap <= OBJECTIVE_TOLERANCE and violation <= VIOLATION_TOLERANCE
    assert not library.ppc_daqp_arena_overflowed() and library.ppc_daqp_arena_blocks() == 0
    # A QP this size needs tens of kB, within the bound the build sizes the arena by.
    assert 40000 < library.ppc_daqp_arena_peak() <= daqp.arena_bytes(50, 49)
