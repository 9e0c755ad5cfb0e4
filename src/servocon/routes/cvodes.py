"""The adaptive orthogonal route: ODE (13) integrated by SUNDIALS CVODES with error control
(:mod:`servocon.routes.sundials`), output every ``dt``; orthogonal realization only."""

from __future__ import annotations

import time

import numpy as np

from servocon.analysis.singularity import check_along, check_start
from servocon.exceptions import ConvergenceError, OptionError, RealizationError
from servocon.results.postprocess import build_result
from servocon.results.progress import time_bar
from servocon.routes.base import Plan, output_grid
from servocon.solvers.base import SolverStats


class CvodesPlan(Plan):
    """ODE (13) by CVODES."""

    route = "cvodes"

    def __init__(self, problem, analysis, options):
        super().__init__(problem, analysis, options)
        if options.formulation != "ode":
            raise OptionError("method='cvodes' integrates ODE (13): use formulation='ode' (orthogonal realization).")
        if analysis.realization != "orthogonal":
            raise RealizationError(
                f"method='cvodes' integrates ODE (13), which needs orthogonal realization; '{problem.name}' has "
                f"{analysis.realization} realization. Use formulation='projection' or 'flat'."
            )

    def _solve(self, problem, initial_state, progress, start, check=False):
        from servocon.routes.sundials import explain_cvodes_failure, integrate_ode, saddle_point_solution

        analysis, options, control = self.analysis, self.options, self.options.error_control
        t0, t_end = self.time_span(problem)
        times = output_grid(t0, t_end, options.dt)
        init = self.initial_state(problem, t0, initial_state)
        check_start(problem, analysis.solved_inputs, t0, init.q)  # a singular Y at t0 would make CVODES fail with a NaN
        x0 = np.concatenate([init.q, init.v])
        # CVODES integrates the whole grid in one call without callbacks: the bar shows that it runs and
        # completes when it returns (the integration itself is short in the models measured).
        bar, update = time_bar(progress, t0, t_end)
        try:
            X, cvodes = integrate_ode(problem, times, x0, control.rtol, control.atol)
            if update is not None:
                update(t_end)
        except ConvergenceError as failure:
            m, stability = analysis.solved_inputs, analysis.internal_dynamics
            explain_cvodes_failure(problem, m, stability, times, x0, control.rtol, control.atol, failure)
            raise
        finally:
            if bar is not None:
                bar.close()
        self.loop_seconds = cvodes["integration_seconds"]
        f = problem.n_coordinates
        Q, V = X[:, :f], X[:, f:]
        Phi, H, h, M, k, g, B = problem.compiled.along(Q, V, problem.parameter_vector)
        check_along(problem, times, Q, H, M, B, analysis.solved_inputs, ())
        reference = problem.trajectory.derivatives(times, 2)
        A, U = saddle_point_solution(M, k, g, B, H, h, reference[2])
        if not all(np.all(np.isfinite(a)) for a in (Q, V, U)):
            raise ConvergenceError("CVODES returned non-finite values; tighten rtol/atol or check the model.")
        stats = SolverStats(
            steps=int(cvodes.get("nsteps", 0)),
            rejected_steps=int(cvodes.get("netfails", 0)),
            newton_iterations=int(cvodes.get("nniters", 0)),
            newton_failures=int(cvodes.get("nncfails", 0)),
            jacobian_evaluations=int(cvodes.get("n_call_jacF", 0)),
            wall_time=time.perf_counter() - start,
        )
        info = self.provenance(
            problem, "cvodes", t0, t_end, adaptive=True, rtol=control.rtol, atol=control.atol, index=1,
            integration_seconds=cvodes["integration_seconds"],
        )  # fmt: skip
        result = build_result(problem, times, Q, V, U, stats, info, (Phi[..., 0], H, h[..., 0], A), reference)
        return result, (M, k, g, B)
