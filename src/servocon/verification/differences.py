"""The derivatives the independent check takes of a returned motion: finite differences of order 6 on the uniform
pieces of its grid, interpolating splines of degree 5 elsewhere, never across a kink of the trajectory."""

from __future__ import annotations

from functools import cache

import numpy as np

from servocon.verification.plant import uniform_grid

DIFFERENCE_POINTS = 7  # finite differences of order 6 on uniform grids (error ~ dt^6 x^(7) / 140)
SPLINE_DEGREE = 5  # quintic splines elsewhere: derivative error O(dt^5) on smooth pieces
HALF = DIFFERENCE_POINTS // 2


@cache
def difference_weights(offsets: tuple[int, ...]) -> np.ndarray:
    """Weights ``w`` with ``sum_j w_j x(o_j h) = h x'(0) + O(h^(n+1))`` for the ``n`` offsets ``o_j``."""
    o = np.array(offsets, dtype=float)
    return np.linalg.solve(o[None, :] ** np.arange(o.size)[:, None], np.eye(o.size)[1])


def central_weights() -> np.ndarray:
    """The central stencil's weights, for the offsets ``-3 .. 3``."""
    return difference_weights(tuple(range(-HALF, HALF + 1)))


@cache
def _end_weights() -> tuple[np.ndarray, np.ndarray]:
    """The one-sided stencils of the first and of the last ``HALF`` points, as rows of two matrices applied to
    the first and the last ``DIFFERENCE_POINTS`` values."""
    width = DIFFERENCE_POINTS
    head = [difference_weights(tuple(range(-i, width - i))) for i in range(HALF)]
    tail = [difference_weights(tuple(range(-(width - HALF + i), HALF - i))) for i in range(HALF)]
    return np.array(head), np.array(tail)


@cache
def noise_gain() -> float:
    """The largest sum of |weights| of the difference stencils: noise of size e in the data gives derivative
    errors up to this times e / h (the one-sided stencil at the ends of a piece)."""
    return float(np.abs(difference_weights(tuple(range(DIFFERENCE_POINTS)))).sum())


def _edges(X: np.ndarray, h: float, out: np.ndarray) -> None:
    """The one-sided stencils' rows of ``X'`` (the first and last ``HALF`` of a piece of at least 7 points)."""
    n, width = X.shape[0], DIFFERENCE_POINTS
    head, tail = _end_weights()
    # One product per end, of the same shapes for every piece of a given width: the same rounding every time.
    np.divide(head @ X[:width], h, out=out[:HALF])
    np.divide(tail @ X[n - width :], h, out=out[n - HALF :])


@cache
def _antisymmetric_weights() -> tuple[float, ...]:
    """The central stencil's weights of the offsets ``1 .. HALF``, as ``(w_o - w_-o) / 2``: a first derivative's
    stencil is antisymmetric (``w_0 = 0``, ``w_-o = -w_o``; the solved weights are so to ~1e-15)."""
    central = central_weights()
    return tuple((central[HALF + o] - central[HALF - o]) / 2 for o in range(1, HALF + 1))


def finite_difference(X: np.ndarray, h: float, out: np.ndarray | None = None) -> np.ndarray:
    """``X'`` on a uniform grid of step ``h`` by finite differences of order 6 (7-point stencils, one-sided
    within 3 points of the ends); needs ``len(X) >= DIFFERENCE_POINTS``.  ``out``: where to write it (an array
    shaped like ``X``)."""
    n = X.shape[0]
    derivative = np.empty(X.shape) if out is None else out
    inner = derivative[HALF : n - HALF]
    # The antisymmetric stencil as sum_o (w_o / h) (x_{i+o} - x_{i-o}): three differences and products instead
    # of seven products and six sums, and no pass of its own for the division (the numbers differ from the
    # seven-term sum over h in rounding only).
    scratch = np.empty_like(inner)
    for o, w in enumerate(_antisymmetric_weights(), start=1):
        target = inner if o == 1 else scratch
        np.subtract(X[HALF + o : n - HALF + o], X[HALF - o : n - HALF - o], out=target)
        target *= w / h
        if o > 1:
            inner += scratch
    _edges(X, h, derivative)
    return derivative


def _spline_derivative(tp: np.ndarray, X: np.ndarray) -> np.ndarray:
    # Imported here: scipy.interpolate (and the scipy.optimize it imports) are slow to import, and a process's
    # first solve, whose fixed-step grid is uniform, needs no spline.
    from scipy.interpolate import make_interp_spline

    degree = min(SPLINE_DEGREE, tp.size - 1)
    return make_interp_spline(tp, X, k=degree, axis=0).derivative()(tp)


def derivative(t: np.ndarray, X: np.ndarray, pieces: list[slice], uniform=None) -> np.ndarray:
    """``X'`` at the grid points, on each piece separately: finite differences of order 6 where the piece is a
    uniform grid of at least 7 points, else an interpolating spline of degree 5 (lower on pieces too short).
    ``uniform``: whether each piece is a uniform grid (:func:`~servocon.verification.plant.uniform_grid`), where
    the caller knows."""
    result = np.zeros_like(X)
    for i, piece in enumerate(pieces):
        tp = t[piece]
        if tp.size < 2:
            continue
        if tp.size >= DIFFERENCE_POINTS and (uniform_grid(tp) if uniform is None else uniform[i]):
            finite_difference(X[piece], (tp[-1] - tp[0]) / (tp.size - 1), result[piece])
        else:
            result[piece] = _spline_derivative(tp, X[piece])
    return result
