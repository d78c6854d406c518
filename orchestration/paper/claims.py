"""The paper's claims beside our measurements: what the reproduction report is made of.

Each :class:`Claim` names the paper's figure(s), says what the paper claims in our words,
what this project measured (with the number), and a verdict: the claim ``holds``, ``fails``
(the number says by how much), or ``cannot be measured here`` (the reason says why).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .exo_example import exo_metrics

#: The joints, in the order of every per-joint column.
JOINTS = ("hip", "knee", "ankle")
#: The verdicts a claim can get.
VERDICTS = ("holds", "fails", "cannot be measured here")


@dataclass(frozen=True)
class Claim:
    """One claim of the paper and our measurement of it.

    Attributes
    ----------
    figures : str
        The paper's figures or section the claim is read from, e.g. ``"Fig. 1, 4-5"``.
    claim : str
        The claim, in our words.
    measured : str
        What we measured, with the number(s) and their units.
    verdict : str
        One of :data:`VERDICTS`.
    """

    figures: str
    claim: str
    measured: str
    verdict: str

    def __post_init__(self) -> None:
        if self.verdict not in VERDICTS:
            raise ValueError(f"verdict = {self.verdict!r}: expected one of {VERDICTS}")
        for name in ("figures", "claim", "measured"):
            if not getattr(self, name):
                raise ValueError(f"{name}: expected a non-empty text")


def claims_table(claims: list[Claim]) -> str:
    """The claims as a Markdown table, one row each, in the given order."""
    lines = ["| figures | the paper claims | we measured | verdict |", "|---|---|---|---|"]
    for c in claims:
        cells = [c.figures, c.claim, c.measured, f"**{c.verdict}**"]
        lines.append("| " + " | ".join(cell.replace("|", "\\|").replace("\n", " ") for cell in cells) + " |")
    return "\n".join(lines) + "\n"


#: Example 3: "much better" tracking means an RMS error at most this share of PID's, at every joint.
MUCH_BETTER = 0.5


def _ratio(a: float, b: float) -> float:
    """a / b, with 1 for 0 / 0 and inf for a / 0 (an error-free reference run)."""
    if b == 0.0:
        return 1.0 if a == 0.0 else math.inf
    return a / b


def _per_joint(values, unit: str = "", digits: int = 3) -> str:
    return ", ".join(f"{name} {v:.{digits}g}{unit}" for name, v in zip(JOINTS, values))


def example3_claims(runs: dict, T: float) -> list[Claim]:
    """The claims of Example 3 (Figures 11-14) measured on the runs through the FMUs.

    Parameters
    ----------
    runs : dict of str to ExoRun
        The runs by controller label: ``"PID"``, ``"PID + FF"``, ``"PID + FF + PPC"``.
    T : float
        Their sample time (s).
    """
    metrics = {label: exo_metrics(run, T) for label, run in runs.items()}
    claims = []
    diverged = [label for label, run in runs.items() if run.diverged_at is not None]
    duration = max(float(run.t[-1]) for run in runs.values())
    claims.append(Claim(
        "Example 3 (hardware)", "The printed gains (Table 2) control the exoskeleton: every controller stays "
        "bounded along the gait.",
        (f"{', '.join(diverged)} diverged" if diverged else
         f"every controller stays bounded over {duration:.0f} s") + "; the largest |tau|: "
        + "; ".join(f"{label} {np.max(np.abs(run['tau'])):.3g} N m" for label, run in runs.items()),
        "fails" if diverged else "holds"))
    rms = {label: [m["RMS_e"] for m in joints] for label, joints in metrics.items()}
    ratios = [max(_ratio(rms[label][j], rms["PID"][j]) for j in range(3)) for label in ("PID + FF", "PID + FF + PPC")]
    claims.append(Claim(
        "Fig. 11", "PID + FF and PID + FF + PPC track much better than PID (taken as: RMS error at most "
        f"{MUCH_BETTER:g} of PID's at every joint).",
        "RMS error " + "; ".join(f"{label}: {_per_joint(rms[label], ' deg')}" for label in ("PID", "PID + FF",
                                                                                            "PID + FF + PPC"))
        + f"; the largest ratio to PID: {ratios[0]:.2f} (PID + FF), {ratios[1]:.2f} (PID + FF + PPC)",
        "holds" if max(ratios) <= MUCH_BETTER else "fails"))
    inside = [m["inside_fraction"] for m in metrics["PID + FF + PPC"]]
    worst = [-m["min_margin"] for m in metrics["PID + FF + PPC"]]
    claims.append(Claim(
        "Fig. 12-13", "PID + FF + PPC keeps every joint's error inside its funnel at every sample.",
        f"inside at {_per_joint([100 * v for v in inside], ' %', 4)} of the samples; the largest excursion "
        f"past a bound {_per_joint(worst, ' deg')} (negative: always inside)",
        "holds" if min(inside) == 1.0 else "fails"))
    inside_ff = [m["inside_fraction"] for m in metrics["PID + FF"]]
    claims.append(Claim(
        "Fig. 12-13", "PID + FF's error stays inside the same funnel too.",
        f"inside at {_per_joint([100 * v for v in inside_ff], ' %', 4)} of the samples",
        "holds" if min(inside_ff) == 1.0 else "fails"))
    better = [j for j in range(3) if rms["PID + FF + PPC"][j] < rms["PID + FF"][j]]
    claims.append(Claim(
        "Fig. 12-13", "PID + FF + PPC does not track better than PID + FF.",
        "RMS error PID + FF + PPC / PID + FF: "
        + _per_joint([_ratio(rms["PID + FF + PPC"][j], rms["PID + FF"][j]) for j in range(3)]),
        "fails" if better else "holds"))
    claims.append(Claim(
        "Fig. 14", "The control inputs of the three controllers (the motor torques).",
        "drawn in figure_14.png; the paper's curves are not available to compare with",
        "cannot be measured here"))
    return claims


def claims_summary(sections: list[tuple[str, list[Claim]]], extras: list[tuple[str, str]] = ()) -> str:
    """A count of the verdicts, each section's claims with their verdicts, then the extra sections
    (title, Markdown): the body of the reproduction report and of ``docs/reproduction.md``."""
    counts = {verdict: sum(c.verdict == verdict for _, claims in sections for c in claims) for verdict in VERDICTS}
    lines = ["Verdicts: " + ", ".join(f"{counts[v]} {v}" for v in VERDICTS) + ".", ""]
    for title, claims in sections:
        lines += [f"## {title}", "", claims_table(claims)]
    for title, text in extras:
        lines += [f"## {title}", "", text]
    return "\n".join(lines)


def report_page(summary: str, figures: list[tuple[str, str]]) -> str:
    """The reproduction report (``results/paper/README.md``): the :func:`claims_summary`, the figures
    (file, caption) and the tables beside them."""
    lines = ["# The paper's claims beside our measurements", "",
             "Zhang et al., *Sliding-mode control based on prescribed performance function and its application to "
             "a SEA-based lower limb exoskeleton*, Front. Robot. AI 12:1534040 (2025), reproduced by "
             "`ppc-cosim paper` (the settings as printed; what the paper does not print is listed in "
             "`docs/fidelity.md`). Every number below is measured from the runs in this folder.", "", summary]
    lines += ["## Figures", "", "Numbered as the paper's (its Figures 9-10 are photographs of the hardware).", ""]
    lines += [f"- [{caption}]({name})" for name, caption in figures]
    lines += ["", "## Tables", "",
              "- [metrics.md](metrics.md): Examples 1-2, every run (IAE, ISE, RMS, TV(u), funnel margin, "
              "Theorem 1, the loop's spectral radius, the FMU agreement)",
              "- [example3.md](example3.md): Example 3 through the FMUs, per controller and joint",
              "- [stability.md](stability.md): the exoskeleton loop linearized, every controller and posture",
              "- [example3_variants.md](example3_variants.md): Example 3 with the readings not taken",
              "- [mpc.md](mpc.md): the MPC linear part (Remark 1) against the one-step-ahead laws",
              "- [claims_examples12.md](claims_examples12.md), [eq29_readings.md](eq29_readings.md): the "
              "claims of Examples 1-2 and the four sign readings of Eq. 29",
              "- [plant.md](plant.md): the true plant's parameters (SEAExoskeleton's start values)", ""]
    return "\n".join(lines)
