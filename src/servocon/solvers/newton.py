"""Newton and Gauss-Newton kernels: pure functions on numeric callables.

References: Deuflhard, *Newton Methods for Nonlinear Problems* (2004), ch. 2
and 4 (Gauss-Newton for underdetermined systems: the minimum-norm correction
converges locally quadratically to a nearby solution); Ruiz, *A scaling
algorithm to equilibrate both rows and columns norms in matrices* (2001).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

# Relative singular-value cut-off for the least-squares corrections: the
# equilibrated Jacobians have entries O(1), so directions below 1e-12 are
# rounding noise (amplified by derivative arrays) and must not be followed.
LSTSQ_RCOND = 1e-12
# Step halvings before a Gauss-Newton iteration is declared stagnant
# (2^-30 ~ 1e-9 of the full step: below that no progress is possible).
MAX_STEP_HALVINGS = 30
# Sweeps of Ruiz equilibration; a handful bring every row and column
# max-norm within a factor ~2 of one.
EQUILIBRATION_SWEEPS = 10


def ruiz_scaling(J: np.ndarray, sweeps: int = EQUILIBRATION_SWEEPS) -> tuple[np.ndarray, np.ndarray]:
    """Row and column scale factors ``r, c`` such that ``diag(r) J diag(c)`` has unit max-norm rows and columns."""
    rows = np.ones(J.shape[0])
    cols = np.ones(J.shape[1])
    A = np.abs(J)
    for _ in range(sweeps):
        rn = np.sqrt(np.max(A, axis=1)) if A.shape[1] else np.ones(A.shape[0])
        cn = np.sqrt(np.max(A, axis=0)) if A.shape[0] else np.ones(A.shape[1])
        rn[rn == 0] = 1.0
        cn[cn == 0] = 1.0
        A = A / rn[:, None] / cn[None, :]
        rows /= rn
        cols /= cn
    return rows, cols


@dataclass(frozen=True)
class NewtonOutcome:
    converged: bool
    iterations: int
    x: np.ndarray
    residual_norm: float


def gauss_newton(
    residual: Callable[[np.ndarray], np.ndarray],
    jacobian: Callable[[np.ndarray], np.ndarray],
    x0: np.ndarray,
    tol: float = 1e-12,
    max_iterations: int = 100,
) -> NewtonOutcome:
    """Solve ``residual(x) = 0`` (square, over- or underdetermined).

    Each iteration equilibrates the Jacobian (:func:`ruiz_scaling`), takes
    the minimum-norm least-squares correction of the scaled system and halves
    it until the scaled residual's 2-norm decreases.  Converged when the
    max-norm of the *row-scaled* residual (the residual in units of the
    unknowns' changes) is below ``tol``; stops when no step reduces it
    (stagnation, as on an inconsistent system).
    Returns ``NewtonOutcome(converged, iterations, x, scaled ||r||_inf)``.
    """
    x = np.array(x0, dtype=float)
    r = np.asarray(residual(x), dtype=float).ravel()
    norm = np.inf
    for iteration in range(max_iterations + 1):
        J = np.asarray(jacobian(x), dtype=float)
        rows, cols = ruiz_scaling(J)
        scaled = rows * r
        norm = float(np.max(np.abs(scaled))) if r.size else 0.0
        if not np.isfinite(norm):
            return NewtonOutcome(False, iteration, x, norm)
        if norm <= tol:
            return NewtonOutcome(True, iteration, x, norm)
        if iteration == max_iterations:
            break
        dx = cols * np.linalg.lstsq(rows[:, None] * J * cols[None, :], -scaled, rcond=LSTSQ_RCOND)[0]
        merit = float(scaled @ scaled)
        for _ in range(MAX_STEP_HALVINGS):
            r_new = np.asarray(residual(x + dx), dtype=float).ravel()
            s_new = rows * r_new
            if np.all(np.isfinite(r_new)) and float(s_new @ s_new) < merit:
                break
            dx = 0.5 * dx
        else:
            return NewtonOutcome(False, iteration, x, norm)
        x, r = x + dx, r_new
    return NewtonOutcome(False, max_iterations, x, norm)
