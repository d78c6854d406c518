"""Mutation testing of the laws, the plant and the master against the fast tier of the tests.

A mutant is one small change of one target module (an operator, a comparison, a constant,
``fmin`` for ``fmax``): if the module's tests still pass, the change *survives* and names
something no test checks. Two kinds are run:

- the **known bugs** of :data:`KNOWN_BUGS`, realistic mistakes written by hand (each must be
  caught; the report lists every test that catches it);
- a seeded sample of **generated mutants** per target module (:data:`TARGETS`), from every
  site of the operators in :class:`_Sites`.

Mutants run in copies of the project (git's files only; one per job, each mutant applied and
then undone), ahead of any installed copy on ``sys.path``, against the target's test files
(``-x`` for a generated mutant). Usage::

    python tests/mutate.py                  # known bugs + 12 generated mutants per module
    python tests/mutate.py --sample 0       # the known bugs only
    python tests/mutate.py --sample all     # every generated mutant (hours)
    python tests/mutate.py --module plant_fmu/sea_model.py --sample 30 --seed 2

It prints one line per mutant and the score (killed / run); survivors are listed with their
line and change, for a person to judge (an equivalent mutant cannot be killed).
"""

from __future__ import annotations

import argparse
import ast
import concurrent.futures
import dataclasses
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import zlib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: Target module -> the test files that verify it (the fast tier; the master's build the FMUs once per run).
TARGETS: dict[str, tuple[str, ...]] = {
    "controller_fmu/funnel.py": ("tests/test_siso_laws.py", "tests/test_exo_controller.py", "tests/test_bad_input.py"),
    "controller_fmu/siso_laws.py": ("tests/test_siso_laws.py", "tests/test_bad_input.py"),
    "controller_fmu/mpc_laws.py": ("tests/test_mpc_laws.py", "tests/test_mpc_reference.py"),
    "controller_fmu/exo_laws.py": ("tests/test_exo_controller.py",),
    "controller_fmu/exo_mpc.py": ("tests/test_mpc_reference.py", "tests/test_exo_controller.py"),
    "controller_fmu/cost_to_go.py": ("tests/test_cost_to_go.py",),
    "plant_fmu/arx.py": ("tests/test_siso_laws.py", "tests/test_mpc_laws.py", "tests/test_bad_input.py"),
    "plant_fmu/sea_model.py": ("tests/test_sea_model.py", "tests/test_sea_reference.py"),
    "orchestration/master.py": ("tests/test_orchestration.py", "tests/test_engine_api.py"),
}


@dataclasses.dataclass(frozen=True)
class KnownBug:
    """A realistic mistake: ``old`` (which must occur exactly once in ``path``) becomes ``new``."""

    name: str
    path: str
    old: str
    new: str


#: Realistic bugs (those an audit once seeded into a copy, and more); each must make a test of its module fail.
KNOWN_BUGS: tuple[KnownBug, ...] = (
    KnownBug("plant: RK4 replaced by the (second-order) midpoint rule", "plant_fmu/sea_model.py",
             "x_next = ca.vertcat(z + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4), motor_torque(h))",
             "x_next = ca.vertcat(z + h * k2, motor_torque(h))"),
    KnownBug("plant: linearize returns the continuous-time input matrix", "plant_fmu/sea_model.py",
             "ca.jacobian(x_next, tau_cmd)]", "ca.jacobian(sea_dynamics()(x, tau_cmd, p), tau_cmd)]"),
    KnownBug("plant: the foot's centre of mass on the wrong side of the ankle", "plant_fmu/sea_model.py",
             "ankle + P.c[2] * f3]", "ankle - P.c[2] * f3]"),
    KnownBug("plant: the drive's spring damping dropped", "plant_fmu/sea_model.py",
             "spring_damping = P.D * (dtheta_m - dq)", "spring_damping = 0.0 * P.D * (dtheta_m - dq)"),
    KnownBug("MPC: the sign of the input-weight term flipped", "controller_fmu/mpc_laws.py",
             "+ w_u * ca.mtimes(L.T, u_prev * ones) + g_t)", "- w_u * ca.mtimes(L.T, u_prev * ones) + g_t)"),
    KnownBug("exoskeleton MPC: the terminal cost's pull reversed", "controller_fmu/exo_mpc.py",
             "ca.mtimes(weighted, G_s), ca.mtimes(weighted, offset)])",
             "ca.mtimes(weighted, G_s), -ca.mtimes(weighted, offset)])"),
    KnownBug("cost-to-go: the error counted before the step, e(m), not after it", "controller_fmu/cost_to_go.py",
             "C_e, D_e = A[0, :], B[0]", "C_e, D_e = ca.SX.eye(A.size1())[0, :], 0 * B[0]"),
    KnownBug("MPC: a stale prediction for j >= 2 (the new increment not kept)", "controller_fmu/mpc_laws.py",
             "        dys.append(dy_next)\n", ""),
    KnownBug("MPC: the fallback holds u(k-1) instead of the clipped Eq. 24 increment", "controller_fmu/mpc_laws.py",
             "u_fb = ca.fmin(ca.fmax(u_prev + du_fallback, -u_max), u_max)", "u_fb = u_prev"),
    KnownBug("exoskeleton MPC: the fallback holds the torque instead of taking mode 2's", "controller_fmu/exo_mpc.py",
             'z[0], pieces["tau_pid"][i])', "z[0], tau_1[i])"),
    KnownBug("funnel: the bound factors swapped in the error ratio of Eq. 16", "controller_fmu/funnel.py",
             "    numerator = chi_lower * rho + e\n    denominator = chi_upper * rho - e\n",
             "    numerator = chi_upper * rho + e\n    denominator = chi_lower * rho - e\n"),
    KnownBug("funnel: Eq. 6-7 update each bound factor from the other", "controller_fmu/funnel.py",
             "kappa + (1.0 - kappa) * chi_upper,\n            kappa + (1.0 - kappa) * chi_lower)",
             "kappa + (1.0 - kappa) * chi_lower,\n            kappa + (1.0 - kappa) * chi_upper)"),
    KnownBug("master: a feedthrough component's outputs read before its inputs are set", "orchestration/master.py",
             "for op in c.feed + c.fetch]", "for op in c.fetch + c.feed]"),
)


@dataclasses.dataclass(frozen=True)
class Mutant:
    """One change of ``path``: the known bug's text replacement, or the ``site``-th generated mutation."""

    path: str
    label: str
    line: int
    site: int | None = None
    bug: KnownBug | None = None


# --- generated mutants ---------------------------------------------------------------------------

_BINARY = {ast.Add: ast.Sub, ast.Sub: ast.Add, ast.Mult: ast.Div, ast.Div: ast.Mult, ast.Pow: ast.Mult}
_COMPARE = {ast.Lt: ast.LtE, ast.LtE: ast.Lt, ast.Gt: ast.GtE, ast.GtE: ast.Gt, ast.Eq: ast.NotEq,
            ast.NotEq: ast.Eq}
_BOOL = {ast.And: ast.Or, ast.Or: ast.And}
_CALLS = {"fmin": "fmax", "fmax": "fmin", "sin": "cos", "cos": "sin", "exp": "log"}


class _Sites:
    """The mutable sites of a module, in a fixed order: ``sites(tree)`` lists (node, description, line).

    Left alone: docstrings and other strings, annotations, and what only builds an error
    message (``raise`` statements and f-strings), where a change shows in a text, not a value.
    """

    def __init__(self, tree: ast.AST) -> None:
        self.skip: set[int] = set()
        for node in ast.walk(tree):
            if isinstance(node, (ast.Raise, ast.JoinedStr)):
                self.skip.update(id(n) for n in ast.walk(node))
            for annotation in _annotations(node):
                self.skip.update(id(n) for n in ast.walk(annotation))
        self.tree = tree

    def sites(self) -> list[tuple[ast.AST, str]]:
        found = []
        for node in ast.walk(self.tree):
            if id(node) in self.skip:
                continue
            description = _describe(node)
            if description:
                found.append((node, description))
        return found


def _annotations(node: ast.AST) -> list[ast.AST]:
    if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
        args = node.args.posonlyargs + node.args.args + node.args.kwonlyargs + [node.args.vararg, node.args.kwarg]
        return [a.annotation for a in args if a is not None and a.annotation is not None] + \
            ([node.returns] if node.returns is not None else [])
    if isinstance(node, ast.AnnAssign):
        return [node.annotation]
    return []


def _describe(node: ast.AST) -> str | None:
    """What mutating ``node`` does, or None if it is no site."""
    if isinstance(node, ast.BinOp) and type(node.op) in _BINARY:
        return f"{type(node.op).__name__} -> {_BINARY[type(node.op)].__name__}"
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
        return "unary minus dropped"
    if isinstance(node, ast.Compare) and len(node.ops) == 1 and type(node.ops[0]) in _COMPARE:
        return f"{type(node.ops[0]).__name__} -> {_COMPARE[type(node.ops[0])].__name__}"
    if isinstance(node, ast.BoolOp) and type(node.op) in _BOOL:
        return f"{type(node.op).__name__} -> {_BOOL[type(node.op)].__name__}"
    if isinstance(node, ast.Constant) and type(node.value) in (int, float):
        return f"constant {node.value!r} -> {_changed_constant(node.value)!r}"
    if isinstance(node, ast.Attribute) and node.attr in _CALLS:
        return f"{node.attr} -> {_CALLS[node.attr]}"
    return None


def _changed_constant(value: int | float) -> int | float:
    if isinstance(value, int):
        return value + 1
    return 2.0 * value if value != 0 else 1.0


def _mutate(node: ast.AST) -> ast.AST | None:
    """Change ``node`` in place; return a replacement node where the change is one (a dropped minus)."""
    if isinstance(node, ast.BinOp):
        node.op = _BINARY[type(node.op)]()
    elif isinstance(node, ast.UnaryOp):
        return node.operand
    elif isinstance(node, ast.Compare):
        node.ops = [_COMPARE[type(node.ops[0])]()]
    elif isinstance(node, ast.BoolOp):
        node.op = _BOOL[type(node.op)]()
    elif isinstance(node, ast.Constant):
        node.value = _changed_constant(node.value)
    elif isinstance(node, ast.Attribute):
        node.attr = _CALLS[node.attr]
    return None


class _Replace(ast.NodeTransformer):
    def __init__(self, target: ast.AST, replacement: ast.AST) -> None:
        self.target, self.replacement = target, replacement

    def generic_visit(self, node: ast.AST) -> ast.AST:
        return self.replacement if node is self.target else super().generic_visit(node)


def generated_mutants(path: str) -> list[Mutant]:
    """Every generated mutant of ``path`` (relative to the project root)."""
    tree = ast.parse((ROOT / path).read_text())
    return [Mutant(path, description, getattr(node, "lineno", 0), site=index)
            for index, (node, description) in enumerate(_Sites(tree).sites())]


def _check_once(bug: KnownBug, source: str) -> None:
    if source.count(bug.old) != 1:
        raise ValueError(f"known bug {bug.name!r}: its text occurs {source.count(bug.old)} times in {bug.path}, "
                         f"expected once (update KNOWN_BUGS)")


def mutated_source(root: Path, mutant: Mutant) -> str:
    """The text of ``mutant.path`` under ``root`` with the mutant applied."""
    source = (root / mutant.path).read_text()
    if mutant.bug is not None:
        _check_once(mutant.bug, source)
        return source.replace(mutant.bug.old, mutant.bug.new)
    tree = ast.parse(source)
    node, _ = _Sites(tree).sites()[mutant.site]
    replacement = _mutate(node)
    if replacement is not None:
        tree = _Replace(node, replacement).visit(tree)
    return ast.unparse(tree)


def known_bug_mutants() -> list[Mutant]:
    """The known bugs as mutants; raises ValueError at once if one's text is not in its module exactly once."""
    mutants = []
    for bug in KNOWN_BUGS:
        source = (ROOT / bug.path).read_text()
        _check_once(bug, source)
        line = source.split(bug.old)[0].count("\n") + 1
        mutants.append(Mutant(bug.path, bug.name, line, bug=bug))
    return mutants


# --- running -------------------------------------------------------------------------------------

@dataclasses.dataclass
class Outcome:
    """``killed``: True if a test failed (or the tests timed out), False if all passed, None if the run
    said nothing of the mutant (pytest stopped for another reason)."""

    mutant: Mutant
    killed: bool | None
    reason: str
    seconds: float


def _project_copy(into: Path) -> Path:
    """git's files of the project, copied under ``into`` (no build folders, no environment)."""
    files = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, check=True, capture_output=True).stdout
    for name in filter(None, files.decode().split("\0")):
        source = ROOT / name
        if source.is_file():
            target = into / name
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, target)
    return into


