"""The kinetic energy of a model must be positive: ``T = v^T M(q) v / 2 > 0`` for every velocity ``v != 0``."""

from __future__ import annotations

import numpy as np

from servocon.exceptions import ModelError

# An eigenvalue of M below -KINETIC_RTOL times its largest magnitude is negative beyond the rounding of the
# evaluation (sympy's evalf at 15 digits); a zero one is a singular configuration, which the rank tests report.
KINETIC_RTOL = 1e-12


def check_positive_kinetic_energy(model) -> None:
    """Refuse a kinetic energy ``T = v^T M(q) v / 2`` that is negative for some velocity at the model's nominal
    configuration and parameter values (a negative mass or inertia, or a sign error in ``T``), naming the
    eigenvalue of ``M`` and its direction, before the mass matrix is called singular somewhere later."""
    values = dict(model.parameters) | dict(zip(model.coordinates, model.nominal_configuration, strict=True))
    try:
        # xreplace: the symbols replaced at once, where subs sorts them, and rebuilds and compares every
        # expression once per symbol (it took a tenth of building the crane's model).
        M = np.array(model.mass_matrix.xreplace(values).evalf(), dtype=float)
    except (TypeError, ValueError):
        return  # M keeps symbols without values here: the problem's own checks see it numerically later
    if not np.all(np.isfinite(M)):
        return
    eigenvalues, vectors = np.linalg.eigh(0.5 * (M + M.T))
    scale = max(float(np.max(np.abs(eigenvalues), initial=0.0)), np.finfo(float).tiny)
    if eigenvalues[0] < -KINETIC_RTOL * scale:
        direction = ", ".join(f"{c:+.3g} {q}_dot" for c, q in zip(vectors[:, 0], model.coordinates, strict=True))
        raise ModelError(
            f"The kinetic energy is not positive definite: at the nominal configuration M has the eigenvalue "
            f"{eigenvalues[0]:.6g} (largest {scale:.6g}), so T < 0 for the velocity {direction}. A kinetic energy "
            "is positive for every motion: check the signs of the masses and inertias in kinetic_energy."
        )
