"""DAE (15): the equations of motion projected on the tangent space G and
on the constraint directions H (Blajer 2001; Sect. 3.3)::

    q' = v
    G^T M (v' - a) = 0                      (= G^T M v' - G^T (g - k + B u))
    M a + k - g - B u = 0                   (a = M^-1 (g - k + B u))
    H a + h - y~'' = 0                      (eq. 15_3)
    Phi(q) - y~ = 0                         (eq. 15_4)

``G = [-H_a^-1 H_u; I]`` (in the partition ``q = [q_a, q_u]``) is a smooth
orthogonal complement of ``H`` (``H G = 0``) that cannot flip sign between
steps as an SVD basis can.  The accelerations are unknowns so that no
symbolic ``M^-1`` enters the residual.  Index: that of DAE (11) minus two.
"""

import casadi as ca

from servocon.formulations.base import Formulation, equation_labels, make_formulation, make_symbols, unactuated


def build(problem, index: int, partition) -> Formulation:
    s = make_symbols(problem)
    f, m = problem.n_coordinates, problem.n_inputs
    act, una = list(partition), unactuated(f, partition)
    w = s.mass_times_difference(s.vd, s.a)
    Ha, Hu = s.H[:, act], s.H[:, una]
    # G^T w = w_u - H_u^T H_a^-T w_a
    tangential = w[una] - ca.mtimes(Hu.T, ca.solve(Ha.T, w[act]))
    F = ca.vertcat(
        s.qd - s.v,
        tangential,
        s.equations_of_motion_residual(s.a),
        s.acceleration_constraint(),
        s.Phi - s.y,
    )
    labels = equation_labels(
        problem,
        ("q' = v", list(range(f))),
        ("tangential dynamics G^T M (v' - a)", una),
        ("equation of motion", list(range(f))),
        ("acceleration constraint", None),
        ("position constraint", None),
    )
    differential = [True] * (2 * f) + [False] * (m + f)
    return make_formulation("projection", problem, s, F, differential, max(index - 2, 0), labels, actuated=act)
