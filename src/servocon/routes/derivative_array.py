"""The derivative-array routes: ``flat`` (the flat parametrisation (21), pointwise from the derivative array)
and ``reduced`` (the reduced derivative array: hidden constraints exact, internal dynamics by BDF; any index),
by :class:`~servocon.solvers.array.DerivativeArraySolver`.

The plan takes the array's level and its symbolic expression (parameters as symbols) once; a run puts in its
parameter values and maneuver.
"""

from __future__ import annotations

import dataclasses
import time

import casadi as ca
import numpy as np

from servocon.analysis.singularity import check_along, check_start, explain_failure
from servocon.exceptions import ConvergenceError, OptionError, RealizationError
from servocon.formulations.base import exogenous_function
from servocon.results.postprocess import build_result, motion_terms
from servocon.results.progress import time_bar
from servocon.routes.base import Plan, output_grid, riding


class DerivativeArrayPlan(Plan):
    """The flat or reduced derivative array, solved on a fixed grid."""

    route = "derivative array"

    def __init__(self, problem, analysis, options):
        super().__init__(problem, analysis, options)
        name, method = options.formulation, options.method
        if name == "flat" and method is not None:
            raise OptionError("formulation='flat' is a pointwise solve of eq. (21) and takes no method.")
        if options.error_control.adaptive:
            raise OptionError(f"formulation='{name}' runs on a fixed grid; adaptive steps are not available.")
        method = method or "euler"
        if method == "euler":
            self.order = 1
        elif method.startswith("bdf") and method[3:].isdigit() and 2 <= int(method[3:]) <= 6:
            self.order = int(method[3:])
        else:
            raise OptionError(f"formulation='{name}' integrates with BDF: use method='euler' or 'bdf2' ... 'bdf6'.")
        self.method = method
        self.level = _array_level(analysis, name)
        self.internal_dimension = analysis.internal_dynamics_dim if name == "reduced" else 0
        self.array = problem.compiled.derivative_array.expression(self.level)  # (F, z, Y, p)

    def _solve(self, problem, initial_state, progress, start, check=False):
        from servocon.solvers.array import DerivativeArraySolver

        analysis = self.analysis
        t0, t_end = self.time_span(problem)
        f, m = problem.n_coordinates, problem.n_inputs
        F, z, Y, p = self.array
        F = ca.substitute(F, p, ca.DM(problem.parameter_vector))
        init = self.initial_state(problem, t0, initial_state)
        check_start(problem, analysis.solved_rank, t0, init.q)
        # The level-`level` array is a prefix (rows and unknowns) of the index-level one the initial state solved.
        z0 = init.array_point[: z.numel()]
        times = output_grid(t0, t_end, self.options.dt)
        solver = DerivativeArraySolver(
            (F, z, Y), 2 * f + m, self.internal_dimension, exogenous_function(problem, self.level), z0, self.order
        )
        bar, update = time_bar(progress, t0, t_end)
        try:
            X, stats = solver.run(times, progress=update)
        except ConvergenceError as failure:
            if hasattr(failure, "x_last"):  # Y near singular where the pointwise Newton stopped?
                times_last = np.concatenate([[t0], failure.t_failed])
                Q_last = np.vstack([init.q, failure.x_last[:, :f]])
                explain_failure(problem, analysis.solved_rank, times_last, Q_last, analysis.internal_dynamics, failure)
            raise
        finally:
            if bar is not None:
                bar.close()
        self.loop_seconds = stats.wall_time
        Q, V, U = X[:, :f], X[:, f : 2 * f], X[:, 2 * f :]
        Phi, H, h, A, terms = motion_terms(problem, Q, V, U, times, check=riding(check))
        # The array's structure needs rank Y = p.
        check_along(problem, times, Q, H, terms[0], terms[3], analysis.solved_rank, (), decoupling=terms.decoupling)
        stats = dataclasses.replace(stats, wall_time=time.perf_counter() - start)
        info = self.provenance(
            problem,
            "pointwise Newton" if self.formulation == "flat" else self.method,
            t0,
            t_end,
            adaptive=False,
            index=analysis.index,
            array_level=self.level,
            internal_dynamics_dim=self.internal_dimension,
        )
        return build_result(problem, times, Q, V, U, stats, info, batched=(Phi, H, h, A), terms=terms), terms


def _array_level(analysis, formulation: str) -> int:
    """The derivative-array level to solve: the flatness order r (it fixes x), or the index (it fixes x
    and x', so the BDF rows on x' constrain the internal state)."""
    if formulation == "flat":
        if not analysis.flat:
            raise RealizationError(
                f"formulation='flat' needs a differentially flat problem, but '{analysis.model}' has "
                f"{analysis.internal_dynamics_dim}-dimensional internal dynamics. Use 'reduced' or 'projection'."
            )
        return analysis.flatness_order
    return analysis.index
