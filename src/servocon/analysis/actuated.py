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
import scipy.optimize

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
    first kinematic singularity on the way (module docstring); ``Q`` stops before it."""
    trajectory = problem.trajectory
    Y = trajectory(times)
    Q, values, guess = [], [], np.asarray(q0, dtype=float)
    duration = max(float(times[-1] - times[0]), 1e-300)

    def at(time: float, start: np.ndarray) -> tuple[np.ndarray | None, float]:
        q = inverse_kinematics(problem, trajectory(np.array([time]))[0], start)
        return q, (np.nan if q is None else _value(problem, q))

    for i, time in enumerate(times):
        if len(Q) >= 2:  # linear extrapolation: Newton starts within O(dt^2) of the next point
            guess = 2 * Q[-1] - Q[-2]
        q = inverse_kinematics(problem, Y[i], guess)
        s = np.nan if q is None else _value(problem, q)
        if q is None or abs(s) <= SINGULARITY_RTOL:
            if i == 0:
                return Kinematics(np.zeros((0, len(q0))), np.zeros(0), _crossing(time, guess if q is None else q, s))
            lo, hi, good = float(times[i - 1]), float(time), Q[-1]
            for _ in range(FAILURE_BISECTIONS):  # the last time with a regular configuration
                middle = 0.5 * (lo + hi)
                trial, value = at(middle, good)
                if trial is None or abs(value) <= SINGULARITY_RTOL:
                    hi = middle
                else:
                    lo, good = middle, trial
            return Kinematics(np.array(Q), np.array(values), _crossing(hi, good, abs(_value(problem, good))))
        Q.append(q)
        values.append(s)
        guess = q
    Q, s = np.array(Q), np.array(values)
    found = []
    for i in np.flatnonzero(s[:-1] * s[1:] < 0):
        when = scipy.optimize.brentq(lambda x, i=i: at(x, Q[i])[1], times[i], times[i + 1], xtol=TIME_RTOL * duration)
        found.append(_crossing(when, at(when, Q[i])[0], 0.0))
    a = np.abs(s)
    dips = np.flatnonzero(
        (a[1:-1] <= a[:-2]) & (a[1:-1] <= a[2:]) & (a[1:-1] < (1 - DIP_RTOL) * np.maximum(a[:-2], a[2:]))
    )
    for i in dips + 1:
        best = scipy.optimize.minimize_scalar(
            lambda x, i=i: abs(at(x, Q[i - 1])[1]),
            bounds=(times[i - 1], times[i + 1]),
            method="bounded",
            options={"xatol": MINIMUM_RTOL * duration},
        )
        if best.fun <= SINGULARITY_RTOL:
            found.append(_crossing(float(best.x), at(float(best.x), Q[i - 1])[0], float(best.fun)))
    first = min(found, key=lambda c: c.time, default=None)
    return Kinematics(Q, s, first)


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
