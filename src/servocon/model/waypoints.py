"""A path through waypoints at given times, at rest at its ends and at chosen stops (:class:`Waypoints`)."""

from __future__ import annotations

import numpy as np
from scipy.interpolate import make_interp_spline

from servocon.exceptions import TrajectoryError
from servocon.model.piecewise import (
    PiecewiseTrajectory,
    check_smoothness,
    check_times,
    check_values,
    taylor_coefficients,
)


def _stop_indices(stops, n: int) -> list[int]:
    """The sorted indices of the points where the path rests (always the first and the last)."""
    if isinstance(stops, str):
        if stops == "ends":
            return [0, n - 1]
        if stops == "all":
            return list(range(n))
        raise TrajectoryError(f"stops must be 'ends', 'all' or a list of point indices, got {stops!r}.")
    try:
        indices = [int(i) for i in stops]
    except (TypeError, ValueError) as exc:
        raise TrajectoryError(f"stops must be 'ends', 'all' or a list of point indices, got {stops!r}.") from exc
    if any(isinstance(i, bool) or int(i) != i for i in stops):
        raise TrajectoryError(f"stops must be integer point indices, got {list(stops)!r}.")
    bad = [i for i in indices if not -n <= i < n]
    if bad:
        raise TrajectoryError(f"stops {bad} are not indices of the {n} points (0 to {n - 1}).")
    return sorted({i % n for i in indices} | {0, n - 1})


class Waypoints(PiecewiseTrajectory):
    """A path through ``points[i]`` at ``times[i]`` that rests at its ends and at the ``stops``.

    Between two consecutive stops the path is the interpolating spline of odd degree ``2k + 1`` through the
    points of that stretch whose first ``k`` derivatives vanish at both stops (scipy's ``make_interp_spline``
    with clamped derivatives), ``k = smoothness``.  Of all functions with ``k`` continuous derivatives that
    pass through the points and rest at the stops, it has the smallest ``integral (y~^(k+1))^2 dt``: the
    minimum-derivative (minimum-jerk for ``k = 2``, minimum-snap-rate for ``k = 4``) path.  At the via points
    it is ``C^(2k)``, at the stops ``C^k``; a stretch of two points is the rest-to-rest polynomial of
    :class:`~servocon.model.trajectory.RestToRest`.  Before the first time and after the last the output rests
    at the first and the last point.

    Parameters
    ----------
    times : array_like, shape (n,)
        Strictly increasing, finite times [s], ``n >= 2``.
    points : array_like, shape (n, m) or (n,)
        The outputs at those times (one column per output, in the problem's output order).
    stops : {"ends", "all"} or sequence of int, optional
        Where the path rests besides its ends: "ends" (only there), "all" (at every point) or the indices of
        the points to stop at.
    smoothness : int or "auto", optional
        ``k`` (continuous derivatives at the stops); "auto" (the default) lets each solve choose the smallest
        ``k`` with which its method keeps its order (:mod:`servocon.routes.smoothness`), on a copy made by
        :meth:`with_smoothness`; the object itself evaluates as ``k = 4``.

    Raises
    ------
    TrajectoryError
        Times not strictly increasing or not finite, points of the wrong shape or not finite, unknown stops,
        or a smoothness that is not a positive integer or "auto".
    """

    def __init__(self, times, points, stops="ends", smoothness="auto"):
        times = check_times(times)
        points = check_values(points, times.size)
        k, self.auto_smoothness = check_smoothness(smoothness)
        self.times, self.points = times, points
        self.times.setflags(write=False)
        self.points.setflags(write=False)
        self.stops = _stop_indices(stops, times.size)
        pieces = []
        for a, b in zip(self.stops[:-1], self.stops[1:], strict=True):
            clamped = [(j, np.zeros(points.shape[1])) for j in range(1, k + 1)]
            spline = make_interp_spline(times[a : b + 1], points[a : b + 1], k=2 * k + 1, bc_type=(clamped, clamped))
            c = taylor_coefficients(spline, times[a : b + 1])
            c[0, 1 : k + 1] = 0.0  # the clamped derivatives at the stop, exact (the solve leaves rounding)
            c[:, 0] = points[a:b]  # and the points themselves (interpolated to rounding)
            pieces.append(c)
        self._set_pieces(times, np.concatenate(pieces), k)

    def with_smoothness(self, smoothness: int) -> Waypoints:
        """The same path with another smoothness ``k`` (degree ``2k + 1``)."""
        return Waypoints(self.times, self.points, self.stops, smoothness)

    @property
    def stop_times(self) -> np.ndarray:
        """The times at which the path rests (its ends and its stops)."""
        return self.times[self.stops]

    def rests_at(self, t: float, order: int) -> bool:
        at_stop = bool(np.any(self.stop_times == float(t))) and order <= self.smoothness
        return at_stop or super().rests_at(t, order)

    def __repr__(self) -> str:
        return (
            f"Waypoints(times={self.times.tolist()}, points={self.points.tolist()}, stops={self.stops}, "
            f"smoothness={self.smoothness})"
        )
