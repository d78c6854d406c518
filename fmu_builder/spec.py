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

A model without a solve stage has ``solve = ()``, and then ``update`` and ``output``
take (x, u, p) only.

``u`` are the FMU inputs, ``p`` its parameters (Integer parameters are stored
as doubles in ``p``), ``y`` its outputs. Every FMU variable names one slot of
``u``, ``p`` or ``y``. Its value reference is its position in ``variables``
(:meth:`FmuSpec.value_reference`): the order of ``variables`` is part of the FMU's
interface.

When leaving initialization the FMU refuses parameters that are not finite, lie
outside their [minimum, maximum] or violate the spec's :class:`ParameterCheck`;
:meth:`FmuSpec.parameter_errors` gives the same verdicts, in the same words, from Python.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import casadi as ca
import numpy as np

CAUSALITIES = ("parameter", "input", "output")
TYPES = ("Real", "Integer")
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\[[0-9]+\])?$")


class Sizes(NamedTuple):
    """Lengths of the model's vectors."""

    nx: int  #: state x
    nu: int  #: inputs u
    np: int  #: parameters p
    ny: int  #: outputs y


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

    def value_error(self, value: float) -> str | None:
        """What the FMU logs for a parameter ``value`` that is not finite or outside [minimum, maximum];
        None for a valid one."""
        return range_error(self.name, value, self.minimum, self.maximum)


def range_error(name: str, value: float, minimum: float, maximum: float) -> str | None:
    """The FMU's message for a parameter ``name = value`` that is not finite or outside [minimum, maximum]
    (the texts of ``fmi2ExitInitializationMode``); None for a valid one."""
    if not math.isfinite(value):
        return f"parameter {name} = {value:g}: expected a finite number"
    if not minimum <= value <= maximum:
        return f"parameter {name} = {value:g} is outside [{minimum:g}, {maximum:g}]"
    return None


