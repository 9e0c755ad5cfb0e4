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

from servocon.checks import _kind, integer, real
from servocon.exceptions import OptionError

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


# Componentwise backward error at which a Gauss-Newton iterate is exact to
# rounding: ~5000 ulps of the terms of each equation.
GN_BACKWARD_ERROR = 1e-12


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
    acceptable: float | None = None,
    polish: int = 0,
) -> NewtonOutcome:
    """Solve ``residual(x) = 0`` (square, over- or underdetermined).

    Each iteration equilibrates the Jacobian (:func:`ruiz_scaling`), takes
    the minimum-norm least-squares correction of the scaled system and halves
    it until the scaled residual's 2-norm decreases.  Converged when the
    max-norm of the *row-scaled* residual (the residual in units of the
    unknowns' changes) is below ``tol``; stops when no step reduces it
    (stagnation, as on an inconsistent system).
    With ``polish``, an iterate accepted by the backward-error test but above ``tol`` takes up to that many
    further corrections, each kept only while it reduces the scaled residual: the backward error can pass at a
    point whose scaled residual still depends on the BLAS kernel's rounding, which a rank test then reads.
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
        if norm <= tol or (r.size and backward_error(J, r, np.abs(x), floor_fraction=1e-3) <= GN_BACKWARD_ERROR):
            if norm > tol and polish:
                return _polished(residual, jacobian, x, r, norm, iteration, tol, polish)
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
            return NewtonOutcome(acceptable is not None and norm <= acceptable, iteration, x, norm)
        x, r = x + dx, r_new
    return NewtonOutcome(acceptable is not None and norm <= acceptable, max_iterations, x, norm)


def _polished(residual, jacobian, x, r, norm, iteration, tol, steps) -> NewtonOutcome:
    """Further full Gauss-Newton corrections of a converged iterate while they reduce the scaled residual."""
    for _ in range(steps):
        J = np.asarray(jacobian(x), dtype=float)
        rows, cols = ruiz_scaling(J)
        dx = cols * np.linalg.lstsq(rows[:, None] * J * cols[None, :], -(rows * r), rcond=LSTSQ_RCOND)[0]
        r_new = np.asarray(residual(x + dx), dtype=float).ravel()
        J_new = np.asarray(jacobian(x + dx), dtype=float)
        new_norm = float(np.max(np.abs(ruiz_scaling(J_new)[0] * r_new)))
        if not np.isfinite(new_norm) or new_norm >= norm:
            break
        x, r, norm, iteration = x + dx, r_new, new_norm, iteration + 1
        if norm <= tol:
            break
    return NewtonOutcome(True, iteration, x, norm)


# -- Newton for the square systems of the time-stepping methods ---------------

# Componentwise backward error (Oettli & Prager 1964) below which an iterate
# solves the step equations as well as double precision allows (~500 ulps).
# High-index systems have Jacobians with condition numbers ~ dt^-(index-1), so
# their increments stagnate at rounding noise long before they are small; the
# residual of a (row-equilibrated) backward-stable LU solve stays at rounding
# level whatever the conditioning, so this is the test that always terminates.
NEWTON_BACKWARD_ERROR = 1e-13
# Increment test: |dx_i| <= rtol * scale_i.
NEWTON_RTOL = 1e-10
# The Jacobian is exact and the predictor is O(dt^k) accurate, so Newton
# converges quadratically in a few iterations; needing more than this means
# the step is too large or the problem singular.
NEWTON_MAX_ITERATIONS = 12


@dataclass(frozen=True)
class NewtonOptions:
    """Convergence test and iteration limit of the step Newton solves."""

    rtol: float = NEWTON_RTOL
    backward_error: float = NEWTON_BACKWARD_ERROR
    max_iterations: int = NEWTON_MAX_ITERATIONS


def backward_error(J: np.ndarray, r: np.ndarray, scale: np.ndarray, floor_fraction: float = 0.0) -> float:
    """``max_i |r_i| / (|J| scale)_i``: the residual relative to the size of each equation's terms.

    ``scale`` holds the magnitudes of the unknowns (non-negative), so the
    denominator is the magnitude the terms of each equation have.  With
    ``floor_fraction`` the denominators are floored at that fraction of the
    largest, so that equations whose terms all vanish (rest, zero outputs) do
    not hold the test at 1.
    """
    terms = np.abs(J) @ scale
    floor = floor_fraction * float(np.max(terms)) if terms.size else 0.0
    return float(np.max(np.abs(r) / np.maximum(terms, max(floor, np.finfo(float).tiny))))


def newton_solve(
    fun_and_jacobian: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
    x0: np.ndarray,
    scale: np.ndarray,
    options: NewtonOptions = NewtonOptions(),
) -> tuple[bool, int, np.ndarray, float, int]:
    """Newton's method with the exact Jacobian for a square system.

    ``scale`` (positive, same shape as ``x``) holds the magnitudes of the
    unknowns.  Each linear system is row-equilibrated before its LU solve so
    that equations of very different size (constraints next to equations of
    motion) are all solved to rounding accuracy.  Converged when
    ``|dx_i| <= rtol * scale_i`` for all ``i`` or the backward error
    (:func:`backward_error`) is below ``options.backward_error``.  Returns
    ``(converged, iterations, x, residual max-norm, index of the largest residual)``.
    """
    x = np.array(x0, dtype=float)
    r, J = fun_and_jacobian(x)
    for iteration in range(1, options.max_iterations + 1):
        if not (np.all(np.isfinite(r)) and np.all(np.isfinite(J))):
            break
        rows = np.max(np.abs(J), axis=1)
        rows[rows == 0] = 1.0
        try:
            dx = np.linalg.solve(J / rows[:, None], -r / rows)
        except np.linalg.LinAlgError:
            break
        x = x + dx
        r, J = fun_and_jacobian(x)
        if not np.all(np.isfinite(r)):
            break
        if np.all(np.abs(dx) <= options.rtol * scale) or backward_error(J, r, scale) <= options.backward_error:
            return True, iteration, x, float(np.max(np.abs(r))), int(np.argmax(np.abs(r)))
    finite = np.all(np.isfinite(r))
    worst = int(np.argmax(np.abs(r))) if finite else int(np.argmax(~np.isfinite(r)))
    return False, options.max_iterations, x, float(np.max(np.abs(r))) if finite else float("inf"), worst


# Floor of the magnitude of an unknown, as a fraction of the largest (and of
# one SI unit when the whole state is zero, e.g. at rest at the origin):
# components passing through zero are measured against the size of the state.
SCALE_FLOOR = 1e-3


def state_scale(*states: np.ndarray) -> np.ndarray:
    """Magnitudes of the unknowns from states near the step: ``max |x| + floor``."""
    magnitude = np.abs(states[0]) if len(states) == 1 else np.max(np.abs(np.vstack(states)), axis=0)
    return magnitude + SCALE_FLOOR * max(float(magnitude.max(initial=0.0)), 1.0)


def check_newton_options(newton) -> None:
    """``newton``: None, or :class:`NewtonOptions` with non-negative tolerances and 1 to 1000 iterations."""
    if newton is None:
        return
    if not isinstance(newton, NewtonOptions):
        raise OptionError(
            f"newton must be a servocon.solvers.newton.NewtonOptions or None, got {newton!r} ({_kind(newton)})."
        )
    for name in ("rtol", "backward_error"):  # 0 is allowed: that test then never declares convergence
        if real(f"NewtonOptions.{name}", getattr(newton, name)) < 0:
            raise OptionError(f"NewtonOptions.{name} must be >= 0, got {getattr(newton, name)!r}.")
    integer("NewtonOptions.max_iterations", newton.max_iterations, 1, 1000)
