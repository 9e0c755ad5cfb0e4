"""Fully specified problems: fully actuated (``m = f``) and overactuated (``m > f``) models with ``f`` outputs.

With as many independent outputs as coordinates the prescribed motion fixes the whole configuration (the
paper's eqs. 4-7): ``q`` from the inverse kinematics ``Phi(q) = y~``, ``v`` from ``H v = y~'``, ``a`` from
``H a = y~'' - h`` and then the inputs pointwise from ``B u = M a + k - g``.  There are no internal dynamics
and nothing is integrated, so the only error is the inverse kinematics' tolerance.  What can go wrong is
the inverse kinematics itself: where ``rank H < f`` (a kinematic singularity: a stretched arm) the velocities
and accelerations, and the inputs, are unbounded.

:func:`follow` solves the inverse kinematics along a grid by Newton's method continued from point to point and
follows the smallest singular value of the scaled ``H`` (signed by ``det H``); a sign change, a dip that
reaches zero or a point where Newton finds no configuration is bracketed and refined to the time of the
singularity, as :mod:`servocon.analysis.along` does for ``det Y``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from servocon.analysis.along import DIP_RTOL, MINIMUM_RTOL, TIME_RTOL, Crossing
from servocon.analysis.singularity import SINGULARITY_RTOL, inertia_scales, scaled_output_jacobian
from servocon.exceptions import ControlSingularityError

# Newton on Phi(q) = y~ has converged when the correction is below this, relative to 1 + |q|: quadratic
# convergence takes the next correction to rounding (~1e-16), and up to IK_POLISH more corrections are taken
# while they shrink, so the configuration is as exact as double precision gives it and the inputs carry no
# discretisation error.  (A test of the correction against a few ulps stagnates: near a singularity the
# rounding of the correction is cond(H) eps.)
IK_STEP_RTOL = 1e-9
IK_POLISH = 3
# ... or after this many iterations (continued from the previous point, Newton needs 2-4).
IK_MAX_ITERATIONS = 50
# Times at which the analysis follows the inverse kinematics along the maneuver (as along.ALONG_SAMPLES).
KINEMATIC_SAMPLES = 33
# What the analysis says of each kind of actuation besides its name (servocon.analysis.structure.Analysis).
ACTUATION_NOTES = {
    "fully actuated": " (fully specified: q, v, u pointwise from y~, y~', y~'')",
    "overactuated": " (fully specified: q, v pointwise; the inputs not unique, chosen by solve(allocation=...))",
}
# Long grids are walked point by point at this many of their times, the rest predicted by a spline and
# corrected by batched Newton (each point walked costs a few compiled calls; a batched iteration, one for all).
WALKED_POINTS = 129
# A batched correction larger than this (relative to 1 + |q|) means Newton left the walked branch: walk all.
BRANCH_RTOL = 1e-2
# Bisections of a step at whose end Newton found no configuration (2^-50 of a step: below a reported digit).
FAILURE_BISECTIONS = 50


@dataclass(frozen=True)
class Kinematics:
    """The configuration along a grid: ``Q`` (rows), the signed scaled smallest singular value of ``H`` there,
    and the singularity found (None where the grid is regular)."""

    Q: np.ndarray
    signed: np.ndarray
    singularity: Crossing | None


def kinematic_values(H: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Smallest singular value of ``H D`` with unit rows (``D = diag(M)^-1/2``: an angle and a length weigh by
    their inertia), times ``sign(det H)``; batched over leading axes.  At most 1; 0 where ``rank H < f``."""
    scaled = scaled_output_jacobian(H, M)
    values = np.linalg.svd(scaled, compute_uv=False)[..., -1]
    return values * np.sign(np.linalg.det(H * inertia_scales(M)[..., None, :]))


def _terms(problem, q):
    Phi, H, _ = problem.compiled.outputs(q, np.zeros_like(q), problem.parameter_vector)
    return np.array(Phi).ravel(), np.array(H)


def inverse_kinematics(problem, y: np.ndarray, guess: np.ndarray) -> np.ndarray | None:
    """``q`` with ``Phi(q) = y`` by Newton's method from ``guess``; None where it does not converge (no
    configuration near ``guess`` has these outputs, or ``H`` is singular on the way)."""
    q = np.array(guess, dtype=float)
    converged, size, polish = None, np.inf, 0
    for _ in range(IK_MAX_ITERATIONS + IK_POLISH):
        Phi, H = _terms(problem, q)
        try:
            step = np.linalg.solve(H, y - Phi)
        except np.linalg.LinAlgError:
            return converged
        previous, size = size, float(np.max(np.abs(step)))
        if not np.isfinite(size) or (converged is not None and size >= previous):
            return converged  # the corrections reached rounding
        q = q + step
        if converged is not None or size <= IK_STEP_RTOL * (1.0 + np.max(np.abs(q))):
            converged, polish = q, (polish + 1 if converged is not None else 0)
            if polish >= IK_POLISH:
                return converged
    return converged


