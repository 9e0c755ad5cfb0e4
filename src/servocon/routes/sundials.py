"""The adaptive index-1 route: ODE (13) integrated by SUNDIALS CVODES through CasADi.

For orthogonal realization (``Y`` invertible) the accelerations and the
inputs of eq. (12) follow from the linear saddle-point system
``[M -B; H 0] [a; u] = [g - k; y~'' - h]``, so ``q' = v, v' = a(q, v, t)`` is
an ODE.  The solve is part of one SX graph with the model and the
trajectory (Bernstein form): CasADi eliminates it on the sparsity of the
saddle-point matrix, and CVODES gets exact AD Jacobians of that graph.
Measured on ``serial-arm`` (f = 20): the SX right-hand side costs 3,100
operations and its Jacobian 9,300, and a CVODES run on it is more than
twenty times faster than on the same ODE with the solve as a numeric MX node
(LU per call, Jacobian by AD through the solve).  The expression grows like
a dense LU, O(f^3), which stays cheap for the model sizes servocon targets.
CVODES (variable-order BDF, Newton with the exact Jacobian, local error
control on all of ``q, v``) integrates it in one compiled call; ``u`` is
evaluated from the states afterwards, on the output grid.
"""

from __future__ import annotations

import time
import weakref

import casadi as ca
import numpy as np

from servocon.exceptions import ControlSingularityError, ConvergenceError

# ODE (13) of each problem, built once: problems are immutable, and the graph
# serves every grid and tolerance.
_GRAPHS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
# CVODES steps allowed between two output points.  At a control singularity (Y -> 0) the step size falls
# to ~1e-17 s and every further step is spent there: 10 million of them on the arm (kappa = 0.5) kept the
# failure from being reported for a long time; 100,000 are still far more than a smooth motion needs
# between outputs (the arm's 12 s at rtol 1e-10 take 1,474 steps in all, even with one output interval).
MAX_STEPS_PER_OUTPUT = 100_000


def ode_right_hand_side(problem) -> tuple[ca.SX, ca.SX, ca.SX]:
    """``x, t`` and the SX expression ``[v; a]`` of eq. (12)-(13) at ``(x, t)``."""
    if problem not in _GRAPHS:
        from servocon.model.trajectory import trajectory_expression

        compiled = problem.compiled
        f, m = problem.n_coordinates, problem.n_inputs
        x = ca.SX.sym("x", 2 * f)
        t = ca.SX.sym("t")
        q, v = x[:f], x[f:]
        p = ca.DM(problem.parameter_vector)
        M, k, g, B = compiled.dynamics(q, v, p)
        _, H, h = compiled.outputs(q, v, p)
        ydd = trajectory_expression(problem.trajectory, t, 2)[2]
        K = ca.blockcat([[M, -B], [H, ca.SX.zeros(m, m)]])
        a = ca.solve(K, ca.vertcat(g - k, ydd - h))[:f]
        _GRAPHS[problem] = (x, t, ca.vertcat(v, a))
    return _GRAPHS[problem]


def integrate_ode(problem, times: np.ndarray, x0: np.ndarray, rtol: float, atol: float):
    """States of ODE (13) at ``times`` by CVODES; returns ``(X, stats)`` (``stats["integration_seconds"]``: the
    CVODES run alone)."""
    x, t, rhs = ode_right_hand_side(problem)
    dae = {"x": x, "t": t, "ode": rhs}
    options = {"abstol": atol, "reltol": rtol, "max_num_steps": MAX_STEPS_PER_OUTPUT}
    integrator = ca.integrator("ode13", "cvodes", dae, float(times[0]), list(times[1:]), options)
    start = time.perf_counter()
    try:
        out = integrator(x0=x0)
    except RuntimeError as exc:
        t_failed = float(integrator.stats().get("tcur", np.nan))
        failure = ConvergenceError(
            f"CVODES failed on ODE (13) at t = {t_failed:.6g} s: {exc}. Tighten rtol/atol, or check the model "
            f"near that time."
        )
        failure.t_failed = t_failed  # where CVODES stopped: solve() looks for a singular Y there
        raise failure from exc
    elapsed = time.perf_counter() - start
    X = np.vstack([x0[None, :], np.array(out["xf"]).T])
    return X, {**integrator.stats(), "integration_seconds": elapsed}


def saddle_point_solution(M, k, g, B, H, h, ydd) -> tuple[np.ndarray, np.ndarray]:
    """Accelerations and inputs of eq. (12) at every row: ``[M -B; H 0] [a; u] = [g - k; y~'' - h]``,
    for arrays ``(N, ...)`` as returned by :meth:`CompiledProblem.along` (``ydd``: ``(N, m)``)."""
    N, f, m = M.shape[0], M.shape[1], B.shape[2]
    K = np.zeros((N, f + m, f + m))
    K[:, :f, :f], K[:, :f, f:], K[:, f:, :f] = M, -B, H
    rhs = np.concatenate([g[..., 0] - k[..., 0], ydd - h[..., 0]], axis=1)
    solution = np.linalg.solve(K, rhs[..., None])[..., 0]
    return solution[:, :f], solution[:, f:]


def explain_cvodes_failure(problem, p: int, stability: str, times, x0, rtol, atol, failure) -> None:
    """CVODES returns nothing when it fails: integrate again up to the output point before the time it
    reached (``failure.t_failed``), and raise :class:`ControlSingularityError` where Y (rank ``p``) is
    singular along that motion or nearly singular at its end (:mod:`servocon.analysis.singularity`)."""
    from servocon.analysis.singularity import check_along, explain_failure

    t_failed = getattr(failure, "t_failed", None)
    before = times[times < t_failed] if t_failed is not None else times[:0]
    if before.size < 2:
        return
    try:
        X = integrate_ode(problem, before, x0, rtol, atol)[0]
    except ConvergenceError:
        return
    f = problem.n_coordinates
    Q, V = X[:, :f], X[:, f:]
    _, H, _, M, _, _, B = problem.compiled.along(Q, V, problem.parameter_vector)
    try:
        check_along(problem, before, Q, H, M, B, p)
    except ControlSingularityError as singular:
        raise singular from failure
    explain_failure(problem, p, before[[0, -2, -1]], Q[[0, -2, -1]], stability, failure)
