"""Solves with the mass matrix ``M(q)``, where a singular ``M`` is reported as the configuration it is.

``M`` of a mechanical model is singular where some direction of motion carries no inertia: a crane's rope
of zero length leaves the rope angle without inertia.  numpy's LinAlgError says only "Singular matrix"; the
:class:`~servocon.exceptions.ModelError` raised here names the time, the configuration and the coordinates
of the direction without inertia.
"""

from __future__ import annotations

import numpy as np

from servocon.exceptions import ModelError

# Components of the null vector of M above this share (of a unit vector) name the coordinates involved.
NULL_COMPONENT = 0.3


def solve_mass_matrix(problem, M: np.ndarray, rhs: np.ndarray, Q: np.ndarray, t=None) -> np.ndarray:
    """``M^-1 rhs`` for one configuration ``Q`` (``M`` f x f, time ``t``) or a batch (``M`` N x f x f, ``Q``
    N x f, times ``t``); ModelError where some ``M`` is singular."""
    try:
        return np.linalg.solve(M, rhs)
    except np.linalg.LinAlgError:
        pass
    M, Q = np.asarray(M), np.asarray(Q)
    if M.ndim == 2:
        raise singular_mass_matrix(problem, M, Q, None if t is None else float(t))
    row = next(i for i in range(len(M)) if _singular(M[i]))
    raise singular_mass_matrix(problem, M[row], Q[row], None if t is None else float(np.asarray(t)[row]))


def _singular(M: np.ndarray) -> bool:
    try:
        np.linalg.solve(M, np.zeros(len(M)))
    except np.linalg.LinAlgError:
        return True
    return False


def singular_mass_matrix(problem, M: np.ndarray, q: np.ndarray, t: float | None) -> ModelError:
    """The ModelError for a mass matrix ``M`` singular at ``q`` (and time ``t`` where known)."""
    names = problem.model.coordinate_names
    null = np.linalg.svd(M)[2][-1] if np.all(np.isfinite(M)) else np.zeros(len(names))
    involved = [names[i] for i in np.nonzero(np.abs(null) > NULL_COMPONENT)[0]] or names
    when = f"t = {t:.6g} s, " if t is not None else ""
    return ModelError(
        f"The mass matrix M of '{problem.name}' is singular at {when}q = {np.round(q, 9).tolist()}: the direction "
        f"of {', '.join(involved)} carries no inertia there (e.g. a pendulum or rope of zero length), so the "
        f"equations of motion do not determine the accelerations. Keep the prescribed motion (and its start and "
        f"end) away from this configuration."
    )