def _value(problem, q: np.ndarray) -> float:
    _, H = _terms(problem, q)
    M = np.array(problem.compiled.dynamics(q, np.zeros_like(q), problem.parameter_vector)[0])
    return float(kinematic_values(H, M))


def follow(problem, times: np.ndarray, q0: np.ndarray) -> Kinematics:
    """The inverse kinematics at ``times`` (ascending), continued from ``q0`` (a guess at ``times[0]``), with the
    first kinematic singularity on the way (module docstring); ``Q`` stops before it.

    Long grids are walked point by point only at :data:`WALKED_POINTS` of their times; a cubic Hermite spline
    through those configurations and velocities predicts the rest, which one batched Newton iteration per
    step (all points in one compiled call) corrects.  Where it does not converge, or a correction leaves the
    branch the walk followed (:data:`BRANCH_RTOL`), every point is walked."""
    times = np.asarray(times, dtype=float)
    if len(times) > WALKED_POINTS:
        picked = np.unique(np.linspace(0, len(times) - 1, WALKED_POINTS).round().astype(int))
        Qc, _, singular = _walk(problem, times[picked], q0)
        if singular is not None:
            return Kinematics(Qc, np.zeros(len(Qc)), singular)
        batched = _batched(problem, times, times[picked], Qc)
        if batched is not None:
            return Kinematics(*batched, _refined(problem, times, *batched))
    Q, s, singular = _walk(problem, times, q0)
    return Kinematics(Q, s, singular if singular is not None else _refined(problem, times, Q, s))


def _at(problem, time: float, start: np.ndarray) -> tuple[np.ndarray | None, float]:
    """The configuration at ``time`` by Newton from ``start``, and its signed kinematic value (NaN: none)."""
    q = inverse_kinematics(problem, problem.trajectory(np.array([time]))[0], start)
    return q, (np.nan if q is None else _value(problem, q))


def _walk(problem, times: np.ndarray, q0: np.ndarray):
    """``(Q, signed values, singularity)`` point by point, each Newton started from the linear extrapolation of
    the last two; at a point without a regular configuration, the last time with one is bisected."""
    Y = problem.trajectory(times)
    Q, values, guess = [], [], np.asarray(q0, dtype=float)
    for i, time in enumerate(times):
        if len(Q) >= 2:  # linear extrapolation: Newton starts within O(dt^2) of the next point
            guess = 2 * Q[-1] - Q[-2]
        q = inverse_kinematics(problem, Y[i], guess)
        s = np.nan if q is None else _value(problem, q)
        if q is None or abs(s) <= SINGULARITY_RTOL:
            if i == 0:
                return np.zeros((0, len(q0))), np.zeros(0), _crossing(time, guess if q is None else q, s)
            lo, hi, good = float(times[i - 1]), float(time), Q[-1]
            for _ in range(FAILURE_BISECTIONS):  # the last time with a regular configuration
                middle = 0.5 * (lo + hi)
                trial, value = _at(problem, middle, good)
                if trial is None or abs(value) <= SINGULARITY_RTOL:
                    hi = middle
                else:
                    lo, good = middle, trial
            return np.array(Q), np.array(values), _crossing(hi, good, abs(_value(problem, good)))
        Q.append(q)
        values.append(s)
        guess = q
    return np.array(Q), np.array(values), None


def _batched(problem, times, walked_times, walked):
    """``(Q, signed values)`` at ``times`` by Newton on all points at once from the spline predictor through the
    ``walked`` configurations; None where that does not converge or leaves their branch."""
    import scipy.interpolate  # here: it imports scipy.optimize, ~0.5 s that most solves never need

    p, trajectory = problem.parameter_vector, problem.trajectory
    _, H, *_ = problem.compiled.along(walked, np.zeros_like(walked), p)
    velocities = np.linalg.solve(H, trajectory.derivatives(walked_times, 1)[1][..., None])[..., 0]
    Q = scipy.interpolate.CubicHermiteSpline(walked_times, walked, velocities)(times)
    predicted, Y, zeros = Q.copy(), trajectory(times), np.zeros_like(Q)
    scale = 1.0 + np.max(np.abs(walked), axis=0)
    done = 0
    for _ in range(IK_MAX_ITERATIONS):
        Phi, H, _, M, *_ = problem.compiled.along(Q, zeros, p)
        try:
            step = np.linalg.solve(H, (Y - Phi[..., 0])[..., None])[..., 0]
        except np.linalg.LinAlgError:
            return None
        if not np.all(np.isfinite(step)):
            return None
        Q = Q + step
        done = done + 1 if done or np.all(np.abs(step) <= IK_STEP_RTOL * (1.0 + np.abs(Q))) else 0
        if done > IK_POLISH:  # converged, then polished to rounding
            break
    else:
        return None
    # The walk's spacing bounds how far the spline may be off; a larger correction is another branch.
    if np.max(np.abs(Q - predicted) / scale) > BRANCH_RTOL:
        return None
    return Q, kinematic_values(H, M)


