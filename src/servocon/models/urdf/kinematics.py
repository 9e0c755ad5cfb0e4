"""Exact numbers and joint rotations for the symbolic kinematics of a URDF tree.

The numbers of the URDF become exact rationals of their decimal text (0.1 is 1/10): exact zeros cancel
(an aligned axis leaves no terms behind) and the small models stay exact for sympy's symbolic rank in the
analysis; their values differ from the doubles by less than one rounding.
"""

from __future__ import annotations

import numpy as np
import sympy as sp


def exact(value: float) -> sp.Rational:
    """The rational of the shortest decimal text of ``value`` (``0.1`` -> 1/10)."""
    return sp.Rational(repr(float(value)))


def exact_matrix(values: np.ndarray) -> sp.Matrix:
    return sp.Matrix([[exact(x) for x in row] for row in np.atleast_2d(values)])


def _skew(a: sp.Matrix) -> sp.Matrix:
    return sp.Matrix([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])


def joint_rotation(axis: sp.Matrix, q: sp.Symbol) -> sp.Matrix:
    """The rotation of a revolute joint at angle ``q`` about its unit ``axis`` (Rodrigues' formula)."""
    return sp.cos(q) * sp.eye(3) + sp.sin(q) * _skew(axis) + (1 - sp.cos(q)) * axis * axis.T
