"""pythonfmu slave that runs the CasADi functions of an FmuSpec from Python.

Shipped inside each pythonfmu FMU's ``resources/`` with ``fmu_xml.py``, ``step_rule.py``,
``<model>.json`` (the variable table and timing) and
``<model>_{update,output,initial,check,solve0,solve1,...}.casadi`` (the functions, serialized).
It follows the native wrapper (``fmi2_wrapper.c``): the same variables, value
references, units, ranges and ModelStructure; outputs from the current inputs
and state; the time and internal-step checks; parameters fixed after
initialization and range-checked when leaving it; non-finite inputs rejected
with the state unchanged; a diverged state reported; the state (x, step
counter) part of the FMU state. pythonfmu itself decides what follows an
error (it has no error state of its own).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from xml.etree.ElementTree import Element

import casadi as ca
import numpy as np
from pythonfmu import DefaultExperiment, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.enums import Fmi2Initial, Fmi2Status

from fmu_xml import model_structure, unit_definitions
from step_rule import internal_steps


class CasadiSlave(Fmi2Slave):
    """Generic slave; a generated subclass names its spec with ``spec_name``."""

    spec_name = ""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        resources = Path(self.resources) if self.resources else Path(__file__).parent
        spec = json.loads((resources / f"{self.spec_name}.json").read_text(encoding="utf-8"))
        self.description = spec["description"]
        self.step_size = spec["step_size"]
        self.exact_step = spec["exact_step"]
        self.output_dependencies = spec["output_dependencies"]
        self.default_experiment = DefaultExperiment(start_time=0.0, step_size=self.step_size)
        self.output_variability = spec["output_variability"]
        self.table = spec["variables"]
        self.step_size_index = spec["step_size_index"]
        self.check_messages = spec["check_messages"]
        self._update, self._output, self._initial, self._check = (
            ca.Function.load(str(resources / f"{self.spec_name}_{role}.casadi"))
            for role in ("update", "output", "initial", "check"))
        self._solves = [ca.Function.load(str(resources / f"{self.spec_name}_solve{k}.casadi"))
                        for k in range(spec["solve_stages"])]
        nx, nu, np_, ny = spec["sizes"]
        self.staged = spec["solve_stages"] > 0
        self._cached = None  # (arguments, outputs) at the current state and inputs, once computed
        self.warnings = [tuple(w) for w in spec["warning_slots"]]
        self.x = np.zeros(nx)
        self.u = np.zeros(nu)
        self.p = np.zeros(np_)
        self.y = np.zeros(ny)
        self.start_time = 0.0
        self.step_count = 0
        self.initialized = False
        for variable in self.table:
            self._register(variable)

    def _register(self, v: dict) -> None:
        store = {"parameter": self.p, "input": self.u, "output": self.y}[v["causality"]]
        index = v["index"]
        causality = getattr(Fmi2Causality, v["causality"])
        if v["causality"] == "parameter":
            variability, initial = Fmi2Variability.fixed, Fmi2Initial.exact
        elif v["causality"] == "input":
            variability, initial = Fmi2Variability.continuous, None
        else:
            variability, initial = getattr(Fmi2Variability, self.output_variability), Fmi2Initial.calculated
        if v["causality"] == "output":
            def getter(index=index):
                return float(self._outputs()[index])
        else:
            store[index] = v["start"]

            def getter(store=store, index=index):
                return float(store[index])

        def setter(value, store=store, index=index, name=v["name"], fixed=v["causality"] == "parameter"):
            if fixed and self.initialized:
                raise ValueError(f"parameter {name} is fixed after initialization")
            store[index] = value
            self._cached = None

        kind = Integer if v["type"] == "Integer" else Real
        kwargs = dict(causality=causality, variability=variability, getter=getter,
                      setter=None if v["causality"] == "output" else setter, description=v["description"])
        if initial is not None:
            kwargs["initial"] = initial
        if v["causality"] != "output":
            kwargs["start"] = int(v["start"]) if kind is Integer else v["start"]
        self.register_variable(kind(v["name"], **kwargs), nested=False)

    def to_xml(self, model_options=None) -> Element:
        """pythonfmu's modelDescription with what it does not write: units, ranges, ModelStructure."""
        root = super().to_xml(model_options if model_options is not None else {})
        by_name = {v["name"]: v for v in self.table}
        for scalar in root.iter("ScalarVariable"):
            v = by_name[scalar.get("name")]
            typed = scalar.find(v["type"])
            if v["unit"] and v["type"] == "Real":
                typed.set("unit", v["unit"])
            for bound in ("minimum", "maximum"):
                if math.isfinite(v[bound]):
                    value = int(v[bound]) if v["type"] == "Integer" else float(v[bound])
                    typed.set(bound[:3], repr(value))
        old = root.find("ModelStructure")
        position = list(root).index(old)
        root.remove(old)
        root.insert(position, model_structure([(v["causality"], v["index"]) for v in self.table],
                                              self.output_dependencies))
        units = unit_definitions(v["unit"] for v in self.table if v["type"] == "Real")
        if units is not None:
            root.insert([child.tag for child in root].index("CoSimulation") + 1, units)
        return root

    def _arguments(self, x: np.ndarray) -> list:
        """The arguments of output and update at x: x, u, p and, with a solve stage, its result."""
        if not self.staged:
            return [x, self.u, self.p]
        return [x, self.u, self.p, np.concatenate([np.asarray(solve(x, self.u, self.p)).ravel()
                                                   for solve in self._solves])]

    def _evaluated(self) -> tuple[list, np.ndarray]:
        """(arguments, outputs) at the current state and inputs, evaluated once until one changes."""
        if self._cached is None:
            x = self.x if self.initialized else np.asarray(self._initial(self.p)).ravel()
            arguments = self._arguments(x)
            self._cached = (arguments, np.asarray(self._output(*arguments)).ravel())
        return self._cached

    def _outputs(self) -> np.ndarray:
        return self._evaluated()[1]

    def setup_experiment(self, start_time: float, stop_time=None, tolerance=None):
        self.start_time = start_time
        self.step_count = 0

    def exit_initialization_mode(self):
        for v in self.table:
            if v["causality"] == "parameter":
                value = self.p[v["index"]]
                if not (math.isfinite(value) and v["minimum"] <= value <= v["maximum"]):
                    raise ValueError(f"parameter {v['name']} = {value!r} is outside [{v['minimum']}, {v['maximum']}]")
        violated = np.asarray(self._check(self.p)).ravel()
        for flag, message in zip(violated, self.check_messages):
            if flag != 0.0:
                raise ValueError(message)
        x0 = np.asarray(self._initial(self.p)).ravel()
        if not np.all(np.isfinite(x0)):
            raise ValueError("the initial state is not finite for these parameters")
        self.x = x0
        self.initialized = True
        self._cached = None

    def _dt(self) -> float:
        """The internal step: fixed, or a parameter (a sampled controller's T)."""
        return float(self.p[self.step_size_index]) if self.step_size_index >= 0 else self.step_size

    def do_step(self, current_time: float, step_size: float) -> bool:
        dt = self._dt()
        now = self.start_time + self.step_count * dt
        if not abs(current_time - now) <= 1e-6 * dt + 4 * np.finfo(float).eps * abs(now):
            self.log(f"doStep: currentCommunicationPoint = {current_time!r} but the FMU is at t = {now!r}",
                     Fmi2Status.error)
            return False
        n = internal_steps(step_size, dt, self.exact_step)
        if n == 0:
            self.log(f"doStep: communication step {step_size!r} s does not fit the internal step "
                     f"{dt!r} s", Fmi2Status.error)
            return False
        if not all(math.isfinite(v) for v in self.u):
            self.log("doStep: an input is not finite; the state is left as it was", Fmi2Status.error)
            return False
        x = self.x
        for k in range(n):
            # The first internal step starts where the outputs were read: their solve stage serves.
            arguments, y = self._evaluated() if k == 0 else (self._arguments(x), None)
            if self.warnings:
                y = np.asarray(self._output(*arguments)).ravel() if y is None else y
                for slot, message in self.warnings:
                    if y[slot] != 0.0:
                        self.log(f"t = {now + k * dt!r} s: {message}", Fmi2Status.warning)
            x = np.asarray(self._update(*arguments)).ravel()
        if not np.all(np.isfinite(x)):
            self.log("doStep: the model state diverged", Fmi2Status.error)
            return False
        self.x = x
        self.step_count += n
        self._cached = None
        return True

    def _get_fmu_state(self):
        state = super()._get_fmu_state()
        state["__x"] = self.x.tolist()
        state["__start_time"] = self.start_time
        state["__step_count"] = self.step_count
        state["__initialized"] = self.initialized
        return state

    def _set_fmu_state(self, state):
        state = dict(state)
        self.x = np.array(state.pop("__x"))
        self.start_time = state.pop("__start_time")
        self.step_count = state.pop("__step_count")
        initialized = state.pop("__initialized")
        self.initialized = False  # lets the stored parameters be written back
        super()._set_fmu_state(state)
        self.initialized = initialized
        self._cached = None
