"""Prepared solves: ``plan = problem.prepare(...)``, ``plan.run(...)``, ``plan.run_many(...)``.

See :func:`servocon.routes.choose.prepare` and :class:`servocon.routes.base.Plan`.
"""

from servocon.routes.base import Plan
from servocon.routes.choose import prepare
from servocon.routes.summary import RunSummary
from servocon.solvers.compiled import compilations

__all__ = ["Plan", "RunSummary", "compilations", "prepare"]