_HEADER = re.compile(r"^_{3,} (?P<test>\S+) _{3,}$")


def _failures(output: str) -> list[str]:
    """One line per failed test: its id, then the first line of its assertion message that says something
    (the ``err_msg`` of an ``assert_allclose``, not its "Not equal to tolerance" line)."""
    reasons, test = {}, None
    for line in output.splitlines():
        header = _HEADER.match(line)
        if header:
            test = header["test"]
        elif test and test not in reasons and line.startswith("E ") and (text := line[1:].strip()) and \
                text not in ("AssertionError:", "AssertionError") and not text.startswith("Not equal to tolerance"):
            reasons[test] = text.removeprefix("AssertionError: ")[:160]
    lines = []
    for line in output.splitlines():
        if line.startswith(("FAILED ", "ERROR ")):
            node = line.split()[1]
            reason = reasons.get(node.split("::")[-1])
            lines.append(f"{node}: {reason}" if reason else line)
    return lines


def _environment(copy: Path) -> dict[str, str]:
    """The copy's modules ahead of any installed ones; wide lines, so that the summary keeps each message."""
    return dict(os.environ, PYTHONPATH=str(copy), PYTHONDONTWRITEBYTECODE="1", COLUMNS="400")


def run_mutant(copy: Path, mutant: Mutant, timeout: float) -> Outcome:
    """Apply ``mutant`` to ``copy``, run its target's tests, restore.

    A generated mutant stops at the first failure; a known bug runs every test, so that the
    report lists each test that catches it.
    """
    original = (ROOT / mutant.path).read_text()
    target = copy / mutant.path
    start = time.perf_counter()
    try:
        target.write_text(mutated_source(ROOT, mutant))
        env = _environment(copy)
        command = [sys.executable, "-m", "pytest", "-q", "-rfE", "-p", "no:cacheprovider", "-m", "not slow",
                   *([] if mutant.bug else ["-x"]), *TARGETS[mutant.path]]
        # A session of its own, so that a timeout also stops what the tests started (compilers, interpreters).
        process = subprocess.Popen(command, cwd=copy, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                   text=True, start_new_session=True)
        try:
            output, _ = process.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.communicate()
            return Outcome(mutant, True, f"timeout after {timeout:.0f} s", time.perf_counter() - start)
        seconds = time.perf_counter() - start
        if process.returncode == 0:
            return Outcome(mutant, False, "every test passed", seconds)
        # pytest's 1 is "tests failed"; 2 with failures listed is a module that no longer imports or collects.
        failures = _failures(output)
        if process.returncode in (1, 2) and failures:
            return Outcome(mutant, True, "\n    ".join(failures), seconds)
        tail = " | ".join(output.strip().splitlines()[-3:])
        return Outcome(mutant, None, f"pytest exit code {process.returncode} and no failed test: {tail}", seconds)
    finally:
        target.write_text(original)


