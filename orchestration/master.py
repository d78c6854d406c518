"""A fixed-step co-simulation master over FMI 2.0 co-simulation FMUs, through fmpy.

Algorithms (``h`` the macro step, ``t_k = t_0 + k h`` from the integer k):

* **Gauss-Seidel** (default), the data flow of one sampled control loop: at each t_k the
  components with direct feedthrough (declared in their ModelStructure), in
  dependency order, get their inputs from outputs already known at t_k and give
  their outputs; then the others get their inputs; then every component steps
  from t_k to t_k+1 and those without feedthrough give their outputs for t_k+1.
  A controller with feedthrough thus adds no delay.
* **Jacobi**: at each t_k every component gets its inputs from the outputs read
  after the previous step, then all step. Outputs are exchanged only between
  steps, so a feedthrough controller's output reaches the plant one sample late
  (its output read after a step is computed from the inputs of that step's start).
  This is the algorithm of libcosim's fixed-step master.

Per FMU and step there is one ``fmi2SetReal`` and one ``fmi2GetReal`` call; value
references and buffers are prepared once, and the loop that makes the calls runs in C where it can
be compiled (:mod:`orchestration.native`), else in Python, with the same results. Every
instance is terminated and freed, also when a call fails; a failed call ends the run with :class:`RunError`, which
carries the samples recorded up to then. Connections must join an output to an
input of the same type (Real) and unit; every name must exist. A value given for an
unconnected input (in the .ssd's parameter bindings or the scenario) is set before
initialization and held for the run: a constant reference, for example. An unconnected
input may instead follow an array over time (``inputs`` of :func:`simulate`): at each t_k it
takes the value of the last row at or before t_k and holds it over the step.

Every component with a Real parameter named ``T`` (a sampled controller, a discrete plant,
a reference that previews one sample) must agree on its value: a controller sampled at one
rate and a plant discretized at another is refused before any FMU is loaded.
"""

from __future__ import annotations

import ctypes
import math
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, NamedTuple, Union

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from fmu_builder.step_rule import SAMPLE_TIME, internal_steps

from . import native
from .errors import ConfigError, RunError
from .native import COPY, DO_STEP, GET_REAL, SET_REAL
from .system import SystemStructure

ALGORITHMS = ("gauss-seidel", "jacobi")


