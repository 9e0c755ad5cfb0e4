"""The initial DAE (11): ``q' = v``, ``M v' + k = g + B u``, ``Phi(q) = y~``.

Index 3 for orthogonal realization and more otherwise (Sect. 3.1): for
comparison studies; the reduced formulations are the ones to use.
"""

import casadi as ca

from servocon.formulations.base import Formulation, equation_labels, make_formulation, make_symbols


def build(problem, index: int, partition=None) -> Formulation:
    s = make_symbols(problem)
    f, m = problem.n_coordinates, problem.n_inputs
    F = ca.vertcat(s.qd - s.v, s.equations_of_motion_residual(s.vd), s.Phi - s.y)
    labels = equation_labels(
        problem, ("q' = v", list(range(f))), ("equation of motion", list(range(f))), ("position constraint", None)
    )
    differential = [True] * (2 * f) + [False] * m
    return make_formulation("index3", problem, s, F, differential, index, labels, accelerations=False)
