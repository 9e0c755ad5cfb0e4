"""The Python time-stepping route: BDF-k or Radau IIA, fixed or error-controlled steps, on a formulation of
the servo-constraint problem (ODE 13, DAE 15, 18 or 11).

It runs every method and option, and explains every Newton failure (where and why it failed: a control
singularity, a singular mass matrix, the step).  The plan holds the formulation's template, built once; a
run binds it to its data.
"""

from __future__ import annotations

from servocon.analysis.initial import at_rest
from servocon.analysis.singularity import check_start
from servocon.exceptions import ConvergenceError
from servocon.results.progress import time_bar
from servocon.routes.base import Plan, needed_rank
from servocon.routes.stepping import (
    FormulationCache,
    explain_step_failure,
    finish,
    rest_history,
    solver_class,
    warn_high_index,
)
from servocon.solvers.bdf import BDF


class PythonStepPlan(Plan):
    """BDF-k or Radau IIA in a Python loop over the steps."""

    route = "python"
    rest_starts = True

    def __init__(self, problem, analysis, options):
        super().__init__(problem, analysis, options)
        self.method = options.method or "euler"
        self.solver_class, self.solver_options = solver_class(self.method)
        self.formulations = FormulationCache(problem, analysis, options.formulation, options.partition)

    def _solve(self, problem, initial_state, progress, start, check=False):
        options, analysis = self.options, self.analysis
        t0, t_end = self.time_span(problem)
        init = self.initial_state(problem, t0, initial_state)
        form = self.formulations.for_run(problem, init.q)
        check_start(problem, needed_rank(analysis, form.name), t0, init.q, form.actuated)
        warn_high_index(problem, form)
        x0 = form.assemble(init.q, init.v, init.u, init.a)
        extra = {}
        if self.solver_class is BDF and initial_state is None and at_rest(problem, t0, analysis.index):
            extra["past"] = rest_history(x0, self.solver_options["order"])
        control = options.error_control
        solver = self.solver_class(
            form.system, t0, x0, t_end, options.dt, newton=options.newton, adaptive=control.adaptive,
            rtol=control.rtol, atol=control.atol, **self.solver_options, **extra,
        )  # fmt: skip
        bar, update = time_bar(progress, t0, t_end)
        try:
            output = solver.run(progress=update)
        except ConvergenceError as failure:
            explain_step_failure(problem, analysis, form, solver, failure)
            raise
        finally:
            if bar is not None:
                bar.close()
        self.loop_seconds = output.stats.wall_time
        result, terms = finish(self, problem, form, output, start, t0, t_end, check)
        return result, terms
