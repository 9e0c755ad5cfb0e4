"""ODE (13) for orthogonal realization: ``q' = v``, ``v' = a``, with
``a`` and ``u`` from ``M a + k = g + B u`` and ``H a + h = y~''``.

This is eq. (13) without a symbolic ``M^-1``: the accelerations and the
inputs of the inverse model (12) are solved numerically at every stage, which
is the same ODE (a semi-explicit index-1 system whose algebraic part is
uniquely solvable exactly when ``Y = H M^-1 B`` is invertible).
"""

import casadi as ca

from servocon.formulations.base import Formulation, equation_labels, make_formulation, make_symbols


def build(problem, index: int, partition=None) -> Formulation:
    s = make_symbols(problem)
    f, m = problem.n_coordinates, problem.n_inputs
    F = ca.vertcat(
        s.qd - s.v,
        s.vd - s.a,
        s.equations_of_motion_residual(s.a),
        s.acceleration_constraint(),
    )
    labels = equation_labels(
        problem,
        ("q' = v", list(range(f))),
        ("v' = a", list(range(f))),
        ("equation of motion", list(range(f))),
        ("acceleration constraint", None),
    )
    differential = [True] * (2 * f) + [False] * (m + f)
    return make_formulation("ode", problem, s, F, differential, 0, labels)
