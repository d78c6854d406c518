"""``ARXPlant.fmu``: the ARX plant of Eq. 1-2 with orders na, nb chosen as parameters (1..4).

The CasADi step is built once at the largest order, 4; coefficients above the
chosen orders are masked to zero, so one binary serves every (na, nb).
Sample time: the parameter ``T`` is the FMU's internal step (one ARX sample); a
communication step of m T holds u for m samples. Its start value is Examples 1-2's
T = 0.5 ms as printed (:data:`plant_fmu.arx.EXAMPLE1_T`), the SISO controller's default,
so that a default Example 1 system agrees on T. The coefficients start at the Example 1
plant (:data:`plant_fmu.arx.EXAMPLE1_PLANT`).
"""

from __future__ import annotations

import functools

import casadi as ca

from fmu_builder import FmuSpec, FmuVariable, ParameterCheck

from .arx import EXAMPLE1_PLANT, EXAMPLE1_T, arx_step_function

MAX_ORDER = 4


@functools.lru_cache(maxsize=None)  # a spec is immutable: build its symbolic functions once
def arx_fmu_spec() -> FmuSpec:
    """The FMU specification of ``ARXPlant``."""
    n = MAX_ORDER
    step = arx_step_function(n, n)
    x = ca.SX.sym("x", 2 * n - 1)  # y(k)..y(k-3), u(k-1)..u(k-3)
    u = ca.SX.sym("u", 1)
    p = ca.SX.sym("p", 2 + 2 * n + 2)  # na, nb, a[1..4], b[1..4], y_0, T
    na, nb = p[0], p[1]
    a = ca.vertcat(*[ca.if_else(i + 1 <= na, p[2 + i], 0.0) for i in range(n)])
    b = ca.vertcat(*[ca.if_else(j + 1 <= nb, p[2 + n + j], 0.0) for j in range(n)])
    y_next, x_next = step(x, u, 0.0, a, b)
    del y_next  # the output is read from the state
    update = ca.Function("arx_update", [x, u, p], [x_next])
    output = ca.Function("arx_output", [x, u, p], [x[0]])
    y_0 = p[2 + 2 * n]
    # At rest at y_0: past inputs at A(1) y_0 / B(1), as plant_fmu.arx.rest_input.
    gain = ca.sum1(b)
    u_rest = ca.if_else(gain != 0, (1 + ca.sum1(a)) * y_0 / ca.if_else(gain != 0, gain, 1.0), 0.0)
    initial = ca.Function("arx_initial", [p], [ca.vertcat(ca.repmat(y_0, n, 1), ca.repmat(u_rest, n - 1, 1))])
    variables = [
        FmuVariable("na", "parameter", 0, "order of A(z^-1) = 1 + a_1 z^-1 + ... + a_na z^-na", start=2,
                    type="Integer", minimum=1, maximum=n),
        FmuVariable("nb", "parameter", 1, "order of B(z^-1) = b_1 z^-1 + ... + b_nb z^-nb", start=2,
                    type="Integer", minimum=1, maximum=n),
    ]
    defaults_a = EXAMPLE1_PLANT.a + (0.0,) * (n - EXAMPLE1_PLANT.na)
    defaults_b = EXAMPLE1_PLANT.b + (0.0,) * (n - EXAMPLE1_PLANT.nb)
    for i in range(n):
        variables.append(FmuVariable(f"a[{i + 1}]", "parameter", 2 + i,
                                     f"coefficient a_{i + 1} of A(z^-1) (Eq. 1-2 convention, dimensionless); unused above na",
                                     start=defaults_a[i]))
    for j in range(n):
        variables.append(FmuVariable(f"b[{j + 1}]", "parameter", 2 + n + j,
                                     f"coefficient b_{j + 1} of B(z^-1) (Eq. 1-2), in unit of y per unit of u; unused above nb",
                                     start=defaults_b[j]))
    variables += [
        FmuVariable("y_0", "parameter", 2 + 2 * n,
                    "output at rest before and at t = 0, in the unit of y (past inputs at the rest value "
                    "A(1) y_0 / B(1))", start=0.0),
        FmuVariable("T", "parameter", 2 + 2 * n + 1,
                    "sample time of the ARX model, the internal step: a communication step must be a whole "
                    "multiple of it", unit="s", start=EXAMPLE1_T),
        FmuVariable("u", "input", 0, "plant input u(k) in the unit of u, held over the sample", start=0.0),
        FmuVariable("y", "output", 0, "plant output y(k) = -sum a_i y(k-i) + sum b_j u(k-j) (Eq. 1), "
                    "in the unit of y"),
    ]
    names = tuple(v.name for v in variables if v.causality == "parameter")
    return FmuSpec(
        model_name="ARXPlant",
        description="ARX plant y(k) = -sum a_i y(k-i) + sum b_j u(k-j), orders 1..4 (Zhang et al. 2025, Eq. 1-2)",
        update=update, output=output, initial=initial, step_size=EXAMPLE1_T, step_size_parameter="T",
        variables=tuple(variables), output_variability="discrete",
        check=ParameterCheck.of("arx_check", names, ((lambda P: P["T"] <= 0, "T: expected T > 0 (s)"),)),
    )