def _baseline_seconds(copy: Path, paths: set[str]) -> dict[str, float]:
    """Each target's tests on the unchanged code: they must pass (else no mutant means anything)."""
    seconds = {}
    for path in sorted(paths):
        start = time.perf_counter()
        done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-m", "not slow",
                               *TARGETS[path]], cwd=copy, env=_environment(copy), capture_output=True, text=True)
        if done.returncode != 0:
            raise SystemExit(f"the tests of {path} fail on the unchanged code:\n{done.stdout[-2000:]}")
        seconds[path] = time.perf_counter() - start
    return seconds


def choose(mutants: list[Mutant], sample: int | None, seed: int) -> list[Mutant]:
    """``sample`` of one module's ``mutants`` (all for None), drawn from ``seed`` and the module's path: the
    same mutants whichever other modules run."""
    if sample is None or sample >= len(mutants):
        return mutants
    generator = random.Random(seed + zlib.crc32(mutants[0].path.encode()))
    return sorted(generator.sample(mutants, sample), key=lambda m: m.site)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sample", default="12",
                        help="generated mutants per module: a number, 0 for none, 'all' for every one (default 12)")
    parser.add_argument("--seed", type=int, default=1, help="seed of the sample (default 1)")
    parser.add_argument("--module", action="append", choices=sorted(TARGETS),
                        help="a target module (repeatable; default every one)")
    parser.add_argument("--jobs", type=int, default=max(1, min(2, os.cpu_count() or 1)),
                        help="mutants run at once, each in its own copy (default: up to 2)")
    args = parser.parse_args(argv)
    if args.sample != "all" and not args.sample.isdigit():
        parser.error(f"--sample {args.sample!r}: expected a whole number or 'all'")
    sample = None if args.sample == "all" else int(args.sample)
    modules = args.module or sorted(TARGETS)
    mutants = [m for m in known_bug_mutants() if m.path in modules]
    for path in modules:
        mutants += choose(generated_mutants(path), sample, args.seed) if sample != 0 else []
    if not mutants:
        print("no mutant to run")
        return 0
    with tempfile.TemporaryDirectory(prefix="mutate-") as scratch:
        copies = [_project_copy(Path(scratch) / f"copy{j}") for j in range(max(1, args.jobs))]
        baseline = _baseline_seconds(copies[0], {m.path for m in mutants})
        print("tests on the unchanged code: " + ", ".join(f"{p} {s:.0f} s" for p, s in baseline.items()))
        free = list(copies)
        outcomes: list[Outcome] = []

        def work(mutant: Mutant) -> Outcome:
            copy = free.pop()
            try:
                # A mutant that makes the tests loop: ten times the unchanged run, at least a minute.
                return run_mutant(copy, mutant, timeout=max(60.0, 10 * baseline[mutant.path]))
            finally:
                free.append(copy)

        with concurrent.futures.ThreadPoolExecutor(len(copies)) as pool:
            for outcome in pool.map(work, mutants):
                outcomes.append(outcome)
                m = outcome.mutant
                kind = "bug" if m.bug else "gen"
                verdict = {True: "killed ", False: "SURVIVED", None: "NO VERDICT"}[outcome.killed]
                print(f"{verdict} {kind} {m.path}:{m.line} {m.label} ({outcome.seconds:.0f} s): {outcome.reason}",
                      flush=True)
    return report(outcomes)


def report(outcomes: list[Outcome]) -> int:
    bugs = [o for o in outcomes if o.mutant.bug]
    generated = [o for o in outcomes if not o.mutant.bug]
    print()
    if bugs:
        print(f"known bugs caught: {sum(o.killed is True for o in bugs)} of {len(bugs)}")
        for o in bugs:
            print(f"  {o.mutant.label}: {o.reason if o.killed else 'NOT CAUGHT: ' + o.reason}")
    judged = [o for o in generated if o.killed is not None]
    if judged:
        killed = sum(o.killed for o in judged)
        print(f"generated mutants killed: {killed} of {len(judged)} (score {killed / len(judged):.0%})")
        for o in judged:
            if not o.killed:
                print(f"  survivor {o.mutant.path}:{o.mutant.line}: {o.mutant.label}")
    for o in generated:
        if o.killed is None:
            print(f"  no verdict {o.mutant.path}:{o.mutant.line}: {o.mutant.label}: {o.reason}")
    return 0 if all(o.killed is True for o in bugs) else 1


if __name__ == "__main__":
    sys.exit(main())
