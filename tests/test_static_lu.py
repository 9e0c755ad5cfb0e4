"""The compiled loop's static-pivot LU and its fallback to a pivoting solver."""

import casadi as ca
import numpy as np

from servocon.solvers import compiled as blocks
from servocon.solvers import system_block
from servocon.solvers.system import ImplicitSystem


def _sparsity(A):
    return ca.sparsify(ca.DM(A)).sparsity()


def test_static_lu_solves_and_inverts_like_lapack():
    rng = np.random.default_rng(0)
    for _ in range(5):
        A = rng.standard_normal((12, 12)) * (rng.random((12, 12)) < 0.25)
        A[np.arange(12), rng.permutation(12)] += 3.0  # nonsingular, but not diagonally dominant in this order
        lu = blocks.StaticLU(_sparsity(A), blocks.static_pivots(A))
        F = lu.factor(ca.DM(A))
        b = np.arange(1.0, 13.0)
        x = np.array(lu.solve(F, b)).ravel()
        # Partial pivoting's row order on this very matrix: LAPACK's LU, so the backward error is at
        # rounding level (a few eps times |A| |x|).
        assert np.max(np.abs(A @ x - b)) < 1e-13 * np.max(np.abs(A) @ np.abs(x))
        assert np.allclose(np.array(lu.inverse(F)) @ A, np.eye(12), atol=1e-11)


def test_static_lu_follows_the_sparsity():
    """A tridiagonal matrix has no fill-in: factorization and solve cost O(n), not O(n^3)."""
    n = 40
    A = 4 * np.eye(n) + np.eye(n, k=1) + np.eye(n, k=-1)
    lu = blocks.StaticLU(_sparsity(A), blocks.static_pivots(A))
    assert lu.operations < 20 * n  # a dense LU would take n^3 / 3 = 21,000 multiply-adds
    x = np.array(lu.solve(lu.factor(ca.DM(A)), np.ones(n))).ravel()
    assert np.max(np.abs(A @ x - 1.0)) < 1e-14


def test_structurally_zero_pivot_is_refused():
    A = np.array([[0.0, 1.0], [1.0, 1.0]])
    assert blocks.StaticLU.maybe(_sparsity(A), (0, 1)) is None  # A[0, 0] is no nonzero
    assert blocks.StaticLU.maybe(_sparsity(A), (1, 0)) is not None


def test_compiled_loop_falls_back_to_qr_where_the_static_pivot_vanishes():
    """``A(w) x = c`` with ``A = [[w, 1], [1, -4]]``, ``w = (2 - t)^2``: the row order chosen at the start
    (row 0 first: |w| = 4 against 1 in column 0, also after row scaling) divides by w = 0 at t = 2, a grid
    point; that step must be redone by the QR.  A stays well conditioned (det = -1 - 4 w), also on the
    continued grid that fills the last block."""
    x, xdot, w = ca.SX.sym("x", 2), ca.SX.sym("xdot", 2), ca.SX.sym("w")
    residual = ca.vertcat(w * x[0] + x[1] - 1.0, x[0] - 4.0 * x[1] - 2.0) + 0 * xdot

    def exogenous(t):
        return ((2.0 - np.asarray(t, dtype=float)) ** 2)[:, None]

    def exact(t):
        wt = exogenous(t)[:, 0]
        x1 = (1.0 - 2.0 * wt) / (4.0 * wt + 1.0)
        return np.stack([2.0 + 4.0 * x1, x1], axis=-1)

    system = ImplicitSystem(
        ca.Function("F", [x, xdot, w], [residual]), exogenous, np.zeros(2, bool), 1, ("x0", "x1"), ("a", "b")
    )
    dt = 0.01
    history = exact(np.array([0.0, -dt, -2 * dt]))
    scaling = system_block.system_scales(system, 1, history, dt, exogenous(np.array([dt]))[0])
    assert scaling.pivots == (0, 1)
    loop = system_block.system_block(system, 1, scaling.pivots, jit=False)
    times = dt * np.arange(1, 301)
    assert np.count_nonzero(exogenous(times) == 0.0) == 1  # the vanishing pivot is on the grid
    data = np.concatenate([scaling.rows, scaling.columns])
    run = blocks.run_blocks(loop, history, times, dt, data, np.zeros(0), exogenous)
    assert np.all(run.errors <= blocks.FAILURE_RESIDUAL)
    assert np.max(np.abs(run.x - exact(times))) < 1e-12


def test_a_blocks_cache_key_is_made_of_what_the_block_is_built_from():
    """A compiled block is found on disk by a key of its inputs, without building it: step equations built
    twice the same way give the same key and the same block (serialized); other equations, another row order
    or validity conditions give another key."""
    from servocon.solvers.compiled_step import StepEquations, history_depth, predictor_jacobian

    def equations(mass):
        def residual(x, xdot, w, p):
            return ca.vertcat(xdot[0] - x[1], mass * xdot[1] + p[0] * x[0] - w[0])

        return StepEquations.build(residual, 2, 1, 1, order=1, depth=history_depth(1))

    x, data = ca.SX.sym("x", 2), ca.SX.sym("data", 5)
    conditions = ca.Function("conditions", [x, data], [x[0]])

    def key(eq, pivots=(1, 0), condition=None):
        return blocks._key(blocks._built_from(eq, pivots, None, 0, condition), True)

    def chunk(eq, pivots=(1, 0)):
        lu = blocks.StaticLU.maybe(eq.J.sparsity_out(0), pivots)
        return blocks._chunk(eq, predictor_jacobian(eq), lu).serialize()

    first, again = equations(1.0), equations(1.0)
    assert key(first) == key(again) and chunk(first) == chunk(again)
    others = [key(equations(2.0)), key(first, pivots=(0, 1)), key(first, condition=conditions), key(first)]
    assert len(set(others)) == len(others)
