"""The MPC mode of a controller FMU, added one way: law 4 of ``PPCSisoController``, mode 3 of
``PPCExoController``.

The mode's QPs are the FMU's solve stages, solved only when the mode is selected; the
selection of its results is short-circuited too, so that the other modes pay for neither
the QPs nor the judgement of their solutions. Its horizons are fixed when the FMU is built
and exposed as Integer parameters whose minimum and maximum are the built values.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from fmu_builder.spec import FmuVariable


@dataclass(frozen=True)
class MpcMode:
    """The solve stages of an MPC mode and the choice between its results and the other modes'.

    Attributes
    ----------
    selected : casadi.MX
        Nonzero when the parameters select the MPC mode.
    solve : tuple of casadi.Function
        ``solve_k(x, u, p)``: QP k's raw solution when selected, zeros otherwise.
    s : casadi.MX
        The stages' results one after the other: the fourth argument of update and output.
    """

    selected: ca.MX
    solve: tuple[ca.Function, ...]
    s: ca.MX

    @classmethod
    def build(cls, selected, arguments: Sequence, stages: Sequence[tuple[str, ca.MX]]) -> "MpcMode":
        """The mode whose QP k, named ``stages[k][0]``, gives ``stages[k][1]`` at ``arguments`` (x, u, p).
        One stage per independent QP: a failed solve voids its own part only."""
        solve = tuple(ca.Function(name, list(arguments), [ca.if_else(selected, s, ca.MX.zeros(s.numel()), True)])
                      for name, s in stages)
        return cls(selected, solve, ca.MX.sym("s", sum(s.numel() for _, s in stages)))

    def choose(self, in_mode: Sequence, otherwise: Sequence) -> list:
        """``in_mode`` when the mode is selected, else ``otherwise`` (parts of equal sizes, in order)."""
        chosen = ca.if_else(self.selected, ca.vertcat(*in_mode), ca.vertcat(*otherwise), True)
        ends = np.cumsum([part.numel() for part in otherwise])
        return [chosen[int(end - part.numel()):int(end)] for part, end in zip(otherwise, ends)]


def horizon_variables(label: str, horizon: int, moves: int, first_slot: int) -> list[FmuVariable]:
    """``mpc_horizon`` (N) and ``mpc_moves`` (M) at parameter slots ``first_slot`` and the next: Integer
    parameters fixed at the built values (minimum = maximum = start); ``label`` names the mode."""
    return [FmuVariable(name, "parameter", first_slot + k, f"{label}: {meaning} (samples), fixed when the FMU "
                        "is built", start=value, type="Integer", minimum=value, maximum=value)
            for k, (name, value, meaning) in enumerate((("mpc_horizon", horizon, "prediction horizon N"),
                                                        ("mpc_moves", moves, "control horizon M")))]
