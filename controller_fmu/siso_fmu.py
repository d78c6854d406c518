"""``PPCSisoController.fmu``: the SISO law family for a user's own plant.

One binary serves every law and every ARX order 1..4: the four law functions
of :mod:`controller_fmu.siso_laws` and the MPC-PPC law of
:mod:`controller_fmu.mpc_laws` are built at order 4, the coefficients above
``na``, ``nb`` are masked to zero, and the Integer parameter ``law`` selects the
law's outputs and next state. The QP of law 4 is the FMU's solve stage: solved once
per sample (outputs and update share it), and only under law 4. The MPC's horizon N and
control horizon M are fixed when the FMU is built (:func:`siso_fmu_spec`). Timing: outputs
are computed from the inputs of t_k and the current state when read (direct
feedthrough, declared); ``fmi2DoStep(t_k, h)`` commits the state; ``h`` must
equal the parameter ``T``.

Variables: parameters ``law`` (0 OSAC, 1 OSAC_PPC, 2 IMPROVED_OSAC_PPC,
3 NGUYEN2017, 4 MPC_PPC), ``na``, ``nb``, ``a[1..4]``, ``b[1..4]`` (Eq. 1-2 convention),
``T``, ``ppc_q``, ``kappa``, ``rho_0``, ``rho_inf``, ``chi_upper_0``,
``chi_lower_0``, ``shape_a``, ``shape_b``, ``lambda``, ``u_max``, ``input_delay``, and for law 4 ``mpc_horizon``,
``mpc_moves`` (fixed at build), ``mpc_weight_error``, ``mpc_weight_input``,
``mpc_weight_increment``, ``du_max``; inputs ``y_ref`` (y_d(k)),
``y_ref_next`` (y_d(k+1)), ``y``; outputs ``u``, ``e``, ``rho``,
``bound_upper``, ``bound_lower``, ``tau_e``, ``outside_funnel``, ``measurement_hold``,
``qp_fallback``. The start values are Example 1's OSAC-PPC as printed (T = 0.5 ms, q = 300,
kappa = 0.05, rho_0 = 10, rho_inf = 0.5, chi_upper_0 = 2, chi_lower_0 = 1, a = 1, b = 2) on
the Example 1 plant. The parameter conditions are those of the laws, the funnel and the MPC
(:func:`controller_fmu.siso_laws.parameter_check`, :func:`controller_fmu.funnel.parameter_check`,
:func:`controller_fmu.mpc_laws.parameter_check`), refused when leaving initialization.

``PPCSisoControllerDelayed`` (:func:`siso_delayed_fmu_spec`) is laws 0-3 with their outputs held one
step: no direct feedthrough, for masters that exchange values only between steps.
"""

from __future__ import annotations

import functools

import casadi as ca

from fmu_builder import FmuSpec, FmuVariable, ParameterCheck, with_held_outputs

from plant_fmu.arx import EXAMPLE1_PLANT, ArxModel

from . import funnel, mpc_laws, siso_laws
from .mpc_laws import DIAGNOSTICS, MPC_PARAMETERS, NO_LIMIT, MpcParameters, mpc_law_function, mpc_solve_function
from .mpc_mode import MpcMode, horizon_variables
from .siso_laws import DIAGNOSTICS as SISO_DIAGNOSTICS
from .input_delay import HELD_CONTROL, MAX_DELAY, held_output_variables
from .siso_laws import Law, SisoLawParameters, law_function, state_size

ORDER = 4  #: largest ARX order the FMU takes
MPC_PPC = 4  #: the ``law`` value of MPC-PPC
#: The MPC the FMU is built with unless told otherwise: N = 10, M = 3, DAQP capped at 100 iterations.
FMU_MPC = MpcParameters(horizon=10, moves=3, max_iter=100)
#: The start values: Example 1's OSAC-PPC as printed (q = 300) on the Example 1 plant.
_DEFAULT, _DEFAULT_MODEL = SisoLawParameters(), EXAMPLE1_PLANT

