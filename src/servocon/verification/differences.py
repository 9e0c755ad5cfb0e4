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


def noise_gain() -> float:
    """The largest sum of |weights| of the difference stencils: noise of size e in the data gives derivative
    errors up to this times e / h (the one-sided stencil at the ends of a piece)."""
    return float(np.abs(difference_weights(tuple(range(DIFFERENCE_POINTS)))).sum())


def _edges(X: np.ndarray, h: float, out: np.ndarray) -> None:
    """The one-sided stencils' rows of ``X'`` (the first and last ``HALF`` of a piece of at least 7 points)."""
    n, width = X.shape[0], DIFFERENCE_POINTS
    head, tail = _end_weights()
    for i in range(HALF):  # row by row: a stencil's rounding then does not depend on how many rows are stacked
        out[i], out[n - HALF + i] = head[i] @ X[:width] / h, tail[i] @ X[n - width :] / h


def finite_difference(X: np.ndarray, h: float) -> np.ndarray:
    """``X'`` on a uniform grid of step ``h`` by finite differences of order 6 (7-point stencils, one-sided
    within 3 points of the ends); needs ``len(X) >= DIFFERENCE_POINTS``."""
    n = X.shape[0]
    offsets = tuple(range(-HALF, HALF + 1))
    central = central_weights()
    derivative = np.empty(X.shape)
    inner = derivative[HALF : n - HALF]
    # Accumulated in place, in the order of the stencil (the same sums as a running total, fewer temporaries),
    # then divided by h: the compiled pass sums and divides in the same order (the same numbers).
    np.multiply(X[: n - 2 * HALF], central[0], out=inner)
    scratch = np.empty_like(inner)
    for w, o in zip(central[1:], offsets[1:], strict=True):
        np.multiply(X[HALF + o : n - HALF + o], w, out=scratch)
        inner += scratch
    inner /= h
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
            result[piece] = finite_difference(X[piece], (tp[-1] - tp[0]) / (tp.size - 1))
        else:
            result[piece] = _spline_derivative(tp, X[piece])
    return result
