"""DAE (18): the dynamics in the coordinates ``q' = [y, q_u]`` (Sect. 3.3)::

    q_u' = v_u
    v_u' = a_u                               (= [0 I] M^-1 (g - k + B u))
    M a + k - g - B u = 0
    H a + h - y~'' = 0                       (eq. 18_3)
    H v - y~' = 0                            (eq. 18_4)
    Phi(q) - y~ = 0                          (eq. 18_5)

``q_a`` and ``v_a`` are algebraic: the servo-constraints fix them.  The
partition needs ``det H_a != 0`` so that ``H'`` of eq. (16) is invertible.
Index: that of DAE (11) minus two; same solution as DAE (15).
"""

import casadi as ca

from servocon.formulations.base import Formulation, equation_labels, make_formulation, make_symbols, unactuated


def build(problem, index: int, partition) -> Formulation:
    s = make_symbols(problem)
    f, m = problem.n_coordinates, problem.n_inputs
    una = unactuated(f, partition)
    F = ca.vertcat(
        s.qd[una] - s.v[una],
        s.vd[una] - s.a[una],
        s.equations_of_motion_residual(s.a),
        s.acceleration_constraint(),
        ca.mtimes(s.H, s.v) - s.yd,
        s.Phi - s.y,
    )
    labels = equation_labels(
        problem,
        ("q_u' = v_u", una),
        ("v_u' = a_u", una),
        ("equation of motion", list(range(f))),
        ("acceleration constraint", None),
        ("velocity constraint", None),
        ("position constraint", None),
    )
    differential = [False] * (2 * f + m + f)
    for i in una:
        differential[i] = differential[f + i] = True
    return make_formulation("coordinates", problem, s, F, differential, max(index - 2, 0), labels, actuated=partition)
