"""ARX plant of the paper's Examples 1-2, in the convention of Eq. 1-2.

    y(k) = -sum_{i=1..na} a_i y(k-i) + sum_{j=1..nb} b_j u(k-j) + zeta(k)

i.e. ``A(z^-1) y = B(z^-1) u + zeta`` with ``A = 1 + a_1 z^-1 + ...`` and
``B = b_1 z^-1 + ...``. The same convention is used for the controller's
nominal model, so "a_1 + 0.3" (Example 2) always means the coefficient of
``A(z^-1)``.

=========  ==========================================  =========
symbol     meaning                                     unit
=========  ==========================================  =========
``y``      plant output                                of y
``u``      plant input (control)                       of u
``a``      coefficients a_1..a_na of A(z^-1)           -
``b``      coefficients b_1..b_nb of B(z^-1)           of y / u
``zeta``   unmodeled term / disturbance (Eq. 1, 30)    of y
=========  ==========================================  =========

Sign reading of Eq. 29-30: Eq. 29 is read as the recursion with all plus signs,
``y(k+1) = a1 y(k) + a2 y(k-1) + b1 u(k) + b2 u(k-1)`` with the printed a1 = -0.1903,
a2 = -0.00906, b1 = 0.4906, b2 = 0.04723: the one reading of the four sign choices of
the a-terms under which Example 2's estimates (a1 + 0.3, a2 + 0.7, b1 - 0.1, b2 - 0.02)
leave exactly Eq. 30 as the model error (:mod:`orchestration.paper.examples` tabulates
all four). :func:`arx_from_recursion` converts such a recursion into this module's
convention (``a_i = -a_i`` of the recursion), so the printed numbers are typed as printed:
:data:`EXAMPLE1_PLANT`. When the controller's estimates are ``a_hat``, ``b_hat`` (this
convention), the model error it sees is

    zeta(k) = sum_i (a_hat_i - a_i) y(k-i) - sum_j (b_hat_j - b_j) u(k-j),

so that the true plant is exactly "nominal model + zeta";
:func:`model_error` returns that term as an ARX pair.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from fmu_builder.spec import range_error


@dataclass(frozen=True)
class ArxModel:
    """ARX model of Eq. 1-2.

    Attributes
    ----------
    a : tuple of float
        a_1..a_na, coefficients of A(z^-1) = 1 + a_1 z^-1 + ... (-); na >= 1.
    b : tuple of float
        b_1..b_nb, coefficients of B(z^-1) = b_1 z^-1 + ... (unit of y per unit of u); nb >= 1.
    """

    a: tuple[float, ...]
    b: tuple[float, ...]

    def __post_init__(self) -> None:
        for name in ("a", "b"):
            values = tuple(float(v) for v in getattr(self, name))
            if len(values) < 1:
                raise ValueError(f"{name}: expected at least one coefficient (order >= 1), got none")
            for i, v in enumerate(values, start=1):
                _require_finite(f"{name}[{i}]", v)
            object.__setattr__(self, name, values)

    @property
    def na(self) -> int:
        """Order of A(z^-1)."""
        return len(self.a)

    @property
    def nb(self) -> int:
        """Order of B(z^-1)."""
        return len(self.b)

    def perturbed(self, da: tuple[float, ...], db: tuple[float, ...]) -> "ArxModel":
        """Model with ``a_i + da_i`` and ``b_j + db_j`` (missing entries add 0)."""
        a = tuple(v + (da[i] if i < len(da) else 0.0) for i, v in enumerate(self.a))
        b = tuple(v + (db[j] if j < len(db) else 0.0) for j, v in enumerate(self.b))
        return ArxModel(a, b)


def _require_finite(name: str, value: float) -> None:
    """Raise ValueError with the FMUs' message (ARXPlant, PPCSisoController) if ``value`` is not finite."""
    error = range_error(name, value, -math.inf, math.inf)
    if error is not None:
        raise ValueError(error)


def arx_from_recursion(c_y: tuple[float, ...], c_u: tuple[float, ...]) -> ArxModel:
    """The :class:`ArxModel` of a model written as a recursion with plus signs.

    Parameters
    ----------
    c_y : tuple of float
        ``c_1, c_2, ...`` of ``y(k+1) = c_1 y(k) + c_2 y(k-1) + ... + d_1 u(k) + d_2 u(k-1) + ...`` (-).
    c_u : tuple of float
        ``d_1, d_2, ...`` (unit of y per unit of u).

    Returns
    -------
    ArxModel
        In the convention of Eq. 1-2: ``a_i = -c_i``, ``b_j = d_j``.
    """
    return ArxModel(tuple(-float(c) for c in c_y), tuple(c_u))


