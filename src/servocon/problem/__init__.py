"""The servo-constraint problem: a model, its outputs and their prescribed motion, with its compiled functions.

:class:`ServoConstraintProblem` is the entry point of every analysis and solve; it lives in
:mod:`servocon.problem.definition`.
"""

from servocon.problem.definition import ServoConstraintProblem

__all__ = ["ServoConstraintProblem"]
