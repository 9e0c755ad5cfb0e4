"""Forward simulation of the plant, eq. (1), driven by a Result's inputs, in compiled code: the last stage of
:func:`servocon.verification.checks.verify`.

Classical RK4 on the Result's own grid: one RK4 step over every two intervals where the plant is slow (its
midpoint is then a grid point, so the inputs are used exactly where they were computed), ``substeps`` per
interval where it is fast, with ``u`` between grid points from cubic Lagrange polynomials on each smooth piece
of the motion (error O(dt^4), as RK4's).  The steps run in blocks through CasADi's ``mapaccum`` (no Python
inside a block); the step function is built once per compiled problem and number of substeps.  A Python
right-hand side through ``solve_ivp`` costs ~30 us per call, more than the solve being checked.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from servocon.symbolic.jit import machine_code

UNIFORM_RTOL = 1e-9  # steps equal to this are a uniform grid (t0 + i dt in floating point)
BLOCK = 512  # steps per compiled call: the per-call overhead (~50 us) is then negligible
# Largest h * omega of one RK4 step: RK4's relative error per unit time is then ~(h omega)^4 / 120 <= 5e-4,
# and it is stable (its stability limit on oscillations is h omega = 2.8).
SUBSTEP_OMEGA = 0.5
MAX_SUBSTEPS = 64  # beyond this the plant is too stiff for an explicit check at this grid: skipped, said so
# Symbolic M^-1 in the RK4 step grows like f^3 operations: beyond this many coordinates the simulation is skipped.
MAX_COORDINATES = 12
# Bound on the simulation error in units of (equation + tracking tolerance) (1 + omega T): an O((dt omega)^k)
# force defect displaces the outputs by as much, and a marginally stable plant (undamped modes, rigid-body
# motion) lets the displacement grow over a run of length T.  Measured on the paper's BE runs: simulation error
# / (dt omega) <= 0.65; on random linear systems a projection BE run missed by 0.11 of the range at
# dt omega = 0.005, omega T = 12.6 (the bound without the growth factor, 0.1, failed it).
SIMULATION_CONSTANT = 1.0
# Strided RK4 steps (over several grid intervals) keep h omega below this: RK4's relative error per unit time
# ~(h omega)^4 / 120 <= 5e-8.  MAX_STRIDE bounds how many of the returned inputs the step skips between its
# nodes and midpoint.
STRIDE_OMEGA = 0.05
MAX_STRIDE = 8
# Error of the simulation itself per unit (h omega)^4 (1 + omega T): RK4's leading constant is 1/120, but the
# inputs between grid points are interpolated and their derivatives exceed omega^k |u|; measured on an exact
# (flat) result of a random linear system, 2 dof, omega = 10.7 1/s: 11 x 1/120, at dt = 5 and 2.5 ms alike.
RK4_CONSTANT = 1.0


def _step_block(compiled, substeps: int, jit: bool | None = None) -> ca.Function:
    """``(x, U, h, p) -> (x, Phi)`` after each of ``BLOCK`` steps; ``U`` holds ``2 substeps + 1`` input columns
    per step (at the substep points and midpoints).  Machine code where cached or ``jit``
    (:func:`servocon.symbolic.jit.machine_code`: it rounds as the virtual machine does)."""
    cache = compiled.__dict__.setdefault("_verification", {})
    key = ("plant", substeps)
    if jit is None and (key, True) in cache:  # compiled since: machine code from now on
        jit = True
    if (key, jit) not in cache:
        cache[(key, jit)] = machine_code(_virtual_step_block(compiled, substeps), jit)
    return cache[(key, jit)]


def _virtual_step_block(compiled, substeps: int) -> ca.Function:
    cache = compiled.__dict__.setdefault("_verification", {})
    key = ("plant", substeps)
    if key not in cache:
        f = compiled.q.numel()
        m = compiled.dynamics.size2_out(3)
        x, h, p = ca.SX.sym("x", 2 * f), ca.SX.sym("h"), ca.SX.sym("p", compiled.p.numel())
        U = ca.SX.sym("U", m, 2 * substeps + 1)

        def rhs(state, u):
            q, v = state[:f], state[f:]
            M, k, g, B = compiled.dynamics(q, v, p)
            return ca.vertcat(v, ca.solve(M, g - k + ca.mtimes(B, u)))

        state, dh = x, h / substeps
        for j in range(substeps):
            u0, um, u1 = U[:, 2 * j], U[:, 2 * j + 1], U[:, 2 * j + 2]
            k1 = rhs(state, u0)
            k2 = rhs(state + dh / 2 * k1, um)
            k3 = rhs(state + dh / 2 * k2, um)
            k4 = rhs(state + dh * k3, u1)
            state = state + dh / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        Phi = compiled.outputs(state[:f], state[f:], p)[0]
        step = ca.Function("plant_step", [x, U, h, p], [state, Phi])
        cache[key] = step.mapaccum("plant_block", BLOCK)
    return cache[key]


def uniform_grid(t: np.ndarray) -> bool:
    """Whether ``t`` is a uniform grid (``t0 + i dt`` in floating point)."""
    h = np.diff(t)
    return bool(h.size and np.all(np.abs(h - h[0]) <= UNIFORM_RTOL * h[0]))


def _domain(t: np.ndarray, piece: slice, kinks: list[float]) -> tuple[float, float]:
    """The times a piece's polynomials serve: its grid span, extended to a kink that lies in the grid interval
    next to it (that interval belongs to no piece; each side of the kink is served by its own piece)."""
    lo, hi = piece.start, piece.stop - 1
    a, b = t[lo], t[hi]
    for kink in kinks:
        if lo > 0 and t[lo - 1] < kink < t[lo]:
            a = kink
        if hi < t.size - 1 and t[hi] < kink < t[hi + 1]:
            b = kink
    return a, b


def _lagrange_inputs(
    t: np.ndarray, U: np.ndarray, pieces: list[slice], times: np.ndarray, kinks: list[float] = ()
) -> np.ndarray:
    """``u`` at ``times`` (sorted, within ``t``), shape ``(len(times), m)``: cubic Lagrange interpolation on
    the 4 grid nodes around each time within its smooth piece (exact at the nodes themselves)."""
    values = np.empty((times.size, U.shape[1]))
    at = np.clip(np.searchsorted(t, times), 0, t.size - 1)
    done = np.abs(t[at] - times) <= 1e-12 * np.maximum(np.abs(times), 1.0)  # at a grid point: its own input
    values[done] = U[at[done]]
    for piece in pieces:
        lo, hi = piece.start, piece.stop - 1
        a, b = _domain(t, piece, kinks)
        inside = ~done & (times >= a) & (times <= b)
        if not np.any(inside):
            continue
        done |= inside
        width = min(4, hi - lo + 1)
        interval = np.clip(np.searchsorted(t, times[inside], side="right") - 1, lo, hi - 1)
        first = np.clip(interval - 1, lo, hi - width + 1)
        nodes = first[:, None] + np.arange(width)[None, :]
        tn, x = t[nodes], times[inside][:, None]
        weights = np.ones(nodes.shape)
        for a in range(width):
            for b in range(width):
                if a != b:
                    weights[:, a] *= (x[:, 0] - tn[:, b]) / (tn[:, a] - tn[:, b])
        values[inside] = np.einsum("ia,iam->im", weights, U[nodes])
    # Linear interpolation where no piece applies (an interval that straddles a kink between grid points).
    rest = ~done
    if np.any(rest):
        values[rest] = np.column_stack([np.interp(times[rest], t, U[:, j]) for j in range(U.shape[1])])
    return values


def stride_for(t: np.ndarray, dt_omega: float) -> int:
    """Grid intervals per RK4 step: the largest even number up to MAX_STRIDE with ``h omega <= STRIDE_OMEGA``
    on a uniform grid (the midpoints are then grid points: the inputs are used where they were computed), else 1."""
    if not uniform_grid(t) or t.size < 3:
        return 1
    stride = min(MAX_STRIDE, int(STRIDE_OMEGA / max(dt_omega, np.finfo(float).tiny)))
    stride -= stride % 2
    return max(stride, 1)


def substeps_for(dt: float, omega: float) -> int:
    """RK4 substeps per interval of length ``dt`` for a plant of rate ``omega``."""
    return max(1, math.ceil(dt * omega / SUBSTEP_OMEGA))


def simulate_plant(
    problem, t, U, x0, pieces, stride: int, substeps: int, kinks=(), jit: bool | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Outputs ``Phi(q)`` of eq. (1) from ``x0`` driven by the inputs ``U`` on the grid ``t``, at the nodes
    ``t[::stride]`` (and ``t[-1]``): ``(node indices, outputs)``; the steps in machine code where cached or
    ``jit``."""
    # Every piece's ends are nodes: no RK4 step spans a kink of the inputs by more than one grid interval.
    ends = [[piece.start, piece.stop - 1] for piece in pieces]
    nodes = np.unique(np.concatenate([np.arange(0, t.size, stride), np.ravel(ends), [t.size - 1]]).astype(int))
    h = np.diff(t[nodes])
    theta = np.arange(2 * substeps + 1) / (2 * substeps)
    times = np.minimum(t[nodes[:-1], None] + theta[None, :] * h[:, None], t[-1])
    inputs = _lagrange_inputs(t, U, pieces, times.ravel(), kinks).reshape(h.size, theta.size, U.shape[1])
    block = _step_block(problem.compiled, substeps, jit)
    padded = -(-h.size // BLOCK) * BLOCK
    steps = np.zeros(padded)
    steps[: h.size] = h
    m = U.shape[1]
    # Inputs as the block reads them: m x (columns of all steps), column-major, i.e. row-major (steps, columns, m).
    stacked = np.empty((padded, theta.size, m))
    stacked[: h.size] = inputs
    stacked[h.size :] = inputs[-1]  # h = 0 there: the state does not move
    P = np.asfortranarray(np.repeat(problem.parameter_vector[:, None], BLOCK, axis=1))
    n, k = block.size1_out(0), block.size1_out(1)
    x = np.array(x0, dtype=float)
    X, outputs = np.zeros((BLOCK, n)), np.zeros((padded, k))
    # Bound once to numpy arrays (column-major matrices are row-major arrays of their columns): no conversions.
    buffer, evaluate = block.buffer()
    buffer.set_arg(0, memoryview(x))
    buffer.set_arg(3, memoryview(P.reshape(-1, order="F")))
    buffer.set_res(0, memoryview(X.reshape(-1)))
    for start in range(0, padded, BLOCK):
        buffer.set_arg(1, memoryview(stacked[start : start + BLOCK].reshape(-1)))
        buffer.set_arg(2, memoryview(steps[start : start + BLOCK]))
        buffer.set_res(1, memoryview(outputs[start : start + BLOCK].reshape(-1)))
        evaluate()
        x[:] = X[-1]
    return nodes, outputs[: h.size]
