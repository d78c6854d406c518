"""Components coupled symbolically: one macro step of a system of FmuSpecs, and its linearization.

The components are the FMUs' own CasADi functions (:class:`~fmu_builder.spec.FmuSpec`),
so what is analysed here is what the FMUs run. One macro step of length ``h``
follows the Gauss-Seidel order of a sampled control loop: the outputs of components
without direct feedthrough (plants, references) are read first, then those of
components with feedthrough (controllers), each from the inputs the
connections give it; then every component advances by ``h`` (as many internal
steps as fit), its inputs held. Inputs that no connection drives are external:
they form the vector ``e``.

``step(x, e) -> x_next`` with ``x`` the stacked states of the components in the
given order; :func:`linearization` and :func:`loop_modes` analyse it at an
operating point. A component's parameters may be given as a CasADi symbol
instead of numbers: they then become trailing inputs of ``step`` (in component
order), so that one symbolic system serves many parameter values. Non-smooth terms (``sign``, saturations) enter the
linearization with CasADi's derivative, which is 0 for ``sign``: what is
analysed is the smooth part of the laws.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from fmu_builder import FmuSpec
from fmu_builder.step_rule import internal_steps

from ..system import Connection


@dataclass(frozen=True)
class CoupledSystem:
    """The symbolic macro step of a system of components.

    Attributes
    ----------
    step : casadi.Function
        ``step(x, e) -> x_next`` over one macro step.
    state_slices : dict of str to slice
        Where each component's state sits in ``x``.
    external : tuple of (str, str)
        The (component, input) of each entry of ``e``, in order.
    parameter_inputs : tuple of str
        The components whose parameter vectors are trailing inputs of ``step``, in order.
    """

    step: ca.Function
    state_slices: dict[str, slice]
    external: tuple[tuple[str, str], ...]
    parameter_inputs: tuple[str, ...] = ()


def _slot(spec: FmuSpec, causality: str, name: str) -> int:
    for v in spec.variables:
        if v.causality == causality and v.name == name:
            return v.index
    raise ValueError(f"{spec.model_name}: no {causality} named {name!r}")


def couple(components: dict[str, FmuSpec], connections: list[Connection], parameters: dict[str, np.ndarray],
           macro_step: float) -> CoupledSystem:
    """Build the macro step of ``components`` joined by ``connections``.

    Parameters
    ----------
    components : dict
        Component name -> its FmuSpec.
    connections : list of Connection
        Which output drives which input; an input may be driven once.
    parameters : dict
        Component name -> parameter vector ``p`` (its FMU parameters): numbers, or a
        ``casadi.SX`` symbol of that size, which becomes an input of ``step``. A
        component with a step-size parameter and symbolic parameters must take exactly
        one internal step per macro step (``exact_step``).
    macro_step : float
        Communication step h (s); a whole number of each component's internal step.
    """
    drivers = _drivers(components, connections)
    states, slices = _state_symbols(components)
    inputs, external, e_symbols = _input_rows(components, drivers)
    outputs: dict[str, ca.SX] = {}

    def input_vector(name: str) -> ca.SX:
        row = list(inputs[name])
        for slot, value in enumerate(row):
            if value is None:
                source, out_slot = drivers[(name, slot)]
                if source not in outputs:
                    raise ValueError(f"{name} needs {source}'s outputs before they are known: "
                                     "an algebraic loop between feedthrough components")
                row[slot] = outputs[source][out_slot]
        return ca.vertcat(*row) if row else ca.SX(0, 1)

    ordered = [n for n, s in components.items() if not s.feedthrough] + \
              [n for n, s in components.items() if s.feedthrough]
    for name in ordered:
        spec = components[name]
        # Without feedthrough the outputs ignore the inputs: evaluate them with zeros.
        u = input_vector(name) if spec.feedthrough else ca.SX.zeros(spec.sizes()[1])
        outputs[name] = spec.outputs(states[name], u, parameters[name])
    next_states = []
    for name, spec in components.items():
        x, u = states[name], input_vector(name)
        for _ in range(_internal_steps(name, spec, parameters[name], macro_step)):
            x = spec.next_state(x, u, parameters[name])
        next_states.append(x)
    x_all = ca.vertcat(*states.values())
    e_all = ca.vertcat(*e_symbols) if e_symbols else ca.SX(0, 1)
    symbolic = tuple(name for name in components if isinstance(parameters[name], ca.SX))
    step = ca.Function("coupled_step", [x_all, e_all] + [parameters[name] for name in symbolic],
                       [ca.vertcat(*next_states)], ["x", "e"] + [f"p_{name}" for name in symbolic], ["x_next"])
    return CoupledSystem(step, slices, tuple(external), symbolic)


def _drivers(components: dict[str, FmuSpec], connections: list[Connection]) -> dict[tuple[str, int], tuple[str, int]]:
    """(target, input slot) -> (source, output slot) of every connection."""
    drivers: dict[tuple[str, int], tuple[str, int]] = {}
    for c in connections:
        for name in (c.source, c.target):
            if name not in components:
                raise ValueError(f"connection {c}: unknown component {name!r}")
        key = (c.target, _slot(components[c.target], "input", c.input))
        if key in drivers:
            raise ValueError(f"connection {c}: {c.target}.{c.input} is already driven")
        drivers[key] = (c.source, _slot(components[c.source], "output", c.output))
    return drivers


def _state_symbols(components: dict[str, FmuSpec]) -> tuple[dict[str, ca.SX], dict[str, slice]]:
    """Each component's state symbol and where it sits in the stacked ``x``."""
    states, slices, offset = {}, {}, 0
    for name, spec in components.items():
        nx = spec.sizes()[0]
        states[name] = ca.SX.sym(f"x_{name}", nx)
        slices[name] = slice(offset, offset + nx)
        offset += nx
    return states, slices


