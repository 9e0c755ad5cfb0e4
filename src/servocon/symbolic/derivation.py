"""The symbolic derivations of a servo-constraint problem, kept in the on-disk cache (:mod:`servocon.symbolic.cache`).

sympy's simplification of the derived terms (Lagrange's equations, the output Jacobian and bias) is most
of the time of loading a model; both are deterministic in their inputs, so a
model derived once is read back from the cache by every later process.
"""

from __future__ import annotations

from collections.abc import Sequence

import sympy as sp

from servocon.exceptions import ModelError
from servocon.symbolic.stored import cached_matrices


def lagrange_terms(T: sp.Expr, V: sp.Expr, D: sp.Expr, Q: sp.Matrix, q: Sequence, v: Sequence, u: Sequence):
    """``(M, k, g, B)`` of eq. (1) from Lagrange's equations (see :meth:`MechanicalModel.from_lagrangian`)."""
    inputs = [T, V, D, Q, sp.Matrix(q), sp.Matrix(v), sp.Matrix(u)]
    return cached_matrices("lagrange", inputs, _lagrange_terms, T, V, D, Q, q, v, u)


def _lagrange_terms(T, V, D, Q, q, v, u):
    qv, vv = sp.Matrix(q), sp.Matrix(v)
    momentum = sp.Matrix([T]).jacobian(vv).T
    M = momentum.jacobian(vv).applyfunc(sp.simplify)
    if M.free_symbols & set(v):
        raise ModelError(
            "The kinetic energy is more than quadratic in the velocities (M depends on v); "
            "check T: it must be of the form 1/2 v^T M(q) v + b(q)^T v + T0(q)."
        )
    k = (momentum.jacobian(qv) * vv - sp.Matrix([T]).jacobian(qv).T).applyfunc(sp.simplify)
    g = (-sp.Matrix([V]).jacobian(qv).T - sp.Matrix([D]).jacobian(vv).T).applyfunc(sp.simplify)
    B = Q.jacobian(sp.Matrix(u)).applyfunc(sp.simplify)
    if any(sp.simplify(e) != 0 for e in Q - B * sp.Matrix(u)):
        raise ModelError("input_forces must be linear in the inputs (Q = B(q) u), with no input-free terms.")
    return M, k, g, B


def output_terms(Phi: sp.Matrix, q: Sequence, v: Sequence) -> tuple[sp.Matrix, sp.Matrix]:
    """``H = dPhi/dq`` (eq. 3) and ``h = (H v)_q v`` (eq. 4) of the outputs ``Phi(q)``."""
    return cached_matrices("outputs", [Phi, sp.Matrix(q), sp.Matrix(v)], _output_terms, Phi, q, v)


def _output_terms(Phi, q, v):
    qv, vv = sp.Matrix(q), sp.Matrix(v)
    H = Phi.jacobian(qv).applyfunc(sp.simplify)
    return H, ((H * vv).jacobian(qv) * vv).applyfunc(sp.simplify)
