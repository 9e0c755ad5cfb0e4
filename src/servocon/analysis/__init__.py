"""Structural analysis of a servo-constraint problem: realization, index, flatness, internal dynamics, and the
rank tests, rests and singularities it rests on.

``servocon.analysis.analyze`` and ``servocon.analysis.Analysis`` are the documented paths; they live in
:mod:`servocon.analysis.structure`.
"""

from servocon.analysis.structure import Analysis, analyze

__all__ = ["Analysis", "analyze"]