_PARAMETERS = (
    # name, description, unit, start, type, minimum, maximum
    ("law", "0 OSAC (Eq. 25), 1 OSAC-PPC (Eq. 24), 2 improved OSAC-PPC (Eq. 28), 3 Nguyen 2017 (reconstruction), "
     "4 MPC-PPC (MPC linear part, Remark 1)", "", int(_DEFAULT.law), "Integer", 0, MPC_PPC),
    ("na", "order of A(z^-1) = 1 + a_1 z^-1 + ... (Eq. 2)", "", _DEFAULT_MODEL.na, "Integer", 1, ORDER),
    ("nb", "order of B(z^-1) = b_1 z^-1 + ... (Eq. 2)", "", _DEFAULT_MODEL.nb, "Integer", 1, ORDER),
) + tuple(
    (f"a[{i}]", f"nominal coefficient a_{i} of A(z^-1) (Eq. 1-2 convention, dimensionless); unused above na", "",
     _DEFAULT_MODEL.a[i - 1] if i <= _DEFAULT_MODEL.na else 0.0, "Real", None, None) for i in range(1, ORDER + 1)
) + tuple(
    (f"b[{j}]", f"nominal coefficient b_{j} of B(z^-1) (Eq. 1-2), in unit of y per unit of u; unused above nb", "",
     _DEFAULT_MODEL.b[j - 1] if j <= _DEFAULT_MODEL.nb else 0.0, "Real", None, None) for j in range(1, ORDER + 1)
) + (
    ("T", "sample time T (Eq. 17-18); the communication step must equal it", "s", _DEFAULT.T, "Real", None, None),
    ("ppc_q", "reaching-law rate q (Eq. 17-18), Lambda_s = q T; 0 < q T < 1", "1/s", _DEFAULT.q, "Real", None,
     None),
    ("kappa", "funnel rate per sample (Eq. 5-7), 0 < kappa < 1: each sample moves rho the share kappa of the way "
     "to rho_inf and each bound factor the share kappa of the way to 1", "", _DEFAULT.funnel.kappa, "Real", None,
     None),
    ("rho_0", "initial funnel width rho_0 (Eq. 5), in the unit of y; rho_0 >= rho_inf", "", _DEFAULT.funnel.rho_0,
     "Real", None, None),
    ("rho_inf", "final funnel width rho_inf (Eq. 4-5), in the unit of y; rho_inf >= 0", "",
     _DEFAULT.funnel.rho_inf, "Real", None, None),
    ("chi_upper_0", "initial upper bound factor (Eq. 6), > 0: e(k) < chi_upper_k rho_k, chi_upper_k -> 1", "",
     _DEFAULT.funnel.chi_upper_0, "Real", None, None),
    ("chi_lower_0", "initial lower bound factor (Eq. 7), > 0: e(k) > -chi_lower_k rho_k, chi_lower_k -> 1", "",
     _DEFAULT.funnel.chi_lower_0, "Real", None, None),
    ("shape_a", "shape constant a of the transformed error (1/b) ln(a theta) (Eq. 12-13), > 0", "",
     _DEFAULT.shape_a, "Real", None, None),
    ("shape_b", "shape constant b of the transformed error (1/b) ln(a theta) (Eq. 12-13), > 0", "",
     _DEFAULT.shape_b, "Real", None, None),
    ("lambda", "penalty on the control increment (Eq. 28), in (unit of y / unit of u)^2, >= 0; law 2 only, else 0",
     "", _DEFAULT.lam, "Real", None, None),
    ("u_max", f"saturation |u| <= u_max in the unit of u, kept as u(k-1) (anti-windup); {NO_LIMIT:g} = none", "",
     NO_LIMIT, "Real", None, None),
    ("input_delay", "samples d from the measurement y(k) to the sample at which u(k) first acts on the plant, "
     "counting every delay of the loop (a master exchanging between steps, a target's computing or fieldbus "
     "cycle); 0 is the paper's one-step-ahead law, d > 0 predicts through the delay with the ARX model; "
     "laws 0-3 only", "", _DEFAULT.input_delay, "Integer", 0, MAX_DELAY),
    ("mpc_weight_error", "law 4: weight w_e on the predicted error, > 0, in 1/(unit of y)^2", "", 1.0, "Real",
     None, None),
    ("mpc_weight_input", "law 4: weight w_u on u, >= 0, in 1/(unit of u)^2", "", 0.0, "Real", None, None),
    ("mpc_weight_increment", "law 4: weight w_du on u(k) - u(k-1), >= 0, in 1/(unit of u)^2", "", 0.0, "Real",
     None, None),
    ("du_max", f"law 4: bound |u(k) - u(k-1)| <= du_max per sample, in the unit of u; {NO_LIMIT:g} = none", "",
     NO_LIMIT, "Real", None, None),
)


