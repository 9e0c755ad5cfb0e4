"""Feedback gains from requested closed-loop poles: the error dynamics of order ``r``

    e^(r) + a_(r-1) e^(r-1) + ... + a_1 e' + a_0 e = 0,        e = y~ - y,

of the stabilised output (8) (``r = 2``: ``a_1 = alpha``, ``a_0 = beta``) and of the higher-order law (33).
The gains are the coefficients of ``prod (s - p_i)``; a user asks for poles or a bandwidth, never for raw
numbers only, and the error dynamics is checked to be asymptotically stable (every pole in the open left half
plane, eq. (33) with the sign of docs/paper-notes.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from servocon.exceptions import OptionError

# Conjugate pairs are matched to this relative accuracy (poles typed as decimals).
CONJUGATE_RTOL = 1e-9


@dataclass(frozen=True)
class ErrorDynamics:
    """``e^(r) = -sum_j a_j e^(j) - a_I xi``, ``xi' = e``: the requested poles, the gains ``a_0 ... a_(r-1)``
    and, with integral action, ``a_I`` (zero without)."""

    poles: tuple[complex, ...]
    gains: np.ndarray  # a_0 ... a_(r-1)
    integral_gain: float = 0.0
    integral: bool = False

    @property
    def order(self) -> int:
        """``r``: the highest output derivative the law sets (the poles are ``r``, one more with integral)."""
        return len(self.poles) - int(self.integral)

    def companion(self) -> np.ndarray:
        """The matrix ``A`` of ``d/dt s = A s``, ``s = [xi,] e, e', ..., e^(r-1)`` (``xi`` with integral)."""
        n, k = len(self.poles), int(self.integral)
        A = np.zeros((n, n))
        A[:-1, 1:] = np.eye(n - 1)
        A[-1, k:] = -self.gains
        if self.integral:
            A[-1, 0] = -self.integral_gain
        return A

    def propagator(self, h: float) -> np.ndarray:
        """``exp(A h)``: the state of the prescribed error dynamics after ``h`` seconds."""
        return expm(self.companion() * h)

    def __str__(self) -> str:
        poles = ", ".join(_format_pole(p) for p in self.poles)
        kind = " with integral action" if self.integral else ""
        return f"error dynamics of order {self.order}{kind}, poles {poles} 1/s"


def _format_pole(p: complex) -> str:
    return f"{p.real:.4g}" if p.imag == 0 else f"{p.real:.4g}{p.imag:+.4g}j"


def error_dynamics(order: int, poles=None, bandwidth: float | None = None, integral: bool = False) -> ErrorDynamics:
    """The error dynamics of ``order`` with the given ``poles`` (``order`` numbers, one more with ``integral``
    action; complex ones in conjugate pairs, all with negative real part) or a multiple pole at
    ``-bandwidth``."""
    order += int(integral)
    if (poles is None) == (bandwidth is None):
        raise OptionError("Give the closed-loop error dynamics as poles=[...] or as bandwidth=OMEGA (1/s), not both.")
    if bandwidth is not None:
        omega = float(bandwidth)
        if not np.isfinite(omega) or omega <= 0:
            raise OptionError(f"bandwidth = {bandwidth!r}: give a positive, finite rate in 1/s.")
        poles = [-omega] * order
    try:
        values = np.array([complex(p) for p in np.ravel(poles)])
    except (TypeError, ValueError):
        raise OptionError(f"poles = {poles!r}: give {order} numbers (complex ones in conjugate pairs).") from None
    if values.size != order:
        raise OptionError(
            f"{values.size} pole(s) given, but the error dynamics of this controller has order {order}: give "
            f"{order} poles (or a bandwidth for an {order}-fold pole)."
        )
    if not np.all(np.isfinite(values)):
        raise OptionError(f"poles = {poles!r}: every pole must be finite.")
    unstable = [p for p in values if p.real >= 0]
    if unstable:
        raise OptionError(
            f"The requested poles {', '.join(_format_pole(p) for p in unstable)} are not in the open left half "
            "plane: the error dynamics would not decay. Give poles with negative real parts."
        )
    coefficients = np.poly(values)  # monic: s^r + c_1 s^(r-1) + ... + c_r
    scale = np.maximum(np.abs(coefficients), 1.0)
    if np.max(np.abs(coefficients.imag) / scale) > CONJUGATE_RTOL:
        raise OptionError(f"poles = {poles!r}: complex poles must come in conjugate pairs (real gains).")
    gains = coefficients.real[1:][::-1]  # [a_I,] a_0 ... a_(r-1)
    if integral:
        return ErrorDynamics(tuple(complex(p) for p in values), gains[1:], float(gains[0]), True)
    return ErrorDynamics(tuple(complex(p) for p in values), gains)
