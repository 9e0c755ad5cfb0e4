"""The boundary conditions of stable inversion from the zero dynamics linearised at the two rests.

Near a rest the internal motion is ``z(t) = sum_i c_i exp(lambda_i t) r_i`` over the finite eigenvalues of the
pencil ``E z' = A z`` (:func:`servocon.analysis.rest.zero_dynamics_pencil`); the left eigenvectors pick out each mode,
``w_i^H E z(t) = c_i exp(lambda_i t) w_i^H E r_i``.  Before the maneuver nothing has excited the stable modes
(they would have decayed from ``t = -inf``), after it nothing drives the unstable ones: so at ``t0 - T_pre`` the
stable components of the deviation from the start's rest vanish, at ``tf + T_post`` the unstable ones from the
end's rest.  This splitting (the dichotomy) is what makes the boundary value problem well conditioned.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from servocon.analysis.rest import zero_dynamics_pencil
from servocon.exceptions import RealizationError

# An eigenvalue whose real part is below this (relative to max(1, |lambda|max)) lies on the imaginary axis:
# as servocon.analysis.structure classifies them.
MARGINAL_RTOL = 1e-8
# A finite eigenvalue of the pencil: |beta| above this times max(|alpha|, 1) (as servocon.analysis.rest).
FINITE_RTOL = 1e-9
# Default tolerance of the rests at both ends: the modes that are not held at a boundary are exp(-|Re lambda| T)
# of their size during the maneuver there.
DEFAULT_TOLERANCE = 1e-8


@dataclass(frozen=True)
class Dichotomy:
    """The boundary rows at one rest: ``rows @ (z - z_rest) = 0`` over ``z = (q, v, u)``; the eigenvalues kept."""

    stable: np.ndarray  # eigenvalues with Re < 0
    unstable: np.ndarray  # eigenvalues with Re > 0
    stable_rows: np.ndarray  # (n_stable, 2f + m)
    unstable_rows: np.ndarray  # (n_unstable, 2f + m)


def _real_rows(rows: np.ndarray, count: int) -> np.ndarray:
    """``count`` real rows spanning the real and imaginary parts of the complex ``rows`` (a conjugate pair's
    condition ``w^H E dz = 0`` is two real ones)."""
    if count == 0:
        return np.zeros((0, rows.shape[1]))
    stacked = np.vstack([rows.real, rows.imag])
    _, _, vh = np.linalg.svd(stacked)
    return vh[:count]


def split_modes(problem, equilibrium, free: int | None = None) -> Dichotomy:
    """The stable and unstable modes of the zero dynamics at the rest ``equilibrium = (q, u)`` and their rows;
    ``free``: the number of internal states (the analysis's), to drop infinite eigenvalues made finite by
    rounding.  Raises :class:`RealizationError` for eigenvalues on the imaginary axis."""
    import scipy.linalg  # here: ~0.35 s to import, and only a stable inversion needs it

    A, E = zero_dynamics_pencil(problem, equilibrium)
    (alpha, beta), left = scipy.linalg.eig(A, E, left=True, right=False, homogeneous_eigvals=True)
    finite = np.abs(beta) > FINITE_RTOL * np.maximum(np.abs(alpha), 1.0)
    values = alpha[finite] / beta[finite]
    vectors = left[:, finite]
    order = np.argsort(np.abs(values))
    if free is not None and 0 <= free < values.size:
        order = order[:free]  # the surplus are infinite eigenvalues perturbed by rounding
    values, vectors = values[order], vectors[:, order]
    scale = max(1.0, float(np.max(np.abs(values), initial=0.0)))
    marginal = np.abs(values.real) <= MARGINAL_RTOL * scale
    if np.any(marginal):
        raise RealizationError(
            f"Stable inversion of '{problem.name}' needs a hyperbolic zero dynamics, but it has eigenvalues on the "
            f"imaginary axis ({', '.join(f'{z:.4g}' for z in values[marginal])}): such a mode neither decays "
            f"before nor after the maneuver, so no boundary condition can put it at rest. Add damping to the "
            f"model, or use a causal formulation (e.g. 'projection'): with marginal internal dynamics it stays "
            f"bounded."
        )
    projections = vectors.conj().T @ E  # w_i^H E, one row per mode
    negative = values.real < 0
    stable_rows = _real_rows(projections[negative], int(np.sum(negative)))
    unstable_rows = _real_rows(projections[~negative], int(np.sum(~negative)))
    return Dichotomy(values[negative], values[~negative], stable_rows, unstable_rows)


def horizon(eigenvalues: np.ndarray, tolerance: float) -> float:
    """``ln(1 / tolerance) / min |Re lambda|``: the time after which every mode of ``eigenvalues`` has decayed
    to ``tolerance`` of its size (0 without modes)."""
    if eigenvalues.size == 0:
        return 0.0
    return math.log(1.0 / tolerance) / float(np.min(np.abs(eigenvalues.real)))
