"""What a native FMU is made of: three CasADi functions and a table of variables.

A model is a discrete-time system advanced by one internal step of fixed size
``step_size``::

    x_next = update(x, u, p)     one internal step (inputs held)
    y      = output(x, u, p)     outputs from the current state and inputs
    x0     = initial(p)          state at the end of initialization

A model whose outputs and next state share an expensive part that may fail (an
MPC's QP) gives it as solve stages, evaluated once per state and input::

    s_k    = solve_k(x, u, p)    the shared parts; a failure is the model's to handle
    s      = [s_1, s_2, ...]
    y      = output(x, u, p, s)
    x_next = update(x, u, p, s)

The native wrappers ignore each stage's return code and fill its part of ``s`` with
NaN before calling it, so that a solver that gives up leaves NaN for the model to
detect (CasADi's generated C of a failing QP solver returns an error code, which
would otherwise stop every function that calls it). Independent parts (one QP per
joint) go in stages of their own: a failure leaves NaN in its own part only.

``u`` are the FMU inputs, ``p`` its parameters (Integer parameters are stored
as doubles in ``p``), ``y`` its outputs. Every FMU variable names one slot of
``u``, ``p`` or ``y``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import casadi as ca

CAUSALITIES = ("parameter", "input", "output")
TYPES = ("Real", "Integer")
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\[[0-9]+\])?$")


@dataclass(frozen=True)
class FmuVariable:
    """One FMU variable.

    Attributes
    ----------
    name : str
        FMI structured name, e.g. ``tau_cmd[1]``.
    causality : str
        ``"parameter"``, ``"input"`` or ``"output"``.
    index : int
        Slot in ``p`` (parameter), ``u`` (input) or ``y`` (output).
    description : str
        What it is, for the modelDescription and the documentation.
    unit : str
        SI unit (``""`` for dimensionless).
    start : float
        Start value (parameters and inputs); ignored for outputs.
    type : str
        ``"Real"`` or ``"Integer"`` (Integer only for parameters).
    minimum, maximum : float
        Allowed range of a parameter, checked when leaving initialization (and by
        ``fmi2SetInteger`` for Integers).
    """

    name: str
    causality: str
    index: int
    description: str
    unit: str = ""
    start: float = 0.0
    type: str = "Real"
    minimum: float = -math.inf
    maximum: float = math.inf

    def __post_init__(self) -> None:
        if not _NAME.match(self.name):
            raise ValueError(f"variable name {self.name!r}: expected an identifier, optionally with [index]")
        if self.causality not in CAUSALITIES:
            raise ValueError(f"{self.name}: causality {self.causality!r}, expected one of {CAUSALITIES}")
        if self.type not in TYPES:
            raise ValueError(f"{self.name}: type {self.type!r}, expected one of {TYPES}")
        if self.type == "Integer" and self.causality != "parameter":
            raise ValueError(f"{self.name}: Integer variables must be parameters")
        if not self.description:
            raise ValueError(f"{self.name}: a description is required")
        if self.causality != "output" and not math.isfinite(self.start):
            raise ValueError(f"{self.name}: start = {self.start!r}, expected a finite number")


@dataclass(frozen=True)
class FmuSpec:
    """A native co-simulation FMU to build.

    Attributes
    ----------
    model_name : str
        Model identifier (file and library name), a C identifier.
    description : str
        One-line description.
    update, output, initial : casadi.Function
        ``update(x, u, p) -> x_next``, ``output(x, u, p) -> y``, ``initial(p) -> x``; with
        ``solve``, ``update`` and ``output`` take its result as a fourth argument.
    step_size : float
        Internal step (s); ``fmi2DoStep`` accepts whole multiples of it.
    exact_step : bool
        If True, ``fmi2DoStep`` accepts only h equal to the internal step (``step_size``,
        or the ``step_size_parameter``): a sampled controller.
    feedthrough : bool
        Whether outputs depend directly on inputs; must agree with the structure of
        ``output`` (each output's own input dependencies go into ModelStructure).
    output_variability : str
        ``"continuous"`` (a sampled continuous-time model) or ``"discrete"`` (outputs
        change only at communication points: a discrete-time system).
    variables : tuple of FmuVariable
        Every variable; each slot of u, p and y exactly once.
    documentation : str
        Extra HTML for ``documentation/index.html`` (the timing contract and so on).
    step_size_parameter : str or None
        Name of a Real parameter that sets the internal step at run time (a sampled
        controller's T); ``step_size`` is then its start value.
    parameter_check : casadi.Function or None
        ``check(p) -> violated`` (one entry per condition, nonzero = violated),
        evaluated when leaving initialization, for conditions that span several
        parameters (``rho_0 >= rho_inf``, ``b_1 != 0`` unless ...).
    check_messages : tuple of str
        One message per entry of ``violated``: what is wrong and what is expected.
    solve : tuple of casadi.Function
        The solve stages ``solve_k(x, u, p) -> s_k`` of the module docstring; none by default.
    warning_outputs : tuple of (str, str)
        (output name, message): the FMU logs the message as a warning at every internal
        step at which that output is nonzero (a controller's fallback, for instance).
    """

    model_name: str
    description: str
    update: ca.Function
    output: ca.Function
    initial: ca.Function
    step_size: float
    variables: tuple[FmuVariable, ...]
    exact_step: bool = False
    feedthrough: bool = False
    output_variability: str = "continuous"
    documentation: str = ""
    step_size_parameter: str | None = None
    parameter_check: ca.Function | None = None
    check_messages: tuple[str, ...] = ()
    warning_outputs: tuple[tuple[str, str], ...] = ()
    solve: tuple[ca.Function, ...] = ()

    def __post_init__(self) -> None:
        if not re.match(r"^[A-Za-z_][A-Za-z0-9_]*$", self.model_name):
            raise ValueError(f"model_name {self.model_name!r}: expected a C identifier")
        if not (self.step_size > 0 and math.isfinite(self.step_size)):
            raise ValueError(f"step_size = {self.step_size!r}: expected a positive number (s)")
        if self.output_variability not in ("continuous", "discrete"):
            raise ValueError(f"output_variability {self.output_variability!r}: expected 'continuous' or 'discrete'")
        nx, nu, np_ = self.sizes()[:3]
        if not isinstance(self.solve, tuple):
            raise ValueError(f"{self.model_name}: solve = {self.solve!r}: expected a tuple of casadi.Function")
        solution = [self.solution_size()] if self.solve else []
        for stage in self.solve:
            _check_signature(stage, [nx, nu, np_], [stage.size1_out(0)], "solve")
        _check_signature(self.update, [nx, nu, np_] + solution, [nx], "update")
        _check_signature(self.output, [nx, nu, np_] + solution, [self.output.size1_out(0)], "output")
        _check_signature(self.initial, [np_], [nx], "initial")
        if self.parameter_check is not None:
            _check_signature(self.parameter_check, [np_], [len(self.check_messages)], "parameter_check")
        elif self.check_messages:
            raise ValueError(f"{self.model_name}: check_messages without a parameter_check")
        if self.step_size_parameter is not None:
            match = [v for v in self.variables if v.name == self.step_size_parameter]
            if len(match) != 1 or match[0].causality != "parameter" or match[0].type != "Real":
                raise ValueError(f"{self.model_name}: step_size_parameter {self.step_size_parameter!r} "
                                 "is not a Real parameter of the FMU")
            if match[0].start != self.step_size:
                raise ValueError(f"{self.model_name}: step_size {self.step_size!r} differs from the start "
                                 f"value {match[0].start!r} of {self.step_size_parameter}")
        outputs = {v.name for v in self.variables if v.causality == "output"}
        for name, _ in self.warning_outputs:
            if name not in outputs:
                raise ValueError(f"{self.model_name}: warning output {name!r} is not an output of the FMU")
        depends = any(self.output_dependencies())
        if depends != self.feedthrough:
            raise ValueError(f"{self.model_name}: feedthrough = {self.feedthrough}, but the output function "
                             f"{'depends' if depends else 'does not depend'} on the inputs")
        names = [v.name for v in self.variables]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise ValueError(f"{self.model_name}: duplicate variable names {duplicates}")
        for causality, size in zip(CAUSALITIES, (np_, nu, self.sizes()[3])):
            slots = sorted(v.index for v in self.variables if v.causality == causality)
            if slots != list(range(size)):
                raise ValueError(
                    f"{self.model_name}: the {causality} variables cover slots {slots}, expected 0..{size - 1}"
                )

    def output_dependencies(self) -> list[list[int]]:
        """For each output slot, the input slots it depends on directly (structural, from ``output``
        and, through its result, ``solve``)."""
        output = self.output
        if self.solve:
            symbols = self.solve[0].mx_in()
            output = ca.Function("outputs", symbols, [self.outputs(*symbols)])
        pattern = output.jac_sparsity(0, 1)
        rows, cols = pattern.row(), pattern.get_col()
        deps: list[list[int]] = [[] for _ in range(self.output.size1_out(0))]
        for row, col in zip(rows, cols):
            deps[row].append(col)
        return [sorted(d) for d in deps]

    def checks(self) -> tuple[ca.Function, tuple[str, ...]]:
        """The parameter check and its messages; a check that never fails when none is given."""
        if self.parameter_check is not None:
            return self.parameter_check, self.check_messages
        p = ca.SX.sym("p", self.sizes()[2])
        return ca.Function("no_check", [p], [ca.SX(0.0)]), ("",)

    def warning_slots(self) -> list[tuple[int, str]]:
        """(slot in y, message) of each warning output."""
        slots = {v.name: v.index for v in self.variables if v.causality == "output"}
        return [(slots[name], message) for name, message in self.warning_outputs]

    def solve_stages(self) -> tuple[ca.Function, ...]:
        """The solve stages, or one with an empty result for a model without any."""
        if self.solve:
            return self.solve
        nx, nu, np_ = self.sizes()[:3]
        symbols = [ca.SX.sym(name, n) for name, n in (("x", nx), ("u", nu), ("p", np_))]
        return (ca.Function("no_solve", symbols, [ca.SX(0, 1)]),)

    def solution(self, x, u, p):
        """``s`` at x, u, p (numeric or symbolic): the stages' results one after the other."""
        return ca.vertcat(*[stage(x, u, p) for stage in self.solve])

    def step_size_index(self) -> int:
        """Slot in p of the step-size parameter, or -1 for the fixed ``step_size``."""
        for v in self.variables:
            if v.name == self.step_size_parameter:
                return v.index
        return -1

    def start_values(self, causality: str) -> list[float]:
        """Start values of the parameter or input slots, in slot order."""
        values = [0.0] * self.sizes()[{"parameter": 2, "input": 1}[causality]]
        for v in self.variables:
            if v.causality == causality:
                values[v.index] = v.start
        return values

    def solution_size(self) -> int:
        """Length of ``s``, the stages' results together (0: no solve stage)."""
        return sum(stage.size1_out(0) for stage in self.solve)

    def outputs(self, x, u, p):
        """``y`` at x, u, p (numeric or symbolic), through ``solve`` if there is one."""
        if self.solve:
            return self.output(x, u, p, self.solution(x, u, p))
        return self.output(x, u, p)

    def next_state(self, x, u, p):
        """``x_next`` of one internal step at x, u, p (numeric or symbolic), through ``solve``."""
        if self.solve:
            return self.update(x, u, p, self.solution(x, u, p))
        return self.update(x, u, p)

    def sizes(self) -> tuple[int, int, int, int]:
        """(nx, nu, np, ny)."""
        return (self.update.size1_in(0), self.update.size1_in(1), self.update.size1_in(2),
                self.output.size1_out(0))


def _check_signature(function: ca.Function, inputs: list[int], outputs: list[int], role: str) -> None:
    got_in = [function.size1_in(i) for i in range(function.n_in())]
    got_out = [function.size1_out(i) for i in range(function.n_out())]
    if got_in != inputs or got_out[: len(outputs)] != outputs or len(got_out) != len(outputs):
        raise ValueError(
            f"{role} function {function.name()}: inputs {got_in} and outputs {got_out}, "
            f"expected inputs {inputs} and outputs {outputs}"
        )
