"""Solving a derivative array along a time grid: flat problems and index reduction.

The derivative array ``F(z, Y(t)) = 0`` of a DAE at a level at which it fixes
all hidden constraints determines the state ``x`` (the first ``n`` entries of
``z = (x, x', x'', ...)``) up to ``d`` free directions, the internal states.

* ``d = 0`` (a *flat* problem): ``x(t)`` follows pointwise from ``Y(t)``
  (eq. 21 of the paper, computed numerically).  Each time point is one
  Newton solve, warm-started from the previous point, on a square subsystem
  chosen once by pivoted QR; the LU factors are reused while Newton
  converges fast (simplified Newton), so a linear problem is factorised once.
* ``d > 0``: the ``d`` free directions are integrated with BDF-k.  With ``T``
  an orthonormal basis of the tangent space of the constraint manifold at
  the last point, the equations ``T^T (x' - BDF(x)) = 0`` are appended to the
  array, where ``x'`` is the array's own derivative unknown: the hidden
  constraints hold exactly at every step and the internal dynamics is
  discretised by BDF-k, which keeps order k on the resulting index-1 system.
  This is the reduced derivative array of Kunkel & Mehrmann (*Differential-
  Algebraic Equations*, EMS 2006, ch. 4 and 6) with the derivative unknowns
  kept, as in their code GENDA.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np

from servocon.exceptions import ConvergenceError
from servocon.solvers.base import SolverStats
from servocon.solvers.bdf import bdf_coefficients
from servocon.solvers.buffered import BufferedFunction
from servocon.solvers.newton import ruiz_scaling, state_scale

# Relative singular-value threshold of the rank tests on the equilibrated
# derivative-array Jacobian, in units of max(rows, cols) * eps (numpy's
# matrix_rank default is 1): rounding sits at ~1-3 of these units.  The
# smallest true singular values shrink with the level -- ~1e-4 for the crane
# (level 5), ~4e-9 for the 8-mass chain (level 16) -- so a fixed threshold
# such as 1e-8 mis-ranks long chains, while this one sits in every gap seen.
RANK_EPS_UNITS = 100.0
# Newton on the square subsystem: increment test and iteration limit; a
# contraction slower than SLOW_RATE triggers a fresh factorisation.
NEWTON_RTOL = 1e-11
MAX_ITERATIONS = 10
SLOW_RATE = 0.2
# Relative increment at which a stalled Newton iteration (no contraction) is
# accepted as having reached the rounding floor; measured floors: ~1e-9 for the
# 10-mass chain's level-20 array, 1.3e-7 for the damped 6-mass chain (level 8).
NOISE_FLOOR = 1e-6
# ... or at a residual this small relative to the largest term of the equations
# (at rest after a maneuver the increments of vanishing derivatives are all noise).
STALL_BACKWARD_ERROR = 1e-13
# Above that, an accepted point's residual must be one that rounding explains: at most this many units of
# eps * cond * terms (cond of the equilibrated square system, terms the size of its equations' terms), the
# residual of an iterate whose error is the LU's rounding amplified by cond; a point stalled above it is no
# solution.  (On its own this did not stop the crane on a steep waypoint path: there the unknowns the array
# leaves free had drifted to 1e20, so cond * terms explained residuals of 1e5; CONDITION_LIMIT does.)
FLOOR_UNITS = 100.0
# A point accepted at NOISE_FLOOR claims that relative accuracy, so the rounding of its square system,
# eps * cond, must stay below it: above this condition number the flat route chooses its subsystem anew, and
# refuses where even the new one is that badly conditioned (the crane on a steep waypoint path reached 1e11..1e18).
CONDITION_LIMIT = NOISE_FLOOR / np.finfo(float).eps


def rank_threshold(shape: tuple[int, ...], scale: float) -> float:
    """Singular values (or pivots) above this count towards the rank of a matrix of ``shape`` and size ``scale``."""
    return RANK_EPS_UNITS * max(shape) * np.finfo(float).eps * scale


@dataclass(frozen=True)
class RankDecision:
    """A numerical rank and the singular values that decided it.

    ``kept`` is the smallest singular value counted (``inf`` when none is), ``dropped`` the largest one not
    counted (0 when none is), both in units of ``threshold``; the decision is as safe as these are far from 1.
    """

    rank: int
    kept: float
    dropped: float
    threshold: float
    scale: float  # the size of the matrix the threshold is relative to

    @property
    def gap(self) -> float:
        """Ratio of the last kept to the first dropped singular value (inf when nothing was dropped or kept)."""
        return self.kept / self.dropped if self.dropped > 0 else float("inf")


def rank_decision(A: np.ndarray, scale: float | None = None) -> RankDecision:
    """:func:`array_rank` with the singular values next to its threshold (see :class:`RankDecision`)."""
    if A.size == 0:
        return RankDecision(0, float("inf"), 0.0, 0.0, 0.0)
    s = np.linalg.svd(A, compute_uv=False)
    scale = s[0] if scale is None else scale
    threshold = rank_threshold(A.shape, scale)
    rank = int(np.sum(s > threshold))
    kept = s[rank - 1] / threshold if rank > 0 else float("inf")
    dropped = s[rank] / threshold if rank < min(A.shape) else 0.0
    return RankDecision(rank, float(kept), float(dropped), float(threshold), float(scale))


def array_rank(A: np.ndarray, scale: float | None = None) -> int:
    """Numerical rank of an equilibrated derivative-array matrix; ``scale`` defaults to its largest singular value."""
    return rank_decision(A, scale).rank


def independent_columns(A: np.ndarray, forced: list[int], rank: int) -> list[int]:
    """``forced`` plus columns chosen by pivoted QR so that ``A[:, cols]`` has ``rank`` independent columns."""
    rest = [j for j in range(A.shape[1]) if j not in set(forced)]
    if forced:
        Q, _ = np.linalg.qr(A[:, forced])
        residual = A[:, rest] - Q @ (Q.T @ A[:, rest])
    else:
        residual = A[:, rest]
    import scipy.linalg  # here, as in the functions below: ~0.35 s to import, and only array routes need it

    _, _, pivots = scipy.linalg.qr(residual, mode="economic", pivoting=True)
    return list(forced) + [rest[j] for j in pivots[: rank - len(forced)]]


def tangent_basis(J: np.ndarray, n: int, d: int, scales: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """Orthonormal basis (n x d) of the x-projection of the null space of ``J``.

    The null space comes from a pivoted QR of the equilibrated ``J^T`` (about
    3x cheaper than an SVD, and this runs at every step).  ``scales`` are Ruiz scales of ``J`` (of a
    nearby ``J``: positive row and column scales leave the null space as it is, and 10 Ruiz sweeps per
    step were ~40 % of a solve).
    """
    import scipy.linalg

    rows, cols = scales
    Q, R, _ = scipy.linalg.qr((rows[:, None] * J * cols[None, :]).T, pivoting=True)
    diagonal = np.abs(np.diag(R))
    rank = int(np.sum(diagonal > rank_threshold(J.shape, diagonal[0])))
    null = cols[:, None] * Q[:, rank:]  # null space of J, unscaled
    U, _, _ = np.linalg.svd(null[:n], full_matrices=False)
    return U[:, :d]


class DerivativeArraySolver:
    """Integrates a derivative array from a consistent ``z0`` over a fixed grid (see the module docstring).

    ``array`` is ``(F, z, Y)``: SX of the array, its unknowns and its
    exogenous inputs; ``exogenous(times) -> (N, len(Y))``.
    """

    def __init__(self, array, n: int, d: int, exogenous: Callable, z0: np.ndarray, order: int = 1):
        F, z, Y = array
        self.n, self.d, self.order = n, d, order
        self.exogenous = exogenous
        self.z0 = np.asarray(z0, dtype=float)
        self._F, self._z, self._Y = F, z, Y
        self._jacobian = BufferedFunction(ca.Function("array_jacobian", [z, Y], [ca.jacobian(F, z)]))
        self.alpha = bdf_coefficients(order) if d else None
        # Symbols of the BDF rows T^T (x' - a0 x - b) = 0.
        self._T = ca.SX.sym("T", n, max(d, 1))
        self._a0 = ca.SX.sym("a0")
        self._b = ca.SX.sym("b", n)
        self.iterations = self.factorizations = 0
        self._systems = {}  # (array rows, columns) -> the square system's functions
        self.condition = float("nan")  # of the equilibrated square system, at its last factorisation

    # -- the square subsystem -----------------------------------------------------
    def _extra_rows(self) -> ca.SX:
        if not self.d:
            return ca.SX(0, 1)
        x, xdot = self._z[: self.n], self._z[self.n : 2 * self.n]
        return ca.mtimes(self._T[:, : self.d].T, xdot - self._a0 * x - self._b)

    def _select(self, J: np.ndarray, z: np.ndarray, Yt: np.ndarray, T: np.ndarray | None, a0: float) -> None:
        """Choose rows and columns of a square, nonsingular subsystem at the point ``z`` (``J`` the array
        Jacobian there)."""
        if self.d:
            extra = np.zeros((self.d, J.shape[1]))
            extra[:, self.n : 2 * self.n] = T.T
            extra[:, : self.n] = -a0 * T.T
            J_all = np.vstack([J, extra])
        else:
            J_all = J
        rows_s, cols_s = ruiz_scaling(J_all)
        Je = rows_s[:, None] * J_all * cols_s[None, :]
        rank = array_rank(Je)
        columns = independent_columns(Je, list(range(self.n)), rank)
        extra_rows = list(range(J.shape[0], J_all.shape[0]))
        rows = independent_columns(Je[:, columns].T, extra_rows, rank)
        array_rows = sorted(r for r in rows if r < J.shape[0])
        self.columns = np.array(sorted(columns))
        self._frozen = np.setdiff1d(np.arange(J.shape[1]), self.columns)  # the unknowns Newton leaves as they are
        key = (tuple(array_rows), tuple(self.columns))
        if key not in self._systems:  # a path that passes the condition limit often returns to a subsystem
            G = ca.vertcat(self._F[array_rows], self._extra_rows())
            zS = self._z[self.columns.tolist()]
            inputs = [self._z, self._Y, self._T, self._a0, self._b]
            self._systems[key] = (
                BufferedFunction(ca.Function("square", inputs, [G, ca.jacobian(G, zS)])),
                BufferedFunction(ca.Function("square_residual", inputs, [G])),
            )
        self._system, self._residual = self._systems[key]
        # Equilibration of the square system, fixed while the subsystem is: the
        # unknowns range from positions to 2n-th derivatives, and a scaled LU
        # keeps every component accurate relative to its own size.
        _, Jsq = self._system(z, Yt, (np.zeros((self.n, 1)) if T is None else T).ravel(order="F"), a0, np.zeros(self.n))
        self._row_scale, self._col_scale = ruiz_scaling(np.array(Jsq))
        self.condition = float(np.linalg.cond(self._row_scale[:, None] * np.array(Jsq) * self._col_scale[None, :]))
        self._terms = float(np.max(np.abs(np.array(Jsq)) @ np.abs(z[self.columns])))
        self._lu = None

    # -- Newton ---------------------------------------------------------------------
    def _newton(self, z: np.ndarray, Yt, T, a0, b, reuse: bool, full: bool = False) -> tuple[bool, np.ndarray, float]:
        """Newton on the square subsystem from ``z``: simplified (the LU kept while it contracts fast) unless
        ``full`` (a fresh LU at every iterate); ``reuse`` keeps the LU of the previous point to start with."""
        import scipy.linalg.lapack

        S = self.columns
        T = (np.zeros((self.n, 1)) if T is None else T).ravel(order="F")
        rs, cs = self._row_scale, self._col_scale
        if not reuse:
            self._lu = None
        G = None if self._lu is None else self._residual(z, Yt, T, a0, b)[0]  # else the first _system gives it
        previous = None
        for _ in range(MAX_ITERATIONS):
            if self._lu is None:
                G, J = self._system(z, Yt, T, a0, b)
                self._terms = float(np.max(np.abs(J) @ np.abs(z[S])))  # size of the equations' terms
                scaled = rs[:, None] * J * cs[None, :]
                self._norm = float(np.max(np.sum(np.abs(scaled), axis=0)))  # 1-norm, for the condition estimate
                self._lu = scipy.linalg.lu_factor(scaled)
                rcond = scipy.linalg.lapack.dgecon(self._lu[0], self._norm, norm="1")[0]
                self.condition = 1.0 / rcond if rcond > 0 else float("inf")
                self.factorizations += 1
            # LAPACK's getrs directly: what lu_solve calls, without its wrappers' checks (a third of the
            # pointwise route's time on the 10,000 points of the chain).
            dz = cs * scipy.linalg.lapack.dgetrs(*self._lu, -rs * G[:, 0])[0]
            z = z.copy()
            z[S] += dz
            self.iterations += 1
            (G,) = self._residual(z, Yt, T, a0, b)
            if not np.all(np.isfinite(G)):
                break
            # Only a small increment proves convergence: after a large first step the residual is
            # small relative to the largest terms while the small components still carry that
            # step's rounding (the 10-mass chain's x1 was off by 1e-5 after one step, exact after two).
            size = float(np.max(np.abs(dz) / state_scale(z[S])))
            residual = float(np.max(np.abs(G)))
            stalled = previous is not None and size > 0.5 * previous
            floor = stalled and (size <= NOISE_FLOOR or residual <= STALL_BACKWARD_ERROR * self._terms)
            if size <= NEWTON_RTOL or floor:
                # Converged, or no more contraction at a tiny increment or residual: rounding noise amplified
                # by the conditioning of high derivative arrays -- if the residual is what rounding explains.
                return self._explained(residual), z, residual
            if full or (previous is not None and size > SLOW_RATE * previous):
                self._lu = None  # slow contraction (or full Newton): refactorise at the current iterate
            previous = size
        return False, z, float(np.max(np.abs(G))) if np.all(np.isfinite(G)) else float("inf")

    def _explained(self, residual: float) -> bool:
        """Whether ``residual`` is one that the rounding of the current LU explains (see FLOOR_UNITS)."""
        if residual <= STALL_BACKWARD_ERROR * self._terms:
            return True
        return residual <= FLOOR_UNITS * np.finfo(float).eps * self.condition * self._terms

    def _conditioning_message(self, t: float, residual: float) -> str:
        return (
            f"The derivative array's equation system is near singular at t = {t:.6g} s: condition number "
            f"{self.condition:.1e} (rounding alone could reach {np.finfo(float).eps * self.condition:.1e} relative, "
            f"above the {NOISE_FLOOR:.0e} the pointwise solve claims), residual {residual:.3e} against terms of "
            f"size {self._terms:.1e}, also with its equations chosen anew there. The flat parametrisation cannot "
            f"be trusted along this motion; use formulation='projection'."
        )

    def _failure_message(self, t: float, residual: float) -> str:
        message = f"Newton on the derivative array did not converge at t = {t:.6g} s (residual {residual:.3e}"
        if np.isfinite(residual) and np.isfinite(self.condition) and residual > STALL_BACKWARD_ERROR * self._terms:
            explained = FLOOR_UNITS * np.finfo(float).eps * self.condition * self._terms
            return (
                f"{message}, where rounding explains {explained:.1e}: condition number {self.condition:.1e} of "
                f"the equation system, terms of size {self._terms:.1e}). The derivative array is near singular "
                f"along this motion and its pointwise solve cannot be trusted; use formulation='projection'."
            )
        return (
            f"{message}). The trajectory may pass a singular configuration, or be too fast or not smooth enough "
            f"for the problem's flatness order; formulation='projection' may still solve it."
        )

    def run(self, times: np.ndarray, progress=None) -> tuple[np.ndarray, SolverStats]:
        """The states ``x`` at ``times`` (``times[0]`` is the time of ``z0``); ``progress(t)`` is called after
        each point where given (a progress bar)."""
        start = time.perf_counter()
        Ys = self.exogenous(times)
        n, k = self.n, self.order
        z = self.z0.copy()
        X = np.empty((len(times), n))
        X[0] = z[:n]
        T, a0, b = None, 0.0, np.zeros(n)
        previous_z = None
        J = np.array(self._jacobian(z, Ys[0])[0])
        if self.d:
            scales = ruiz_scaling(J)
            T = tangent_basis(J, n, self.d, scales)
        self._select(J, z, Ys[0], T, self.alpha[0] / (times[1] - times[0]) if self.d else 0.0)
        for i in range(1, len(times)):
            dt = times[i] - times[i - 1]
            if self.d:
                # Constant history before t0: the servo-constraint problem starts from rest.
                past = [X[max(i - 1 - j, 0)] for j in range(k)]
                a0 = self.alpha[0] / dt
                b = sum(a * xp for a, xp in zip(self.alpha[1:], past, strict=True)) / dt
                if i > 1:  # at i = 1, J and T are those of the start
                    J = np.array(self._jacobian(z, Ys[i - 1])[0])
                    T = tangent_basis(J, n, self.d, scales)
            # Predictor: linear extrapolation of the array point, except (flat) the unknowns left out of the
            # square system: Newton never corrects them, and extrapolated they drifted without bound (1e20 on
            # the crane's steep waypoint path), taking the conditioning of the system with them.
            guess = 2 * z - previous_z if previous_z is not None else z
            if not self.d:
                guess[self._frozen] = z[self._frozen]
            converged, z_new, residual = self._newton(guess, Ys[i], T, a0, b, reuse=not self.d)
            if not converged:
                if self.d:
                    scales = ruiz_scaling(J)  # re-equilibrate with the subsystem
                else:
                    J = np.array(self._jacobian(z, Ys[i - 1])[0])
                self._select(J, z, Ys[i - 1], T, a0)  # the subsystem may have become singular here
                converged, z_new, residual = self._newton(z, Ys[i], T, a0, b, reuse=False)
            if not converged:
                # Last, full Newton from the guess: from a far guess (a coarse step) simplified Newton contracts
                # only linearly, 0.08 per iteration on the crane's waypoint path at dt = 10 ms, and its ten
                # iterations from an increment of 1 ended at 6e-11 against the 1e-11 asked (t = 0.22 s).
                converged, z_new, residual = self._newton(guess, Ys[i], T, a0, b, reuse=False, full=True)
            if not converged:
                failure = ConvergenceError(self._failure_message(times[i], residual))
                # The accepted points before the failure, for the caller's diagnosis (a singular Y?).
                failure.t_failed, failure.x_last = times[max(i - 2, 0) : i].copy(), X[max(i - 2, 0) : i].copy()
                raise failure
            if not self.d and self.condition > CONDITION_LIMIT:
                # Rounding could exceed the accuracy the point claims: choose the subsystem anew at this point.
                self._select(np.array(self._jacobian(z_new, Ys[i])[0]), z_new, Ys[i], T, a0)
                if self.condition > CONDITION_LIMIT:
                    raise ConvergenceError(self._conditioning_message(times[i], residual))
            previous_z, z = z, z_new
            X[i] = z[:n]
            if progress is not None:
                progress(times[i])
        stats = SolverStats(
            steps=len(times) - 1,
            newton_iterations=self.iterations,
            jacobian_evaluations=self.factorizations,
            wall_time=time.perf_counter() - start,
        )
        return X, stats