@dataclass(frozen=True)
class ParameterCheck:
    """Conditions that span several parameters (``rho_0 >= rho_inf``, ``b_1 != 0`` unless ...), evaluated
    by the FMU when leaving initialization and by the Python classes whose values become its parameters.

    Attributes
    ----------
    function : casadi.Function
        ``check(p) -> violated``: one entry per message, nonzero = violated.
    messages : tuple of str
        One per entry of ``violated``: the parameter, then what is expected (``"T: expected T > 0 (s)"``);
        the FMU logs it as it stands.
    names : tuple of str
        The FMU parameter name of each entry of ``p``, in order.
    """

    function: ca.Function
    messages: tuple[str, ...]
    names: tuple[str, ...]

    def __post_init__(self) -> None:
        _check_signature(self.function, [len(self.names)], [len(self.messages)], "parameter check")

    @classmethod
    def of(cls, name: str, names: Sequence[str], conditions: Sequence[tuple[Callable, str]],
           symbol: type = ca.SX) -> "ParameterCheck":
        """The check of ``conditions``, each ``(violated(P), message)``: ``violated`` takes the parameters by
        name (CasADi ``symbol``: SX, or MX for a condition that calls a function with a loop) and is nonzero
        when the condition fails."""
        p = symbol.sym("p", len(names))
        P = dict(zip(names, ca.vertsplit(p)))
        violated = [condition(P) for condition, _ in conditions]
        return cls(ca.Function(name, [p], [ca.vertcat(*violated)]), tuple(message for _, message in conditions),
                   tuple(names))

    @classmethod
    def combine(cls, name: str, names: Sequence[str], checks: Sequence["ParameterCheck"]) -> "ParameterCheck":
        """One check on the parameters ``names`` made of ``checks``, each reading its own parameters from them."""
        # SX parts stay SX (inlined), so that the check's C stays flat.
        sym = ca.SX if all(check.function.is_a("SXFunction") for check in checks) else ca.MX
        p = sym.sym("p", len(names))
        slot = {n: i for i, n in enumerate(names)}
        violated = [check.function(ca.vertcat(*[p[slot[n]] for n in check.names])) for check in checks]
        return cls(ca.Function(name, [p], [ca.vertcat(*violated)]),
                   tuple(m for check in checks for m in check.messages), tuple(names))

    def errors(self, values: Mapping[str, float]) -> list[str]:
        """The messages of the conditions that ``values`` (by name; every one of ``names``) violate."""
        missing = [n for n in self.names if n not in values]
        if missing:
            raise ValueError(f"{self.function.name()}: no value for {missing}")
        violated = np.asarray(self.function([float(values[n]) for n in self.names])).ravel()
        return [message for flag, message in zip(violated, self.messages) if flag != 0.0]

    def raise_errors(self, values: Mapping[str, float]) -> None:
        """Raise ValueError with the first message of :meth:`errors`, if there is one."""
        for message in self.errors(values):
            raise ValueError(message)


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
    output_variability : str
        ``"continuous"`` (a sampled continuous-time model) or ``"discrete"`` (outputs
        change only at communication points: a discrete-time system).
    variables : tuple of FmuVariable
        Every variable; each slot of u, p and y exactly once; the position is the value reference.
    documentation : str
        Extra HTML for ``documentation/index.html`` (the timing contract and so on).
    step_size_parameter : str or None
        Name of a Real parameter that sets the internal step at run time (a sampled
        controller's T); ``step_size`` is then its start value.
    check : ParameterCheck or None
        The conditions spanning several parameters, on every parameter in slot order.
    solve : tuple of casadi.Function
        The solve stages ``solve_k(x, u, p) -> s_k`` of the module docstring; ``()``: none.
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
    output_variability: str = "continuous"
    documentation: str = ""
    step_size_parameter: str | None = None
    check: ParameterCheck | None = None
    warning_outputs: tuple[tuple[str, str], ...] = ()
    solve: tuple[ca.Function, ...] = ()

    def __post_init__(self) -> None:
        if not re.match(r"^[A-Za-z_][A-Za-z0-9_]*$", self.model_name):
            raise ValueError(f"model_name {self.model_name!r}: expected a C identifier")
        if not (self.step_size > 0 and math.isfinite(self.step_size)):
            raise ValueError(f"step_size = {self.step_size!r}: expected a positive number (s)")
        if self.output_variability not in ("continuous", "discrete"):
            raise ValueError(f"output_variability {self.output_variability!r}: expected 'continuous' or 'discrete'")
        self._check_functions()
        self._check_variables()
        if self.check is not None and self.check.names != self.parameter_names():
            raise ValueError(f"{self.model_name}: the parameter check reads {self.check.names}, expected the "
                             f"parameters in slot order {self.parameter_names()}")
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

    def _check_functions(self) -> None:
        if not isinstance(self.solve, tuple):
            raise ValueError(f"{self.model_name}: solve = {self.solve!r}: expected a tuple of casadi.Function")
        sizes = self.sizes()
        for stage in self.solve:
            _check_signature(stage, [sizes.nx, sizes.nu, sizes.np], [stage.size1_out(0)], "solve")
            if stage.size1_out(0) == 0:
                raise ValueError(f"{self.model_name}: solve stage {stage.name()} has an empty result: "
                                 "expected at least one value (leave the stage out)")
        arguments = [sizes.nx, sizes.nu, sizes.np] + ([self.solution_size()] if self.solve else [])
        _check_signature(self.update, arguments, [sizes.nx], "update")
        _check_signature(self.output, arguments, [sizes.ny], "output")
        _check_signature(self.initial, [sizes.np], [sizes.nx], "initial")

    def _check_variables(self) -> None:
        names = [v.name for v in self.variables]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise ValueError(f"{self.model_name}: duplicate variable names {duplicates}")
        sizes = self.sizes()
        for causality, size in zip(CAUSALITIES, (sizes.np, sizes.nu, sizes.ny)):
            slots = sorted(v.index for v in self.variables if v.causality == causality)
            if slots != list(range(size)):
                raise ValueError(
                    f"{self.model_name}: the {causality} variables cover slots {slots}, expected 0..{size - 1}"
                )

    @property
    def feedthrough(self) -> bool:
        """Whether any output depends directly on an input (from the structure of ``output`` and ``solve``)."""
        return any(self.output_dependencies())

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
        """The parameter check's function and messages; a check that never fails when there is none
        (the C wrappers call one in every model)."""
        if self.check is not None:
            return self.check.function, self.check.messages
        p = ca.SX.sym("p", self.sizes().np)
        return ca.Function("no_check", [p], [ca.SX(0.0)]), ("",)

    def parameter_names(self) -> tuple[str, ...]:
        """The parameters' names in slot order (the order of ``p``)."""
        return tuple(v.name for v in sorted(self.parameters(), key=lambda v: v.index))

    def parameters(self) -> tuple[FmuVariable, ...]:
        """The parameter variables, in value-reference order."""
        return tuple(v for v in self.variables if v.causality == "parameter")

    def parameter_errors(self, values: Mapping[str, float]) -> list[str]:
        """Every reason the FMU would refuse ``values`` (by parameter name; a missing one takes its start
        value) when leaving initialization, in its words: each parameter that is not finite or lies
        outside [minimum, maximum], in value-reference order, then each violated condition of ``check``
        (evaluated only on finite values, as the FMU does)."""
        by_name = {v.name: v for v in self.parameters()}
        unknown = sorted(set(values) - set(by_name))
        if unknown:
            raise ValueError(f"{self.model_name}: no parameters {unknown}")
        full = {name: float(values.get(name, v.start)) for name, v in by_name.items()}
        errors = [e for e in (v.value_error(full[v.name]) for v in by_name.values()) if e is not None]
        if self.check is not None and all(math.isfinite(value) for value in full.values()):
            errors += self.check.errors(full)
        return errors

    def value_reference(self, name: str) -> int:
        """The value reference of the variable ``name``: its position in ``variables``."""
        for vr, v in enumerate(self.variables):
            if v.name == name:
                return vr
        raise ValueError(f"{self.model_name}: no variable {name!r}")

    def warning_slots(self) -> list[tuple[int, str]]:
        """(slot in y, message) of each warning output."""
        slots = {v.name: v.index for v in self.variables if v.causality == "output"}
        return [(slots[name], message) for name, message in self.warning_outputs]

    def solve_stages(self) -> tuple[ca.Function, ...]:
        """The solve stages as the C wrappers table them: ``solve``, or for a model without any one
        stage with an empty result (C has no empty arrays; ``solution_size()`` is 0: the runtime calls it and it writes nothing)."""
        if self.solve:
            return self.solve
        sizes = self.sizes()
        symbols = [ca.SX.sym(name, n) for name, n in (("x", sizes.nx), ("u", sizes.nu), ("p", sizes.np))]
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
        values = [0.0] * {"parameter": self.sizes().np, "input": self.sizes().nu}[causality]
        for v in self.variables:
            if v.causality == causality:
                values[v.index] = v.start
        return values

    def solution_size(self) -> int:
        """Length of ``s``, the stages' results together (0: no solve stage)."""
        return sum(stage.size1_out(0) for stage in self.solve)

    def _arguments(self, x, u, p) -> list:
        """The arguments of ``update`` and ``output``: x, u, p and, with solve stages, their result."""
        return [x, u, p] + ([self.solution(x, u, p)] if self.solve else [])

    def outputs(self, x, u, p):
        """``y`` at x, u, p (numeric or symbolic), through ``solve`` if there is one."""
        return self.output(*self._arguments(x, u, p))

    def next_state(self, x, u, p):
        """``x_next`` of one internal step at x, u, p (numeric or symbolic), through ``solve``."""
        return self.update(*self._arguments(x, u, p))

    def sizes(self) -> Sizes:
        """(nx, nu, np, ny), by name or position."""
        return Sizes(self.update.size1_in(0), self.update.size1_in(1), self.update.size1_in(2),
                     self.output.size1_out(0))


def _check_signature(function: ca.Function, inputs: list[int], outputs: list[int], role: str) -> None:
    got_in = [function.size1_in(i) for i in range(function.n_in())]
    got_out = [function.size1_out(i) for i in range(function.n_out())]
    if got_in != inputs or got_out[: len(outputs)] != outputs or len(got_out) != len(outputs):
        raise ValueError(
            f"{role} function {function.name()}: inputs {got_in} and outputs {got_out}, "
            f"expected inputs {inputs} and outputs {outputs}"
        )


def with_held_outputs(spec: FmuSpec, model_name: str, description: str, initial_output: ca.Function,
                      variables: Sequence[FmuVariable], documentation: str) -> FmuSpec:
    """``spec`` with its outputs computed in each step and held until the next one: no direct feedthrough.

    The state grows by the outputs: ``update`` also stores ``y(x, u, p)`` of the step's inputs, and
    ``output`` reads what the previous step stored, so the outputs of t_k are those of the inputs of
    t_{k-1} under any master, Gauss-Seidel or Jacobi alike. Before the first step they are
    ``initial_output(p)``. ``variables`` and ``documentation`` replace the spec's (the same slots); a
    spec with solve stages is refused (its stages would have to run in the update only).
    """
    if spec.solve or spec.warning_outputs:
        raise ValueError(f"{spec.model_name}: with_held_outputs takes a spec without solve stages or warning "
                         "outputs (held, a warning would be logged a step late)")
    nx, nu, n_p, ny = spec.sizes()
    _check_signature(initial_output, [n_p], [ny], "initial_output")
    sym = ca.SX if spec.update.is_a("SXFunction") else ca.MX
    x, u, p = sym.sym("x", nx + ny), sym.sym("u", nu), sym.sym("p", n_p)
    state, held = x[:nx], x[nx:]
    # The update and the outputs share the model's law: evaluated once (CSE keeps the same operations).
    options = {"cse": True} if sym is ca.SX else {}
    return dataclasses.replace(
        spec, model_name=model_name, description=description, variables=tuple(variables),
        documentation=documentation,
        update=ca.Function(f"{model_name}_update", [x, u, p],
                           [ca.vertcat(spec.update(state, u, p), spec.output(state, u, p))], options),
        output=ca.Function(f"{model_name}_output", [x, u, p], [held]),
        initial=ca.Function(f"{model_name}_initial", [p], [ca.vertcat(spec.initial(p), initial_output(p))]))
