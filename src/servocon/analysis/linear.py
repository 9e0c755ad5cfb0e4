"""Exact structure of linear time-invariant servo-constraint problems.

For a model with constant ``M``, ``B``, ``H = C`` and forces affine in ``(q, v)``,
``M q'' + D q' + K q = B u + g0``, ``y = C q + y0``, DAE (11) is a linear pencil
equivalent to the Rosenbrock system matrix

    R(s) = [[M s^2 + D s + K, -B], [C, 0]],    G(s) = C (M s^2 + D s + K)^-1 B.

Everything the analysis reports follows from it in exact rational arithmetic
(sympy's ``DomainMatrix`` over QQ and QQ[s]):

* the orders ``rho_1 <= ... <= rho_m`` of the zeros at infinity of ``G`` (for
  ``m = 1`` the relative degree) from the Markov parameters ``G_k = C_s A_s^(k-1) B_s``
  of the first-order form: ``#{i : rho_i <= k} = rank T_k - rank T_(k-1)`` with
  ``T_k`` the block-Toeplitz matrix of ``G_1 ... G_k`` (Van Dooren, Dewilde &
  Vandewalle 1979);
* the pencil of DAE (11) has infinite elementary divisors of degrees ``rho_i + 1``
  (Verghese, Van Dooren & Kailath 1979), so its differentiation index is
  ``max rho_i + 1``, and the level-``j`` derivative array leaves
  ``d + sum_i max(0, rho_i - j)`` free states (Weierstrass form: ``w = -sum N^i g^(i)``);
* the finite eigenvalues of the pencil, the invariant zeros, are the roots of
  ``det R(s)``; their number ``d = deg det R = 2 f - sum rho_i`` is the dimension of
  the internal dynamics.  The problem is flat (of order ``r = index - 1``) iff ``d = 0``.

Parameters are floats; they enter as the rational numbers they print as
(``Rational(repr(x))``: 0.1 -> 1/10, what ``sympy.nsimplify(x, rational=True)``
gives), so "exact" means exact for the decimal values the user wrote.  Numeric
constants that are not rational (``pi``, ``sqrt(2)``) become their double the same way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import sympy as sp
from sympy.polys.matrices import DomainMatrix
from sympy.solvers.solveset import NonlinearError

from servocon.exceptions import RealizationError
from servocon.symbolic.graph import small_as_tree

# Largest f + m for which the exact path runs: det R(s) of the 20-mass chain (21 x 21) is still quick; the cost grows
# like (f + m)^4 or faster with the coefficient sizes; larger models fall back to the numeric path (and its certainty).
LINEAR_MAX_SIZE = 41
# Digits of the zeros computed from the exact polynomial (each square-free factor separately, so multiple
# zeros such as (d s + c)^(n-1) of a damped chain are exact in number and well conditioned in value).
ROOT_DIGITS = 30


@dataclass(frozen=True)
class LinearStructure:
    """The exact structure of a linear servo-constraint problem (see the module docstring)."""

    infinite_zero_orders: tuple[int, ...]  # rho_i, ascending; for m = 1 the relative degree
    index: int
    internal_dynamics_dim: int
    zeros: np.ndarray  # the invariant zeros (eigenvalues of the zero dynamics), with multiplicity
    imaginary_axis_zeros: int  # how many of them lie exactly on the imaginary axis
    free_states_by_level: list[int]

    @property
    def flat(self) -> bool:
        return self.internal_dynamics_dim == 0

    @property
    def flatness_order(self) -> int | None:
        return self.index - 1 if self.flat else None

    @property
    def stability(self) -> str:
        """``none``, ``stable``, ``marginal`` or ``unstable``, decided exactly on the imaginary axis."""
        if self.flat:
            return "none"
        if np.any(self.zeros.real > 0):
            return "unstable"  # roots off the axis, to ROOT_DIGITS digits: a positive real part is not rounding
        return "marginal" if self.imaginary_axis_zeros else "stable"


def _rational(value) -> sp.Rational:
    """``value`` itself if rational, else the decimal its double prints as (0.1 -> 1/10; pi -> 3.141592653589793)."""
    return value if value.is_Rational else sp.Rational(repr(float(value)))


# Linear models are small: a model written out larger than this is analysed numerically (a robot's kinematics).
LINEAR_MAX_NODES = 20_000


def linear_matrices(problem) -> tuple[sp.Matrix, ...] | None:
    """``(M, D, K, B, C)`` with rational entries if the problem is linear time-invariant, else None."""
    model = problem.model
    expressions = [*model.mass_matrix, *model.dynamic_forces, *model.applied_forces, *problem.output_function]
    if not small_as_tree(expressions, LINEAR_MAX_NODES):
        return None  # too large for sympy's tree algorithms; the numeric analysis serves, linear or not
    values = {s: _rational(sp.Float(problem.parameters[s.name])) for s in model.parameters}

    def exact(matrix: sp.Matrix) -> sp.Matrix:  # parameters and floats as rationals: sympy is fast on those
        matrix = matrix.xreplace(values)
        return matrix.xreplace({x: _rational(x) for x in matrix.atoms(sp.Float)})

    q, v = list(model.coordinates), list(model.velocities)
    try:  # A x - b = expressions; NonlinearError for any term not affine in x
        force, _ = sp.linear_eq_to_matrix(list(exact(model.applied_forces - model.dynamic_forces)), v + q)
        C, _ = sp.linear_eq_to_matrix(list(exact(problem.output_function)), q)
    except NonlinearError:
        return None
    f = len(q)
    matrices = (exact(model.mass_matrix), -force[:, :f], -force[:, f:], exact(model.input_matrix), C)
    if any(matrix.free_symbols for matrix in matrices):
        return None  # depends on the state (or on a symbol without a value, which the numeric path reports)
    matrices = tuple(matrix.applyfunc(_rational) for matrix in matrices)
    return matrices if matrices[0].det() != 0 else None  # a singular M: the numeric path reports it


def _markov_orders(M, D, K, B, C) -> tuple[int, ...]:
    """Orders of the zeros at infinity from the ranks of the Markov-parameter Toeplitz matrices."""
    f, m = B.shape
    QQ = sp.QQ
    Minv = DomainMatrix.from_Matrix(M).convert_to(QQ).inv()
    MK, MD, MB = (Minv * DomainMatrix.from_Matrix(X).convert_to(QQ) for X in (K, D, B))
    Cd = DomainMatrix.from_Matrix(C).convert_to(QQ)
    # First-order form x_s = (q, v): A_s = [[0, I], [-M^-1 K, -M^-1 D]], B_s = [0; M^-1 B], C_s = [C, 0].
    pos, vel = DomainMatrix.zeros((f, m), QQ), MB  # A_s^(k-1) B_s, split into its q and v rows
    markov = []
    for _ in range(2 * f):
        markov.append(Cd * pos)
        pos, vel = vel, -(MK * pos) - (MD * vel)
    orders: list[int] = []
    previous = 0
    for k in range(1, 2 * f + 1):
        rows = [[markov[i - j] if i >= j else DomainMatrix.zeros((m, m), QQ) for j in range(k)] for i in range(k)]
        rank = DomainMatrix.vstack(*[DomainMatrix.hstack(*row) for row in rows]).rank()
        orders += [k] * (rank - previous - len(orders))
        previous = rank
        if len(orders) == m:
            break
    return tuple(orders)


def _zero_polynomial(M, D, K, B, C) -> sp.Poly:
    """``det R(s)``, the invariant-zero polynomial, exactly over QQ[s]."""
    s = sp.Symbol("s")
    f, m = B.shape
    R = sp.zeros(f + m, f + m)
    R[:f, :f] = M * s**2 + D * s + K
    R[:f, f:] = -B
    R[f:, :f] = C
    # Rows scaled to integer coefficients: fraction-free elimination over ZZ[s] is about 3x faster than over
    # QQ[s] (the damped 20-mass chain).
    rows = DomainMatrix.from_Matrix(R).convert_to(sp.QQ[s]).to_list()
    scales = [math.lcm(1, *(c.denominator for e in row for c in e.coeffs())) for row in rows]
    integer = DomainMatrix(
        [[sp.QQ[s](scale) * e for e in row] for row, scale in zip(rows, scales, strict=True)], R.shape, sp.QQ[s]
    )
    det = integer.convert_to(sp.ZZ[s]).det()
    return sp.Poly(sp.ZZ[s].to_sympy(det), s, domain=sp.QQ) * sp.Rational(1, math.prod(scales))


def _imaginary_axis_roots(factor: sp.Poly) -> int:
    """Distinct roots ``s = i w`` of ``factor``: common real roots of the real and imaginary parts of factor(i w)."""
    coeffs = factor.all_coeffs()[::-1]  # a_k of s^k; (i w)^k = i^k w^k
    real = [c * (-1) ** (k // 2) if k % 2 == 0 else 0 for k, c in enumerate(coeffs)]
    imaginary = [c * (-1) ** (k // 2) if k % 2 == 1 else 0 for k, c in enumerate(coeffs)]
    w = sp.Symbol("w")
    common = sp.Poly(real[::-1], w, domain=sp.QQ).gcd(sp.Poly(imaginary[::-1], w, domain=sp.QQ))
    return common.count_roots() if common.degree() > 0 else 0


def _zeros(poly: sp.Poly) -> tuple[np.ndarray, int]:
    """Roots of ``poly`` with multiplicity, and how many lie exactly on the imaginary axis."""
    zeros: list[complex] = []
    on_axis = 0
    for factor, multiplicity in poly.sqf_list()[1]:
        try:
            roots = [complex(r) for r in factor.nroots(n=ROOT_DIGITS, maxsteps=500)]
        except sp.polys.polyerrors.NoConvergence:
            roots = list(np.roots([float(c) for c in factor.all_coeffs()]))
        axis = _imaginary_axis_roots(factor)
        for i in sorted(range(len(roots)), key=lambda i: abs(roots[i].real))[:axis]:
            roots[i] = complex(0.0, roots[i].imag)  # exactly on the axis (the 30-digit root is within 1e-30)
        zeros += roots * multiplicity
        on_axis += axis * multiplicity
    return np.array(zeros, dtype=complex), on_axis


def linear_structure(problem, max_level: int) -> LinearStructure | None:
    """The exact structure of a linear time-invariant problem; None for other (or too large) problems.

    Raises :class:`RealizationError` when ``det R(s)`` vanishes identically (``G(s)`` is not invertible:
    no level of the derivative array determines the inputs) or the index exceeds ``max_level``.
    """
    f, m = problem.n_coordinates, problem.n_inputs
    if f + m > LINEAR_MAX_SIZE:
        return None
    matrices = linear_matrices(problem)
    if matrices is None:
        return None
    poly = _zero_polynomial(*matrices)
    if poly.is_zero:
        raise RealizationError(
            f"The servo-constraints of '{problem.name}' cannot be realized: the model is linear and its transfer "
            f"matrix G(s) = C (M s^2 + D s + K)^-1 B is singular (det [[M s^2 + D s + K, -B], [C, 0]] = 0 "
            f"identically): the inputs do not reach the outputs, or not independently, and no derivative of the "
            f"outputs determines the inputs. Choose outputs that the inputs influence (directly or through the "
            f"couplings of the system), each through its own input."
        )
    orders = _markov_orders(*matrices)
    d = poly.degree()
    if len(orders) < m or d != 2 * f - sum(orders):  # cannot happen for a regular pencil; never guess
        raise ArithmeticError(f"inconsistent linear structure: orders {orders}, deg det R = {d}, f = {f}")
    zeros, on_axis = _zeros(poly)
    index = max(orders) + 1
    if index > max_level:
        raise RealizationError(
            f"The servo-constraints of '{problem.name}' have index {index} (orders of the zeros at infinity "
            f"{list(orders)}), beyond the requested max_level = {max_level}. Raise max_level."
        )
    free = [d + sum(max(0, rho - j) for rho in orders) for j in range(index + 1)]
    return LinearStructure(orders, index, d, zeros, on_axis, free)
