"""Parameters of the SEA exoskeleton leg: links, series-elastic joints, current loops.

The plant is the planar hip-knee-ankle chain of :mod:`plant_fmu.sea_model`
(thigh, shank, foot; the trunk is fixed in space), driven by motor torque.
Every value below is either taken from a stated source or marked ASSUMED.

The defaults of the dataclasses are the **true plant** (:data:`TRUE_PLANT`): the
exoskeleton alone, as the paper's Example 3 ran it (scaled gait angles chosen to
test the controllers, no wearer described). Its links are the physical entries of
the paper's Table 1 (:data:`TABLE_1`); what Table 1 does not give, or gives
unphysically, is stated per field. The values the paper does not print
(spring, gear, rotor, drive friction, current loop) were chosen within
physically plausible ranges by one criterion: the linearized closed loop of
every controller of Example 3 with the gains as printed (Table 2) must be
stable at standing and along the gait
(:func:`orchestration.paper.stability.exo_stability_table`), because those gains
ran on the hardware. No value was chosen by a tracking result.

The paper's joints are modules of one design ("six modular joints", two legs of
hip, knee and ankle), so gear, rotor and drive friction are the same at every
joint; only the spring differs at the ankle (see :class:`JointParameters`).
The drive friction is Table 1's ankle entry: the foot's own dynamics are nearly
nil (first moment 0.0024 kg m, gravity torque below 0.024 N m), so the ankle
identification measures the drive module almost alone, while the hip and knee
estimates share their regressors with large gravity and inertia terms (their
J_1 < 0 shows how far off they are). The hip's and knee's entries, 3.3 and
3.7 N m s/rad, cannot be the truth of this hip: a PI controller on a joint of
inertia J and damping b needs ``b (Kp + k_g) > J Ki / T`` (Routh, rigid joint,
k_g the gravity stiffness), that is b > 8.6 N m s/rad for the hip's
J = 0.89 kg m^2 (link and rotor, standing) and the printed Kp = 300 N m/rad,
Ki = 3 N m/rad per sample. Twice the ankle's entry would make every printed
loop stable too, but its drive would need 127 N m to turn the knee at the gait's
5.1 rad/s, beyond any exoskeleton joint's budget.

The printed feed-forward of Eq. 33, evaluated at the measured state, adds the
nominal inertias times accelerations from backward differences: one sample late,
it cancels whatever inertia the nominal model knows exactly, and the loop then
rests on the damping that is left. The nominal model knows the links from
Table 1 and the rotors from the motor's catalogue; the gear's input inertia and
the spring's damping are what keep those loops stable
(:func:`orchestration.paper.stability.exo_stability_table` shows each undone).

The controllers' nominal model is Table 1 itself (:mod:`controller_fmu.nominal_model`);
as a true plant its negative inertia and negative viscous friction are refused.

Sources
-------
* [T1] Zhang et al., Front. Robot. AI 12:1534040 (2025), Table 1 (the identified
  exoskeleton) and Example 3 (six modular joints, current loops, 1 kHz EtherCAT).
* [A]  D. Accoto et al., "Design and characterization of a novel high-power
  series elastic actuator for a lower limb robotic orthosis", Int. J. Adv.
  Robot. Syst. 10:359 (2013), doi:10.5772/56927: a hip/knee SEA of a lower-limb
  wearable robot, torsion spring of 272.25 N m/rad.
* [TR] I. Tregear, A. Aktas, F. Rodriguez y Baena, "Investigating the effect of a
  series elastic actuation retrofit to black-box actuators", arXiv:2605.24127
  (2026): a rotary SEA with a torsional element of 2155.4 N m/rad.
* [M]  Maxon EC 45 flat brushless motor class (catalogue): rotor inertias of the
  order of 1e-5 kg m^2.

Parameter vector
----------------
:func:`parameter_vector` flattens a :class:`SeaParameters` in the order of
:data:`PARAMETER_NAMES` (index ``i`` of a per-joint or per-link value is 1 for
hip / thigh, 2 for knee / shank, 3 for ankle / foot); :data:`PARAMETER_UNITS`
and :data:`PARAMETER_DESCRIPTIONS` give each entry's unit and meaning, so an
FMU builder can expose every entry as an FMU parameter.
"""

