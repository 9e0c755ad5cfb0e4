"""ODE (13) for orthogonal realization: ``q' = v``, ``v' = a``, with
``a`` and ``u`` from ``M a + k = g + B u`` and ``H a + h = y~''``.

This is eq. (13) without a symbolic ``M^-1``: the accelerations and the
inputs of the inverse model (12) are solved numerically at every stage, which
is the same ODE (a semi-explicit index-1 system whose algebraic part is
uniquely solvable exactly when ``Y = H M^-1 B`` is invertible).
"""

import casadi as ca

from servocon.formulations.base import Formulation, equation_labels, make_symbols, make_system


def build(problem, index: int, partition=None) -> Formulation:
    s = make_symbols(problem)
    f, m = problem.n_coordinates, problem.n_inputs
    x = ca.vertcat(s.q, s.v, s.u, s.a)
    xdot = ca.vertcat(s.qd, s.vd, ca.SX.sym("ud", m), ca.SX.sym("ad", f))
    F = ca.vertcat(
        s.qd - s.v,
        s.vd - s.a,
        s.equations_of_motion_residual(s.a),
        ca.mtimes(s.H, s.a) + s.h - s.ydd,
    )
    labels = equation_labels(
        problem,
        ("q' = v", list(range(f))),
        ("v' = a", list(range(f))),
        ("equation of motion", list(range(f))),
        ("acceleration constraint", None),
    )
    differential = [True] * (2 * f) + [False] * (m + f)
    system = make_system(problem, s, F, x, xdot, differential, 0, accelerations=True, equations=labels)
    return Formulation("ode", system, f, m, carries_accelerations=True)
