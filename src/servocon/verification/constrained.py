"""The plant of a model with passive constraints ``c(q) = 0``: driven by the actuator inputs ``u`` only, it
computes the reactions ``lambda`` itself.

A servo-constraint solution of a constrained model returns ``[u, lambda]`` (the reactions are inputs of the
augmented model, :meth:`~servocon.model.mechanical.MechanicalModel.augmented`).  A plant driven by the
prescribed ``lambda(t)`` is not the constrained system: nothing keeps ``c(q) = 0`` and the loop closes in the
wrong place.  The constrained plant takes ``u`` and solves, at every evaluation, the forward dynamics of index 1::

    [ M   C^T ] [ a      ]   [ g - k + B_u u  ]
    [ C   0   ] [ lambda ] = [ -(C v)_q v     ],        q' = v,  v' = a,

with ``c`` and ``C = dc/dq`` from the problem's compiled outputs (the constraints are its last ``n_c`` outputs,
held at zero) and ``M, k, g, B`` from its compiled dynamics (``B_u``: its first ``m`` columns, the actuators; an
augmented model's last ``n_c`` columns are ``-C^T``).  Along the exact flow ``c'' = 0``, so ``c`` and ``C v``
stay at their initial values; a numerical integration lets them drift (linearly in ``C v``, quadratically in ``c``).

**Stabilisation: projection, not Baumgarte.**  After each step of a fixed-step integration (the verification's
RK4, each sample of a sampled loop) and wherever an adaptive integration's drift reaches a small multiple of its
own error allowance (:data:`DRIFT_FACTOR`), the state is projected back: ``q`` onto ``c(q) = 0`` by Gauss-Newton
steps and then ``v`` onto ``C(q) v = 0``, both in the kinetic-energy metric ``M`` (the correction an impulsive
reaction along ``C^T`` would make, ``dq = -M^-1 C^T (C M^-1 C^T)^-1 c``; it does not depend on the units of the
coordinates as a Euclidean projection does).  Why projection:

* it needs no gains: Baumgarte's ``c'' + 2 alpha c' + beta^2 c = 0`` must be tuned to the problem's own rates
  (too slow and the drift stays, too fast and the plant becomes stiff for an explicit integrator), and the
  inputs of a servo-constraint problem span rates from a slow maneuver to a stiff elastic joint;
* it leaves the motion on ``c(q) = 0`` unchanged and keeps the integrator's order (projection methods, Hairer,
  Lubich and Wanner, *Geometric Numerical Integration*, Sect. IV.4), while Baumgarte's terms change the
  dynamics wherever the state is off the constraints;
* the drift is then bounded by the integrator's tolerance over any duration, not merely damped.

The defect the projection removes (``c`` and ``C v`` before it) is reported: it is how far the integration
itself left the constraints, which the verification checks (:mod:`servocon.verification.simulation_check`).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from servocon.exceptions import ConvergenceError
from servocon.solvers.buffered import BufferedFunction
from servocon.verification.scales import SCALE_FLOOR

# Gauss-Newton steps of the projection of q onto c(q) = 0 after one integration step: the defect is then
# O(h^5) (RK4) or at the integrator's tolerance, and each step squares it (quadratic convergence), so two reach
# rounding; a third costs one more small solve and covers a defect of up to ~1e-4 relative.
PROJECTION_ITERATIONS = 3
# An adaptive integration is stopped and the state projected where |c_i| or |(C v)_i| reaches this many times the
# integrator's own error allowance for it (sum_j |C_ij| (atol + rtol |x_j|)): the drift then stays at the
# integrator's tolerance, and the integration is restarted only every few hundred steps (a restart costs its
# initial-step selection).
DRIFT_FACTOR = 10.0
# The projection of a start (an initial offset, a result's state) iterates to this relative defect.
START_RTOL = 1e-12
START_ITERATIONS = 50


@dataclass(frozen=True)
class ConstrainedDynamics:
    """The compiled functions of a constrained plant (:func:`constrained_dynamics`).

    ``rhs(x, u, p) -> (x', lambda)``: the forward dynamics of the module docstring, ``x = (q, v)``, ``u`` the
    ``m`` actuator inputs; ``xdot(x, u, p) -> x'`` alone; ``project(x, p) -> (x, defect)``: the state projected
    onto ``c(q) = 0``, ``C v = 0`` (:data:`PROJECTION_ITERATIONS` Gauss-Newton steps) and ``defect = [c(q); C v]``
    before the projection; ``defect(x, p) -> [c(q); C v]`` alone.
    """

    n: int
    m: int
    n_c: int
    rhs: ca.Function
    xdot: ca.Function
    project: ca.Function
    defect: ca.Function


def is_constrained(problem) -> bool:
    """Whether ``problem``'s model has passive constraints (its plant is then :func:`constrained_dynamics`)."""
    return bool(getattr(problem.model, "n_constraints", 0))


def constrained_dynamics(problem) -> ConstrainedDynamics | None:
    """The constrained plant of ``problem`` (None for a model without constraints), built once per compiled
    problem."""
    if not is_constrained(problem):
        return None
    model, compiled = problem.model, problem.compiled
    return compiled.functions.get(("constrained plant",), lambda: _build(model, compiled))


def _kkt(M, C):
    n_c = C.size1()
    return ca.vertcat(ca.horzcat(M, C.T), ca.horzcat(C, ca.SX.zeros(n_c, n_c)))


def _build(model, compiled) -> ConstrainedDynamics:
    n, n_c, m = compiled.q.numel(), model.n_constraints, model.n_actuators
    x, u, p = ca.SX.sym("x", 2 * n), ca.SX.sym("u", m), ca.SX.sym("p", compiled.p.numel())

    def constraints(q, p):
        """``c(q)`` and ``C = dc/dq``: the problem's last ``n_c`` outputs and their rows of ``H`` (which does not
        depend on ``v``)."""
        Phi, H, _ = compiled.outputs(q, ca.SX.zeros(n), p)
        return Phi[-n_c:], H[-n_c:, :]

    q, v = x[:n], x[n:]
    M, k, g, B = compiled.dynamics(q, v, p)
    _, C = constraints(q, p)
    gamma = -ca.jtimes(ca.mtimes(C, v), q, v)  # -(C v)_q v: C a = gamma keeps c'' = 0
    solution = ca.solve(_kkt(M, C), ca.vertcat(g - k + ca.mtimes(B[:, :m], u), gamma))
    xdot = ca.vertcat(v, solution[:n])
    rhs = ca.Function("constrained_plant", [x, u, p], [xdot, solution[n:]])
    # The projection, in the metric M (see the module docstring).
    y = ca.SX.sym("y", 2 * n)
    qp = y[:n]
    c0, C0 = constraints(qp, p)
    for i in range(PROJECTION_ITERATIONS):
        c, C = (c0, C0) if i == 0 else constraints(qp, p)
        Mq = compiled.dynamics(qp, y[n:], p)[0]
        qp = qp + ca.solve(_kkt(Mq, C), ca.vertcat(ca.SX.zeros(n), -c))[:n]
    _, C = constraints(qp, p)
    Mq = compiled.dynamics(qp, y[n:], p)[0]
    vp = y[n:] + ca.solve(_kkt(Mq, C), ca.vertcat(ca.SX.zeros(n), -ca.mtimes(C, y[n:])))[:n]
    defect = ca.vertcat(c0, ca.mtimes(C0, y[n:]))
    project = ca.Function("constraint_projection", [y, p], [ca.vertcat(qp, vp), defect])
    defect_function = ca.Function("constraint_defect", [y, p], [defect])
    xdot_function = ca.Function("constrained_plant_rhs", [x, u, p], [xdot])
    return ConstrainedDynamics(n, m, n_c, rhs, xdot_function, project, defect_function)


def project_start(problem, x: np.ndarray, what: str = "the start") -> np.ndarray:
    """``x`` projected onto ``c(q) = 0``, ``C v = 0`` to rounding (an offset start, a result's state); a
    :class:`~servocon.exceptions.ConvergenceError` naming ``what`` where the constraints cannot be met near it."""
    dynamics = constrained_dynamics(problem)
    p = problem.parameter_vector
    x = np.asarray(x, dtype=float)
    for _ in range(START_ITERATIONS):
        projected, defect = (np.array(a, dtype=float).ravel() for a in dynamics.project(x, p))
        if not np.all(np.isfinite(projected)):
            break
        x = projected
        size = 1.0 + float(np.max(np.abs(x)))
        if np.max(np.abs(defect), initial=0.0) <= START_RTOL * size:
            return x
    raise ConvergenceError(
        f"The plant's state at {what} cannot be brought onto its constraints c(q) = 0, C v = 0 (|defect| = "
        f"{float(np.max(np.abs(defect))):.3g}): start nearer to a configuration where they hold, e.g. with a smaller "
        "initial offset."
    )


def reactions_along(problem, X: np.ndarray, U: np.ndarray) -> np.ndarray:
    """The reactions ``lambda`` of the constrained plant at the states ``X`` (rows ``(q, v)``) under the actuator
    inputs ``U`` (rows, at least ``m`` columns: further columns, a solve's own reactions, are ignored)."""
    dynamics = constrained_dynamics(problem)
    N = X.shape[0]
    if N == 0:
        return np.zeros((0, dynamics.n_c))
    mapped = dynamics.rhs.map(N)
    P = np.repeat(problem.parameter_vector[:, None], N, axis=1)
    _, lam = mapped(np.asarray(X, dtype=float).T, np.asarray(U, dtype=float)[:, : dynamics.m].T, P)
    return np.array(lam, dtype=float).T


def constraint_defect(problem, result, defect: np.ndarray) -> float:
    """The largest defect ``[c; C v]`` removed by the projection (rows: simulation steps, ``2 n_c`` columns; none
    for a plant without constraints), relative to what the motion of ``result`` makes of each constraint: row
    ``i`` of ``|C|`` times the range of each coordinate, and times the largest ``|v|`` of each (``C`` at the first
    state; ranges floored at ``SCALE_FLOOR`` of the largest).  This is the relative local error of the integration
    across the constraints, which the bound of the simulation covers.  Not finite where the defect is not."""
    n_c = defect.shape[1] // 2
    if not n_c or not defect.size:
        return 0.0
    n = problem.n_coordinates
    C = np.abs(constraint_jacobian(problem, result.q[0]))
    sizes = [np.ptp(result.q, axis=0), np.max(np.abs(result.v), axis=0)]
    sizes = [
        np.maximum(size, max(SCALE_FLOOR * float(np.max(size, initial=0.0)), np.finfo(float).tiny)) for size in sizes
    ]
    scale = np.concatenate([C @ sizes[0][:n], C @ sizes[1][:n]])
    relative = np.abs(defect) / np.maximum(scale, np.finfo(float).tiny)
    return float(np.max(relative)) if np.all(np.isfinite(relative)) else np.inf


def drift_allowance(dynamics: ConstrainedDynamics, problem, x: np.ndarray, rtol: float, atol: float) -> np.ndarray:
    """``DRIFT_FACTOR`` times the integrator's error allowance for ``[c; C v]`` at ``x``: ``sum_j |C_ij| (atol +
    rtol |x_j|)`` per row, with ``C`` the Jacobian of the constraints there."""
    n = dynamics.n
    C = np.abs(constraint_jacobian(problem, x[:n]))
    weights = atol + rtol * np.abs(x)
    return DRIFT_FACTOR * np.concatenate([C @ weights[:n], C @ weights[n:]])


def constraint_jacobian(problem, q: np.ndarray) -> np.ndarray:
    """``C(q) = dc/dq``: the rows of the output Jacobian ``H`` that belong to the passive constraints (the
    problem's last ``n_c`` outputs)."""
    return problem.output_jacobian(q)[-len(problem.model.reactions) :]


def integrate_constrained(problem, inputs, t_span, x0, t_eval, method, rtol, atol, not_finite=None):
    """:func:`servocon.verification.plant.integrate` for a constrained plant: scipy's ``solve_ivp`` on the
    forward dynamics of index 1, stopped where the drift of ``c`` or ``C v`` reaches :func:`drift_allowance`
    (a terminal event), projected there, and restarted.  ``inputs(t, x)`` may return more than the ``m``
    actuator inputs (a solve's own reactions): only the first ``m`` are used.

    Returns a ``solve_ivp`` OdeResult over the whole span, with ``reactions`` (one row per returned time) and
    ``projections`` (how many times the state was projected) added.
    """
    from scipy.integrate import solve_ivp  # ~60 ms to import: only where a plant is integrated

    dynamics = constrained_dynamics(problem)
    # Their own buffers: simulations may run side by side.
    rhs_function, defect_function = BufferedFunction(dynamics.xdot), BufferedFunction(dynamics.defect)
    p, m = problem.parameter_vector, dynamics.m

    def rhs(t, x):
        xdot = rhs_function(x, np.asarray(inputs(t, x), dtype=float)[:m], p)[0][:, 0].copy()
        if not_finite is not None and not np.all(np.isfinite(xdot)):
            not_finite(t, x)
        return xdot

    t0, t1 = float(t_span[0]), float(t_span[1])
    grid = None if t_eval is None else np.asarray(t_eval, dtype=float)
    x = project_start(problem, x0, f"t = {t0:.6g} s")
    times, states, projections, start = [], [], 0, t0
    while True:
        allowance = drift_allowance(dynamics, problem, x, rtol, atol)

        def drift(t, state, allowance=allowance):
            return float(np.max(np.abs(defect_function(state, p)[0][:, 0]) / allowance)) - 1.0

        drift.terminal = True
        # Each returned time once: the first leg includes t0; a restart starts between requested times.
        remaining = None if grid is None else grid[(grid > start) | ((grid == start) & (start == t0))]
        solution = solve_ivp(rhs, (start, t1), x, method=method, rtol=rtol, atol=atol, t_eval=remaining,
                             events=drift)  # fmt: skip
        times.append(solution.t)
        states.append(solution.y)
        if solution.status != 1:
            break
        start = float(solution.t_events[0][0])
        x = np.array(dynamics.project(solution.y_events[0][0], p)[0], dtype=float).ravel()
        projections += 1
    solution.t = np.concatenate(times)
    solution.y = np.concatenate(states, axis=1)
    solution.projections = projections
    if solution.success:
        U = np.array(
            [np.asarray(inputs(t, xi), dtype=float)[:m] for t, xi in zip(solution.t, solution.y.T, strict=True)]
        )
        solution.reactions = reactions_along(problem, solution.y.T, U.reshape(-1, m))
    return solution
