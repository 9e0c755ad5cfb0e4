"""The derivative-array rank tests of :func:`servocon.analysis.structure.analyze` (index, flatness, free states).

At level ``j`` of the derivative array of DAE (11), with ``J = dF_j/dz`` equilibrated (Ruiz) at a
consistent point and split into the columns of ``x`` and of ``w = (x', ...)``: the free states are
``d_j = n - (rank J - rank J_w)``, and the array is 1-full iff ``rank J_w - rank J_(w without x') = n``
(Campbell & Gear 1995).  Each rank comes with the singular values that decided it
(:class:`servocon.solvers.array.RankDecision`), which :mod:`servocon.analysis.certainty` judges.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from servocon.exceptions import RealizationError, TrajectoryError, UncertainAnalysisError
from servocon.solvers.array import RankDecision, rank_decision
from servocon.solvers.newton import gauss_newton, ruiz_scaling

# Gauss-Newton tolerance for a consistent point of the array: max-norm of the
# equilibrated residual, i.e. roughly the relative change of the unknowns
# still needed; rank tests need the point accurate well beyond the rank threshold.
CONSISTENCY_TOL = 1e-11
# ... and the rounding floor accepted when Gauss-Newton stagnates above it
# (arrays of level ~10 and more); still far above the rounding level of the rank tests.
CONSISTENCY_FLOOR = 1e-9
# Corrections past the backward-error test, kept while they reduce the residual: the certainty of the rank
# decisions (:mod:`servocon.analysis.certainty`) is judged against the point's residual, which must therefore sit at
# the rounding floor of the equations rather than wherever the last BLAS kernel's rounding left it.
CONSISTENCY_POLISH = 3
# A Gauss-Newton stall with a larger row-scaled residual (the relative correction of the unknowns still needed)
# is a failure of the arithmetic, not a least-squares minimum: a genuine inconsistency (outputs the inputs do
# not reach) stalls at the size of the prescribed data in the rows' units, O(1); a correction 1/sqrt(eps) times
# the unknowns cannot be computed from a Jacobian whose rounding is eps times its norm.
RESOLVABLE_RESIDUAL = 1.0 / np.sqrt(np.finfo(float).eps)
# The continuation in the motion's speed (see _consistent_point) when Gauss-Newton from the guess fails: its
# first step, and the smallest step it halves to before it reports how far it came.
SPEED_STEP = 1.0 / 8
SPEED_STEP_MIN = 1.0 / 1024
# A Gauss-Newton that stops short of a consistent point shows the outputs unreachable only at a least-squares
# minimum: the scaled gradient J^T r there vanishes relative to |J| |r| (rounding leaves ~1e-16; an iteration
# that merely stalled on badly scaled terms leaves orders more).
STATIONARY_RTOL = 1e-8
# ... and only where the model's terms (|M|, the static forces, |B|) lie within this ratio of each other: beyond
# it the residual's own rounding (eps times the largest term) can pass for a minimum after one step (the
# cart-pendulum with its bob 1e30 times heavier than the cart); the rank tests' own span (model.bounds).
TERM_SPAN = 1e9


@dataclass
class _LevelRanks:
    free_states: int
    one_full: bool
    decisions: dict[str, RankDecision]  # the three rank decisions of the level, by the columns they rank


def _level_ranks(J: np.ndarray, n: int) -> _LevelRanks:
    rows, cols = ruiz_scaling(J)
    Je = rows[:, None] * J * cols[None, :]
    scale = float(np.linalg.norm(Je, 2))
    decisions = {
        "J": rank_decision(Je, scale),
        "J_w": rank_decision(Je[:, n:], scale),
        "J_w2": rank_decision(Je[:, 2 * n :], scale),
    }
    r_all, r_w, r_w2 = (d.rank for d in decisions.values())
    return _LevelRanks(free_states=n - (r_all - r_w), one_full=(r_w - r_w2 == n), decisions=decisions)


def derivative_array_test(problem, q_test: np.ndarray, t_test: float, max_level: int):
    """Index, flatness order, free states (last level and by level) and the rank decisions of each level."""
    f = problem.n_coordinates
    array = problem.compiled.derivative_array
    n = array.n
    p = problem.parameter_vector
    z = np.concatenate([q_test, np.zeros(n - f), np.zeros(n)])
    free_by_level = []
    levels = []  # (level, rank decisions, residual of the point) for the certainty of the verdict
    flat_order = None
    for j in range(max_level + 1):
        residual, jacobian = array.functions(j)
        jet = problem.trajectory.derivatives(t_test, j)[:, 0, :]
        Y = jet.ravel()
        outcome, speed = _consistent_point(residual, jacobian, p, jet, z, n)
        too_fast = speed > 0.0 and outcome.residual_norm <= RESOLVABLE_RESIDUAL and _resolvable(problem, q_test)
        if not outcome.converged and too_fast:  # only where double precision can tell (else uncertain, below)
            raise TrajectoryError(
                f"The prescribed motion of '{problem.name}' is too fast at t = {t_test:.4g} s: the derivative "
                f"array of DAE (11) at level {j} has a consistent state there for the same path run slower, up to "
                f"{100 * speed:.0f} % of its speed, and none was found beyond (the state runs into a singular "
                f"configuration as the speed grows). The outputs are reachable; this path asks for accelerations "
                f"the system cannot follow there. For a crane or any load hanging on a rope: the load would be "
                f"accelerated downward (braked on its way up or pushed on its way down) at g or more, where the "
                f"rope's tension falls to zero and the trolley would have to be infinitely far to the side. Slow "
                f"the path near t = {t_test:.4g} s (more time between its waypoints, fewer stops) or make it "
                f"gentler there."
            )
        if not outcome.converged and not outcome.residual_norm <= RESOLVABLE_RESIDUAL:
            raise UncertainAnalysisError(
                f"The derivative-array test of '{problem.name}' cannot decide in double precision: Gauss-Newton for a "
                f"consistent point at level {j} (t = {t_test:.4g} s) stopped with a scaled residual of "
                f"{outcome.residual_norm:.3e}, a correction beyond what double precision resolves (not a least-"
                f"squares minimum that would show the outputs unreachable). The model's terms span too many orders "
                f"of magnitude: {_scales(problem, q_test)}. Express the model in units in which these are nearer 1."
            )
        if not outcome.converged and not (
            _stationary(np.array(jacobian(outcome.x, Y, p)), residual(outcome.x, Y, p)) and _resolvable(problem, q_test)
        ):
            raise UncertainAnalysisError(
                f"The derivative-array test of '{problem.name}' cannot decide in double precision: Gauss-Newton for a "
                f"consistent point at level {j} (t = {t_test:.4g} s) stalled with a scaled residual of "
                f"{outcome.residual_norm:.3e} away from any least-squares minimum (which would show the outputs "
                f"unreachable). The model's terms span too many orders of magnitude: {_scales(problem, q_test)}. "
                f"Express the model in units in which these are nearer 1."
            )
        if not outcome.converged:
            raise RealizationError(
                f"The servo-constraints of '{problem.name}' cannot be realized: the derivative array of DAE (11) "
                f"at level {j} has no consistent solution at t = {t_test:.4g} s (residual "
                f"{outcome.residual_norm:.3e} after {outcome.iterations} Gauss-Newton iterations). The inputs do "
                f"not reach the outputs, or reach them only for special trajectories; choose outputs that the "
                f"inputs influence (directly or through the couplings of the system)."
            )
        ranks = _level_ranks(np.array(jacobian(outcome.x, Y, p)), n)
        free_by_level.append(ranks.free_states)
        levels.append((j, ranks.decisions, outcome.residual_norm))
        if flat_order is None and ranks.free_states == 0:
            flat_order = j
        if ranks.one_full:
            return j, flat_order, ranks.free_states, free_by_level, levels
        z = np.concatenate([outcome.x, np.zeros(n)])
    return None, flat_order, free_by_level[-1], free_by_level, levels


def _solve_at(residual, jacobian, p, Y: np.ndarray, z: np.ndarray):
    return gauss_newton(
        lambda zz: np.array(residual(zz, Y, p)).ravel(),
        lambda zz: np.array(jacobian(zz, Y, p)),
        z,
        tol=CONSISTENCY_TOL,
        acceptable=CONSISTENCY_FLOOR,
        polish=CONSISTENCY_POLISH,
    )


def _consistent_point(residual, jacobian, p, jet: np.ndarray, z: np.ndarray, n: int):
    """Gauss-Newton for a point of the array consistent with the outputs' ``jet`` (rows: derivative orders),
    from ``z``; where that fails, by continuation in the motion's speed.

    A guess from the static equilibria along the motion can be too far from the consistent point of a fast
    motion (a crane whose load is braked hard swings its rope far from the vertical) for Gauss-Newton to reach
    it.  Running the same motion ``s`` times as fast scales the ``i``-th derivative by ``s**i``; at ``s = 0``
    the consistent point is the static equilibrium at the outputs' position, and each step in ``s`` starts
    from the last one's point (the derivative unknowns scaled the same way).  Only a failure at full speed
    after that is the outputs' inconsistency.
    """
    outcome = _solve_at(residual, jacobian, p, jet.ravel(), z)
    if outcome.converged or not outcome.residual_norm <= RESOLVABLE_RESIDUAL:
        return outcome, 1.0
    orders = np.arange(jet.shape[0])[:, None]
    start = z.copy()
    start[n:] = 0.0  # at rest: every derivative unknown is zero
    at_rest = _solve_at(residual, jacobian, p, (jet * (orders == 0)).ravel(), start)
    if not at_rest.converged:
        return outcome, 0.0  # not even the static state: the outputs' own inconsistency
    point, reached, step = at_rest.x, 0.0, SPEED_STEP
    while reached < 1.0 and step >= SPEED_STEP_MIN:
        speed = min(1.0, reached + step)
        blocks = point.reshape(-1, n)  # x, x', x'', ...: the i-th block scales like speed**i (a warm start)
        ratio = speed / reached if reached > 0.0 else 1.0
        guess = (blocks * ratio ** np.arange(blocks.shape[0])[:, None]).ravel()
        trial = _solve_at(residual, jacobian, p, (jet * speed**orders).ravel(), guess)
        if trial.converged:
            point, reached = trial.x, speed
            if reached == 1.0:
                return trial, 1.0
        else:
            step /= 2
    return outcome, reached


def _stationary(jacobian: np.ndarray, residual) -> bool:
    """Whether the equilibrated least-squares problem is at a minimum: ``|Js^T rs| <= STATIONARY_RTOL |Js| |rs|``."""
    r = np.array(residual, dtype=float).ravel()
    rows, cols = ruiz_scaling(jacobian)
    scaled_jacobian, scaled_residual = rows[:, None] * jacobian * cols[None, :], rows * r
    gradient = scaled_jacobian.T @ scaled_residual
    size = np.linalg.norm(scaled_jacobian, 2) * np.linalg.norm(scaled_residual)
    return bool(np.linalg.norm(gradient) <= STATIONARY_RTOL * size)


def _resolvable(problem, q: np.ndarray) -> bool:
    """Whether the nonzero sizes of M, the static forces and B at ``q`` lie within :data:`TERM_SPAN`."""
    M, k, g, B = problem._dynamics(q)
    sizes = [float(np.max(np.abs(a))) for a in (M, g - k, B) if np.size(a)]
    sizes = [size for size in sizes if size > 0]
    return max(sizes) <= TERM_SPAN * min(sizes)


def _scales(problem, q: np.ndarray) -> str:
    """The sizes of the mass matrix and of the static forces at ``q``, for a message."""
    M, k, g, B = problem._dynamics(q)
    return (
        f"|M| = {np.max(np.abs(M)):.1e}, static forces |g - k| = {np.max(np.abs(g - k)):.1e} and |B| = "
        f"{np.max(np.abs(B)):.1e} at q = {np.round(q, 6).tolist()}"
    )
