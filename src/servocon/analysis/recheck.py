"""The verdicts a route rests on, checked cheaply for a run's own parameter values or maneuver.

:func:`servocon.analysis.along.examine` follows the static equilibria along the motion by continuation from the
nominal configuration (about thirty homotopies) and brackets what it finds.  A run of a plan with other values
starts from what the plan's own examination found instead: its equilibria at the :data:`ALONG_SAMPLES` times.

* One batched Newton moves every sample to the run's values (the mapped static equations, one call per
  iteration).  Its first increment is the predictor of a one-step continuation in the data; a sample counts as
  followed where the rest of the iteration stays within the corrector's bounds of
  :func:`servocon.analysis.initial._continue` (:data:`~servocon.analysis.initial.CORRECTOR_RATIO` of the
  predictor's move, less than :data:`~servocon.analysis.initial.CORRECTOR_MAX_MOVE`): the continuation would
  have accepted that step, so the sample is on the branch the examination followed.
* ``Y`` at every sample in one mapped call (:meth:`servocon.problem.compiled.CompiledProblem.along`), its
  scaled singular value ``p`` signed by ``det Y`` as the examination signs it.
* The eigenvalues of the zero dynamics at the two rests.

Where a sample is not followed, where the signed values change sign or dip between samples (the examination
would bracket and refine there), the quick check gives no answer and the full examination decides.  So the
verdicts are those the examination gives on the same samples, and the cost of a run's check is a few mapped
calls and two small eigenvalue problems.
"""

from __future__ import annotations

import numpy as np

from servocon.analysis.initial import CORRECTOR_MAX_MOVE, CORRECTOR_RATIO, REST_ITERATIONS, REST_TOL, rest_newton
from servocon.analysis.singularity import decoupling_singular_values


def followed_samples(problem, samples: np.ndarray) -> np.ndarray | None:
    """The static equilibria ``(q, u)`` (rows) of ``problem`` at its :data:`ALONG_SAMPLES` times by one batched
    Newton from ``samples`` (those of a problem of the same model at other data), or None where a row does not
    converge or leaves its guess's branch (module docstring)."""
    S, k = samples.shape
    f = problem.n_coordinates
    outputs = _sample_outputs(problem, S)
    residual, jacobian = _mapped(problem, S)
    P = np.broadcast_to(problem.parameter_vector[:, None], (problem.parameter_vector.size, S))

    def evaluate(z):
        F = np.array(residual(z.T, outputs.T, P)).T
        return F, np.array(jacobian(z.T, outputs.T, P)).reshape(k, S, k).transpose(1, 0, 2)

    F, J = evaluate(samples)
    if not (np.all(np.isfinite(F)) and np.all(np.isfinite(J))):
        return None
    try:
        predicted = samples + np.linalg.solve(J, -F[..., None])[..., 0]
    except np.linalg.LinAlgError:
        return None
    z = rest_newton(evaluate, predicted)
    if z is None:
        return None
    move, correction = np.abs(predicted - samples), np.abs(z - predicted)
    for group in (slice(0, f), slice(f, None)):
        floor = 1e-9 * (1 + np.abs(predicted[:, group]))  # a guess already at the run's equilibrium
        limit = CORRECTOR_RATIO * np.max(move[:, group], axis=1, initial=0.0)[:, None] + floor
        if np.any(correction[:, group] > limit):
            return None
    if np.any(np.abs(z[:, :f] - samples[:, :f]) >= CORRECTOR_MAX_MOVE):
        return None
    return z


def signed_values(problem, Q: np.ndarray, p: int, signed: bool) -> np.ndarray:
    """Scaled singular value ``p`` of ``Y`` at the rows of ``Q``, times ``sign(det Y)`` where ``signed`` (as
    :func:`servocon.analysis.along.crossings` samples it), in one mapped call."""
    _, H, _, M, _, _, B = problem.compiled.along(Q, np.zeros_like(Q), problem.parameter_vector)
    values = decoupling_singular_values(H, M, B)
    s = values.singular_values[:, p - 1]
    return s * values.det_sign if signed else s


def _mapped(problem, S: int):
    """The static equations mapped over ``S`` columns, built once per compiled problem and size."""
    compiled = problem.compiled
    residual, jacobian = compiled.static_equations
    return compiled.functions.get(("static equations mapped", S), lambda: (residual.map(S), jacobian.map(S)), keep=4)


