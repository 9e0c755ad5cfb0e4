"""Bounds of model parameters, and the scale check of the mass matrix.

A model declares the physically meaningful range of each parameter (masses and lengths positive, dampers
non-negative, ...) as ``parameter_bounds``; every value is checked against it where it enters servocon
(the model's defaults, ``load``, ``--set``, ``with_parameters`` and problem construction).  A parameter
without a declared bound must be a real, finite number.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from servocon.checks import is_real
from servocon.exceptions import ModelError


@dataclass(frozen=True)
class Bound:
    """The interval ``low .. high`` of a parameter's values; each end included or not."""

    low: float = -math.inf
    high: float = math.inf
    low_inclusive: bool = True
    high_inclusive: bool = True

    def __contains__(self, value: float) -> bool:
        above = value >= self.low if self.low_inclusive else value > self.low
        below = value <= self.high if self.high_inclusive else value < self.high
        return above and below

    def __str__(self) -> str:
        if self.high == math.inf:
            return "finite" if self.low == -math.inf else f"{'>=' if self.low_inclusive else '>'} {self.low:g}"
        if self.low == -math.inf:
            return f"{'<=' if self.high_inclusive else '<'} {self.high:g}"
        left, right = "[" if self.low_inclusive else "(", "]" if self.high_inclusive else ")"
        return f"in {left}{self.low:g}, {self.high:g}{right}"


POSITIVE = Bound(0.0, low_inclusive=False)  # masses, lengths, inertias, stiffnesses
NONNEGATIVE = Bound(0.0)  # dampers, gravity, offsets that may vanish
FINITE = Bound()  # the default: any real, finite number
# Largest magnitude of any parameter value: products of three such values (m l^2) stay inside the double
# range (1.8e308); physical data in SI units stay far below it (1e40 or so).
MAX_MAGNITUDE = 1e100


def as_bound(name: str, bound) -> Bound:
    """A :class:`Bound` from a Bound or a tuple ``(low, high)`` / ``(low, high, inclusive)``."""
    if isinstance(bound, Bound):
        return bound
    try:
        low, high, *rest = bound
        inclusive = rest[0] if rest else True
        result = Bound(float(low), float(high), bool(inclusive), bool(inclusive))
    except (TypeError, ValueError) as exc:
        raise ModelError(
            f"The bound of parameter '{name}' must be a servocon.model.bounds.Bound or (low, high[, inclusive]), "
            f"got {bound!r}."
        ) from exc
    if math.isnan(result.low) or math.isnan(result.high) or result.low > result.high:
        raise ModelError(f"The bound of parameter '{name}' is empty: {bound!r}.")
    return result


def checked_bounds(names, bounds: Mapping | None) -> dict[str, Bound]:
    """The declared bounds of a model, checked to name its parameters."""
    bounds = dict(bounds or {})
    unknown = sorted(set(bounds) - set(names))
    if unknown:
        raise ModelError(f"parameter_bounds names {', '.join(unknown)}, which are not parameters of the model.")
    return {name: as_bound(name, bound) for name, bound in bounds.items()}


def parameter_value(model: str, name: str, value, bound: Bound = FINITE) -> float:
    """``value`` as a float, after checking that it is a real, finite number within ``bound``."""
    if isinstance(value, str) or not (is_real(value) or _numeric_scalar(value)):
        raise ModelError(f"Parameter '{name}' of model '{model}' must be a number, got {value!r}.")
    try:
        number = float(value)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ModelError(f"Parameter '{name}' of model '{model}' must be a number, got {value!r}.") from exc
    if not math.isfinite(number):
        raise ModelError(f"Parameter '{name}' of model '{model}' must be a finite number, got {value!r}.")
    if abs(number) > MAX_MAGNITUDE:
        raise ModelError(
            f"Parameter '{name}' of model '{model}' = {number:g} is out of range: servocon accepts values up to "
            f"{MAX_MAGNITUDE:g} in magnitude, so that products of parameters do not overflow. Use other units."
        )
    if number not in bound:
        raise ModelError(f"Parameter '{name}' of model '{model}' must be {bound}, got {name} = {number:g}.")
    return number


def _numeric_scalar(value) -> bool:
    """Real scalars that are not ``numbers.Real`` (sympy numbers, 0-d numpy arrays)."""
    return getattr(value, "is_real", False) is True or (isinstance(value, np.ndarray) and value.shape == ())


# -- scale of the mass matrix -----------------------------------------------------------------------------------
# Decimal digits of the exact check of a mass matrix that double precision calls singular: parameters of
# 1e-300 .. 1e300 make determinants of relative size 1e-600, which this precision still resolves.
EXACT_DIGITS = 700
# Size of the largest mass matrix whose determinant is checked that way (symbolic work grows like f!).
EXACT_MAX_COORDINATES = 6


