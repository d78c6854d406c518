"""The controller's nominal model of the exoskeleton: the paper's Table 1, as identified.

Eq. 33's feed-forward evaluates the left side of Eq. 31 on a model of the leg that the
controller holds. Zhang et al. (2025) give it in Table 1 and call it inaccurately
identified: J_1 = -0.304 kg m^2 and the negative viscous coefficients are numbers a
fit returned, not physical quantities. So this model is not a
:class:`plant_fmu.sea_parameters.SeaParameters` (whose checks refuse such values for a
true plant): any finite number is accepted, except where Eq. 31 would divide by it.

Reading of Table 1 (the choices are stated in the fidelity table (docs/fidelity.md))
--------------------------------------------------------------------------
* ``m_i`` are the link masses and ``m_i L_ci`` their first mass moments, so the centre of
  mass lies ``c_i = (m_i L_ci) / m_i`` from the proximal joint; ``L_1``, ``L_2`` are the
  thigh and shank lengths (the ankle's is not printed and not needed: no link follows the
  foot).
* ``J_i`` is the inertia about the centre of mass (the plant's ``I_i``).
* ``f_ci`` and ``f_vi`` are the joint's Coulomb and viscous friction, ``tau_f = f_v dq +
  f_c tanh(dq / v_s)`` (the plant's smoothed sign), on the link side.
* Table 1 lists the links only. The masses are read as including the drives (``m_r = 0``).
  The rotor inertias and gear ratios (``B``, ``S`` of Eq. 31-32) are catalogue data, not
  identified: the nominal model takes the true plant's gear ratios and the motor's
  catalogue rotor inertia, which leaves out the gear's own input inertia (:data:`TABLE1`).

===========  ===========================================  =========
symbol       meaning                                      unit
===========  ===========================================  =========
``l``        thigh and shank lengths                      m
``c``        centre of mass from the proximal joint       m
``m``        link masses                                  kg
``I``        inertia about the centre of mass             kg m^2
``m_r``      drive masses on the knee and ankle axes      kg
``g``        gravitational acceleration                   m/s^2
``N``        gear ratios                                  -
``J_m``      rotor inertias, motor side                   kg m^2
``b_q``      viscous friction (Table 1's f_v)             N m s/rad
``tau_cq``   Coulomb friction (Table 1's f_c)             N m
``v_s``      velocity scale of the smoothed Coulomb term  rad/s
===========  ===========================================  =========
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from plant_fmu.sea_parameters import MOTOR_ROTOR_INERTIA, PARAMETER_NAMES, TABLE_1, TRUE_PLANT

#: Entries that Eq. 31 divides by, or that scale a division: they must be positive.
POSITIVE = ("N", "J_m", "v_s")


@dataclass(frozen=True)
class NominalModel:
    """The links, rotors and friction the feed-forward of Eq. 33 uses (module docstring).

    Attributes
    ----------
    l : tuple of 2 float
        Thigh and shank lengths (m).
    c : tuple of 3 float
        Centres of mass from the proximal joint (m).
    m : tuple of 3 float
        Link masses (kg).
    I : tuple of 3 float
        Inertias about the centres of mass (kg m^2); may be negative (identified).
    m_r : tuple of 2 float
        Drive masses on the knee and ankle axes (kg).
    g : float
        Gravitational acceleration (m/s^2).
    N : tuple of 3 float
        Gear ratios (-), > 0.
    J_m : tuple of 3 float
        Rotor inertias, motor side (kg m^2), > 0.
    b_q : tuple of 3 float
        Viscous friction (N m s/rad); may be negative (identified).
    tau_cq : tuple of 3 float
        Coulomb friction (N m).
    v_s : float
        Velocity scale of the smoothed Coulomb friction (rad/s), > 0.
    coupling : bool
        Whether the rotor-link coupling S of Eq. 31-32 is modelled.
    """

    l: tuple[float, float] = TABLE_1["L"]
    c: tuple[float, float, float] = tuple(mc / m for mc, m in zip(TABLE_1["m_L_c"], TABLE_1["m"]))
    m: tuple[float, float, float] = TABLE_1["m"]
    I: tuple[float, float, float] = TABLE_1["J"]
    m_r: tuple[float, float] = (0.0, 0.0)
    g: float = TRUE_PLANT.links.g
    N: tuple[float, float, float] = TRUE_PLANT.joints.N
    J_m: tuple[float, float, float] = (MOTOR_ROTOR_INERTIA,) * 3
    b_q: tuple[float, float, float] = TABLE_1["f_v"]
    tau_cq: tuple[float, float, float] = TABLE_1["f_c"]
    v_s: float = TRUE_PLANT.joints.v_s
    coupling: bool = True

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "coupling":
                if not isinstance(value, bool):
                    raise ValueError(f"nominal coupling = {value!r}: expected True or False")
                continue
            entries = value if isinstance(value, tuple) else (value,)
            first = 2 if f.name == "m_r" else 1
            for i, v in enumerate(entries, start=first):
                name = f"{f.name}_{i}" if isinstance(value, tuple) else f.name
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                    raise ValueError(f"nominal {name} = {v!r}: expected a finite number")
                if f.name in POSITIVE and v <= 0.0:
                    raise ValueError(f"nominal {name} = {v!r}: expected {name} > 0 (Eq. 31 divides by it)")
            object.__setattr__(self, f.name, tuple(float(v) for v in value) if isinstance(value, tuple)
                               else float(value))

    def values(self) -> dict[str, float]:
        """The model's entries by the plant's parameter names (``m_1``, ..., ``coupling``)."""
        out: dict[str, float] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, tuple):
                first = 2 if f.name == "m_r" else 1
                out.update({f"{f.name}_{i}": v for i, v in enumerate(value, start=first)})
            else:
                out[f.name] = float(value)
        return out

    def plant_vector(self) -> np.ndarray:
        """The plant's parameter vector with this model's entries and 0 elsewhere.

        The other entries (springs, plant friction on the motor side, drive, initial
        state) do not enter Eq. 31's left side.
        """
        values = self.values()
        return np.array([values.get(name, 0.0) for name in PARAMETER_NAMES])


#: Table 1 as printed, with the true plant's gear ratios and the motor's catalogue rotor inertia.
TABLE1 = NominalModel()
