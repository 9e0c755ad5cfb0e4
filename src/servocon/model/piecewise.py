"""Trajectories that are piecewise polynomials in time (waypoint paths and fits of samples).

A piecewise trajectory is stored as its breakpoints ``x_0 < ... < x_n`` and, on each interval, the local Taylor
coefficients ``c[i, p] = y~^(p)(x_i+) / p!`` of a polynomial in ``tau = t - x_i``.  The same numbers drive the numpy
evaluation (scipy's :class:`~scipy.interpolate.PPoly`) and the CasADi template of compiled code, so both agree to
rounding.  Before ``x_0`` and after ``x_n`` the output rests at its end values: the derivatives above the
trajectory's smoothness (which do not vanish at the ends) are masked to zero there, as for
:class:`~servocon.model.trajectory.RestToRest`.
"""

from __future__ import annotations

from functools import cached_property
from math import factorial

import numpy as np
from scipy.interpolate import BSpline, PPoly

from servocon.exceptions import TrajectoryError
from servocon.model.trajectory import Trajectory


def check_times(times, what: str = "times") -> np.ndarray:
    """``times`` as a finite, strictly increasing float vector of at least two entries, else TrajectoryError."""
    try:
        times = np.asarray(times, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TrajectoryError(f"{what} must be numbers, got {_short(times)}.") from exc
    if times.ndim != 1 or times.size < 2:
        raise TrajectoryError(f"{what} must be a vector of at least two times, got shape {times.shape}.")
    if not np.all(np.isfinite(times)):
        raise TrajectoryError(f"{what} must be finite; entry {int(np.argmin(np.isfinite(times)))} is not.")
    steps = np.diff(times)
    if not np.all(steps > 0):
        i = int(np.argmin(steps > 0))
        raise TrajectoryError(
            f"{what} must be strictly increasing: {what}[{i + 1}] = {times[i + 1]:g} s does not come after "
            f"{what}[{i}] = {times[i]:g} s. Sort the rows by time and remove repeated times."
        )
    return times


def check_values(values, n: int, what: str = "points") -> np.ndarray:
    """``values`` as a finite ``(n, m)`` float array (a vector is one output), else TrajectoryError."""
    try:
        values = np.asarray(values, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TrajectoryError(f"{what} must be numbers, got {_short(values)}.") from exc
    if values.ndim == 1:
        values = values[:, None]
    if values.ndim != 2 or values.shape[0] != n or values.shape[1] < 1:
        raise TrajectoryError(
            f"{what} must have one row per time, shape ({n}, number of outputs); got shape {values.shape}."
        )
    if not np.all(np.isfinite(values)):
        row = int(np.argmin(np.all(np.isfinite(values), axis=1)))
        raise TrajectoryError(f"{what} must be finite; row {row} is {values[row].tolist()}.")
    return values


def check_smoothness(smoothness) -> tuple[int, bool]:
    """``(k, auto)`` of a ``smoothness`` argument: a positive integer or "auto" (evaluated as k = 4)."""
    if isinstance(smoothness, str) and smoothness == "auto":
        return 4, True
    if isinstance(smoothness, bool) or not isinstance(smoothness, int | np.integer) or smoothness < 1:
        raise TrajectoryError(f"smoothness must be a positive integer or 'auto', got {smoothness!r}.")
    return int(smoothness), False


def taylor_coefficients(spline: BSpline, breaks: np.ndarray) -> np.ndarray:
    """``c[i, p, :] = spline^(p)(breaks[i]+) / p!`` for the intervals starting at ``breaks[:-1]``, shape
    ``(len(breaks) - 1, degree + 1, m)`` (BSpline evaluates right-continuously at knots)."""
    k = spline.k
    left = breaks[:-1]
    values = [np.atleast_2d(spline(left, nu=p).T).T / factorial(p) for p in range(k + 1)]
    return np.stack(values, axis=1)


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


class PiecewiseTrajectory(Trajectory):
    """A piecewise polynomial ``y~(t)`` of :attr:`breaks` and local coefficients :attr:`coefficients` (see the
    module docstring); subclasses build them and pass them to :meth:`_set_pieces`."""

    breaks: np.ndarray
    coefficients: np.ndarray

    def _set_pieces(self, breaks: np.ndarray, coefficients: np.ndarray, smoothness: int) -> None:
        self.breaks = np.asarray(breaks, dtype=float)
        self.coefficients = np.asarray(coefficients, dtype=float)
        self.breaks.setflags(write=False)
        self.coefficients.setflags(write=False)
        self.smoothness = int(smoothness)
        self.n_outputs = self.coefficients.shape[2]
        self.t_start, self.t_end = float(self.breaks[0]), float(self.breaks[-1])

    @property
    def degree(self) -> int:
        """The polynomial degree of the pieces."""
        return self.coefficients.shape[1] - 1

    @cached_property
    def _ppolys(self) -> dict:
        """scipy PPoly of each derivative order, built on first use."""
        return {0: PPoly(self.coefficients.transpose(1, 0, 2)[::-1], self.breaks, extrapolate=True)}

    def _ppoly(self, order: int) -> PPoly:
        cache = self._ppolys
        if order not in cache:
            cache[order] = cache[0].derivative(order)
        return cache[order]

    def derivatives(self, t, order: int) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        if int(order) != order or order < 0:
            raise TrajectoryError(f"order must be a non-negative integer, got {order!r}.")
        clamped = np.clip(t, self.t_start, self.t_end)
        if self.ends_at_rest:
            resting = (t <= self.t_start) | (t >= self.t_end)
        else:
            resting = (t < self.t_start) | (t > self.t_end)
        out = np.zeros((order + 1, t.size, self.n_outputs))
        for j in range(min(order, self.degree) + 1):
            out[j] = self._ppoly(j)(clamped)
            if j > 0:
                out[j][resting] = 0.0  # at rest before and after (exactly: the ends leave rounding)
        return out

    # True: the first `smoothness` derivatives vanish at the ends, and the rest outside the breaks includes them
    # (as RestToRest's); False (fits of samples): the ends need not be at rest, the derivatives there are the
    # pieces' own and the output rests only strictly outside.
    ends_at_rest = True

    @property
    def run_end(self) -> float:
        # A fit of samples need not end at rest: a solve ends with the data.
        return super().run_end if self.ends_at_rest else self.t_end

    def rests_at(self, t: float, order: int) -> bool:
        outside = t <= self.t_start or t >= self.t_end if self.ends_at_rest else t < self.t_start or t > self.t_end
        return bool(outside) or super().rests_at(t, order)

    @property
    def structure(self) -> tuple:
        return (type(self).__name__, self.n_outputs, len(self.breaks), self.degree, self.smoothness)

    def data(self) -> np.ndarray:
        """``[breaks, coefficients.ravel()]``: what a compiled block takes of this trajectory."""
        return np.concatenate([self.breaks, self.coefficients.ravel()])

    def symbolic_template(self, order: int):
        import casadi as ca

        cache = self._symbolic_templates
        if order not in cache:
            t, data = ca.SX.sym("t"), ca.SX.sym("trajectory", self.data().size)
            cache[order] = ca.Function("y_ref", [t, data], [ca.vertcat(*self.symbolic(t, order, data))])
        return cache[order]

    @cached_property
    def _symbolic_templates(self) -> dict:
        """:meth:`symbolic_template` by order."""
        return {}

    def symbolic(self, t, order: int, data=None):
        """``[y~, ..., y~^(order)]`` at the CasADi symbol ``t`` as :meth:`derivatives` computes them: the time
        clamped to the breaks, the coefficients of the interval that holds it selected by masks (one multiply-add
        per interval and coefficient), then Horner's rule in ``tau = t - x_i``.  ``data``: :meth:`data` as a
        CasADi symbol (default: this trajectory's numbers)."""
        import casadi as ca

        n, degree, m = len(self.breaks), self.degree, self.n_outputs
        data = ca.DM(self.data()) if data is None else data
        x = [data[i] for i in range(n)]
        c = data[n:]

        def coefficient(i, p):  # c[i, p, :] as an m-vector
            start = (i * (degree + 1) + p) * m
            return c[start : start + m]

        clamped = ca.fmin(ca.fmax(t, x[0]), x[-1])
        if self.ends_at_rest:
            inside = ca.logic_and(t > x[0], t < x[-1])
        else:
            inside = ca.logic_and(t >= x[0], t <= x[-1])
        masks = [ca.logic_and(clamped >= x[i], clamped < x[i + 1]) for i in range(n - 2)]
        masks.append(clamped >= x[n - 2])  # the last interval includes its right end
        start = sum(masks[i] * x[i] for i in range(n - 1))
        tau = clamped - start
        selected = [sum(masks[i] * coefficient(i, p) for i in range(n - 1)) for p in range(degree + 1)]
        values = []
        for j in range(order + 1):
            if j > degree:
                values.append(ca.DM.zeros(m))
                continue
            # d^j/dt^j sum_p c_p tau^p = sum_{p >= j} c_p p! / (p - j)! tau^(p - j), by Horner's rule
            value = selected[degree] * (factorial(degree) / factorial(degree - j))
            for p in range(degree - 1, j - 1, -1):
                value = value * tau + selected[p] * (factorial(p) / factorial(p - j))
            if j > 0:
                value = ca.if_else(inside, value, 0.0)
            values.append(value)
        return values
