"""Prescribed output histories ``y~(t)`` and their exact derivatives.

High-index servo-constraint problems amplify rounding noise in ``y~`` and its
derivatives, so trajectories are evaluated in the numerically stable
Bernstein basis on normalised time ``s = (t - t0) / tau`` (scipy's
:class:`~scipy.interpolate.BPoly`), never as expanded monomials, whose
coefficients grow like ``C(2k, k)``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from functools import cached_property

import numpy as np
from scipy.interpolate import BPoly

from servocon.exceptions import TrajectoryError


class Trajectory(ABC):
    """A prescribed output history ``y~(t)`` of ``n_outputs`` components.

    Subclasses implement :meth:`derivatives`.  ``smoothness`` is the number of
    continuous derivatives (``None`` for infinitely smooth); servocon checks it
    against the flatness order of the problem.
    """

    n_outputs: int
    smoothness: int | None = None
    # True: the smoothness follows the problem's index when it is analysed (servocon sets it).
    auto_smoothness: bool = False
    t_start: float = 0.0
    t_end: float = 0.0

    @abstractmethod
    def derivatives(self, t, order: int) -> np.ndarray:
        """``y~`` and its derivatives up to ``order`` at times ``t``.

        Returns an array of shape ``(order + 1, len(t), n_outputs)``; entry
        ``[j, i]`` is the ``j``-th derivative at ``t[i]``.
        """

    def __call__(self, t) -> np.ndarray:
        """``y~(t)``: shape ``(len(t), n_outputs)``, or ``(n_outputs,)`` for a scalar ``t``."""
        scalar = np.ndim(t) == 0
        values = self.derivatives(np.atleast_1d(t), 0)[0]
        return values[0] if scalar else values


class RestToRest(Trajectory):
    """Rest-to-rest motion from ``start`` to ``end`` in ``duration`` seconds.

    ``y~(t) = start + (end - start) S(s)``, ``s = (t - t0) / duration``, with
    the polynomial ``S`` of degree ``2k + 1`` whose first ``k`` derivatives
    vanish at ``s = 0`` and ``s = 1`` (``k = smoothness``).  ``k = 4`` is the
    9th-order polynomial of eq. (26):
    ``S = 126 s^5 - 420 s^6 + 540 s^7 - 315 s^8 + 70 s^9``.
    In Bernstein form ``S(s) = sum_{j > k} C(2k+1, j) s^j (1 - s)^(2k+1-j)``:
    every term is positive, so ``S`` is evaluated without cancellation.
    Before ``t0`` the output rests at ``start``, after ``t0 + duration`` at
    ``end``; the trajectory has ``k`` continuous derivatives.

    ``smoothness="auto"`` (the default) lets the problem that uses the
    trajectory choose the smallest sufficient ``k`` (at least 4, and at least
    the flatness order, so that the inputs are continuous) when it is
    analysed; until then it evaluates as ``k = 4``.
    """

    def __init__(self, start, end, duration: float, t0: float = 0.0, smoothness: int | str = "auto"):
        start = np.atleast_1d(np.asarray(start, dtype=float))
        end = np.atleast_1d(np.asarray(end, dtype=float))
        if start.shape != end.shape or start.ndim != 1:
            raise TrajectoryError(
                f"start and end must be vectors of equal length, got shapes {start.shape} and {end.shape}."
            )
        if not np.all(np.isfinite(start)) or not np.all(np.isfinite(end)):
            raise TrajectoryError("start and end must be finite numbers.")
        if not (np.isfinite(duration) and duration > 0):
            raise TrajectoryError(f"duration must be a positive number of seconds, got {duration!r}.")
        self.auto_smoothness = smoothness == "auto"
        if self.auto_smoothness:
            smoothness = 4
        if isinstance(smoothness, str) or int(smoothness) != smoothness or smoothness < 1:
            raise TrajectoryError(f"smoothness must be a positive integer or 'auto', got {smoothness!r}.")
        self.start = start
        self.end = end
        self.duration = float(duration)
        self.t_start = float(t0)
        self.t_end = float(t0) + self.duration
        self.smoothness = int(smoothness)
        self.n_outputs = start.size

    def with_smoothness(self, smoothness: int) -> RestToRest:
        """The same maneuver with another smoothness."""
        return RestToRest(self.start, self.end, self.duration, self.t_start, smoothness)

    @cached_property
    def _polynomial(self) -> BPoly:
        """The scalar profile ``S`` on the maneuver's interval (every output is ``start + S (end - start)``)."""
        k = self.smoothness
        step = (np.arange(2 * k + 2) > k).astype(float)  # Bernstein coefficients of S
        return BPoly(step[:, None], [self.t_start, self.t_end], extrapolate=False)

    def _derivative_polynomial(self, order: int) -> BPoly:
        cache = self.__dict__.setdefault("_derivative_cache", {0: self._polynomial})
        if order not in cache:
            cache[order] = self._derivative_polynomial(order - 1).derivative()
        return cache[order]

    def derivatives(self, t, order: int) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        if int(order) != order or order < 0:
            raise TrajectoryError(f"order must be a non-negative integer, got {order!r}.")
        out = np.zeros((order + 1, t.size, self.n_outputs))
        before = t <= self.t_start
        after = t >= self.t_end
        inside = ~(before | after)
        out[0, before] = self.start
        out[0, after] = self.end
        change = self.end - self.start
        degree = 2 * self.smoothness + 1
        if inside.any():
            for j in range(min(order, degree) + 1):
                out[j, inside] = self._derivative_polynomial(j)(t[inside])[:, None] * change
            out[0, inside] += self.start
        return out

    def __repr__(self) -> str:
        return (
            f"RestToRest(start={self.start.tolist()}, end={self.end.tolist()}, duration={self.duration}, "
            f"t0={self.t_start}, smoothness={self.smoothness})"
        )