# -- many runs at once ---------------------------------------------------------------------------------------
# Runs whose samples go through one mapped call: enough to share the call overhead, few enough that one size of
# map serves every chunk (a short last chunk is padded with its last run).
CHUNK = 32


def followed_samples_many(problems: list, samples: np.ndarray) -> list:
    """:func:`followed_samples` of each of ``problems`` (of one model and structure) from the same ``samples``,
    by one batched Newton over all their rows.  Each run's rows iterate exactly as :func:`followed_samples`
    iterates them alone (a run stops when its own increment is at rounding level; the mapped calls and the
    stacked solves evaluate every row as the single-run calls do), so each entry is what
    :func:`followed_samples` returns for that run, or None where that run is not followed.  Raises
    ``np.linalg.LinAlgError`` where a stacked solve meets a singular matrix (the caller then asks run by run)."""
    R, (S, k) = len(problems), samples.shape
    f = problems[0].n_coordinates
    outputs = np.concatenate([_sample_outputs(problem, S) for problem in problems])  # (R S, m)
    P = np.repeat(np.array([problem.parameter_vector for problem in problems]), S, axis=0)
    residual, jacobian = _mapped(problems[0], R * S)

    def evaluate(z):
        F = np.array(residual(z.T, outputs.T, P.T)).T
        return F, np.array(jacobian(z.T, outputs.T, P.T)).reshape(k, R * S, k).transpose(1, 0, 2)

    def per_run(rows: np.ndarray) -> np.ndarray:  # (R S,) -> (R,): every row of a run
        return rows.reshape(R, S).all(axis=1)

    start = np.tile(samples, (R, 1))
    F, J = evaluate(start)
    alive = per_run(np.all(np.isfinite(F), axis=1) & np.all(np.isfinite(J), axis=(1, 2)))
    rows = np.repeat(alive, S)
    predicted = start.copy()
    predicted[rows] += np.linalg.solve(J[rows], -F[rows][..., None])[..., 0]
    z, converged = predicted.copy(), np.zeros(R, dtype=bool)
    for _ in range(REST_ITERATIONS):  # rest_newton, each run on its own rows
        active = alive & ~converged
        if not np.any(active):
            break
        rows = np.repeat(active, S)
        F, J = evaluate(z)
        dz = np.linalg.solve(J[rows], -F[rows][..., None])[..., 0]
        z[rows] += dz
        alive &= ~active | per_run(np.all(np.isfinite(z), axis=1))
        small = np.ones(R * S, dtype=bool)
        small[rows] = np.max(np.abs(dz) / (1 + np.abs(z[rows])), axis=1) <= REST_TOL
        converged |= active & alive & per_run(small)
    alive &= converged
    move, correction = np.abs(predicted - start), np.abs(z - predicted)
    for group in (slice(0, f), slice(f, None)):
        floor = 1e-9 * (1 + np.abs(predicted[:, group]))
        limit = CORRECTOR_RATIO * np.max(move[:, group], axis=1, initial=0.0)[:, None] + floor
        alive &= ~np.any((correction[:, group] > limit).reshape(R, -1), axis=1)
    alive &= ~np.any((np.abs(z[:, :f] - start[:, :f]) >= CORRECTOR_MAX_MOVE).reshape(R, -1), axis=1)
    Z = z.reshape(R, S, k)
    return [Z[r] if alive[r] else None for r in range(R)]


def signed_values_many(problems: list, Q: np.ndarray, p: int, signed: bool) -> np.ndarray:
    """:func:`signed_values` of each run (``Q``: ``R x S x f``, the rows of run ``r`` at ``problems[r]``'s
    parameter values), in one mapped call; ``R x S``."""
    R, S, f = Q.shape
    P = np.repeat(np.array([problem.parameter_vector for problem in problems]), S, axis=0)
    rows = Q.reshape(R * S, f)
    _, H, _, M, _, _, B = problems[0].compiled.along(rows, np.zeros_like(rows), P)
    values = decoupling_singular_values(H, M, B)
    s = values.singular_values[:, p - 1]
    return (s * values.det_sign if signed else s).reshape(R, S)


def _sample_outputs(problem, S: int) -> np.ndarray:
    """The prescribed outputs of ``problem`` at ``S`` equally spaced times of its motion (rows)."""
    traj = problem.trajectory
    return np.asarray(traj(np.linspace(traj.t_start, traj.t_end, S)), dtype=float).reshape(S, -1)