def _refined(problem, times, Q, s) -> Crossing | None:
    """The first kinematic singularity between the points of a regular grid: a sign change of ``s`` (refined by
    brentq) or a dip of ``|s|`` that reaches zero (by a bounded minimisation)."""
    import scipy.optimize  # here: slow to import, and most motions have no singularity to refine

    duration = max(float(times[-1] - times[0]), 1e-300)
    found = []
    for i in np.flatnonzero(s[:-1] * s[1:] < 0):
        when = scipy.optimize.brentq(
            lambda x, i=i: _at(problem, x, Q[i])[1], times[i], times[i + 1], xtol=TIME_RTOL * duration
        )
        found.append(_crossing(when, _at(problem, when, Q[i])[0], 0.0))
    a = np.abs(s)
    dips = np.flatnonzero(
        (a[1:-1] <= a[:-2]) & (a[1:-1] <= a[2:]) & (a[1:-1] < (1 - DIP_RTOL) * np.maximum(a[:-2], a[2:]))
    )
    for i in dips + 1:
        best = scipy.optimize.minimize_scalar(
            lambda x, i=i: abs(_at(problem, x, Q[i - 1])[1]),
            bounds=(times[i - 1], times[i + 1]),
            method="bounded",
            options={"xatol": MINIMUM_RTOL * duration},
        )
        if best.fun <= SINGULARITY_RTOL:
            found.append(_crossing(float(best.x), _at(problem, float(best.x), Q[i - 1])[0], float(best.fun)))
    return min(found, key=lambda c: c.time, default=None)


def _crossing(time: float, q, value: float) -> Crossing:
    q = () if q is None else tuple(float(x) for x in q)
    return Crossing(float(time), q, "kinematic", 0.0 if not np.isfinite(value) else abs(float(value)))


def refuse_singularity(problem, crossing: Crossing | None) -> None:
    """Raise :class:`ControlSingularityError` at a kinematic singularity on the prescribed motion."""
    if crossing is None:
        return
    raise ControlSingularityError(
        f"The prescribed outputs of '{problem.name}' pass through {crossing.describe()}: there the outputs do "
        f"not fix the configuration's velocity and the inputs are unbounded (or no configuration reaches the "
        f"outputs beyond it). Keep the path inside the workspace and away from its boundary, or choose outputs "
        f"whose Jacobian stays regular along the motion."
    )


def actuated_analysis(problem) -> dict:
    """The fields of the :class:`~servocon.analysis.structure.Analysis` of a fully specified problem: ``p = f``
    outputs, index 3 (``q`` from the outputs, ``v`` and ``a`` from their derivatives, ``u`` from the equations of
    motion), flat of order 2, no internal dynamics; the kinematic singularities found along the maneuver are its
    crossings."""
    f, m, trajectory = problem.n_coordinates, problem.n_inputs, problem.trajectory
    times = np.linspace(trajectory.t_start, trajectory.t_end, KINEMATIC_SAMPLES)
    guess = problem.configuration_for_output(trajectory(times[:1])[0])
    found = follow(problem, times, guess)
    notes = (
        [] if found.singularity is None else [f"the prescribed motion passes through {found.singularity.describe()}."]
    )
    return dict(
        model=problem.name,
        f=f,
        m=m,
        p=f,
        realization="orthogonal",
        index=3,
        flat=True,
        flatness_order=2,
        internal_dynamics_dim=0,
        internal_dynamics="none",
        p_range=(f, f),
        test_time=float(times[len(times) // 2]),
        warnings=notes,
        crossings=[] if found.singularity is None else [found.singularity],
        actuation=problem.model.actuation,
        rank_gaps={"H": float(np.min(np.abs(found.signed))) if len(found.Q) else 0.0},
    )