def _parameter_variables(mpc: MpcParameters | None) -> list[FmuVariable]:
    """The parameters; with the MPC, its horizons (fixed at build: minimum = maximum = the value)."""
    rows = _PARAMETERS
    if mpc is None:
        law = _PARAMETERS[0][:-1] + (int(Law.NGUYEN2017),)
        rows = (law,) + tuple(row for row in _PARAMETERS[1:] if row[0] not in MPC_PARAMETERS)
    variables = []
    for index, (name, description, unit, start, type_, minimum, maximum) in enumerate(rows):
        bounds = {} if minimum is None else {"minimum": minimum, "maximum": maximum}
        variables.append(FmuVariable(name, "parameter", index, description, unit=unit, start=start, type=type_,
                                     **bounds))
    if mpc is not None:
        variables += horizon_variables("law 4", mpc.horizon, mpc.moves, len(rows))
    return variables


#: Inputs of the FMU, in order, and where each goes in the law's w = [y, y_ref, y_ref_next].
INPUTS = (("y_ref", "reference y_d(k) at the communication point t_k", 1),
          ("y_ref_next", "reference one sample ahead, y_d(k+1)", 2),
          ("y", "measured plant output y(k)", 0))
#: Outputs of the FMU: (name, description, diagnostic it reads, or None for u).
OUTPUTS = (("u", "control u(k), from the inputs of t_k and the state (direct feedthrough)", None),
           ("e", "tracking error y_ref - y (Eq. 3), in the unit of y", "e"),
           ("rho", "funnel width rho_k (Eq. 5), in the unit of y", "rho"),
           ("bound_upper", "upper funnel bound chi_upper_k rho_k (Eq. 3, 6), in the unit of y", "bound_upper"),
           ("bound_lower", "lower funnel bound -chi_lower_k rho_k (Eq. 3, 7), in the unit of y", "bound_lower"),
           ("tau_e", "transformed error (1/b) ln(a theta) (Eq. 13) of the error at k (with an input delay d, of the "
            "predicted error at k+d), a = shape_a, b = shape_b (-)", "tau_e"),
           ("outside_funnel", "1 if e(k) is outside the funnel; the law aims at the funnel's centre line while its "
            "error (at k+d with an input delay d) is outside", "outside_funnel"),
           ("measurement_hold", "1 if an input was NaN or infinite: the law held u(k-1)", "measurement_hold"))
QP_FALLBACK_OUTPUT = ("qp_fallback", "law 4: 1 if the QP solution was rejected and u is Eq. 24's increment "
                      "saturated to the bounds (also logged as a warning)", "qp_fallback")


def fmu_parameters(model: ArxModel, params: SisoLawParameters,
                   mpc: MpcParameters | None = None) -> dict[str, float]:
    """The FMU parameter values that run ``params`` on the nominal ``model`` (orders up to 4);
    with ``mpc``, law 4 (MPC-PPC) with ``params``' funnel, reaching law and u_max.

    Raises ValueError for what the FMU cannot express: orders above 4, an MPC without the PPC part.
    """
    if model.na > ORDER or model.nb > ORDER:
        raise ValueError(f"orders na = {model.na}, nb = {model.nb}: the FMU takes 1..{ORDER}")
    f = params.funnel
    values = {"law": int(params.law), "na": model.na, "nb": model.nb, "T": params.T, "ppc_q": params.q,
              "kappa": f.kappa, "rho_0": f.rho_0, "rho_inf": f.rho_inf, "chi_upper_0": f.chi_upper_0,
              "chi_lower_0": f.chi_lower_0, "shape_a": params.shape_a, "shape_b": params.shape_b,
              "lambda": params.lam, "u_max": params.u_max if params.u_max < NO_LIMIT else NO_LIMIT,
              "input_delay": params.input_delay}
    for i in range(ORDER):
        values[f"a[{i + 1}]"] = model.a[i] if i < model.na else 0.0
        values[f"b[{i + 1}]"] = model.b[i] if i < model.nb else 0.0
    if mpc is not None:
        if not mpc.ppc:
            raise ValueError("mpc.ppc = False: the FMU's law 4 is MPC-PPC; expected ppc = True")
        if params.input_delay != 0:
            raise ValueError(f"input_delay = {params.input_delay}: law 4 (MPC-PPC) takes 0 only")
        values.update({"law": MPC_PPC, "mpc_horizon": mpc.horizon, "mpc_moves": mpc.moves,
                       "mpc_weight_error": mpc.weight_error, "mpc_weight_input": mpc.weight_input,
                       "mpc_weight_increment": mpc.weight_increment,
                       "du_max": mpc.du_max if mpc.du_max < NO_LIMIT else NO_LIMIT})
    return values