@dataclass(frozen=True)
class RunOptions:
    """How to run a system.

    Attributes
    ----------
    stop_time : float
        End of the run (s), a whole number of steps after ``start_time``.
    step : float
        Macro step h (s), > 0.
    start_time : float
        t_0 (s).
    algorithm : str
        "gauss-seidel" or "jacobi".
    record : tuple of str
        Outputs to record, "component.variable".
    parameters : dict of str to float or int
        Parameter values over those of the system, "component.variable" -> value.
    origin : str
        Where ``record`` and ``parameters`` come from (a scenario file), for error messages.
    """

    stop_time: float
    step: float = SAMPLE_TIME
    start_time: float = 0.0
    algorithm: str = "gauss-seidel"
    record: tuple[str, ...] = ()
    parameters: dict[str, float | int] | None = None
    origin: str = "run options"

    def steps(self) -> int:
        """Number of macro steps; ConfigError unless positive and whole."""
        if not (isinstance(self.step, (int, float)) and math.isfinite(self.step) and self.step > 0):
            raise ConfigError(f"step = {self.step!r}: expected a step > 0 (s)")
        for name in ("start_time", "stop_time"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ConfigError(f"{name} = {value!r}: expected a finite number (s)")
        span = self.stop_time - self.start_time
        n = round(span / self.step)
        if n < 1 or abs(n * self.step - span) > 1e-9 * max(abs(span), self.step):
            raise ConfigError(f"stop_time = {self.stop_time!r}: expected start_time + a whole number (>= 1) "
                             f"of steps of {self.step!r} s")
        return n


#: Name of the sample-time parameter that every component declaring it must agree on (s).
SAMPLE_TIME_PARAMETER = "T"


@dataclass
class _Instance:
    """One FMU of a run: its description, its wiring and, while the run lasts, its loaded slave."""

    name: str
    path: Path
    description: object
    feedthrough: bool
    slave: FMU2Slave | None = None
    input_refs: list[int] = field(default_factory=list)
    input_sources: list[tuple[int, int]] = field(default_factory=list)  # (component index, output slot)
    output_refs: list[int] = field(default_factory=list)
    output_slots: dict[str, int] = field(default_factory=dict)
    external_refs: list[int] = field(default_factory=list)  # inputs that follow an array over time
    external_columns: list[str] = field(default_factory=list)  # their names in that array


def _variables(description) -> dict[str, object]:
    return {v.name: v for v in description.modelVariables}


def _split(name: str, what: str) -> tuple[str, str]:
    component, dot, variable = name.partition(".")
    if not dot or not component or not variable:
        raise ConfigError(f"{what} {name!r}: expected 'component.variable'")
    return component, variable


def _has_feedthrough(description) -> bool:
    """Whether an output depends directly on an input (ModelStructure; no list means all)."""
    inputs = {v.name for v in description.modelVariables if v.causality == "input"}
    if not inputs:
        return False
    for output in description.outputs:
        if output.dependencies is None or any(d.name in inputs for d in output.dependencies):
            return True
    return False


def check_system(system: SystemStructure, options: RunOptions, inputs: np.ndarray | None = None) -> None:
    """Every check :func:`simulate` makes before loading an FMU, for ``system`` with ``options`` and
    ``inputs``: the algorithm and the run's length; every modelDescription read; names,
    causalities, types, units, parameter values, sample times and the step; an algebraic loop
    under Gauss-Seidel. Raises :class:`ConfigError`."""
    _plan(system, options, inputs)


def _plan(system: SystemStructure, options: RunOptions,
          inputs: np.ndarray | None) -> tuple[list[_Instance], list[int]]:
    """The instances of a run, wired (which outputs are read, which inputs are set from where), and the
    Gauss-Seidel order of the feedthrough components (empty under Jacobi)."""
    if options.algorithm not in ALGORITHMS:
        raise ConfigError(f"algorithm = {options.algorithm!r}: expected one of {ALGORITHMS}")
    options.steps()
    instances = _read_descriptions(system)
    index = {inst.name: k for k, inst in enumerate(instances)}
    _check_parameter_values(system, options, instances, index)
    _check_sample_times(system, options, instances)
    _wire_connections(system, options, instances, index)
    _wire_records(options, instances, index)
    _wire_inputs(system, options, instances, index, inputs)
    order = _gauss_seidel_order(instances, system) if options.algorithm == "gauss-seidel" else []
    return instances, order


def _read_descriptions(system: SystemStructure) -> list[_Instance]:
    where = system.path or system.name
    instances = []
    for c in system.components:
        if not c.source.is_file():
            raise ConfigError(f"{where}: component {c.name!r}: FMU {c.source} not found (build it: ppc-cosim build)")
        try:
            description = read_model_description(str(c.source))
        except Exception as error:  # fmpy raises several kinds for a broken file
            raise ConfigError(f"{where}: component {c.name!r}: {c.source} is not a readable FMU ({error})") from None
        if description.coSimulation is None:
            raise ConfigError(f"{where}: component {c.name!r}: {c.source} has no co-simulation interface")
        instances.append(_Instance(c.name, c.source, description, _has_feedthrough(description)))
    return instances


def _check_parameter_values(system: SystemStructure, options: RunOptions, instances: list[_Instance],
                            index: dict[str, int]) -> None:
    where, origin = system.path or system.name, options.origin
    for c in system.components:
        variables = _variables(instances[index[c.name]].description)
        for name, value in c.parameters.items():
            _check_parameter(variables, c.name, name, value, f"{where}: component {c.name!r}")
    for full_name, value in (options.parameters or {}).items():
        component, name = _split(full_name, f"{origin}: parameters:")
        if component not in index:
            raise ConfigError(f"{origin}: parameters.{full_name}: no component {component!r} in {where}")
        _check_parameter(_variables(instances[index[component]].description), component, name, value,
                         f"{origin}: parameters.{full_name}")


def start_values(system: SystemStructure, options: RunOptions) -> dict[str, dict[str, float | int]]:
    """Per component, the values set before initialization: the .ssd's, then the options' over them."""
    values = {c.name: dict(c.parameters) for c in system.components}
    for full_name, value in (options.parameters or {}).items():
        component, name = _split(full_name, "parameter")
        values.setdefault(component, {})[name] = value
    return values


def _check_sample_times(system: SystemStructure, options: RunOptions, instances: list[_Instance]) -> None:
    """Every component that declares the Real parameter ``T`` runs at the same T (s). A T that is not a
    positive number is left to the component, which refuses it with its own range message."""
    values = start_values(system, options)
    sample_times = {}
    for inst in instances:
        variable = _variables(inst.description).get(SAMPLE_TIME_PARAMETER)
        if variable is None or variable.causality != "parameter" or variable.type != "Real":
            continue
        value = float(values[inst.name].get(SAMPLE_TIME_PARAMETER, variable.start))
        if value > 0 and math.isfinite(value):
            sample_times[inst.name] = value
    if len(set(sample_times.values())) > 1:
        listed = ", ".join(f"{name}.{SAMPLE_TIME_PARAMETER} = {value!r} s" for name, value in sample_times.items())
        raise ConfigError(f"{options.origin}: the components disagree on the sample time ({listed}): "
                          f"expected one {SAMPLE_TIME_PARAMETER} for all")
    for inst in instances:
        if inst.name not in sample_times:
            continue
        exact = not inst.description.coSimulation.canHandleVariableCommunicationStepSize
        if internal_steps(options.step, sample_times[inst.name], exact) == 0:
            rule = "equal to" if exact else "a whole number (>= 1) of"
            raise ConfigError(f"{options.origin}: step = {options.step!r} s is not {rule} "
                              f"{inst.name}.{SAMPLE_TIME_PARAMETER} = {sample_times[inst.name]!r} s")


def _wire_connections(system: SystemStructure, options: RunOptions, instances: list[_Instance],
                      index: dict[str, int]) -> None:
    where, origin = system.path or system.name, options.origin
    overrides = options.parameters or {}
    driven = {}
    for connection in system.connections:
        label = f"{where}: connection {connection.source}.{connection.output} -> {connection.target}.{connection.input}"
        for component in (connection.source, connection.target):
            if component not in index:
                raise ConfigError(f"{label}: no component {component!r}")
        source = instances[index[connection.source]]
        target = instances[index[connection.target]]
        out = _variables(source.description).get(connection.output)
        inp = _variables(target.description).get(connection.input)
        if out is None:
            raise ConfigError(f"{label}: {connection.source} has no variable {connection.output!r}")
        if inp is None:
            raise ConfigError(f"{label}: {connection.target} has no variable {connection.input!r}")
        if out.causality != "output":
            raise ConfigError(f"{label}: {connection.output!r} has causality {out.causality!r}: expected output")
        if inp.causality != "input":
            raise ConfigError(f"{label}: {connection.input!r} has causality {inp.causality!r}: expected input")
        if out.type != "Real" or inp.type != "Real":
            raise ConfigError(f"{label}: types {out.type} -> {inp.type}: expected Real -> Real")
        if (out.unit or "") != (inp.unit or ""):
            raise ConfigError(f"{label}: units {out.unit or 'none'!r} -> {inp.unit or 'none'!r}: expected the same unit")
        key = (connection.target, connection.input)
        if connection.input in system.component(connection.target).parameters:
            raise ConfigError(f"{label}: {connection.target}.{connection.input} is connected and also given a value")
        if f"{connection.target}.{connection.input}" in overrides:
            raise ConfigError(f"{origin}: parameters.{connection.target}.{connection.input}: the input is "
                              f"connected and also given a value ({label})")
        if key in driven:
            raise ConfigError(f"{label}: {connection.target}.{connection.input} is already driven by {driven[key]}")
        driven[key] = f"{connection.source}.{connection.output}"
        slot = source.output_slots.setdefault(connection.output, len(source.output_refs))
        if slot == len(source.output_refs):
            source.output_refs.append(out.valueReference)
        target.input_refs.append(inp.valueReference)
        target.input_sources.append((index[connection.source], slot))


def _real_variable(full_name: str, causality: str, instances: list[_Instance], index: dict[str, int],
                   where: str) -> tuple[_Instance, str, object]:
    """(instance, variable name, fmpy variable) of "component.variable", a Real of that causality."""
    component, name = _split(full_name, where)
    if component not in index:
        raise ConfigError(f"{where} {full_name!r}: no component {component!r}")
    instance = instances[index[component]]
    variable = _variables(instance.description).get(name)
    if variable is None or variable.causality != causality or variable.type != "Real":
        raise ConfigError(f"{where} {full_name!r}: expected a Real {causality} of {component}")
    return instance, name, variable


def _wire_records(options: RunOptions, instances: list[_Instance], index: dict[str, int]) -> None:
    repeated = sorted({name for name in options.record if options.record.count(name) > 1})
    if repeated:
        raise ConfigError(f"{options.origin}: record: {repeated[0]!r} repeats")
    for full_name in options.record:
        instance, name, variable = _real_variable(full_name, "output", instances, index, f"{options.origin}: record:")
        if name not in instance.output_slots:
            instance.output_slots[name] = len(instance.output_refs)
            instance.output_refs.append(variable.valueReference)


def _wire_inputs(system: SystemStructure, options: RunOptions, instances: list[_Instance], index: dict[str, int],
                 inputs: np.ndarray | None) -> None:
    """Check ``inputs`` (see :func:`simulate`) and attach each column to its unconnected input."""
    if inputs is None:
        return
    names = inputs.dtype.names or ()
    if inputs.ndim != 1 or "time" not in names or len(names) < 2:
        raise ConfigError("inputs: expected a 1-D structured array with a 'time' field and one field per "
                          "'component.variable' input")
    times = inputs["time"]
    if not np.all(np.isfinite(times)) or np.any(np.diff(times) < 0):
        raise ConfigError("inputs: time: expected finite, non-decreasing times (s)")
    if times[0] > options.start_time:
        raise ConfigError(f"inputs: time starts at {times[0]!r} s, after start_time = {options.start_time!r} s: "
                          "expected a row at or before the start")
    connected = {(c.target, c.input) for c in system.connections}
    given = start_values(system, options)
    for column in names:
        if column == "time":
            continue
        instance, name, variable = _real_variable(column, "input", instances, index, "inputs:")
        component = instance.name
        if (component, name) in connected:
            raise ConfigError(f"inputs: {column!r}: the input is connected")
        if name in given[component]:
            raise ConfigError(f"inputs: {column!r}: the input is also given a value")
        if not np.all(np.isfinite(inputs[column])):
            raise ConfigError(f"inputs: {column!r}: expected finite values")
        instance.external_refs.append(variable.valueReference)
        instance.external_columns.append(column)


def _check_parameter(variables: dict, component: str, name: str, value, where: str) -> None:
    variable = variables.get(name)
    if variable is None:
        raise ConfigError(f"{where}: no variable {name!r} to set in {component}")
    if variable.causality not in ("parameter", "input") or variable.variability == "constant":
        raise ConfigError(f"{where}: {name!r} has causality {variable.causality!r}: "
                         "expected a parameter or an unconnected input")
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{where}: {name!r} = {value!r}: expected a finite number")
    if variable.type in ("Integer", "Boolean") and value != int(value):
        raise ConfigError(f"{where}: {name!r} is {variable.type}: expected a whole number, got {value!r}")


def _gauss_seidel_order(instances: list[_Instance], system: SystemStructure) -> list[int]:
    """Feedthrough components in dependency order; ConfigError for an algebraic loop."""
    index = {inst.name: i for i, inst in enumerate(instances)}
    pending = [i for i, inst in enumerate(instances) if inst.feedthrough]
    needs = {i: {index[c.source] for c in system.connections
                 if index[c.target] == i and instances[index[c.source]].feedthrough} for i in pending}
    order = []
    while pending:
        ready = [i for i in pending if needs[i] <= set(order)]
        if not ready:
            names = ", ".join(instances[i].name for i in pending)
            raise ConfigError(f"{system.path or system.name}: algebraic loop between feedthrough components {names}: "
                             "use the Jacobi algorithm")
        order += ready
        pending = [i for i in pending if i not in ready]
    return order


def _record_layout(options: RunOptions, instances: list[_Instance]) -> list[tuple[int, int]]:
    index = {inst.name: i for i, inst in enumerate(instances)}
    layout = []
    for full_name in options.record:
        component, name = _split(full_name, "recorded variable")  # checked by check_system
        layout.append((index[component], instances[index[component]].output_slots[name]))
    return layout


class _Op(NamedTuple):
    """One prepared call of the inner loop (kinds of :mod:`orchestration.native`): the FMU function (None for
    a copy), its instance, value references (kept alive here) and count, and the addresses of its values (and of
    a copy's source); ``label`` names the call in an error."""

    kind: int
    function: object
    component: ctypes.c_void_p
    refs: object
    count: int
    values: int
    source: int = 0
    label: str | None = None


class _Calls:
    """The inner loop's calls of one instance, prepared once: fetching its outputs into the shared output buffer,
    feeding its inputs from it, stepping, and setting its inputs that follow arrays from the per-step buffer.

    The FMU's functions are taken as untyped function objects on fmpy's library handle, every argument a
    prepared C object (no per-call conversion, no allocation). Inputs are copied from the shared output buffer in
    contiguous runs (or passed in place when they are one run).
    """

    def __init__(self, inst: _Instance, values: np.ndarray, offset: int, sources: list[int],
                 external: np.ndarray, external_offset: int) -> None:
        dll = inst.slave.dll

        def untyped(name: str):  # a fresh function object on fmpy's handle (its own carry argument types)
            return dll._FuncPtr((name, dll))

        component = ctypes.c_void_p(inst.slave.component)
        # Inputs sorted by where they come from, so that the copies are few and contiguous.
        pairs = sorted(zip(sources, inst.input_refs))
        in_refs = (ctypes.c_uint * max(len(pairs), 1))(*[ref for _, ref in pairs])
        out_refs = (ctypes.c_uint * max(len(inst.output_refs), 1))(*inst.output_refs)
        self._inputs = (ctypes.c_double * max(len(pairs), 1))()  # kept alive with the instance
        runs: list[list[int]] = []  # [destination, source, bytes, last source slot]
        base, start = values.ctypes.data, ctypes.addressof(self._inputs)
        for position, (source, _) in enumerate(pairs):
            if runs and source == runs[-1][3] + 1:
                runs[-1][2] += 8
                runs[-1][3] = source
            else:
                runs.append([start + 8 * position, base + 8 * source, 8, source])
        self.fetch = [] if not inst.output_refs else [
            _Op(GET_REAL, untyped("fmi2GetReal"), component, out_refs, len(inst.output_refs), base + 8 * offset,
                label=f"{inst.name}: fmi2GetReal")]
        if len(runs) == 1:  # the inputs sit in the output buffer already, in order: no copy
            copies, source_of_inputs = [], runs[0][1]
        else:
            copies = [_Op(COPY, None, component, None, n, d, src) for d, src, n, _ in runs]
            source_of_inputs = start
        self.feed = [] if not pairs else copies + [
            _Op(SET_REAL, untyped("fmi2SetReal"), component, in_refs, len(pairs), source_of_inputs,
                label=f"{inst.name}: fmi2SetReal")]
        self.step = [_Op(DO_STEP, untyped("fmi2DoStep"), component, None, 0, 0, label=f"{inst.name}: fmi2DoStep")]
        # Inputs that follow an array: set from their slice of the per-step buffer ``external``.
        external_refs = (ctypes.c_uint * max(len(inst.external_refs), 1))(*inst.external_refs)
        self.external = [] if not inst.external_refs else [
            _Op(SET_REAL, untyped("fmi2SetReal"), component, external_refs, len(inst.external_refs),
                external.ctypes.data + 8 * external_offset, label=f"{inst.name}: fmi2SetReal of its inputs from arrays")]


class _CallFailed(RuntimeError):
    """An FMU call of the run returned fmi2Discard, fmi2Error or fmi2Fatal (a RunError for the caller)."""

    def __init__(self, message: str, k: int, rows: int) -> None:
        super().__init__(message)
        self.k, self.rows = k, rows  # the step it failed at, the rows recorded before it


class _PythonLoop:
    """The inner loop in Python: each prepared call made through ctypes (the reference for :class:`_NativeLoop`,
    and the loop where no C compiler is at hand)."""

    def __init__(self, programs: tuple[list, list, list], buffers: "_Buffers") -> None:
        self.t_c, self.h_c = ctypes.c_double(buffers.t0), ctypes.c_double(buffers.h)
        self.prologue, self.before, self.after = (
            [self._call(op) for op in program] for program in programs)
        self.buffers = buffers

    def _call(self, op: _Op) -> tuple:
        if op.kind == COPY:
            return ctypes.memmove, (op.values, op.source, op.count), None
        if op.kind == DO_STEP:
            return op.function, (op.component, self.t_c, self.h_c, 1), op.label
        return op.function, (op.component, op.refs, ctypes.c_size_t(op.count), ctypes.c_void_p(op.values)), op.label

    @staticmethod
    def _execute(program: list, k: int, rows: int) -> None:
        for function, arguments, label in program:
            status = function(*arguments)
            if label is not None and status > 1:  # fmi2Discard, fmi2Error, fmi2Fatal
                raise _CallFailed(f"{label} returned status {status}", k, rows)

    def run_prologue(self) -> None:
        self._execute(self.prologue, 0, 0)

    def run_steps(self, first: int, end: int, last: int) -> int:
        """As ``ppc_run_steps`` of step_loop.c: steps from ``first``; returns after the row of ``last`` (last + 1)
        or after the steps of end - 1 (end)."""
        b = self.buffers
        row_bytes, table_base, values_base = 8 * b.values.size, b.table.ctypes.data, b.values.ctypes.data
        k = first
        while True:
            t = b.t0 + k * b.h
            self.t_c.value = t
            if b.schedule.size:
                b.step_inputs[: b.schedule.shape[1]] = b.schedule[k]
            self._execute(self.before, k, k)
            b.times[k] = t
            ctypes.memmove(table_base + k * row_bytes, values_base, row_bytes)
            if k == last:
                return k + 1
            self._execute(self.after, k, k + 1)
            k += 1
            if k == end:
                return k


class _NativeLoop:
    """The inner loop in C (:mod:`orchestration.native`): the same calls on the same buffers, without a
    return to Python between them."""

    def __init__(self, library, programs: tuple[list, list, list], buffers: "_Buffers") -> None:
        self.library = library
        self.labels = [[op.label for op in program] for program in programs]
        self.prologue, self.before, self.after = (
            native.op_array([self._op(op) for op in program]) for program in programs)
        self.n_prologue, n_before, n_after = (len(program) for program in programs)
        b = buffers
        self.loop = native.StepLoop(
            before=self.before, n_before=n_before, after=self.after, n_after=n_after, t0=b.t0, h=b.h,
            schedule=b.schedule.ctypes.data if b.schedule.size else None, schedule_width=b.schedule.shape[1],
            step_inputs=b.step_inputs.ctypes.data, outputs=b.values.ctypes.data, row_length=b.values.size,
            table=b.table.ctypes.data, times=b.times.ctypes.data)
        self.t0, self.h = b.t0, b.h

    @staticmethod
    def _op(op: _Op) -> native.StepOp:
        function = ctypes.cast(op.function, ctypes.c_void_p).value if op.function is not None else None
        refs = ctypes.addressof(op.refs) if op.refs is not None else None
        return native.StepOp(op.kind, function, op.component, refs, op.count, op.values, op.source or None)

    def run_prologue(self) -> None:
        status = ctypes.c_int(0)
        failed = self.library.ppc_run_ops(self.prologue, self.n_prologue, self.t0, self.h, ctypes.byref(status))
        if failed >= 0:
            raise _CallFailed(f"{self.labels[0][failed]} returned status {status.value}", 0, 0)

    def run_steps(self, first: int, end: int, last: int) -> int:
        failed, status = ctypes.c_long(-1), ctypes.c_int(0)
        k = self.library.ppc_run_steps(ctypes.byref(self.loop), first, end, last, ctypes.byref(failed),
                                       ctypes.byref(status))
        if failed.value >= 0:
            before = self.labels[1]
            if failed.value < len(before):  # before the row of k
                raise _CallFailed(f"{before[failed.value]} returned status {status.value}", k, k)
            label = self.labels[2][failed.value - len(before)]
            raise _CallFailed(f"{label} returned status {status.value}", k, k + 1)
        return k


@dataclass
class _Buffers:
    """The memory the inner loop works on: the shared output buffer, the inputs from arrays (a row per t_k) and
    the one of the current t_k, and the recorded table with its times."""

    t0: float
    h: float
    values: np.ndarray
    schedule: np.ndarray
    step_inputs: np.ndarray
    table: np.ndarray
    times: np.ndarray


#: ``on_step(done, total)`` after every ``callback_interval`` macro steps and after the last; returning False stops
#: the run there.
StepCallback = Callable[[int, int], Union[bool, None]]

#: Steps between two calls of ``on_step`` by default: rare enough to cost nothing per step, often enough for a
#: progress bar (0.1 s of simulated time at 1 ms).
CALLBACK_INTERVAL = 100


def simulate(system: SystemStructure, options: RunOptions, on_step: StepCallback | None = None,
             inputs: np.ndarray | None = None, unpacked: dict[Path, Path] | None = None,
             callback_interval: int = CALLBACK_INTERVAL) -> np.ndarray:
    """Run ``system`` and return the records: a structured array with ``time`` and each recorded name.

    One row per communication point t_0 .. t_N (N = the number of steps), or fewer if
    ``on_step`` stopped the run: it is called with (steps done, N) after every ``callback_interval``
    steps and after the last, and returning False keeps the rows up to the point reached. ``inputs`` drives
    unconnected Real inputs over time: a structured array with ``time`` (s, non-decreasing, its first row at or
    before t_0) and one field per input, named "component.variable"; at t_k each input takes the value of the
    last row at or before t_k and holds it over the step. ``unpacked`` maps FMU files to folders that already
    hold their extracted contents (a caller running many co-simulations extracts each FMU once); the others
    are extracted for the run.

    The loop runs in C (:mod:`orchestration.native`) where a C compiler is at hand, else in Python; both
    make the same calls and give the same bits.

    Raises :class:`ConfigError` for a bad system, options or inputs (before any FMU is loaded,
    or when an FMU refuses its start values), :class:`RunError` when an FMU call fails (with
    the rows recorded before it).
    """
    if isinstance(callback_interval, bool) or not isinstance(callback_interval, int) or callback_interval < 1:
        raise ConfigError(f"callback_interval = {callback_interval!r}: expected a whole number of steps >= 1")
    instances, order = _plan(system, options, inputs)
    n = options.steps()
    values, offsets = _output_buffer(instances)
    recorded = np.array([offsets[c] + s for c, s in _record_layout(options, instances)], dtype=np.intp)
    external, external_offsets = _input_schedule(instances, inputs, options, n)
    # The whole output buffer per row (one copy per step); the recorded columns are picked at the end.
    buffers = _Buffers(options.start_time, options.step, values, external, np.zeros(max(external.shape[1], 1)),
                       np.zeros((n + 1, values.size)), np.zeros(n + 1))
    work = Path(tempfile.mkdtemp(prefix="ppc-cosim-"))
    k = done = 0  # step under way, rows recorded
    failed = False
    try:
        try:
            _start_instances(instances, system, options, work, external[0] if external.size else None,
                             unpacked or {})
        except ConfigError:
            failed = True
            raise
        calls = [_Calls(inst, values, int(offsets[i]), [int(offsets[c]) + s for c, s in inst.input_sources],
                        buffers.step_inputs, external_offsets[i]) for i, inst in enumerate(instances)]
        programs = _programs(calls, order, options.algorithm, instances)
        library = native.load()
        loop = _NativeLoop(library, programs, buffers) if library is not None else _PythonLoop(programs, buffers)
        loop.run_prologue()
        last = n  # the last row to record; on_step may bring it forward
        while True:
            k = done = loop.run_steps(k, min(k + callback_interval, n), last)
            if k > last:
                break
            if on_step is not None and on_step(k, n) is False:
                last = k  # record the point reached, then stop
        failure = None
    except _CallFailed as error:  # anything else (a bug, an exception of on_step) keeps its traceback
        failed, done = True, error.rows
        failure = f"at t = {options.start_time + error.k * options.step:.6g} s (step {error.k}): {error}"
    finally:
        for inst in instances:
            _release(inst, terminate=not failed)
        shutil.rmtree(work, ignore_errors=True)
    records = _records(options, buffers.times[:done], buffers.table[:done], recorded)
    if failure is not None:
        raise RunError(failure, records)
    return records


def _output_buffer(instances: list[_Instance]) -> tuple[np.ndarray, list[int]]:
    """The shared buffer of every output read, and where each component's block starts.

    Components without feedthrough (plants, references) come first, so that a controller's
    inputs from them are usually one contiguous run (passed without a copy).
    """
    offsets, position = [0] * len(instances), 0
    for i in sorted(range(len(instances)), key=lambda i: instances[i].feedthrough):
        offsets[i] = position
        position += len(instances[i].output_refs)
    return np.zeros(max(position, 1)), offsets


def _input_schedule(instances: list[_Instance], inputs: np.ndarray | None, options: RunOptions,
                    n: int) -> tuple[np.ndarray, list[int]]:
    """The inputs from arrays at t_0 .. t_N (one row per t_k, columns in instance order), and where each
    component's columns start; an empty table without inputs."""
    offsets, columns = [], []
    for inst in instances:
        offsets.append(len(columns))
        columns += inst.external_columns
    if not columns:
        return np.zeros((n + 1, 0)), offsets
    t = options.start_time + np.arange(n + 1) * options.step
    # The last row at or before t_k; the tolerance keeps a row stamped t_k from rounding away.
    rows = np.searchsorted(inputs["time"], t + 1e-9 * options.step, side="right") - 1
    return np.column_stack([np.asarray(inputs[c], dtype=float)[rows] for c in columns]), offsets


def _start_instances(instances: list[_Instance], system: SystemStructure, options: RunOptions, work: Path,
                     first_inputs: np.ndarray | None, unpacked: dict[Path, Path]) -> None:
    """Instantiate and initialize every FMU with its start values (and the inputs from arrays at t_0)."""
    values = start_values(system, options)
    column = 0
    for inst in instances:
        given = dict(values[inst.name])
        for name in inst.external_columns:
            given[name.partition(".")[2]] = float(first_inputs[column])
            column += 1
        try:
            _instantiate(inst, work, options.start_time, options.stop_time, given, unpacked.get(inst.path))
        except Exception as error:  # fmpy raises its own kinds; the FMU has logged why
            raise ConfigError(f"{system.path or system.name}: component {inst.name!r} refused its start "
                              f"values or initialization ({error}); its log above says why") from None


def _programs(calls: list[_Calls], order: list[int], algorithm: str,
              instances: list[_Instance]) -> tuple[list, list, list]:
    """(prologue, before, after): the calls once after initialization, at each t_k before recording,
    and after recording (the steps to t_k+1)."""
    external = [op for c in calls for op in c.external]
    if algorithm == "gauss-seidel":
        first = [calls[i] for i in order]
        rest = [c for i, c in enumerate(calls) if i not in order]
        # At t_k: the inputs from arrays; feedthrough components in order (inputs, then outputs); record;
        # the others' inputs; every step; the others' outputs at t_k+1.
        prologue = [op for c in rest for op in c.fetch]
        before = external + [op for c in first for op in c.feed + c.fetch]
        after = ([op for c in rest for op in c.feed] + [op for c in first for op in c.step]
                 + [op for c in rest for op in c.step + c.fetch])
        return prologue, before, after
    # Jacobi. The initial exchange is repeated so that feedthrough outputs see the others' initial
    # outputs (as libcosim does while initializing): one pass per feedthrough component.
    exchange = [op for c in calls for op in c.fetch] + [op for c in calls for op in c.feed]
    prologue = exchange * (1 + sum(inst.feedthrough for inst in instances))
    return prologue, external, [op for c in calls for op in c.step] + exchange


def _records(options: RunOptions, times: np.ndarray, table: np.ndarray, recorded: np.ndarray) -> np.ndarray:
    dtype = np.dtype([("time", "f8")] + [(name, "f8") for name in options.record])
    records = np.zeros(len(times), dtype=dtype)
    records["time"] = times
    for j, name in enumerate(options.record):
        records[name] = table[:, recorded[j]]
    return records


def _instantiate(inst: _Instance, work: Path, t0: float, stop: float, parameters: dict,
                 folder: Path | None = None) -> None:
    description = inst.description
    folder = str(folder) if folder is not None else extract(str(inst.path), unzipdir=str(work / inst.name))
    inst.slave = FMU2Slave(guid=description.guid, unzipDirectory=folder,
                           modelIdentifier=description.coSimulation.modelIdentifier, instanceName=inst.name)
    inst.slave.instantiate(loggingOn=False)
    inst.slave.setupExperiment(startTime=t0, stopTime=stop)
    set_start_values(inst.slave, description, parameters)
    inst.slave.enterInitializationMode()
    inst.slave.exitInitializationMode()


def set_start_values(slave: FMU2Slave, description, values: dict[str, float | int]) -> None:
    """Set parameters or inputs by name before initialization, each through its type's call."""
    variables = _variables(description)
    for name, value in values.items():
        variable = variables[name]
        if variable.type == "Integer":
            slave.setInteger([variable.valueReference], [int(value)])
        elif variable.type == "Boolean":
            slave.setBoolean([variable.valueReference], [bool(value)])
        else:
            slave.setReal([variable.valueReference], [float(value)])


def _release(inst: _Instance, terminate: bool) -> None:
    """Terminate (after a run that did not fail: an FMU in its error state may only be freed) and free."""
    if inst.slave is None:
        return
    if terminate:
        try:
            inst.slave.terminate()
        except Exception:  # not initialized: there is nothing to terminate
            pass
    try:
        inst.slave.freeInstance()
    except Exception:
        pass
    inst.slave = None


class ProgressBar:
    """A one-line progress bar on stderr, shown once a run has taken more than ``delay`` seconds."""

    def __init__(self, label: str, delay: float = 1.0, stream=sys.stderr) -> None:
        self.label, self.delay, self.stream = label, delay, stream
        self.start = time.perf_counter()
        self.last = 0.0
        self.shown = False

    def __call__(self, done: int, total: int) -> None:
        now = time.perf_counter()
        if now - self.start < self.delay or (now - self.last < 0.2 and done < total):
            return
        self.last, self.shown = now, True
        width = 30
        filled = int(width * done / total)
        self.stream.write(f"\r{self.label} [{'#' * filled}{'.' * (width - filled)}] {100 * done / total:5.1f} %")
        if done == total:
            self.stream.write("\n")
        self.stream.flush()
