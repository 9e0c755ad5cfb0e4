"""DAE (15) on a whole time grid at once: the trapezoidal rule, boundary rows, and Newton on the sparse system.

On the grid ``t_0 < ... < t_N`` (step ``h``) the unknowns are ``x_i = (q, v, u, a)`` at every point.  The rows
of the residual ``F(x, x', w)`` that contain ``x'`` (``q' = v`` and the tangential dynamics) are taken by the
trapezoidal rule on each interval, ``(F(x_i, d_i, w_i) + F(x_i+1, d_i, w_i+1)) / 2 = 0`` with
``d_i = (x_i+1 - x_i) / h`` (second order, symmetric: no numerical damping or growth of the internal modes);
the algebraic rows (equations of motion, acceleration and position constraints) hold at every point.  The
trapezoidal rule leaves one more freedom per output, the alternating mode of ``H v`` (the position
constraint at every point fixes only the interval means of ``H v``): the velocity constraint
``H v = y~'`` at the first point removes it.  With the boundary rows of :mod:`.dichotomy` the system is
square, and it is solved for every point together by Newton with the exact, block-banded Jacobian
(CasADi's ``map`` over the intervals, scipy's sparse LU).  Nothing is integrated forward in time, so the
unstable internal modes cannot grow.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from servocon.exceptions import ConvergenceError
from servocon.solvers.buffered import BufferedFunction

# Newton stops when the largest update is below this relative to max(1, |x|) of its component (the
# rounding floor of the residuals' size is ~1e-13 of their terms; a smaller test would only stagnate).
STEP_RTOL = 1e-10
MAX_ITERATIONS = 30
# A residual this small is rounding of the terms (measured 4e-13 on the arm, whose terms are ~1-100): where
# the line search finds no decrease below it, Newton has converged.
STAGNATION_RESIDUAL = 1e-10
# Backtracking: halve the step while the residual's norm does not fall, at most this many times.
MAX_HALVINGS = 12


@dataclass
class Discretisation:
    """The compiled pieces of the trapezoidal system of one formulation (built once per plan)."""

    n: int
    n_interval: int  # differential rows per interval
    n_point: int  # algebraic rows per point
    m: int
    interval: ca.Function  # (x0, x1, w0, w1, h, p) -> (r, dr/dx0, dr/dx1)
    point: ca.Function  # (x, w, p) -> (r, dr/dx)
    velocity: ca.Function  # (x, w, p) -> (H v - y~', its Jacobian)
    interval_residual: ca.Function  # (x0, x1, w0, w1, h, p) -> r
    point_residual: ca.Function  # (x, w, p) -> r


def build(template, compiled, f: int, m: int) -> Discretisation:
    """The trapezoidal discretisation of ``template`` (a :class:`~servocon.solvers.system.SystemTemplate`
    whose ``x`` starts with ``q, v``, ``w = [y~, y~', y~'']``); ``compiled``: the problem's compiled model (for
    ``H``)."""
    F = template.residual
    n, n_w, n_p = F.size1_in(0), F.size1_in(2), F.size1_in(3)
    x, xd, w, p = ca.SX.sym("x", n), ca.SX.sym("xd", n), ca.SX.sym("w", n_w), ca.SX.sym("p", n_p)
    depends = np.array(ca.DM(ca.jacobian(F(x, xd, w, p), xd).sparsity(), 1)).any(axis=1)
    differential, algebraic = np.flatnonzero(depends).tolist(), np.flatnonzero(~depends).tolist()
    x0, x1, h = ca.SX.sym("x0", n), ca.SX.sym("x1", n), ca.SX.sym("h")
    w0, w1 = ca.SX.sym("w0", n_w), ca.SX.sym("w1", n_w)
    d = (x1 - x0) / h
    r = 0.5 * (F(x0, d, w0, p)[differential] + F(x1, d, w1, p)[differential])
    interval = ca.Function("interval", [x0, x1, w0, w1, h, p], [r, ca.jacobian(r, x0), ca.jacobian(r, x1)])
    rp = F(x, ca.SX.zeros(n), w, p)[algebraic]
    point = ca.Function("point", [x, w, p], [rp, ca.jacobian(rp, x)])
    _, H, _ = compiled.outputs(x[:f], x[f : 2 * f], p)
    rv = ca.mtimes(H, x[f : 2 * f]) - w[m : 2 * m]
    velocity = ca.Function("velocity", [x, w, p], [rv, ca.jacobian(rv, x)])
    interval_residual = ca.Function("interval_residual", [x0, x1, w0, w1, h, p], [r])
    point_residual = ca.Function("point_residual", [x, w, p], [rp])
    return Discretisation(
        n, len(differential), len(algebraic), m, interval, point, velocity, interval_residual, point_residual
    )


@dataclass
class Boundary:
    """Rows ``start_rows @ (x_0 - start) = 0`` and ``end_rows @ (x_N - end) = 0`` (over all of ``x``)."""

    start_rows: np.ndarray
    start: np.ndarray
    end_rows: np.ndarray
    end: np.ndarray


@dataclass
class Solution:
    X: np.ndarray  # (N + 1, n)
    iterations: int
    residual: float  # largest residual of the converged system
    boundary_residuals: tuple[float, float]  # |rows (x - rest)| at both ends


class TrapezoidSystem:
    """The square system on one grid: its residual and sparse Jacobian, and Newton on it."""

    def __init__(self, disc: Discretisation, t: np.ndarray, W: np.ndarray, parameters: np.ndarray, bc: Boundary):
        self.disc, self.t, self.W, self.p, self.bc = disc, t, W, np.asarray(parameters, dtype=float), bc
        N = t.size - 1
        self.N = N
        self.h = np.diff(t)

        # Mapped over the grid and called through buffers (no conversion of the large arrays); the parameters (the
        # last input) are shared by every point.  A "thread" map was 14x slower here (arm, 21000 points).
        def mapped(function, count):
            return BufferedFunction(function.map(function.name(), "serial", count, [function.n_in() - 1], []))

        self.interval, self.interval_residual = mapped(disc.interval, N), mapped(disc.interval_residual, N)
        self.point, self.point_residual = mapped(disc.point, N + 1), mapped(disc.point_residual, N + 1)
        self.velocity = BufferedFunction(disc.velocity)
        self._pattern()

    def _pattern(self) -> None:
        """Row and column indices of the Jacobian's entries, in the order :meth:`jacobian` writes them."""
        d, N = self.disc, self.N
        n, ni, npt, m = d.n, d.n_interval, d.n_point, d.m
        s0, s1 = self.bc.start_rows.shape[0], self.bc.end_rows.shape[0]
        # Row blocks: [start boundary (s0) and velocity at 0 (m)] [points: N + 1 blocks of npt] [intervals: N of
        # ni] [end boundary (s1)].
        self.offsets = np.cumsum([0, s0 + m, (N + 1) * npt, N * ni, s1])
        self.size = int(self.offsets[-1])
        if self.size != (N + 1) * n:
            raise ConvergenceError(
                f"The stable-inversion system has {self.size} equations for {(N + 1) * n} unknowns: the boundary "
                f"conditions ({s0} at the start, {s1} at the end, {m} velocity) do not match the internal "
                f"dynamics of the formulation; the zero dynamics at the rests may be degenerate."
            )
        rows, cols = [], []

        def block(r0, c0, nr, nc, count=1, rstride=0, cstride=0):
            k = np.arange(count)[:, None, None]
            rr = r0 + k * rstride + np.arange(nr)[None, :, None] + 0 * np.arange(nc)[None, None, :]
            cc = c0 + k * cstride + 0 * np.arange(nr)[None, :, None] + np.arange(nc)[None, None, :]
            rows.append(rr.ravel())
            cols.append(cc.ravel())

        block(0, 0, s0, n)  # start boundary on x_0
        block(s0, 0, m, n)  # velocity constraint at x_0
        block(self.offsets[1], 0, npt, n, N + 1, npt, n)  # point rows on x_i
        block(self.offsets[2], 0, ni, n, N, ni, n)  # interval rows on x_i
        block(self.offsets[2], n, ni, n, N, ni, n)  # ... and on x_i+1
        block(self.offsets[3], N * n, s1, n)  # end boundary on x_N
        self.rows, self.cols = np.concatenate(rows), np.concatenate(cols)

    def evaluate(self, X: np.ndarray, jacobian: bool = True):
        """The residual (and the Jacobian as CSC) at ``X`` (shape ``(N + 1, n)``)."""
        d, bc, p = self.disc, self.bc, self.p
        n, ni, npt, N = d.n, d.n_interval, d.n_point, self.N
        # Column-major (n, points) inputs are the row-major (points, n) arrays flattened.
        args = (X[:-1].ravel(), X[1:].ravel(), self.W[:-1].ravel(), self.W[1:].ravel(), self.h, p)
        if jacobian:
            ri, J0, J1 = self.interval(*args)
            rp, Jp = self.point(X.ravel(), self.W.ravel(), p)
        else:
            (ri,), (rp,) = self.interval_residual(*args), self.point_residual(X.ravel(), self.W.ravel(), p)
        rv, Jv = self.velocity(X[0], self.W[0], p)
        r = np.concatenate(
            [
                bc.start_rows @ (X[0] - bc.start),
                rv.ravel(),
                rp.T.ravel(),
                ri.T.ravel(),
                bc.end_rows @ (X[-1] - bc.end),
            ]
        )
        if not jacobian:
            return r, None

        # Mapped Jacobians come as (rows, blocks * n): split into per-block (rows, n), row-major.
        def blocks(J, nr, count):
            return J.reshape(nr, count, n).transpose(1, 0, 2).ravel()

        data = np.concatenate(
            [
                bc.start_rows.ravel(),
                Jv.ravel(),
                blocks(Jp, npt, N + 1),
                blocks(J0, ni, N),
                blocks(J1, ni, N),
                bc.end_rows.ravel(),
            ]
        )
        import scipy.sparse  # here, as in solve: slow to import, and only a stable inversion needs it

        J = scipy.sparse.csc_matrix((data, (self.rows, self.cols)), shape=(self.size, self.size))
        return r, J

    def solve(self, X: np.ndarray, max_iterations: int = MAX_ITERATIONS) -> Solution:
        """Newton from ``X`` with backtracking on ``|r|``; a :class:`ConvergenceError` names where the residual
        is worst when it does not converge in ``max_iterations``."""
        import scipy.sparse.linalg

        n = self.disc.n
        scale = np.maximum(1.0, np.max(np.abs(X), axis=0))
        r, J = self.evaluate(X)
        for iteration in range(1, max_iterations + 1):
            try:
                step = scipy.sparse.linalg.splu(J).solve(-r).reshape(-1, n)
            except RuntimeError as exc:  # "Factor is exactly singular"
                raise self._failure(X, r, f"the Jacobian is singular ({exc})") from exc
            if not np.all(np.isfinite(step)):
                raise self._failure(X, r, "the Newton step is not finite")
            norm, alpha = np.linalg.norm(r), 1.0
            for _ in range(MAX_HALVINGS):
                trial = X + alpha * step
                r_trial, _ = self.evaluate(trial, jacobian=False)
                if np.all(np.isfinite(r_trial)) and np.linalg.norm(r_trial) < norm * (1 - 1e-4 * alpha):
                    break
                alpha /= 2
            else:
                if np.max(np.abs(r)) <= STAGNATION_RESIDUAL:  # at rounding: no step can decrease it
                    return self._solution(X, r, iteration)
                raise self._failure(X, r, "the line search found no decrease of the residual")
            X = trial
            scale = np.maximum(scale, np.max(np.abs(X), axis=0))
            small = alpha == 1.0 and np.max(np.abs(step) / scale) <= STEP_RTOL
            r, J = self.evaluate(X, jacobian=not small)
            if small:
                return self._solution(X, r, iteration)
        raise self._failure(X, r, f"Newton did not converge in {max_iterations} iterations")

    def _solution(self, X, r, iterations) -> Solution:
        bc = self.bc
        ends = (
            float(np.max(np.abs(bc.start_rows @ (X[0] - bc.start)), initial=0.0)),
            float(np.max(np.abs(bc.end_rows @ (X[-1] - bc.end)), initial=0.0)),
        )
        return Solution(X, iterations, float(np.max(np.abs(r))), ends)

    def _failure(self, X, r, why: str) -> ConvergenceError:
        """The error naming the time of the worst residual row."""
        d, N = self.disc, self.N
        worst = int(np.argmax(np.abs(np.nan_to_num(r, nan=np.inf))))
        o = self.offsets
        if worst < o[1]:
            where = self.t[0]
        elif worst < o[2]:
            where = self.t[(worst - o[1]) // d.n_point]
        elif worst < o[3]:
            where = self.t[min((worst - o[2]) // d.n_interval, N - 1)]
        else:
            where = self.t[-1]
        error = ConvergenceError(
            f"Stable inversion did not converge: {why}; the largest residual is {np.max(np.abs(r)):.2e} at "
            f"t = {where:.6g} s. The maneuver may need a configuration where Y = H M^-1 B is singular, or be too "
            f"fast for the grid: try a slower maneuver or a smaller dt."
        )
        error.iterate = X  # the last iterate, for the caller's diagnosis
        return error
