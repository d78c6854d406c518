"""``GaitReference.fmu``: the gait reference with the controller's one-step preview.

Outputs at the communication point t_k: ``q_ref[i]`` = q_ref(t_k), and
``q_ref_next[i]``, ``dq_ref_next[i]``, ``ddq_ref_next[i]`` at t_k + T, the
values Eq. 24-36 need one sample ahead. ``T`` is a parameter, the sample time of
the controller the reference feeds and the FMU's internal step (default
:data:`fmu_builder.step_rule.SAMPLE_TIME`, 1 ms). Time is counted from the start of the
run, ``t_k = k * T`` with k an integer sample counter kept as the state.
"""

from __future__ import annotations

import functools

import casadi as ca

from fmu_builder import SAMPLE_TIME, FmuSpec, FmuVariable

from .gait_reference import FMU_PARAMETERS, GaitParameters, gait_reference_function, parameter_check
from .sea_parameters import JOINT_NAMES

#: The outputs, each per joint: (name, unit, meaning).
SIGNALS = (("q_ref", "rad", "reference angle at t_k"), ("q_ref_next", "rad", "reference angle at t_k + T"),
           ("dq_ref_next", "rad/s", "reference velocity at t_k + T"),
           ("ddq_ref_next", "rad/s2", "reference acceleration at t_k + T"))


@functools.lru_cache(maxsize=None)  # a spec is immutable: build its symbolic functions once
def gait_fmu_spec(params: GaitParameters = GaitParameters()) -> FmuSpec:
    """The FMU specification of ``GaitReference`` (harmonics fixed at build time)."""
    gait = gait_reference_function(params)
    k = ca.SX.sym("k")  # samples since the start; exact as a double up to 2^53
    u = ca.SX.sym("u", 0)
    p = ca.SX.sym("p", len(FMU_PARAMETERS))  # scale, period, ramp_time, T
    p_gait, T = p[:-1], p[-1]
    t = k * T
    q_now = gait(t, p_gait)[0]
    q_next, dq_next, ddq_next = gait(t + T, p_gait)[:3]
    update = ca.Function("gait_update", [k, u, p], [k + 1])
    output = ca.Function("gait_output", [k, u, p], [ca.vertcat(q_now, q_next, dq_next, ddq_next)])
    initial = ca.Function("gait_initial", [p], [ca.SX(0.0)])
    # T is the last variable: the value references of the others stay those of the FMU without it.
    parameters = [
        FmuVariable("scale", "parameter", 0, "amplitude scale of the normative gait angles (about zero)",
                    start=params.scale),
        FmuVariable("period", "parameter", 1, "gait cycle duration, > 0", unit="s", start=params.period),
        FmuVariable("ramp_time", "parameter", 2, "duration of the quintic start-up blend from rest, >= 0",
                    unit="s", start=params.ramp_time),
    ]
    outputs = [FmuVariable(f"{name}[{i + 1}]", "output", 3 * block + i, f"{joint}: {meaning}", unit=unit)
               for block, (name, unit, meaning) in enumerate(SIGNALS) for i, joint in enumerate(JOINT_NAMES)]
    step = FmuVariable("T", "parameter", 3, "sample time of the controller it feeds: the preview step of "
                       "q_ref_next, dq_ref_next, ddq_ref_next, and the internal step", unit="s", start=SAMPLE_TIME)
    return FmuSpec(
        model_name="GaitReference",
        description="Scaled normative gait angles (Schwartz et al. 2008), periodic, from rest, with one-step preview",
        update=update, output=output, initial=initial, step_size=SAMPLE_TIME, step_size_parameter="T",
        variables=tuple(parameters + outputs + [step]), output_variability="discrete", check=parameter_check(),
    )