def _law_parameter_vector(law: Law, P: dict):
    """The ``p`` of :func:`~controller_fmu.siso_laws.law_function` at order 4, coefficients masked."""
    a = [ca.if_else(i <= P["na"], P[f"a[{i}]"], 0.0) for i in range(1, ORDER + 1)]
    b = [ca.if_else(j <= P["nb"], P[f"b[{j}]"], 0.0) for j in range(1, ORDER + 1)]
    lam = P["lambda"] if law is Law.IMPROVED_OSAC_PPC else 0.0
    return ca.vertcat(*a, *b, P["ppc_q"], P["T"], P["kappa"], P["rho_inf"], lam, P["u_max"], P["shape_a"],
                      P["shape_b"], P["input_delay"])


def _one_step_laws(x, w, P, sym) -> tuple:
    """(u, x_next, diag) of laws 0-3, the one selected by ``law`` (law 0's under law 4); ``diag`` in the
    order of :data:`~controller_fmu.mpc_laws.DIAGNOSTICS`, the MPC's own entries 0 (no QP)."""
    n_siso = state_size(ORDER, ORDER)
    n_extra = len(DIAGNOSTICS) - len(SISO_DIAGNOSTICS)
    results = {}
    for law in Law:
        u, x_next, diag = law_function(law, ORDER, ORDER)(x[:n_siso], w, _law_parameter_vector(law, P))
        # A one-step-ahead law leaves the MPC's warm start as it is and reports no QP.
        results[law] = (u, ca.vertcat(x_next, x[n_siso:]), ca.vertcat(diag, sym.zeros(n_extra)))

    def selected(index: int):
        value = results[Law.OSAC][index]
        for law in (Law.OSAC_PPC, Law.IMPROVED_OSAC_PPC, Law.NGUYEN2017):
            value = ca.if_else(P["law"] == int(law), results[law][index], value)
        return value

    return selected(0), selected(1), selected(2)


def _with_law_4(mpc: MpcParameters, x, inputs, w, p, P, laws_0_3: tuple) -> tuple[MpcMode, tuple]:
    """Law 4 (MPC-PPC) added to the laws 0-3: its solve stage (the QP) and (u, x_next, diag) of the selected law.

    The funnel diagnostics (e, rho, bounds, outside_funnel, measurement_hold) are computed alike in every
    law: they come from the branch of laws 0-3, whose outputs keep their own input dependencies (rho and
    the bounds depend on none).
    """
    # NO_LIMIT stands for no bound; the QP takes it as one (NO_LIMIT exceeds mpc_laws.NO_BOUND).
    p_mpc = ca.vertcat(_law_parameter_vector(Law.OSAC_PPC, P), 1.0, *[P[name] for name in MPC_PARAMETERS])
    qp = mpc_solve_function(ORDER, ORDER, mpc.horizon, mpc.moves, mpc.max_iter, mpc.qp_solver)(x, w, p_mpc)
    mode = MpcMode.build(P["law"] == MPC_PPC, [x, inputs, p], [("siso_solve", qp)])
    u_4, x_next_4, diag_4 = mpc_law_function(ORDER, ORDER, mpc.horizon, mpc.moves)(x, w, p_mpc, mode.s)
    u, x_next, diag = laws_0_3
    n = len(SISO_DIAGNOSTICS)
    u, x_next, extra = mode.choose((u_4, x_next_4, diag_4[n:]), (u, x_next, diag[n:]))
    return mode, (u, x_next, ca.vertcat(diag[:n], extra))


@functools.cache
def _mpc_delay_check() -> ParameterCheck:
    """Law 4 predicts over its own horizon and takes no input delay."""
    return ParameterCheck.of("siso_mpc_delay_check", ("law", "input_delay"), (
        (lambda P: ca.logic_and(P["law"] == MPC_PPC, P["input_delay"] != 0),
         "input_delay: expected 0 under law 4 (MPC-PPC), whose MPC does not predict through a delay"),))


def _io_variables(outputs) -> list[FmuVariable]:
    return ([FmuVariable(name, "input", index, description) for index, (name, description, _) in enumerate(INPUTS)]
            + [FmuVariable(name, "output", index, description) for index, (name, description, _) in enumerate(outputs)])