from __future__ import annotations

import functools
import math
import re
import sys
from dataclasses import dataclass, field, fields

import numpy as np

from fmu_builder.spec import ParameterCheck, range_error

# --- the paper's Table 1 -------------------------------------------------------------------

#: [T1] Table 1 as printed, per joint hip, knee, ankle: the controller's identified model.
#: ``L`` has no ankle entry. ``J`` and ``f_v`` hold values no physical joint can have
#: (J_1 < 0, f_v < 0), so the table is a nominal model, never a true plant.
TABLE_1 = {
    "m": (2.09, 1.6, 0.55),            # kg
    "m_L_c": (0.1567, 0.0689, 0.0024),  # kg m
    "L": (0.37, 0.36),                 # m
    "J": (-0.304, 0.0002, 0.0097),     # kg m^2
    "f_c": (0.0847, 0.6758, 1.7567),   # N m
    "f_v": (-3.2967, -3.7335, -12.2408),  # N m s/rad
}

#: [M] Rotor inertia of the joint motor, as its catalogue gives it (kg m^2): the motor alone.
MOTOR_ROTOR_INERTIA = 1.8e-5
#: Input inertia of the strain-wave gear (its wave generator, turning with the rotor), motor
#: side (kg m^2). ASSUMED 0.8e-5, the order of a gear of this joint's torque class.
GEAR_INPUT_INERTIA = 0.8e-5

# --- units, ranges and validation ----------------------------------------------------------

_BASE_UNITS = {
    "l": "m", "c": "m", "m": "kg", "I": "kg.m2", "m_r": "kg", "g": "m/s2",
    "N": "-", "J_m": "kg.m2", "K": "N.m/rad", "D": "N.m.s/rad", "b_q": "N.m.s/rad",
    "tau_cq": "N.m", "b_m": "N.m.s/rad", "tau_cm": "N.m", "v_s": "rad/s",
    "T_c": "s", "q_0": "rad", "coupling": "-",
}
#: Allowed range of each kind of entry: (lower, upper, lower bound strict). Checked by the
#: dataclasses and carried into the FMU parameters' min/max.
_BASE_RANGE = {
    "l": (0.0, math.inf, True), "c": (0.0, math.inf, False), "m": (0.0, math.inf, True),
    "I": (0.0, math.inf, True), "m_r": (0.0, math.inf, False), "g": (0.0, math.inf, False),
    "N": (0.0, math.inf, True), "J_m": (0.0, math.inf, True), "K": (0.0, math.inf, True),
    "D": (0.0, math.inf, False), "b_q": (0.0, math.inf, False), "tau_cq": (0.0, math.inf, False),
    "b_m": (0.0, math.inf, False), "tau_cm": (0.0, math.inf, False), "v_s": (0.0, math.inf, True),
    "T_c": (0.0, math.inf, True),
    "q_0": (-math.pi, math.pi, False), "coupling": (0.0, 1.0, False),
}



def fmi_name(name: str) -> str:
    """``K_1`` -> ``K[1]``: the model's indexed names in FMI structured form, as the FMU names its parameters."""
    return re.sub(r"_([0-9]+)$", r"[\1]", name)