def check_mass_matrix_scale(problem, M: np.ndarray, q: np.ndarray, rank_rtol: float) -> None:
    """Refuse a mass matrix whose diagonal spans more than ``1 / rank_rtol`` (its rank test would call it
    singular), or that is regular but too ill-conditioned for double precision (the crane with a trolley of
    1e-299 kg), naming the parameters of extreme size, before it is called singular."""
    _check_diagonal_span(problem, M, q, rank_rtol)
    _check_regular_beyond_double(problem, M, q, rank_rtol)


def _extremes(problem) -> str:
    values = problem.parameters
    extremes = sorted(values, key=lambda k: -abs(math.log10(abs(values[k]))) if values[k] else 0.0)[:3]
    return ", ".join(f"{k} = {values[k]:g}" for k in extremes)


def _check_regular_beyond_double(problem, M: np.ndarray, q: np.ndarray, rank_rtol: float) -> None:
    """A mass matrix singular in double precision (after equilibration) whose exact determinant at these
    parameter values is not zero: out of range, not singular."""
    diagonal = np.abs(np.diag(M))
    if M.shape[0] > EXACT_MAX_COORDINATES or not np.all(np.isfinite(M)):
        return
    if np.all(diagonal > 0):  # else singular in double precision (a zero inertia, or one that underflowed)
        inverse_root = 1 / np.sqrt(diagonal)
        s = np.linalg.svd(M * inverse_root[:, None] * inverse_root[None, :], compute_uv=False)
        if s[-1] > rank_rtol * s[0]:
            return
    import sympy as sp

    model = problem.model
    numbers = {**dict(problem.parameters), **{str(c): float(x) for c, x in zip(model.coordinates, q, strict=True)}}
    symbols = model.mass_matrix.free_symbols
    if any(str(symbol) not in numbers for symbol in symbols):
        return  # a symbol without a value here: the rank test decides
    values = {symbol: sp.Float(numbers[str(symbol)], EXACT_DIGITS) for symbol in symbols}
    exact = model.mass_matrix.xreplace(values).evalf(EXACT_DIGITS)
    determinant = abs(exact.det(method="berkowitz").evalf(EXACT_DIGITS))
    size = sp.prod([abs(exact[i, i]) for i in range(exact.rows)])
    if size == 0 or determinant <= sp.Float(10, EXACT_DIGITS) ** (20 - EXACT_DIGITS) * size:
        return  # singular also exactly (to 680 digits): the rank test tells the truth
    raise ModelError(
        f"The parameter values of '{problem.name}' are out of range: the mass matrix M at q = {q.tolist()} is "
        f"regular (its determinant is {float(determinant / size):.3g} times the product of its diagonal), but "
        f"beyond what double precision resolves: servocon's rank tests would call it singular. The most extreme "
        f"values: {_extremes(problem)}. Choose units that bring the parameters nearer each other."
    )


def _check_diagonal_span(problem, M: np.ndarray, q: np.ndarray, rank_rtol: float) -> None:
    diagonal = np.abs(np.diag(M))
    if diagonal.size < 2 or not np.all(diagonal > 0):
        return  # a zero on the diagonal is a true singularity: the rank test reports it
    spread = diagonal.max() / diagonal.min()
    if spread * rank_rtol < 1:
        return
    inverse_root = 1 / np.sqrt(diagonal)  # an outer product of the diagonal itself would overflow at 1e300
    equilibrated = M * inverse_root[:, None] * inverse_root[None, :]
    s = np.linalg.svd(equilibrated, compute_uv=False)
    if s[-1] <= rank_rtol * s[0]:
        return  # singular also once the scales are taken out: the rank test tells the truth
    names = problem.model.coordinate_names
    raise ModelError(
        f"The parameter values of '{problem.name}' are out of range: the diagonal of the mass matrix M at "
        f"q = {q.tolist()} spans {diagonal.min():.3g} ({names[int(diagonal.argmin())]}) to {diagonal.max():.3g} "
        f"({names[int(diagonal.argmax())]}), a ratio of {spread:.3g}, beyond the {1 / rank_rtol:.0e} at which "
        f"servocon's rank tests can tell a regular matrix from a singular one. The most extreme values: "
        f"{_extremes(problem)}. Choose units that bring the inertias within "
        f"~1e6 of each other."
    )


def check_finite_matrices(problem, matrices: Mapping[str, np.ndarray], q: np.ndarray) -> None:
    """Refuse non-finite M, B, H at the nominal configuration, naming the parameters of extreme size
    (an overflow such as m l^2 with l = 1e200 makes them infinite)."""
    for name, value in matrices.items():
        if not np.all(np.isfinite(value)):
            values = problem.parameters
            large = [f"{k} = {v:g}" for k, v in values.items() if abs(v) > 1e100]
            cause = f" The values {', '.join(large)} overflow in products." if large else ""
            raise ModelError(
                f"{name} is not finite at the nominal configuration q = {q.tolist()}.{cause} Check the model's "
                f"nominal_configuration and parameters."
            )