@functools.lru_cache(maxsize=None)  # a spec is immutable: build its symbolic functions once
def siso_fmu_spec(mpc: MpcParameters | None = FMU_MPC) -> FmuSpec:
    """The FMU specification of ``PPCSisoController``, law 4 built with ``mpc``'s horizon N, control
    horizon M and iteration cap (its weights, bound and ``ppc`` are not used: the weights and the
    bound are FMU parameters, and law 4 is always MPC-PPC).

    ``mpc = None`` leaves law 4 out: laws 0-3 alone, in CasADi SX, which the loop analysis of
    :mod:`orchestration.paper.stability` differentiates (a QP solution has no derivatives in CasADi).
    """
    parameters = _parameter_variables(mpc)
    names = [v.name for v in parameters]
    sym = ca.SX if mpc is None else ca.MX
    p = sym.sym("p", len(names))
    P = dict(zip(names, ca.vertsplit(p)))
    x = sym.sym("x", state_size(ORDER, ORDER) + (0 if mpc is None else mpc.moves))
    inputs = sym.sym("inputs", len(INPUTS))
    w = ca.vertcat(*[inputs[k] for k in sorted(range(len(INPUTS)), key=lambda k: INPUTS[k][2])])
    u, x_next, diag = _one_step_laws(x, w, P, sym)
    arguments, solve, outputs, warnings = [x, inputs, p], (), OUTPUTS, ()
    checks = [siso_laws.parameter_check(), funnel.parameter_check()]
    if mpc is not None:
        mode, (u, x_next, diag) = _with_law_4(mpc, x, inputs, w, p, P, (u, x_next, diag))
        arguments, solve = arguments + [mode.s], mode.solve
        outputs += (QP_FALLBACK_OUTPUT,)
        warnings = (("qp_fallback", "the QP solution of law 4 was rejected: Eq. 24's increment, saturated to "
                     "the bounds, was applied"),)
        checks += [mpc_laws.parameter_check(), _mpc_delay_check()]
    diag_index = {name: i for i, name in enumerate(DIAGNOSTICS)}
    y = ca.vertcat(*[u if source is None else diag[diag_index[source]] for _, _, source in outputs])
    x0 = ca.vertcat(P["rho_0"], P["chi_upper_0"], P["chi_lower_0"], sym.zeros(x.numel() - 3))
    return FmuSpec(
        model_name="PPCSisoController",
        description="Prescribed-performance sliding-mode laws for an ARX plant (Zhang et al. 2025, Eq. 24-28), "
                    "and MPC-PPC",
        update=ca.Function("siso_update", arguments, [x_next]),
        output=ca.Function("siso_output", arguments, [y]),
        initial=ca.Function("siso_initial", [p], [x0]),
        step_size=_DEFAULT.T, step_size_parameter="T", exact_step=True,
        output_variability="discrete", variables=tuple(parameters + _io_variables(outputs)),
        check=ParameterCheck.combine("siso_check", names, checks),
        documentation=_DOCUMENTATION, solve=solve, warning_outputs=warnings,
    )


#: The model name of the controller with held outputs (:func:`siso_delayed_fmu_spec`).
DELAYED_MODEL = "PPCSisoControllerDelayed"


@functools.lru_cache(maxsize=None)
def siso_delayed_fmu_spec() -> FmuSpec:
    """``PPCSisoControllerDelayed``: laws 0-3 of :func:`siso_fmu_spec` with their outputs computed in each
    step and held over the next (:func:`fmu_builder.spec.with_held_outputs`): no direct feedthrough, so a
    Jacobi master and a Gauss-Seidel one run it alike. The hold is one sample of delay, so ``input_delay``
    starts at 1 and takes 1..MAX_DELAY. Before the first step u = u(-1) = 0 and the funnel is that of k = 0."""
    base = siso_fmu_spec(None)
    variables = held_output_variables(base.variables, "law", ", 4 MPC-PPC", (
        "control u(k), from the inputs of t_k and the state (direct feedthrough)", f"control u(k-1): {HELD_CONTROL}"))
    names = base.parameter_names()
    p = ca.SX.sym("p", len(names))
    P = dict(zip(names, ca.vertsplit(p)))
    first = {"rho": P["rho_0"], "bound_upper": P["chi_upper_0"] * P["rho_0"],
             "bound_lower": -P["chi_lower_0"] * P["rho_0"]}
    y0 = ca.vertcat(*[first.get(name, 0.0) for name, _, _ in OUTPUTS])
    return with_held_outputs(base, DELAYED_MODEL, base.description + ", outputs held one step",
                             ca.Function("siso_first_outputs", [p], [y0]), variables,
                             _DELAYED_DOCUMENTATION + base.documentation)


