"""Structural analysis of a servo-constraint problem: realization, index, flatness, internal dynamics, and the
rank tests, rests and singularities it rests on.

``servocon.analysis.analyze`` and ``servocon.analysis.Analysis`` are the documented paths; they live in
:mod:`servocon.analysis.structure`, and ``analyze`` reads its result back from the disk cache where the same
problem was analysed before (:mod:`servocon.analysis.cached`).
"""

from servocon.analysis.cached import analyze
from servocon.analysis.structure import Analysis

__all__ = ["Analysis", "analyze"]
