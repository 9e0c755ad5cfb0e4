"""The analysis is right or says it cannot tell.

References computed here, independently of servocon's derivative array and of its sympy DomainMatrix code:
the transfer function G(s) = C (M s^2 + D s + K)^-1 B as numerator and denominator polynomials, by Laplace
expansion of determinants of polynomial matrices in exact rational arithmetic (``fractions.Fraction``).
Relative degree, zeros and their number follow from those polynomials.
"""

import dataclasses
import functools
import json
import warnings
from fractions import Fraction

import numpy as np
import pytest
import sympy as sp
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

import servocon
from servocon import MechanicalModel, RestToRest, ServoConstraintProblem
from servocon.analysis.linear import linear_structure
from servocon.analysis.structure import analyze
from servocon.cli.app import app
from servocon.exceptions import RealizationError, ServoconError, UncertainAnalysisError
from servocon.model.mechanical import make_symbols

# -- exact polynomial algebra for the references (coefficient lists, lowest degree first) -------------------


def _trim(a):
    a = list(a)
    while a and a[-1] == 0:
        a.pop()
    return a


def _add(a, b):
    n = max(len(a), len(b))
    return _trim([(a[i] if i < len(a) else 0) + (b[i] if i < len(b) else 0) for i in range(n)])


def _mul(a, b):
    if not a or not b:
        return []
    out = [Fraction(0)] * (len(a) + len(b) - 1)
    for i, x in enumerate(a):
        for j, y in enumerate(b):
            out[i + j] += x * y
    return _trim(out)


def _det(matrix):
    """Determinant of a square matrix of polynomials, by Laplace expansion along rows (memoised on columns)."""
    n = len(matrix)

    @functools.cache
    def minor(row, columns):
        if row == n:
            return (Fraction(1),)
        total = []
        for k, col in enumerate(columns):
            entry = matrix[row][col]
            if entry:
                term = _mul(entry, list(minor(row + 1, columns[:k] + columns[k + 1 :])))
                total = _add(total, term if k % 2 == 0 else [-c for c in term])
        return tuple(total)

    return list(minor(0, tuple(range(n))))


def _deg(a):
    return len(_trim(a)) - 1  # -1 for the zero polynomial


def _rosenbrock(M, D, K, B, C, rows=None, cols=None):
    """[[M s^2 + D s + K, -B[:, cols]], [C[rows], 0]] as a matrix of Fraction polynomials."""
    f = M.shape[0]
    rows = range(C.shape[0]) if rows is None else rows
    cols = range(B.shape[1]) if cols is None else cols
    R = [[_trim([Fraction(K[i, j]), Fraction(D[i, j]), Fraction(M[i, j])]) for j in range(f)] for i in range(f)]
    for i in range(f):
        R[i] += [_trim([Fraction(-B[i, j])]) for j in cols]
    R += [[_trim([Fraction(C[i, j])]) for j in range(f)] + [[] for _ in cols] for i in rows]
    return R


@dataclasses.dataclass
class Reference:
    singular: bool  # G(s) not invertible
    max_order: int | None  # degree of the polynomial part of G(s)^-1 (relative degree for m = 1)
    zero_polynomial: list  # det R(s), exact; its roots are the invariant zeros


def transfer_reference(M, D, K, B, C) -> Reference:
    """Structure of G(s) = N(s) / den(s), N_ij = det [[P, -b_j], [c_i, 0]] = den G_ij (Schur complement)."""
    m = B.shape[1]
    den = _det(_rosenbrock(M, D, K, B[:, :0], C[:0]))  # det P(s)
    N = [[_det(_rosenbrock(M, D, K, B, C, [i], [j])) for j in range(m)] for i in range(m)]
    if m == 1:
        det_N, adj_N = N[0][0], [[[Fraction(1)]]]
    else:  # m == 2
        det_N = _add(_mul(N[0][0], N[1][1]), [-c for c in _mul(N[0][1], N[1][0])])
        adj_N = [[N[1][1], [-c for c in N[0][1]]], [[-c for c in N[1][0]], N[0][0]]]
    zero_polynomial = _det(_rosenbrock(M, D, K, B, C))
    if not det_N:
        return Reference(True, None, zero_polynomial)
    # G = N / den: G^-1 = adj(N) den^(1-m) / (det N den^-m) = den adj(N) / det N.
    max_order = max(_deg(a) + _deg(den) - _deg(det_N) for row in adj_N for a in row if a)
    # det R = det P det G = det N / den^(m-1): the reference checks its own algebra here.
    assert _deg(zero_polynomial) == _deg(det_N) - (m - 1) * _deg(den)
    return Reference(False, max_order, zero_polynomial)