def _check(entry: str, base: str, v) -> float:
    """``v`` as the entry ``entry`` of the parameter vector; ValueError with the FMU's message if the FMU
    would refuse it (not finite, outside :data:`PARAMETER_RANGES`)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"parameter {fmi_name(entry)} = {v!r}: expected a finite number ({_BASE_UNITS[base]})")
    error = range_error(fmi_name(entry), float(v), *PARAMETER_RANGES[entry])
    if error is not None:
        raise ValueError(error)
    return float(v)


def _vector(obj: object, name: str, n: int, first: int = 1) -> tuple[float, ...]:
    """Validate the tuple field ``name``: n finite values within ``_BASE_RANGE[name]``.

    Raises ValueError naming the entry as in :data:`PARAMETER_NAMES`, e.g. ``K_2``.
    """
    values = getattr(obj, name)
    try:
        values = tuple(values)
    except TypeError:
        raise ValueError(f"{name} = {values!r}: expected {n} values ({_BASE_UNITS[name]})") from None
    if len(values) != n:
        raise ValueError(f"{name} = {values!r}: expected {n} values ({_BASE_UNITS[name]}), got {len(values)}")
    out = tuple(_check(f"{name}_{i}", name, v) for i, v in enumerate(values, start=first))
    object.__setattr__(obj, name, out)
    return out


def _scalar(obj: object, name: str) -> float:
    """Validate the scalar field ``name``: finite, within ``_BASE_RANGE[name]``."""
    value = _check(name, name, getattr(obj, name))
    object.__setattr__(obj, name, value)
    return value


# --- parameter sets -------------------------------------------------------------------------


@dataclass(frozen=True)
class LinkParameters:
    """Rigid links of the exoskeleton leg: thigh (1), shank (2), foot (3).

    The true plant is the exoskeleton alone, as the paper ran it: its Table 1 ([T1])
    is the identified model of the exoskeleton's links, and the experiment tracks
    scaled gait angles, not a wearer's own walking. Table 1's masses, first moments
    and lengths are physical and are taken as the truth; its inertias are replaced
    where no rigid link could have them.

    Attributes
    ----------
    l : tuple of 2 float
        Joint-to-joint lengths of thigh and shank (m), > 0. Source: [T1] L, 0.37 and 0.36.
    c : tuple of 3 float
        Distance of each link's centre of mass from its proximal joint, along the
        link axis (m); ``0 <= c_i <= l_i`` for thigh and shank, ``c_3 >= 0``.
        Source: [T1] m L_c divided by m: 0.0750, 0.0431, 0.00436.
    m : tuple of 3 float
        Link masses, each the whole body moving with the link, its drive parts
        included (kg), > 0. Source: [T1] m, 2.09, 1.6, 0.55.
    I : tuple of 3 float
        Link inertias about the centre of mass, normal to the sagittal plane (kg m^2), > 0.
        Foot: [T1] J_3 = 0.0097 (a radius of gyration of 0.13 m, plausible for a foot
        plate). Thigh and shank: [T1] prints J_1 = -0.304 (impossible) and J_2 = 0.0002
        (a radius of gyration of 3 % of the link length, as no 0.36 m link has), so both
        are ASSUMED those of a uniform bar of the link's mass and length, ``m l^2 / 12``:
        0.0238 and 0.0173.
    m_r : tuple of 2 float
        Masses of the knee drive (carried by the thigh) and of the ankle drive
        (carried by the shank) as point masses on the joint axes (kg), >= 0. 0: [T1]'s
        link masses and first moments already hold every part that moves with a link,
        the drives included, so the drive masses are not added a second time.
    g : float
        Gravitational acceleration (m/s^2), >= 0. Standard value 9.81.
    """

    l: tuple[float, float] = TABLE_1["L"]
    c: tuple[float, float, float] = tuple(f / m for f, m in zip(TABLE_1["m_L_c"], TABLE_1["m"]))
    m: tuple[float, float, float] = TABLE_1["m"]
    I: tuple[float, float, float] = (TABLE_1["m"][0] * TABLE_1["L"][0] ** 2 / 12.0,
                                     TABLE_1["m"][1] * TABLE_1["L"][1] ** 2 / 12.0, TABLE_1["J"][2])
    m_r: tuple[float, float] = (0.0, 0.0)
    g: float = 9.81

    def __post_init__(self) -> None:
        l, c = _vector(self, "l", 2), _vector(self, "c", 3)
        link_check().raise_errors({"l[1]": l[0], "l[2]": l[1], "c[1]": c[0], "c[2]": c[1]})
        _vector(self, "m", 3)
        _vector(self, "I", 3)
        _vector(self, "m_r", 2, first=2)
        _scalar(self, "g")


@dataclass(frozen=True)
class JointParameters:
    """Series-elastic joints hip (1), knee (2), ankle (3): gear, rotor, spring, friction.

    Motor angles, torques and friction are referred to the link side (through the gear
    ratio N), so that the spring deflection is ``theta_m - q``.

    Attributes
    ----------
    N : tuple of 3 float
        Gear ratios (-), > 0. ASSUMED 100 at every joint (a strain-wave gear, whose
        standard ratios run from 30 to 160).
    J_m : tuple of 3 float
        Inertia turning with the rotor about its axis, motor side (kg m^2), > 0: the motor's
        rotor (:data:`MOTOR_ROTOR_INERTIA`, [M] class) and the gear's wave generator
        (:data:`GEAR_INPUT_INERTIA`, ASSUMED), 2.6e-5; with N = 100, B = 0.26 kg m^2 at
        the joint. A model built from the motor's catalogue misses the gear's share.
    K : tuple of 3 float
        Spring stiffnesses (N m/rad), > 0. Hip and knee: ASSUMED 1000, between the
        272.25 of [A] and the 2155.4 of [TR]; [A]'s 272.25 at the hip leaves the
        printed hip gains unstable with this leg (the stability table shows it).
        Ankle: 272.25, the spring of [A]: the foot needs little torque, and 1000 N m/rad
        on its 0.0097 kg m^2 would put the ankle's spring mode at 52 Hz, which
        the fixed 0.25 ms RK4 substep does not integrate to the energy accuracy the
        tests require (drift 9e-6 of the exchangeable energy over 10 s, bound 1e-6).
    D : tuple of 3 float
        Damping across the spring (N m s/rad), >= 0. ASSUMED 10 (a damping ratio of 0.4
        of the hip's spring mode, the light foot's overdamped): with 0.5, the damping of
        a bare steel spring, the printed feed-forward modes are unstable at the ankle
        (the stability table shows it). Table 1 cannot show it: in steady motion the
        spring does not deflect at a rate.
    b_q : tuple of 3 float
        Link-side viscous friction of the joint bearing (N m s/rad), >= 0. ASSUMED 0.05,
        rolling bearings, far below the drive's.
    tau_cq : tuple of 3 float
        Link-side Coulomb friction of the joint bearing (N m), >= 0. ASSUMED 0.05.
    b_m : tuple of 3 float
        Motor-side viscous friction (motor and gear), referred to the link side
        (N m s/rad), >= 0. Source: [T1] |f_v| of the ankle, 12.2408, for every module
        (the module docstring says why not the hip's and knee's).
    tau_cm : tuple of 3 float
        Motor-side Coulomb friction, referred to the link side (N m), >= 0. Source:
        [T1] f_c of the ankle, 1.7567, for every module.
    v_s : float
        Velocity scale of the smoothed Coulomb friction ``tau_c tanh(v / v_s)`` (rad/s),
        > 0. ASSUMED 0.01: the friction reaches 76 % of its level at 0.01 rad/s.
    """

    N: tuple[float, float, float] = (100.0, 100.0, 100.0)
    J_m: tuple[float, float, float] = (MOTOR_ROTOR_INERTIA + GEAR_INPUT_INERTIA,) * 3
    K: tuple[float, float, float] = (1000.0, 1000.0, 272.25)
    D: tuple[float, float, float] = (10.0, 10.0, 10.0)
    b_q: tuple[float, float, float] = (0.05, 0.05, 0.05)
    tau_cq: tuple[float, float, float] = (0.05, 0.05, 0.05)
    b_m: tuple[float, float, float] = (abs(TABLE_1["f_v"][2]),) * 3
    tau_cm: tuple[float, float, float] = (TABLE_1["f_c"][2],) * 3
    v_s: float = 0.01

    def __post_init__(self) -> None:
        for name in ("N", "J_m", "K", "D", "b_q", "tau_cq", "b_m", "tau_cm"):
            _vector(self, name, 3)
        _scalar(self, "v_s")

    @property
    def B(self) -> tuple[float, float, float]:
        """Reflected rotor inertias ``J_m N^2`` (kg m^2)."""
        return tuple(j * n * n for j, n in zip(self.J_m, self.N))


@dataclass(frozen=True)
class DriveParameters:
    """Current loops of the joints: the commanded motor torque becomes the motor torque.

    ``T_c dtau_m/dt = tau_cmd - tau_m`` (see :mod:`plant_fmu.sea_model`).

    Attributes
    ----------
    T_c : float
        Time constant of the current loop, a first-order lag (s), > 0. ASSUMED 5e-4
        (a bandwidth of 318 Hz): the response of the joint's servo drive to its torque
        command, the current loop together with the drive's handling of the command
        that arrives once per 1 ms cycle. A faster loop (servo drives close their
        current loops at up to a few kHz) is as stable in the model (the lag is
        integrated exactly), but its fast torque transient within each 0.25 ms RK4
        substep costs accuracy: at T_c = 0.16 ms the link angles of 2 s of gait-like
        motion are 1.6e-6 rad off a tight reference, against 1.0e-7 at 0.5 ms.
    """

    T_c: float = 5e-4

    def __post_init__(self) -> None:
        _scalar(self, "T_c")


@dataclass(frozen=True)
class SeaParameters:
    """Complete parameter set of the SEA exoskeleton plant.

    Attributes
    ----------
    links : LinkParameters
        Links of the leg.
    joints : JointParameters
        Series-elastic joints.
    drive : DriveParameters
        Current loops of the joints.
    q_0 : tuple of 3 float
        Initial link angles hip, knee, ankle (rad), each in [-pi, pi]; see
        :func:`plant_fmu.sea_model.sea_initial_state`. Default 0: leg hanging straight,
        foot at right angles to the shank.
    coupling : bool
        True: the complete model with the rotor-link coupling S (Eq. 31-32). False: S = 0
        (the reduced model, whose rotor kinetic energy is the spin relative to the carrying
        link only), kept for comparison.
    """

    links: LinkParameters = field(default_factory=LinkParameters)
    joints: JointParameters = field(default_factory=JointParameters)
    drive: DriveParameters = field(default_factory=DriveParameters)
    q_0: tuple[float, float, float] = (0.0, 0.0, 0.0)
    coupling: bool = True

    def __post_init__(self) -> None:
        for name, kind in (("links", LinkParameters), ("joints", JointParameters),
                           ("drive", DriveParameters)):
            if not isinstance(getattr(self, name), kind):
                raise ValueError(f"{name} = {getattr(self, name)!r}: expected a {kind.__name__}")
        _vector(self, "q_0", 3)
        if not isinstance(self.coupling, bool):
            raise ValueError(f"coupling = {self.coupling!r}: expected True or False")


# --- flat parameter vector ------------------------------------------------------------------


def _indexed(name: str, n: int, first: int = 1) -> tuple[str, ...]:
    return tuple(f"{name}_{i}" for i in range(first, first + n))


#: Names of the entries of :func:`parameter_vector`, in order.
PARAMETER_NAMES: tuple[str, ...] = (
    _indexed("l", 2) + _indexed("c", 3) + _indexed("m", 3) + _indexed("I", 3)
    + _indexed("m_r", 2, first=2) + ("g",)
    + _indexed("N", 3) + _indexed("J_m", 3) + _indexed("K", 3) + _indexed("D", 3)
    + _indexed("b_q", 3) + _indexed("tau_cq", 3) + _indexed("b_m", 3) + _indexed("tau_cm", 3)
    + ("v_s",)
    + ("T_c",)
    + _indexed("q_0", 3) + ("coupling",)
)

_BASE_DESCRIPTIONS = {
    "l": "joint-to-joint length of the {link}",
    "c": "centre of mass of the {link} from its proximal joint",
    "m": "mass of the {link}",
    "I": "inertia of the {link} about its centre of mass",
    "m_r": "mass of the {joint} drive, a point mass on the {joint} axis",
    "g": "gravitational acceleration",
    "N": "gear ratio of the {joint} drive",
    "J_m": "inertia turning with the {joint} rotor (motor and gear input), motor side",
    "K": "stiffness of the {joint} spring",
    "D": "damping of the {joint} spring",
    "b_q": "viscous friction of the {joint}, link side",
    "tau_cq": "Coulomb friction of the {joint}, link side",
    "b_m": "viscous friction of the {joint} motor and gear, referred to the link side",
    "tau_cm": "Coulomb friction of the {joint} motor and gear, referred to the link side",
    "v_s": "velocity scale of the smoothed Coulomb friction tanh(v/v_s)",
    "T_c": "time constant of the current loops (first-order lag)",
    "q_0": "initial {joint} angle",
    "coupling": "1: complete model with rotor-link coupling S (Eq. 31-32); 0: S = 0",
}
_LINKS = ("thigh", "shank", "foot")
#: The joints, in the order of every per-joint vector (index 1, 2, 3).
JOINT_NAMES = ("hip", "knee", "ankle")


def _split_name(name: str) -> tuple[str, int | None]:
    base, _, index = name.rpartition("_")
    if index.isdigit():
        return base, int(index)
    return name, None


def _unit_and_description(name: str) -> tuple[str, str]:
    base, index = _split_name(name)
    text = _BASE_DESCRIPTIONS[base]
    if index is not None:
        text = text.format(link=_LINKS[index - 1], joint=JOINT_NAMES[index - 1])
    return _BASE_UNITS[base], text


#: (minimum, maximum) of each entry of :data:`PARAMETER_NAMES`, as FMU parameter ranges
#: (a strict lower bound 0 becomes the smallest positive double).
PARAMETER_RANGES: dict[str, tuple[float, float]] = {
    n: ((sys.float_info.min if _BASE_RANGE[b][2] else _BASE_RANGE[b][0]), _BASE_RANGE[b][1])
    for n, b in ((n, _split_name(n)[0]) for n in PARAMETER_NAMES)
}



@functools.cache
def link_check() -> ParameterCheck:
    """The condition across entries, on the FMU's names: each centre of mass on its link, ``c_i <= l_i``
    (thigh and shank). The SEAExoskeleton FMU checks it as :class:`LinkParameters` does."""
    return ParameterCheck.of("sea_link_check", ("l[1]", "l[2]", "c[1]", "c[2]"), tuple(
        (lambda P, i=i: P[f"c[{i}]"] > P[f"l[{i}]"], f"c[{i}]: expected c[{i}] <= l[{i}] (m)") for i in (1, 2)))


#: Unit of each entry of :data:`PARAMETER_NAMES`.
PARAMETER_UNITS: dict[str, str] = {n: _unit_and_description(n)[0] for n in PARAMETER_NAMES}
#: Description of each entry of :data:`PARAMETER_NAMES`.
PARAMETER_DESCRIPTIONS: dict[str, str] = {n: _unit_and_description(n)[1] for n in PARAMETER_NAMES}


def parameter_vector(params: SeaParameters) -> np.ndarray:
    """Flatten ``params`` into the numeric ``p`` of the model functions.

    Parameters
    ----------
    params : SeaParameters
        The parameter set.

    Returns
    -------
    numpy.ndarray
        ``p``, one entry per name of :data:`PARAMETER_NAMES`, in that order.
    """
    if not isinstance(params, SeaParameters):
        raise ValueError(f"params = {params!r}: expected a SeaParameters")
    groups = {
        "links": params.links, "joints": params.joints, "drive": params.drive,
    }
    values: dict[str, float] = {}
    for group in groups.values():
        for f in fields(group):
            value = getattr(group, f.name)
            if isinstance(value, tuple):
                first = 2 if f.name == "m_r" else 1
                for i, v in enumerate(value, start=first):
                    values[f"{f.name}_{i}"] = v
            else:
                values[f.name] = value
    for i, v in enumerate(params.q_0, start=1):
        values[f"q_0_{i}"] = v
    values["coupling"] = 1.0 if params.coupling else 0.0
    return np.array([values[name] for name in PARAMETER_NAMES], dtype=float)


#: The true plant: the dataclass defaults.
TRUE_PLANT = SeaParameters()