def _input_rows(components: dict[str, FmuSpec], drivers: dict) -> tuple[dict[str, list], list, list]:
    """Per component its inputs in slot order: a symbol of ``e`` where no connection drives it, None
    where one does (filled from the driver's outputs); and the external inputs with their symbols."""
    external, e_symbols = [], []
    inputs: dict[str, list] = {}
    for name, spec in components.items():
        row = []
        for v in sorted((v for v in spec.variables if v.causality == "input"), key=lambda v: v.index):
            if (name, v.index) not in drivers:
                symbol = ca.SX.sym(f"e_{name}_{v.name}")
                external.append((name, v.name))
                e_symbols.append(symbol)
                row.append(symbol)
            else:
                row.append(None)
        inputs[name] = row
    return inputs, external, e_symbols


def _internal_steps(name: str, spec: FmuSpec, parameters, macro_step: float) -> int:
    """How many internal steps the FMU takes per macro step: its step-size parameter if it has one."""
    index = spec.step_size_index()
    if index >= 0 and isinstance(parameters, ca.SX):
        if not spec.exact_step:
            raise ValueError(f"{name}: symbolic parameters with a step-size parameter need exact_step")
        return 1  # one internal step; its size is the parameter's value at evaluation
    dt = float(parameters[index]) if index >= 0 else spec.step_size
    steps = internal_steps(macro_step, dt, spec.exact_step)
    if steps == 0:
        rule = "equal to" if spec.exact_step else "a whole number of"
        raise ValueError(f"{name}: macro step {macro_step} s is not {rule} its internal step {dt} s")
    return steps


def jacobian_function(system: CoupledSystem) -> ca.Function:
    """``A(x, e, *p)``: d x_next / d x of the macro step (p: the symbolic parameter inputs, if any)."""
    args = [ca.SX.sym(system.step.name_in(i), system.step.size1_in(i)) for i in range(system.step.n_in())]
    return ca.Function("A", args, [ca.jacobian(system.step(*args), args[0])])


def linearization(system: CoupledSystem, x_op: np.ndarray, e_op: np.ndarray, *p: np.ndarray) -> np.ndarray:
    """A = d x_next / d x of the macro step at the operating point (x_op, e_op[, parameter values])."""
    return np.array(jacobian_function(system)(x_op, e_op, *p))


def loop_modes(A: np.ndarray) -> tuple[list[int], np.ndarray, np.ndarray, dict[int, float]]:
    """Split A into the loop and its autonomous states; eigen-decompose the loop.

    A state whose row of A holds only its diagonal (a funnel width, a sample
    counter) evolves on its own: its eigenvalue is that diagonal entry whatever
    the loop does (A is block-triangular), so it is set apart as
    ``{state index: eigenvalue}``.

    Returns
    -------
    loop : list of int
        Indices of the loop's states.
    values, vectors : numpy.ndarray
        Eigenvalues and eigenvectors (columns) of A restricted to the loop.
    autonomous : dict
        The autonomous states and their eigenvalues.
    """
    off_diagonal = A - np.diag(np.diag(A))
    autonomous = {i: float(A[i, i]) for i in range(A.shape[0]) if not np.any(off_diagonal[i])}
    loop = [i for i in range(A.shape[0]) if i not in autonomous]
    values, vectors = np.linalg.eig(A[np.ix_(loop, loop)]) if loop else (np.zeros(0), np.zeros((0, 0)))
    return loop, values, vectors, autonomous


def loop_spectral_radius(system: CoupledSystem, x_op: np.ndarray, e_op: np.ndarray) -> tuple[float, dict[int, float]]:
    """Largest |eigenvalue| of the loop at (x_op, e_op), and the autonomous states left out (:func:`loop_modes`).

    Raises
    ------
    ValueError
        If an autonomous state does not settle (|eigenvalue| >= 1): leaving it out would hide it.
    """
    _, values, _, autonomous = loop_modes(linearization(system, x_op, e_op))
    unsettled = {i: v for i, v in autonomous.items() if abs(v) >= 1.0}
    if unsettled:
        raise ValueError(f"autonomous states {sorted(unsettled)} do not settle: eigenvalues {unsettled}")
    return (float(np.max(np.abs(values))) if values.size else 0.0), autonomous


def participation(vectors: np.ndarray) -> np.ndarray:
    """Participation factors |v_ki w_ik| of state k in mode i (rows: states, columns: modes).

    ``w`` are the left eigenvectors (rows of the inverse of the right ones), so the
    factors do not depend on the states' units; each column sums to 1.
    """
    return np.abs(vectors * np.linalg.inv(vectors).T)