# -- random well-posed linear systems -------------------------------------------------------------------------


def random_system(seed: int, f: int, m: int, sparse: bool, damping: str):
    """SPD M, SPD K, PSD D, full-rank B (f x m) and C (m x f); entries are multiples of 1/2 (exact in binary
    and in decimal, so the exact analysis and the Fraction reference see the same numbers)."""
    rng = np.random.default_rng(seed)
    if sparse:  # a chain: diagonal masses, springs between neighbours and to the ground
        M = np.diag(rng.integers(1, 5, f) / 2)
        springs = rng.integers(1, 5, f - 1) / 2
        K = np.diag(rng.integers(0, 3, f) / 2)
        for i, c in enumerate(springs):
            K[i : i + 2, i : i + 2] += c * np.array([[1, -1], [-1, 1]])
        K += 0.5 * np.eye(f) * (np.linalg.eigvalsh(K)[0] < 0.1)  # keep K positive definite
    else:
        L = rng.integers(-2, 3, (f, f)) / 2
        M = L @ L.T + np.eye(f)
        L = rng.integers(-2, 3, (f, f)) / 2
        K = L @ L.T + 0.5 * np.eye(f)
    if damping == "none":
        D = np.zeros((f, f))
    elif damping == "proportional":
        D = K / 2
    else:  # low rank
        W = rng.integers(-1, 2, (f, rng.integers(1, f + 1))) / 2
        D = W @ W.T
    density = 0.4 if sparse else 0.8
    for _ in range(50):
        B = rng.integers(-2, 3, (f, m)) / 2 * (rng.random((f, m)) < density)
        C = rng.integers(-2, 3, (m, f)) / 2 * (rng.random((m, f)) < density)
        if np.linalg.matrix_rank(B) == m and np.linalg.matrix_rank(C) == m:
            return M, D, K, B, C
    return None


def linear_problem(M, D, K, B, C) -> ServoConstraintProblem:
    f, m = B.shape
    q, v = make_symbols([f"q{i}" for i in range(f)])
    u = sp.symbols(f"u0:{m}")
    qm, vm = sp.Matrix(q), sp.Matrix(v)
    model = MechanicalModel.from_matrices(
        q, u, sp.Matrix(M), sp.Matrix(D) * vm + sp.Matrix(K) * qm, sp.zeros(f, 1), sp.Matrix(B), velocities=v
    )
    return ServoConstraintProblem(model, list(sp.Matrix(C) * qm), RestToRest([0.0] * m, [1.0] * m, duration=2.0))


systems = st.builds(
    lambda seed, f, m2, sparse, damping: (seed, f, 2 if (m2 and f > 2) else 1, sparse, damping),
    st.integers(0, 2**32 - 1),
    st.integers(2, 5),
    st.booleans(),
    st.booleans(),
    st.sampled_from(["none", "proportional", "low rank"]),
)

# Zeros: the analysis's (30-digit roots of the exact det R, rounded to double) against the exact reference
# polynomial, compared as monic coefficient vectors (well conditioned even for multiple zeros, which the
# roots themselves are not); 1e-9 of the largest coefficient is ~1e6 roundings of degree <= 10 expansions.
ZERO_POLY_RTOL = 1e-9


