"""The route of fully specified problems (fully actuated ``m = f`` and overactuated ``m > f`` models with ``f``
outputs): eqs. (4)-(7) pointwise, nothing integrated.

At every time of the grid: ``q`` from the inverse kinematics ``Phi(q) = y~`` (Newton continued along the grid,
:func:`servocon.analysis.actuated.follow`, which refuses a kinematic singularity naming its time), ``v`` from
``H v = y~'``, ``a`` from ``H a = y~'' - h(q, v)``, and the inputs from ``B u = M a + k - g``: ``u = B^-1 (...)``
when ``m = f``, else chosen by the allocation (:mod:`servocon.routes.allocation`).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from servocon.analysis.actuated import follow, refuse_singularity
from servocon.exceptions import OptionError, RealizationError
from servocon.results.postprocess import build_result, motion_terms
from servocon.routes.allocation import at_bounds, bounded, minimum_norm
from servocon.routes.base import Plan, output_grid, riding
from servocon.routes.options import SolveOptions
from servocon.solvers.base import SolverStats

# Bisections of a step at whose end the bounds first cannot be met (2^-50 of a step: below a reported digit).
INFEASIBLE_BISECTIONS = 50


class FullySpecifiedPlan(Plan):
    """A pointwise solve of eqs. (4)-(7), the inputs allocated where ``m > f``."""

    route = "fully specified (eqs. 4-7 pointwise)"

    def __init__(self, problem, analysis, options):
        super().__init__(problem, analysis, options)
        defaults = {f.name: f.default for f in dataclasses.fields(SolveOptions)}  # (None: not given, too)
        ignored = [
            n for n in ("method", "newton", "compiled", "partition") if getattr(options, n) not in (None, defaults[n])
        ]
        if ignored or options.error_control.adaptive:
            raise OptionError(
                f"'{problem.name}' is fully specified ({analysis.actuation}: its {analysis.f} outputs fix the "
                f"configuration), so it is solved pointwise by eqs. (4)-(7) with nothing integrated: it takes no "
                f"{', '.join(ignored) or 'adaptive'} option. Drop it."
            )
        if options.formulation not in ("auto", "flat"):
            raise OptionError(
                f"formulation={options.formulation!r} needs servo-constraints with internal dynamics, but "
                f"'{problem.name}' is {analysis.actuation} with f outputs: it is solved pointwise (formulation "
                f"'auto' or 'flat')."
            )
        self.formulation = "flat"
        self.allocation = options.allocation

    def _solve(self, problem, initial_state, progress, start, check=False):
        if initial_state is not None:
            raise OptionError(
                f"'{problem.name}' is fully specified: its outputs fix q and v at every time, so it takes no "
                f"initial_state. Drop it."
            )
        t0, t_end = self.time_span(problem)
        times = output_grid(t0, t_end, self.options.dt)
        guess = problem.configuration_for_output(problem.trajectory(times[:1])[0])
        kinematics = follow(problem, times, guess)
        refuse_singularity(problem, kinematics.singularity)
        Q = kinematics.Q
        V, B, tau = _forces(problem, times, Q)
        U = self._inputs(problem, times, Q, B, tau)
        Phi, H, h, A, terms = motion_terms(problem, Q, V, U, times, check=riding(check))
        stats = SolverStats(steps=len(times) - 1, wall_time=time.perf_counter() - start)
        details = {"index": 3, "internal_dynamics_dim": 0, "actuation": problem.model.actuation}
        if self.allocation is not None:
            details["allocation"] = "bounded" if self.allocation.bounded else "minimum-norm"
        info = self.provenance(problem, "pointwise", t0, t_end, adaptive=False, **details)
        return build_result(problem, times, Q, V, U, stats, info, batched=(Phi, H, h, A), terms=terms), terms

    def _inputs(self, problem, times, Q, B, tau):
        """The inputs with ``B u = tau`` at every row: eq. (7), or the allocation's choice."""
        if self.allocation is None:  # m = f: B is square and regular (rank B = f, checked with the model)
            try:
                return np.linalg.solve(B, tau[..., None])[..., 0]
            except np.linalg.LinAlgError:
                i = next(i for i in range(len(B)) if np.linalg.matrix_rank(B[i]) < len(B[i]))
                raise RealizationError(
                    f"The input matrix B of '{problem.name}' is singular at t = {times[i]:.9g} s (q = "
                    f"{Q[i].tolist()}): there the inputs cannot drive every coordinate. Keep the motion away "
                    f"from that configuration."
                ) from None
        U = minimum_norm(B, tau, self.allocation)
        if self.allocation.bounded:
            active = None  # the previous point's active set: the next point's first guess
            for i in range(len(times)):
                U[i], feasible, active = bounded(B[i], tau[i], self.allocation, U[i], active)
                if not feasible:
                    self._refuse(problem, times, i, Q)
        if not np.all(np.isfinite(U)):
            raise RealizationError(f"The allocation of '{problem.name}' gave non-finite inputs; check B(q).")
        return U

    def _refuse(self, problem, times, i: int, Q) -> None:
        """Refuse the first point where the bounds cannot be met: its time refined between the grid points."""
        names = problem.model.input_names
        if i == 0:
            when = float(times[0])
            u = self._at(problem, when, Q[0])[1]
        else:
            lo, hi = float(times[i - 1]), float(times[i])
            for _ in range(INFEASIBLE_BISECTIONS):
                middle = 0.5 * (lo + hi)
                if self._at(problem, middle, Q[i - 1])[0]:
                    lo = middle
                else:
                    hi = middle
            when = hi
            u = self._at(problem, when, Q[i - 1])[1]
        binding = at_bounds(u, self.allocation, names) or ["(none at a bound: check the bounds)"]
        raise RealizationError(
            f"No allocation of the inputs of '{problem.name}' within their bounds realizes the prescribed motion "
            f"from t = {when:.9g} s (grid point t = {times[i]:.9g} s): the nearest one leaves the equations of "
            f"motion unmet with {', '.join(binding)}. Widen the bounds of these inputs, or prescribe a slower "
            f"motion."
        )

    def _at(self, problem, when: float, guess) -> tuple[bool, np.ndarray]:
        """Whether the bounds can be met at ``when``, and the nearest allocation there."""
        times = np.array([when])
        kinematics = follow(problem, times, guess)
        refuse_singularity(problem, kinematics.singularity)
        _, B, tau = _forces(problem, times, kinematics.Q)
        u, feasible, _ = bounded(B[0], tau[0], self.allocation, minimum_norm(B, tau, self.allocation)[0])
        return feasible, u


def _forces(problem, times, Q):
    """``(V, B, tau)`` at the configurations ``Q`` (rows, at ``times``): ``v`` from eq. (5), the generalized
    forces ``tau = M a + k - g`` the inputs must supply, ``a`` from eq. (6)."""
    p = problem.parameter_vector
    d = problem.trajectory.derivatives(times, 2)
    _, H, *_ = problem.compiled.along(Q, np.zeros_like(Q), p)
    V = np.linalg.solve(H, d[1][..., None])[..., 0]  # eq. (5): H v = y~'
    _, H, h, M, k, g, B = problem.compiled.along(Q, V, p)
    A = np.linalg.solve(H, (d[2] - h[..., 0])[..., None])[..., 0]  # eq. (6): H a = y~'' - h
    return V, B, (M @ A[..., None])[..., 0] + k[..., 0] - g[..., 0]