#: Eq. 29 as printed: a1, a2 of the recursion y(k+1) = a1 y(k) + a2 y(k-1) + b1 u(k) + b2 u(k-1).
EQ29_A = (-0.1903, -0.00906)
#: Eq. 29 as printed: b1, b2 (unit of y per unit of u).
EQ29_B = (0.4906, 0.04723)
#: The plant of Examples 1-2 (Eq. 29, read with all plus signs) in the convention of Eq. 1-2:
#: a = (0.1903, 0.00906), b = (0.4906, 0.04723).
EXAMPLE1_PLANT = arx_from_recursion(EQ29_A, EQ29_B)
#: Sample time T of Examples 1-2 as printed (s): the default of the ARX plant FMU and of the SISO controller.
EXAMPLE1_T = 5e-4


def model_error(true: ArxModel, nominal: ArxModel) -> tuple[np.ndarray, np.ndarray]:
    """The Eq. 30 model error of ``nominal`` against ``true``, as ARX coefficients.

    Returns
    -------
    c_y, c_u : numpy.ndarray
        ``zeta(k) = sum_i c_y[i-1] y(k-i) + sum_j c_u[j-1] u(k-j)``, so that
        ``true`` equals ``nominal`` plus this zeta at every sample.
    """
    na = max(true.na, nominal.na)
    nb = max(true.nb, nominal.nb)
    a_true, a_nom = _padded(true.a, na), _padded(nominal.a, na)
    b_true, b_nom = _padded(true.b, nb), _padded(nominal.b, nb)
    return a_nom - a_true, b_true - b_nom


def _padded(values: tuple[float, ...], n: int) -> np.ndarray:
    out = np.zeros(n)
    out[: len(values)] = values
    return out


def shift_history(newest, history, length: int):
    """``[newest, history...]`` cut to ``length`` entries: a shift register of past samples.

    Spelled out because CasADi slices a 1-by-1 expression to ``[:0]`` as a
    structural zero of size 1, not as an empty vector.
    """
    if length == 0:
        return ca.SX(0, 1)
    return ca.vertcat(newest, history)[:length]


def arx_step_function(na: int, nb: int) -> ca.Function:
    """CasADi step of the ARX plant, the single source of its dynamics.

    ``arx_step(x, u, zeta_next, a, b) -> (y_next, x_next)``, where the state is
    ``x = [y(k), ..., y(k-na+1), u(k-1), ..., u(k-nb+1)]`` (na + nb - 1 values),
    ``u = u(k)`` and ``zeta_next = zeta(k+1)``; ``y_next = y(k+1)`` by Eq. 1.
    """
    if na < 1 or nb < 1:
        raise ValueError(f"orders na = {na}, nb = {nb}: expected na >= 1 and nb >= 1")
    y_hist = ca.SX.sym("y_hist", na)  # y(k), ..., y(k-na+1)
    u_past = ca.SX.sym("u_past", nb - 1)  # u(k-1), ..., u(k-nb+1)
    x = ca.vertcat(y_hist, u_past)  # built from parts: CasADi slices of a 1-by-1 are not empty
    u = ca.SX.sym("u")
    zeta_next = ca.SX.sym("zeta_next")
    a = ca.SX.sym("a", na)
    b = ca.SX.sym("b", nb)
    u_hist = ca.vertcat(u, u_past)  # u(k), ..., u(k-nb+1)
    y_next = -ca.dot(a, y_hist) + ca.dot(b, u_hist) + zeta_next
    x_next = ca.vertcat(shift_history(y_next, y_hist, na), shift_history(u, u_past, nb - 1))
    return ca.Function(
        "arx_step",
        [x, u, zeta_next, a, b],
        [y_next, x_next],
        ["x", "u", "zeta_next", "a", "b"],
        ["y_next", "x_next"],
    )


def rest_input(model: ArxModel, y0: float) -> float:
    """The constant input that holds the plant at rest at ``y0``: ``A(1) y0 / B(1)``.

    0 when ``B(1) = 0`` (no input holds a non-zero rest then; the plant starts moving).
    """
    gain = sum(model.b)
    return (1.0 + sum(model.a)) * y0 / gain if gain != 0.0 else 0.0


class ArxPlant:
    """Simulated ARX plant: holds the history, steps by the CasADi ``arx_step``.

    Parameters
    ----------
    model : ArxModel
        The plant's coefficients.
    y0 : float
        Output at rest before and at k = 0 (unit of y); the past inputs are the
        rest input :func:`rest_input` that holds it there.
    """

    def __init__(self, model: ArxModel, y0: float = 0.0) -> None:
        _require_finite("y_0", y0)  # the ARXPlant FMU's name
        self.model = model
        self._step = arx_step_function(model.na, model.nb)
        self._a = np.array(model.a)
        self._b = np.array(model.b)
        self._x = np.concatenate([np.full(model.na, float(y0)), np.full(model.nb - 1, rest_input(model, y0))])

    @property
    def y(self) -> float:
        """Current output y(k) (unit of y)."""
        return float(self._x[0])

    def step(self, u: float, zeta_next: float = 0.0) -> float:
        """Apply u(k) and return y(k+1); ``zeta_next`` is zeta(k+1) of Eq. 1."""
        y_next, x_next = self._step(self._x, u, zeta_next, self._a, self._b)
        self._x = np.asarray(x_next).ravel()
        return float(y_next)
