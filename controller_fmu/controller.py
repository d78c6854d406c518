"""Python shell around a pure CasADi law: state in, (u, diagnostics) out, explicit commit.

The law functions are pure ``step(x, w, p) -> (u, x_next, diag)``. This shell
keeps ``x``, evaluates the law for the current inputs (:meth:`evaluate`,
repeatable, changes nothing) and commits the state of that evaluation
(:meth:`commit`), which is the timing of an FMU: outputs computed from the
inputs and the current state, state advanced in ``fmi2DoStep``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import casadi as ca
import numpy as np

from plant_fmu.arx import ArxModel

from . import mpc_laws
from .siso_laws import (
    DIAGNOSTICS,
    INPUT_NAMES,
    SisoLawParameters,
    check_model_for_law,
    initial_state,
    law_function,
    parameter_vector,
)


@dataclass(frozen=True)
class StepResult:
    """One evaluation of a law: the control and its named diagnostics."""

    u: float
    diagnostics: Mapping[str, float]


class SisoController:
    """A SISO PPC law on a nominal ARX model.

    Parameters
    ----------
    model : ArxModel
        Nominal model the law inverts (Eq. 1-2 convention).
    params : SisoLawParameters
        Which law and its tuning.

    Raises
    ------
    ValueError
        If the law would divide by ``b_1 = 0`` (see
        :func:`~controller_fmu.siso_laws.check_model_for_law`).
    """

    def __init__(self, model: ArxModel, params: SisoLawParameters) -> None:
        check_model_for_law(model, params)
        self.model = model
        self.params = params
        self.function: ca.Function = law_function(params.law, model.na, model.nb)
        self._p = parameter_vector(model, params)
        self.state = initial_state(model.na, model.nb, params.funnel)
        self.diagnostic_names: tuple[str, ...] = tuple(DIAGNOSTICS)
        self._pending: np.ndarray | None = None

    def evaluate(self, y: float, y_ref: float, y_ref_next: float) -> StepResult:
        """u(k) from y(k), y_d(k), y_d(k+1) (unit of y) and the current state.

        Raises
        ------
        ValueError
            If an input is NaN or infinite (the CasADi law itself would hold
            the last control; from Python a clear error is more useful).
        """
        inputs = (y, y_ref, y_ref_next)
        for name, value in zip(INPUT_NAMES, inputs):
            if not math.isfinite(value):
                raise ValueError(f"input {name} = {value!r}: expected a finite number")
        u, x_next, diag = self._law(ca.DM(inputs))
        self._pending = np.asarray(x_next).ravel()
        return StepResult(float(u), dict(zip(self.diagnostic_names, np.asarray(diag).ravel())))

    def _law(self, w: ca.DM):
        return self.function(self.state, w, self._p)

    def commit(self) -> None:
        """Advance the state to that of the last :meth:`evaluate`."""
        if self._pending is None:
            raise RuntimeError("commit() called before evaluate(): nothing to commit")
        self.state = self._pending
        self._pending = None

    def step(self, y: float, y_ref: float, y_ref_next: float) -> StepResult:
        """:meth:`evaluate` then :meth:`commit`."""
        result = self.evaluate(y, y_ref, y_ref_next)
        self.commit()
        return result


class MpcController(SisoController):
    """The MPC (or MPC-PPC) linear part of :mod:`controller_fmu.mpc_laws` on a nominal ARX model.

    ``params`` gives the funnel, the reaching law and |u| <= u_max (its ``law`` is not used:
    the fallback is always Eq. 24's OSAC-PPC increment); ``mpc`` the horizon, weights and
    |du| <= du_max.
    """

    def __init__(self, model: ArxModel, params: SisoLawParameters, mpc: mpc_laws.MpcParameters) -> None:
        super().__init__(model, params)
        self.mpc = mpc
        self.solve = mpc_laws.mpc_solve_function(model.na, model.nb, mpc.horizon, mpc.moves, mpc.max_iter,
                                                 mpc.qp_solver)
        self.function = mpc_laws.mpc_law_function(model.na, model.nb, mpc.horizon, mpc.moves)
        self._p = mpc_laws.parameter_vector(model, params, mpc)
        self.state = mpc_laws.initial_state(model.na, model.nb, params, mpc.moves)
        self.diagnostic_names = mpc_laws.DIAGNOSTICS

    def _law(self, w: ca.DM):
        return self.function(self.state, w, self._p, self.solve(self.state, w, self._p))
