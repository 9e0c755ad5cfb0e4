"""The one forward simulator of the plant, eq. (1): ``M(q) v' = g - k + B(q) u``, ``q' = v``, driven by inputs.

The right-hand side ``x' = [v; M^-1 (g - k + B u)]`` of the state ``x = (q, v)`` is defined once, as CasADi
expressions kept with the compiled problem (:func:`plant_ode`; :func:`plant_rhs` is the function of them), and
every simulation of servocon runs it through one of three integrators, each the one its caller needs:

* :func:`integrate`: scipy's ``solve_ivp`` with the inputs a Python function ``u(t, x)`` -- the inputs of a
  Result (:func:`servocon.verification.simulate.simulate`) or a continuous control law (tracking);
* :func:`sample_integrator`: CVODES over one sample interval with the input held (a sampled control loop);
* :func:`simulate_plant`: classical RK4 in compiled blocks on a Result's own grid, the last stage of
  :func:`servocon.verification.checks.verify`.

The inputs between the points of a Result are a cubic spline through them (:func:`input_interpolant`), or,
for the RK4 check, cubic Lagrange polynomials on each smooth piece of the motion (exact at the grid points).

The RK4 check takes one step over every two intervals where the plant is slow (its midpoint is then a grid
point, so the inputs are used exactly where they were computed), ``substeps`` per interval where it is fast,
with ``u`` between grid points of error O(dt^4), as RK4's.  The steps run in blocks through CasADi's
``mapaccum`` (no Python inside a block); the step function is built once per compiled problem and number of
substeps: a Python right-hand side through ``solve_ivp`` would cost more than the solve being checked.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable

import casadi as ca
import numpy as np

from servocon.model.mass import singular_mass_matrix
from servocon.solvers.buffered import BufferedFunction
from servocon.symbolic.jit import machine_code
from servocon.verification.constrained import (
    constrained_dynamics,
    integrate_constrained,
    is_constrained,
    project_start,
)

UNIFORM_RTOL = 1e-9  # steps equal to this are a uniform grid (t0 + i dt in floating point)
GRID_POINT_RTOL = 1e-12  # a time this close to a grid point (relative, at least 1 s) is that point
# Steps per compiled call: the per-call overhead (~5 us) is then small against the block's steps, and the last
# block's padding (steps of length 0) at most this many steps (with 512 the crane's 563 steps ran as 1024).
BLOCK = 128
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


def plant_ode(compiled) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
    """The plant's right-hand side ``x' = [v; M^-1 (g - k + B u)]`` of eq. (1) as SX ``(x, u, p, x')``, with
    ``x = (q, v)``; built once per compiled problem (``compiled``, a
    :class:`~servocon.problem.compiled.CompiledProblem`)."""

    def build():
        f, m = compiled.q.numel(), compiled.dynamics.size2_out(3)
        x, u, p = ca.SX.sym("x", 2 * f), ca.SX.sym("u", m), ca.SX.sym("p", compiled.p.numel())
        M, k, g, B = compiled.dynamics(x[:f], x[f:], p)
        return x, u, p, ca.vertcat(x[f:], ca.solve(M, g - k + ca.mtimes(B, u)))

    return compiled.functions.get(("plant ode",), build)


def plant_rhs(compiled) -> ca.Function:
    """:func:`plant_ode` as the CasADi function ``plant_rhs(x, u, p) -> x'``, built once per compiled problem."""

    def build():
        x, u, p, xdot = plant_ode(compiled)
        return ca.Function("plant_rhs", [x, u, p], [xdot])

    return compiled.functions.get(("plant rhs",), build)


def input_interpolant(result) -> Callable[[float], np.ndarray]:
    """``u(t)`` between the points of a Result: a cubic spline, constant outside (``t`` a scalar or an array)."""
    from scipy.interpolate import CubicSpline  # here: it imports scipy.optimize, ~0.5 s a solve's check never needs

    spline = CubicSpline(result.t, result.solved_inputs, axis=0)
    t0, t1 = result.t[0], result.t[-1]
    return lambda t: spline(np.clip(t, t0, t1))


def integrate(problem, inputs, t_span, x0, t_eval, method: str, rtol: float, atol: float, not_finite=None):
    """The plant of ``problem`` from ``x0`` over ``t_span`` by scipy's ``solve_ivp``.

    Parameters
    ----------
    problem : ServoConstraintProblem
        The plant: its compiled model and parameter values.
    inputs : callable
        ``inputs(t, x) -> u`` at the integrator's time ``t`` and state ``x``.
    t_span : tuple of float
        ``(t0, t1)``.
    x0 : numpy.ndarray
        The state ``(q, v)`` at ``t0``.
    t_eval : numpy.ndarray or None
        The times of the returned states (None: the integrator's steps).
    method, rtol, atol
        ``solve_ivp``'s method and tolerances.
    not_finite : callable, optional
        ``not_finite(t, x)``, called where ``x'`` is not finite, to raise the caller's error; without it (or
        where it returns) the value goes to the integrator as it is.

    Returns
    -------
    scipy.integrate OdeResult
        ``solve_ivp``'s solution; the caller checks its ``success``.  For a model with passive constraints the
        plant is :func:`~servocon.verification.constrained.integrate_constrained`'s (driven by the first ``m``
        inputs, the actuators), and the solution has the plant's ``reactions`` too.
    """
    if is_constrained(problem):  # driven by the actuators: the plant computes its reactions (and projects)
        return integrate_constrained(problem, inputs, t_span, x0, t_eval, method, rtol, atol, not_finite)
    rhs_function = BufferedFunction(plant_rhs(problem.compiled))  # its own buffer: simulations may run side by side
    p = problem.parameter_vector

    def rhs(t, x):
        xdot = rhs_function(x, inputs(t, x), p)[0][:, 0].copy()
        if not_finite is not None and not np.all(np.isfinite(xdot)):
            not_finite(t, x)
        return xdot

    # Imported here: scipy.integrate takes ~60 ms to import, and a solve's own check simulates in machine code.
    from scipy.integrate import solve_ivp

    return solve_ivp(rhs, t_span, x0, method=method, rtol=rtol, atol=atol, t_eval=t_eval)


def singular_mass_check(problem) -> Callable[[float, np.ndarray], None]:
    """``not_finite(t, x)`` for :func:`integrate`: a :class:`~servocon.exceptions.ModelError` naming the time and
    configuration where the mass matrix is singular (the accelerations are then not determined)."""
    f = problem.n_coordinates

    def check(t, x):
        q = x[:f]
        M = np.array(problem.compiled.dynamics(q, x[f:], problem.parameter_vector)[0])
        try:
            np.linalg.solve(M, np.zeros(f))
        except np.linalg.LinAlgError:
            raise singular_mass_matrix(problem, M, q, float(t)) from None

    return check


def sample_integrator(problem, h: float, rtol: float, atol: float) -> ca.Function:
    """CVODES over one sample interval ``h`` with the input held: ``(x0, [u; p]) -> x(h)``; built once per
    compiled problem, interval and tolerances.  For a model with passive constraints ``u`` are the actuator inputs
    and the state at the end of the sample is projected onto the constraints
    (:mod:`servocon.verification.constrained`)."""
    compiled, dynamics = problem.compiled, constrained_dynamics(problem)

    def build():
        if dynamics is None:
            x, u, p, xdot = plant_ode(compiled)
        else:
            x, u = ca.SX.sym("x", 2 * dynamics.n), ca.SX.sym("u", dynamics.m)
            p = ca.SX.sym("p", compiled.p.numel())
            xdot = dynamics.xdot(x, u, p)
        options = {"abstol": atol, "reltol": rtol, "max_num_steps": 100000}
        plant = ca.integrator("plant", "cvodes", {"x": x, "p": ca.vertcat(u, p), "ode": xdot}, 0.0, h, options)
        if dynamics is None:
            return plant
        x0, held = ca.MX.sym("x0", x.numel()), ca.MX.sym("p", u.numel() + p.numel())
        end = plant(x0=x0, p=held)["xf"]
        projected = dynamics.project(end, held[u.numel() :])[0]
        return ca.Function("constrained_plant", [x0, held], [projected], ["x0", "p"], ["xf"])

    return compiled.functions.get(("plant sample", h, rtol, atol, dynamics is not None), build)


def _step_block(compiled, substeps: int, jit: bool | None = None, dynamics=None) -> ca.Function:
    """``(x, U, h, p) -> (x, Phi)`` after each of ``BLOCK`` steps; ``U`` holds ``2 substeps + 1`` input columns
    per step (at the substep points and midpoints).  Machine code where cached or ``jit``
    (:func:`servocon.symbolic.jit.machine_code`: it rounds as the virtual machine does).  With the ``dynamics``
    of a constrained plant (:class:`~servocon.verification.constrained.ConstrainedDynamics`) ``U`` holds the
    actuator inputs, each step ends with the projection onto the constraints, and ``Phi`` is followed by the
    defect ``[c; C v]`` the projection removed."""
    kind = "plant block" if dynamics is None else "constrained plant block"
    if jit in (None, "auto") and (kind, substeps, True) in compiled.functions:  # compiled since
        jit = True
    if jit == "auto":  # machine code once the background compile has written it; the virtual machine till then
        virtual = compiled.functions.get(
            (kind, substeps, None), lambda: _virtual_step_block(compiled, substeps, dynamics)
        )
        function = machine_code(virtual, "auto")
        return function if function is virtual else compiled.functions.get((kind, substeps, True), lambda: function)
    return compiled.functions.get(
        (kind, substeps, jit), lambda: machine_code(_virtual_step_block(compiled, substeps, dynamics), jit)
    )


_BOUND = threading.local()
BOUND_KEPT = 8  # step blocks whose buffers a thread keeps (a plant, constrained or not, at a few substep counts)


def _bound(block: ca.Function):
    """This thread's buffer of ``block`` (its evaluation and work memory) with the sizes of its two outputs: made
    once per thread, not per simulation (a buffer costs ~40 us to make; one shared by two threads would mix
    their arrays).  Every argument and result is bound again before each evaluation."""
    kept = getattr(_BOUND, "buffers", None)
    if kept is None:
        kept = _BOUND.buffers = {}
    entry = kept.get(id(block))
    if entry is None or entry[0] is not block:
        if len(kept) >= BOUND_KEPT:
            kept.pop(next(iter(kept)))
        # The block is kept with its buffer: its id is then not reused while the entry lives.
        entry = kept[id(block)] = (block, *block.buffer(), block.size1_out(0), block.size1_out(1))
    return entry[1:]


def _virtual_step_block(compiled, substeps: int, dynamics=None) -> ca.Function:
    def build():
        f = compiled.q.numel()
        m = compiled.dynamics.size2_out(3) if dynamics is None else dynamics.m
        x, h, p = ca.SX.sym("x", 2 * f), ca.SX.sym("h"), ca.SX.sym("p", compiled.p.numel())
        U = ca.SX.sym("U", m, 2 * substeps + 1)
        rhs = plant_rhs(compiled) if dynamics is None else dynamics.xdot
        state, dh = x, h / substeps
        for j in range(substeps):
            u0, um, u1 = U[:, 2 * j], U[:, 2 * j + 1], U[:, 2 * j + 2]
            k1 = rhs(state, u0, p)
            k2 = rhs(state + dh / 2 * k1, um, p)
            k3 = rhs(state + dh / 2 * k2, um, p)
            k4 = rhs(state + dh * k3, u1, p)
            state = state + dh / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        Phi = compiled.outputs(state[:f], state[f:], p)[0]
        if dynamics is not None:
            state, defect = dynamics.project(state, p)
            Phi = ca.vertcat(compiled.outputs(state[:f], state[f:], p)[0], defect)
        step = ca.Function("plant_step", [x, U, h, p], [state, Phi])
        return step.mapaccum("plant_block", BLOCK)

    key = "virtual plant block" if dynamics is None else "virtual constrained plant block"
    return compiled.functions.get((key, substeps), build)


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
    below = np.maximum(at - 1, 0)  # the nearer of the two grid points around each time
    at = np.where(np.abs(t[below] - times) < np.abs(t[at] - times), below, at)
    done = np.abs(t[at] - times) <= GRID_POINT_RTOL * np.maximum(np.abs(times), 1.0)  # a grid point: its own input
    values[done] = U[at[done]]
    if done.all():  # every time a grid point (a strided step's nodes and midpoints): nothing to interpolate
        return values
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


def stride_for(t: np.ndarray, dt_omega: float, uniform: bool | None = None) -> int:
    """Grid intervals per RK4 step: the largest even number up to MAX_STRIDE with ``h omega <= STRIDE_OMEGA``
    on a uniform grid (the midpoints are then grid points: the inputs are used where they were computed), else 1
    (``uniform``: :func:`uniform_grid` of ``t``, where the caller knows)."""
    if not (uniform_grid(t) if uniform is None else uniform) or t.size < 3:
        return 1
    stride = min(MAX_STRIDE, int(STRIDE_OMEGA / max(dt_omega, np.finfo(float).tiny)))
    stride -= stride % 2
    return max(stride, 1)


def substeps_for(dt: float, omega: float) -> int:
    """RK4 substeps per interval of length ``dt`` for a plant of rate ``omega``."""
    return max(1, math.ceil(dt * omega / SUBSTEP_OMEGA))


def step_schedule(t: np.ndarray, pieces: list[slice], stride: int, substeps: int):
    """The RK4 check's steps on the grid ``t``: ``(nodes, h, theta, times, grid_points)``, the node indices, the
    steps' lengths, the fractions of a step at which the inputs are needed, those times, and the indices of the
    grid points they are (None where one of them is no grid point)."""
    # Every piece's ends are nodes: no RK4 step spans a kink of the inputs by more than one grid interval.
    is_node = np.zeros(t.size, dtype=bool)  # sorted and unique without a sort
    is_node[::stride] = is_node[-1] = True
    for piece in pieces:
        is_node[piece.start] = is_node[piece.stop - 1] = True
    nodes = np.flatnonzero(is_node)
    h = np.diff(t[nodes])
    theta = np.arange(2 * substeps + 1) / (2 * substeps)
    times = np.minimum(t[nodes[:-1], None] + theta[None, :] * h[:, None], t[-1]).ravel()
    # Where a step spans an even number of intervals with one substep, its midpoint may be a grid point too.
    span = np.diff(nodes)
    grid_points = None
    if substeps == 1 and np.all(span % 2 == 0):
        grid_points = np.stack([nodes[:-1], nodes[:-1] + span // 2, nodes[1:]], axis=1).ravel()
        if not np.all(np.abs(t[grid_points] - times) <= GRID_POINT_RTOL * np.maximum(np.abs(times), 1.0)):
            grid_points = None
    return nodes, h, theta, times, grid_points


def simulate_plant(
    problem, t, U, x0, pieces, stride: int, substeps: int, kinks=(), jit: bool | None = None, schedule=None
) -> tuple[np.ndarray, np.ndarray]:
    """Outputs ``Phi(q)`` of eq. (1) from ``x0`` driven by the inputs ``U`` on the grid ``t``, at the nodes
    ``t[::stride]`` (and ``t[-1]``): ``(node indices, outputs)``; the steps in machine code where cached or
    ``jit``.  For a model with passive constraints the plant is the constrained one, driven by the first ``m``
    columns of ``U`` (the actuators), started from ``x0`` projected onto the constraints and projected after each
    step (:mod:`servocon.verification.constrained`); each row of outputs then ends with the ``2 n_c`` defects
    ``[c; C v]`` the projection removed there.  ``schedule``: :func:`step_schedule` of ``(t, pieces, stride,
    substeps)`` where the caller kept it."""
    dynamics = constrained_dynamics(problem)
    U = np.asarray(U, dtype=float)
    if dynamics is not None:
        U = U[:, : dynamics.m]
        x0 = project_start(problem, x0, f"t = {t[0]:.6g} s")
    nodes, h, theta, times, grid_points = schedule or step_schedule(t, pieces, stride, substeps)
    block = _step_block(problem.compiled, substeps, jit, dynamics)
    padded = -(-h.size // BLOCK) * BLOCK
    steps = np.zeros(padded)
    steps[: h.size] = h
    m = U.shape[1]
    # Inputs as the block reads them: m x (columns of all steps), column-major, i.e. row-major (steps, columns, m).
    stacked = np.empty((padded, theta.size, m))
    if grid_points is not None:  # every time a grid point: its own input (as the search below would find)
        np.take(U, grid_points, axis=0, out=stacked[: h.size].reshape(-1, m))
    else:
        stacked[: h.size] = _lagrange_inputs(t, U, pieces, times, kinks).reshape(h.size, theta.size, m)
    stacked[h.size :] = stacked[h.size - 1]  # h = 0 there: the state does not move
    # The parameters of every step of a block, (n_p, BLOCK) column-major: the same vector in each column.
    P = np.empty((BLOCK, problem.parameter_vector.size))
    P[...] = problem.parameter_vector
    buffer, evaluate, n, k = _bound(block)
    x = np.array(x0, dtype=float)
    X, outputs = np.zeros((BLOCK, n)), np.zeros((padded, k))
    # Bound to numpy arrays (column-major matrices are row-major arrays of their columns): no conversions.
    buffer.set_arg(0, memoryview(x))
    buffer.set_arg(3, memoryview(P.reshape(-1)))
    buffer.set_res(0, memoryview(X.reshape(-1)))
    # Each block's arrays are slices of one memoryview of each (no numpy slice and view per block).
    inputs, lengths, results = (memoryview(a.reshape(-1)) for a in (stacked, steps, outputs))
    per_step = theta.size * m
    for start in range(0, padded, BLOCK):
        buffer.set_arg(1, inputs[start * per_step : (start + BLOCK) * per_step])
        buffer.set_arg(2, lengths[start : start + BLOCK])
        buffer.set_res(1, results[start * k : (start + BLOCK) * k])
        evaluate()
        x[:] = X[-1]
    return nodes, outputs[: h.size]