_DELAYED_DOCUMENTATION = """
<h2>Held outputs</h2>
<p>This is PPCSisoController (laws 0-3) with its outputs computed in each fmi2DoStep(t_k, T) from the inputs
of t_k and held until the next step: read at t_k, u is the control of t_{k-1}. The outputs depend on no input
(declared in ModelStructure), so a master that exchanges values only between steps (Jacobi) and a
Gauss-Seidel one give the same run, and the control reaches the plant one sample after its measurement.
input_delay (default 1) counts that sample and any further delay of the loop; the laws predict through it
with the ARX model. Before the first step u = 0 and rho, bound_upper, bound_lower are those of k = 0, the
other outputs 0.</p>
"""

_DOCUMENTATION = """
<h2>Control laws and wiring</h2>
<p>Discrete-time sliding-mode laws with a prescribed-performance funnel (Zhang et al., Front. Robot. AI
12:1534040, 2025) for an ARX plant y(k) = -sum a_i y(k-i) + sum b_j u(k-j) + zeta(k). Wire y_ref to
y_d(t_k), y_ref_next to y_d(t_k + T), y to the measured output, and u to the plant input. Set the inputs of
t_k, read u, then call fmi2DoStep(t_k, T). Histories start at rest: dy = du = 0 before the first sample,
u(-1) = 0. The error is e = y_ref - y; the funnel is -chi_lower_k rho_k &lt; e &lt; chi_upper_k rho_k with
rho_{k+1} = kappa rho_inf + (1 - kappa) rho_k and chi_{k+1} = kappa + (1 - kappa) chi_k for both bound factors
(Eq. 5-7), starting at rho_0, chi_upper_0, chi_lower_0: rho_k = rho_inf + (rho_0 - rho_inf)(1 - kappa)^k and
both factors tend to 1. The law's error ratio uses the funnel of t_k, its desired next error the funnel of
t_k + T (Eq. 22-23). tau_e is the transformed error (1/shape_b) ln(shape_a theta) of Eq. 13 (law 3 slides on
it). rho_0 = rho_inf = 0 with law 1 is OSAC.</p>
<p>If e leaves the funnel the law aims at the funnel's centre line and outside_funnel is 1. A NaN or infinite
input makes fmi2DoStep return fmi2Error (logged) with the state unchanged; the outputs stay finite (the law
holds its last control for such an input). Invalid parameters are refused at fmi2ExitInitializationMode with
a message naming the parameter.</p>
<h2>Law 4: MPC-PPC</h2>
<p>The one-step-ahead linear part replaced by a linear MPC on the same ARX model: over mpc_horizon samples it
minimises mpc_weight_error times the squared predicted distance to y_d(k+1) - E*(k+1), plus mpc_weight_input
u^2 and mpc_weight_increment du^2, deciding the first mpc_moves increments (u held after them), subject to
|u| &lt;= u_max and |du| &lt;= du_max (1e30: none). mpc_horizon and mpc_moves are fixed when the FMU is built.
The QP is solved by DAQP, once per sample. A solution that fails the acceptance test (finite, within
the bounds, the KKT conditions to 1e-6) is replaced by the increment of law 1 saturated to the same bounds:
qp_fallback is then 1 and a warning is logged.</p>
<h2>Input delay: which FMU for which master</h2>
<p>input_delay (d, samples, 0..4) is the delay from the measurement y(k) to the sample at which u(k) first acts on
the plant. With d &gt; 0 laws 0-3 predict y(k+1..k+d) with the ARX model from the controls already sent, hold
the reference at y_ref_next and enforce the funnel on the predicted error. Under a Gauss-Seidel master that reads u after setting the inputs of
t_k (as this FMU's feedthrough declares), d = 0 is the paper. Under a master that exchanges values only between
steps (Jacobi: Maestro's default, libcosim; by MathWorks' account Simulink's FMU block too, and tools that
sample a co-simulation FMU may; set their communication step size to T) take PPCSisoControllerDelayed, whose
outputs are held one step and whose input_delay starts at 1. On a real target (the exported C library) set d
to the cycles between the sensor read and the moment the actuator applies the command. Law 4 takes d = 0
only.</p>
"""