def assert_zeros_match(zeros, zero_polynomial, rtol):
    exact = np.array([float(c) for c in reversed(zero_polynomial)])
    exact /= exact[0]
    computed = np.real_if_close(np.poly(np.asarray(zeros)), tol=1e6) if len(zeros) else np.array([1.0])
    assert computed.shape == exact.shape
    assert np.allclose(computed, exact, rtol=0, atol=rtol * max(1.0, np.max(np.abs(exact))))


def _drawn_system(case):
    """The matrices of a drawn case, ``(f, m, matrices)``; cases without a well-posed system are skipped."""
    seed, f, m, sparse, damping = case
    matrices = random_system(seed, f, m, sparse, damping)
    assume(matrices is not None)
    return f, m, matrices


def _check_exact_structure(case):
    f, m, matrices = _drawn_system(case)
    reference = transfer_reference(*matrices)
    problem = linear_problem(*matrices)
    if reference.singular:
        event("G(s) singular")
        with pytest.raises(RealizationError, match="singular"):
            linear_structure(problem, 2 * f + 2)
        return
    structure = linear_structure(problem, 2 * f + 2)
    event(f"m = {m}, relative degree {reference.max_order}, {_deg(reference.zero_polynomial)} zeros")
    assert structure.index == reference.max_order + 1  # index of DAE (11) = (largest) relative degree + 1
    assert structure.internal_dynamics_dim == _deg(reference.zero_polynomial)
    assert structure.flat == (_deg(reference.zero_polynomial) == 0)
    if m == 1:
        assert structure.infinite_zero_orders == (reference.max_order,)
    assert_zeros_match(structure.zeros, reference.zero_polynomial, ZERO_POLY_RTOL)


# Each example is an exact analysis and its reference (~0.07 s): 100 in the suite, all 500 as a slow study
# (`pytest -m slow`), which keeps the suite within its budget on 2 cores.
@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(systems)
def test_exact_structure_matches_the_transfer_function(case):
    _check_exact_structure(case)


