"""``SEAExoskeleton.fmu``: the SEA leg driven by motor torque, stepped by RK4 substeps of 0.25 ms.

Input ``tau_cmd[i]``: the commanded motor torque, referred to the link side (u of
Eq. 31), which the joint's current loop turns into the motor torque ``tau_m[i]``
(a first-order lag, time constant ``T_c``); held over the step. Outputs ``q[i]``,
``dq[i]``, ``theta_m[i]``, ``dtheta_m[i]``, ``tau_s[i]``, ``tau_m[i]``; parameters: every entry of the true-plant parameter vector, named
``K[1]`` for ``K_1`` and so on, each with its range, ``q_0[i]`` the initial link
angles: links and motors start at rest with the springs holding gravity, and the
leg stays at rest only if ``tau_cmd`` is the gravity torque G(q_0) (the inputs'
start value 0 lets it fall). i = 1 hip, 2 knee, 3 ankle.
The internal step is one RK4 substep, so any whole number of substeps is a valid
communication step (1 ms = 4 substeps).
"""

from __future__ import annotations

import functools

from fmu_builder import FmuSpec, FmuVariable, ParameterCheck

from .sea_model import (
    DT_SUB,
    INPUT_NAMES,
    INPUT_UNITS,
    OUTPUT_NAMES,
    OUTPUT_UNITS,
    sea_initial_state,
    sea_output,
    sea_substep,
)
from .sea_parameters import (
    JOINT_NAMES,
    PARAMETER_DESCRIPTIONS,
    PARAMETER_NAMES,
    PARAMETER_RANGES,
    PARAMETER_UNITS,
    TRUE_PLANT,
    fmi_name,
    link_check,
    parameter_vector,
)

_OUTPUT_MEANING = {
    "q": "link angle (flexion positive)", "dq": "link angular velocity",
    "theta_m": "motor angle referred to the link side", "dtheta_m": "motor angular velocity, link side",
    "tau_s": "spring torque K (theta_m - q) + D (dtheta_m - dq)",
    "tau_m": "motor torque, link side: the current loop's response to tau_cmd",
}


def _unit(unit: str) -> str:
    return "" if unit == "-" else unit


@functools.lru_cache(maxsize=None)  # a spec is immutable: build its symbolic functions once
def sea_fmu_spec() -> FmuSpec:
    """The FMU specification of ``SEAExoskeleton`` with the true-plant parameters as start values."""
    p_true = parameter_vector(TRUE_PLANT)
    variables = [
        FmuVariable(fmi_name(name), "parameter", index, PARAMETER_DESCRIPTIONS[name],
                    unit=_unit(PARAMETER_UNITS[name]), start=float(p_true[index]),
                    type="Integer" if name == "coupling" else "Real",
                    minimum=PARAMETER_RANGES[name][0], maximum=PARAMETER_RANGES[name][1])
        for index, name in enumerate(PARAMETER_NAMES)
    ]
    for index, (name, unit) in enumerate(zip(INPUT_NAMES, INPUT_UNITS)):
        joint = JOINT_NAMES[int(name.rsplit("_", 1)[1]) - 1]
        variables.append(FmuVariable(fmi_name(name), "input", index,
                                     f"{joint}: commanded motor torque, link side (u of Eq. 31), "
                                     "into the current loop", unit=unit))
    for index, (name, unit) in enumerate(zip(OUTPUT_NAMES, OUTPUT_UNITS)):
        base, number = name.rsplit("_", 1)
        variables.append(FmuVariable(fmi_name(name), "output", index,
                                     f"{JOINT_NAMES[int(number) - 1]}: {_OUTPUT_MEANING[base]}", unit=unit))
    return FmuSpec(
        model_name="SEAExoskeleton",
        description="Planar 3-joint SEA lower-limb exoskeleton leg driven by motor torque through current loops "
                    "(Zhang et al. 2025, Eq. 31-32)",
        update=sea_substep(), output=sea_output(), initial=sea_initial_state(), step_size=DT_SUB,
        variables=tuple(variables),
        check=ParameterCheck.combine("sea_check", [fmi_name(name) for name in PARAMETER_NAMES], [link_check()]),
    )
