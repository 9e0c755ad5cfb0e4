"""The adaptive index-1 route: ODE (13) integrated by SUNDIALS CVODES through CasADi.

For orthogonal realization (``Y`` invertible) the accelerations and the
inputs of eq. (12) follow from the linear saddle-point system
``[M -B; H 0] [a; u] = [g - k; y~'' - h]``, solved numerically inside the
CasADi graph (no symbolic ``M^-1``), so ``q' = v, v' = a(q, v, t)`` is an
ODE with exact AD Jacobians.  CVODES (variable-order BDF, Newton with the
exact Jacobian, local error control on all of ``q, v``) integrates it; the
trajectory is evaluated inside the graph (Bernstein form), so the whole run
is one compiled call.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from servocon.exceptions import ConvergenceError


def ode_right_hand_side(problem, y_expressions, t: ca.SX):
    """``(x, t) -> [v; a]`` and the inputs ``u(x, t)`` of eq. (12)-(13)."""
    compiled = problem.compiled
    f, m = problem.n_coordinates, problem.n_inputs
    x = ca.MX.sym("x", 2 * f)
    tm = ca.MX.sym("t")
    q, v = x[:f], x[f:]
    p = ca.DM(problem.parameter_vector)
    M, k, g, B = compiled.dynamics(q, v, p)
    _, H, h = compiled.outputs(q, v, p)
    ydd = ca.Function("ydd", [t], [y_expressions[2]])(tm)
    K = ca.blockcat([[M, -B], [H, ca.MX.zeros(m, m)]])
    solution = ca.solve(K, ca.vertcat(g - k, ydd - h))
    a, u = solution[:f], solution[f:]
    return x, tm, ca.vertcat(v, a), u


def integrate_ode(problem, times: np.ndarray, x0: np.ndarray, rtol: float, atol: float):
    """States and inputs of ODE (13) at ``times`` by CVODES; returns ``(X, U, stats)``."""
    from servocon.export import trajectory_expression

    t = ca.SX.sym("t")
    y_expressions = trajectory_expression(problem.trajectory, t, 2)
    x, tm, rhs, u = ode_right_hand_side(problem, y_expressions, t)
    dae = {"x": x, "t": tm, "ode": rhs}
    options = {"abstol": atol, "reltol": rtol, "max_num_steps": 10_000_000}
    integrator = ca.integrator("ode13", "cvodes", dae, float(times[0]), list(times[1:]), options)
    try:
        out = integrator(x0=x0)
    except RuntimeError as exc:
        raise ConvergenceError(f"CVODES failed on ODE (13): {exc}") from exc
    X = np.column_stack([x0, np.array(out["xf"])]).T
    inputs = ca.Function("u", [x, tm], [u]).map(len(times))
    U = np.array(inputs(X.T, times)).T
    return X, U, integrator.stats()