@pytest.mark.slow
@settings(max_examples=500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(systems)
def test_five_hundred_exact_structures_match_the_transfer_function(case):
    _check_exact_structure(case)


# Zero-dynamics eigenvalues of the numeric path (generalized eigenvalues of the linearised pencil, double
# precision) against the exact polynomial: a pencil's eigenvalues are backward stable, so the monic
# coefficients agree to ~1e-10 relative; multiple zeros only spoil the roots, not these coefficients.
NUMERIC_ZERO_POLY_RTOL = 1e-6


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(systems)
def test_numeric_path_agrees_with_exact_path_when_certain(case):
    """The exact path and the derivative-array test give the same verdict wherever the latter is certain."""
    f, m, matrices = _drawn_system(case)
    problem = linear_problem(*matrices)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            exact = analyze(problem)
        except RealizationError:
            with pytest.raises(ServoconError):
                analyze(problem, exact=False)
            return
        numeric = analyze(problem, exact=False)
    # Nothing of the index and flatness was decided by a singular value (rank Y keeps its own gap entries).
    assert exact.certain and not any(name.startswith("array level") for name in exact.rank_gaps)
    event(f"numeric path certain: {numeric.certain}")
    if not numeric.certain:
        return
    assert (numeric.index, numeric.flat, numeric.flatness_order) == (exact.index, exact.flat, exact.flatness_order)
    assert numeric.internal_dynamics_dim == exact.internal_dynamics_dim
    assert numeric.free_states_by_level == exact.free_states_by_level  # d_j = d + sum max(0, rho_i - j)
    reference = transfer_reference(*matrices).zero_polynomial
    assert_zeros_match(numeric.zero_dynamics_eigenvalues, reference, NUMERIC_ZERO_POLY_RTOL)


# -- chains ---------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", range(2, 21))
def test_undamped_chain_is_certainly_flat_of_order_2n(n):
    """x_n / F = c^(n-1) / det(M s^2 + K): no zeros, relative degree 2n, so flat with r = 2n, index 2n + 1."""
    problem = servocon.load("chain", n=n)
    structure = linear_structure(problem, 2 * n + 2)
    assert (structure.flat, structure.flatness_order, structure.index) == (True, 2 * n, 2 * n + 1)
    assert structure.internal_dynamics_dim == 0 and structure.zeros.size == 0


@pytest.mark.parametrize("n", [11, 14, 20])
def test_chain_analysis_that_used_to_be_wrong(n):
    a = servocon.load("chain", n=n).analyze()
    assert a.certain and not a.uncertainty
    assert (a.flat, a.flatness_order, a.index, a.internal_dynamics_dim) == (True, 2 * n, 2 * n + 1, 0)
    assert a.free_states_by_level == list(range(2 * n, -1, -1)) + [0]  # levels 0 ... index


def _damped_chain_transfer(n, m, c, d, s):
    """G(s) = x_n / F.  P(s) is tridiagonal with off-diagonals -(d s + c); the (n, 1) cofactor of a
    tridiagonal matrix is the product of its off-diagonals, so G(s) = (d s + c)^(n-1) / det P(s)."""
    P = np.diag([m * s**2 + (d * s + c) * (1 if i in (0, n - 1) else 2) for i in range(n)]).astype(complex)
    for i in range(n - 1):
        P[i, i + 1] = P[i + 1, i] = -(d * s + c)
    return np.linalg.solve(P, np.eye(n)[:, 0])[-1], (d * s + c) ** (n - 1) / np.linalg.det(P)


@pytest.mark.parametrize("n", [2, 3, 5, 8])
def test_damped_chain_index_and_zero_dynamics(n):
    """d > 0: G = (d s + c)^(n-1) / det P with deg det P = 2n: relative degree n + 1 (index n + 2), n - 1 zeros
    at -c/d: internal dynamics of dimension n - 1, stable."""
    m, c, d = 1.0, 10.0, 0.7
    for s in (0.3 + 1.1j, -2.0 + 0.5j, 4.0j):  # the closed form, checked against a linear solve
        direct, closed = _damped_chain_transfer(n, m, c, d, s)
        assert direct == pytest.approx(closed, rel=1e-10)  # 1e-10: a few roundings of an n x n solve
    a = servocon.load("chain", n=n, d=d).analyze()
    assert a.certain
    assert (a.index, a.flat, a.internal_dynamics_dim, a.internal_dynamics) == (n + 2, False, n - 1, "stable")
    assert a.zero_dynamics_eigenvalues == [pytest.approx(-c / d, rel=1e-12)] * (n - 1)  # 30-digit roots
    if n <= 5:  # the derivative-array test agrees, with margin (n = 8 is refused: kept 1.7e5 x threshold, but
        # at a residual that could lift a vanishing singular value that high)
        numeric = analyze(servocon.load("chain", n=n, d=d), exact=False)
        assert numeric.certain
        assert (numeric.index, numeric.internal_dynamics_dim) == (n + 2, n - 1)


@pytest.mark.parametrize("n", [2, 4])
def test_numeric_chain_verdicts_are_certain_and_right(n):
    a = analyze(servocon.load("chain", n=n), exact=False)
    assert a.certain and a.rank_gaps and min(a.rank_gaps.values()) >= 1e4  # KEPT_MIN / DROPPED_MAX
    assert (a.flat, a.flatness_order, a.index) == (True, 2 * n, 2 * n + 1)


@pytest.mark.slow  # test_uncertain_levels_without_an_index_are_not_called_unrealizable is the CI case
def test_numeric_verdict_too_close_to_call_is_refused():
    """8 masses, derivative-array test only: right (flat, r = 16), but a kept singular value lies within 6x of what
    the point's residual could produce, so the verdict is not certain and solve() would refuse it."""
    a = analyze(servocon.load("chain", n=8), exact=False)
    assert (a.flat, a.flatness_order) == (True, 16)
    assert not a.certain and a.uncertainty and "residual" in a.uncertainty[0]
    assert any("uncertain" in w for w in a.warnings)


@pytest.mark.slow
@pytest.mark.parametrize("n", range(2, 15))
def test_numeric_chain_verdicts_are_right_or_uncertain(n):
    """The derivative-array test alone: n = 11 and 13 give wrong verdicts ('not flat, 2 / 4 internal states'),
    n = 12, 14 wrong orders; none of them may be certain.  Measured: certain for n <= 7, uncertain from 8 (the
    consistent points are polished to the rounding floor of their equations, so n = 7 has the margins)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        a = analyze(servocon.load("chain", n=n), exact=False)
    right = (a.flat, a.flatness_order, a.index, a.internal_dynamics_dim) == (True, 2 * n, 2 * n + 1, 0)
    assert right or not a.certain
    assert a.certain == (n <= 7)


# -- nonlinear models and the refusal -------------------------------------------------------------------------


@pytest.mark.parametrize("name, params", [("crane2d", {}), ("arm", {}), ("flexible-joint", {"n": 2})])
def test_nonlinear_case_studies_are_certain(name, params):
    a = servocon.load(name, **params).analyze()
    assert a.certain and not a.uncertainty
    assert a.rank_gaps and min(a.rank_gaps.values()) >= 1e4  # measured >= 1e9 (see servocon.analysis.certainty)


def test_solve_refuses_an_uncertain_analysis_unless_trusted():
    problem = servocon.load("two-mass").with_parameters()  # a copy: load() hands out a shared problem
    problem._analysis = dataclasses.replace(
        problem.analysis(), certain=False, uncertainty=["array level 3 rank(J): kept 1.1 x threshold"]
    )
    with pytest.raises(UncertainAnalysisError, match="array level 3.*trust_analysis=True"):
        problem.solve()
    result = problem.solve(trust_analysis=True, t_end=0.5)
    assert np.all(np.isfinite(result.u))


def test_certain_is_in_the_json_of_the_cli():
    result = CliRunner().invoke(app, ["analyze", "chain", "--set", "n=12", "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.output)
    assert data["certain"] is True and data["uncertainty"] == []
    assert (data["index"], data["flatness_order"], data["internal_dynamics_dim"]) == (25, 24, 0)


def test_uncertain_levels_without_an_index_are_not_called_unrealizable():
    """Stopping below the index with doubtful rank decisions: 'cannot tell', not 'cannot be realized'."""
    with pytest.raises(UncertainAnalysisError, match="no index up to level 13.*array level 13 rank"):
        analyze(servocon.load("chain", n=8), max_level=13, exact=False)  # the first doubtful level of n = 8


def test_exact_path_reports_an_index_beyond_max_level():
    with pytest.raises(RealizationError, match=r"index 11 .*max_level = 4"):
        analyze(servocon.load("chain", n=5), max_level=4)


def test_exact_path_rejects_a_singular_transfer_matrix():
    """Three uncoupled masses, forces on 1 and 2, outputs x3 and x2: x3 is reached by no input, G = diag(0, 1/p2)."""
    M, D, K = np.eye(3), np.zeros((3, 3)), np.diag([1.0, 2.0, 3.0])
    B, C = np.eye(3)[:, :2], np.eye(3)[[2, 1]]
    with pytest.raises(RealizationError, match="singular"):
        linear_problem(M, D, K, B, C).analyze()


def test_infinite_eigenvalues_made_finite_by_rounding_are_not_zeros():
    """A random 5-dof, 2-input system (seed 5) whose pencil gave two eigenvalues of +-6.9e7, infinite ones that
    rounding made finite, beside the six zeros of magnitude <= 2: the numeric path keeps the six."""
    matrices = random_system(5, 5, 2, False, "proportional")
    problem = linear_problem(*matrices)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        numeric = analyze(problem, exact=False)
    assert numeric.internal_dynamics_dim == 6 and len(numeric.zero_dynamics_eigenvalues) == 6
    assert_zeros_match(numeric.zero_dynamics_eigenvalues, transfer_reference(*matrices).zero_polynomial, 1e-6)
