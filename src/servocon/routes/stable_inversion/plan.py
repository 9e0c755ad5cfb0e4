"""The stable-inversion route: the bounded, non-causal feedforward of a problem with unstable internal dynamics.

DAE (15) as a boundary value problem on ``[t0 - T_pre, tf + T_post]`` (:mod:`servocon.routes.stable_inversion`): the
prescribed outputs rest outside the maneuver, the unstable internal modes rest at the start and the stable ones
at the end; ``T_pre`` and ``T_post`` are chosen from the zero-dynamics eigenvalues so that the modes left free
at each end have decayed to ``tolerance`` there.  The Result covers the extended interval: the inputs act before
the maneuver (pre-actuation) and after it (post-actuation).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import time

import numpy as np

from servocon.analysis.initial import static_equilibrium
from servocon.analysis.rest import equilibria_along_motion
from servocon.analysis.singularity import check_along
from servocon.exceptions import ControlSingularityError, ConvergenceError, ModelError, OptionError
from servocon.formulations import BUILDERS
from servocon.formulations.base import choose_partition, exogenous_function
from servocon.results.postprocess import build_result, motion_terms
from servocon.routes.base import Plan, finite_or_raise, needed_rank, riding
from servocon.routes.stable_inversion import collocation
from servocon.routes.stable_inversion.dichotomy import DEFAULT_TOLERANCE, horizon, split_modes
from servocon.solvers.base import SolverStats

METHOD = "trapezoid"
# Static equilibria followed along the maneuver for Newton's first guess (and the rests at its ends): enough
# that each is a small step from the last (as servocon.analysis.structure follows them).
GUESS_SAMPLES = 41
# Continuation in the maneuver's amplitude (where Newton from the quasi-static guess fails): the first step,
# and the smallest before giving up (halved at each failure, grown by 1.5 after each success).
CONTINUATION_FIRST_STEP = 0.5
CONTINUATION_SMALLEST_STEP = 1.0 / 16
# Newton iterations from the quasi-static guess before the continuation takes over (converging runs took 5-8).
DIRECT_ITERATIONS = 12


def limit_note(problem) -> str:
    """What a singular ``Y`` means for the built-in models that state it (the arm, by its name: eq. 25)."""
    if problem.name != "arm":
        return ""
    kappa = problem.parameters.get("kappa", 0.0)
    ratio = 2 * (1 - kappa) / (3 * kappa) if kappa > 0 else math.inf
    if ratio >= 1:
        return ""
    limit = math.degrees(math.acos(ratio))
    return (
        f" For the arm this is the limit of eq. (25): Y = 0 where 2 (1 - kappa) = 3 kappa cos(beta), i.e. "
        f"|beta| = |theta2 - theta1| = {limit:.1f} deg at kappa = {kappa:g}. Use a slower or smaller maneuver, or "
        f"a point P nearer the joint (kappa < 0.4: no limit)."
    )


def _sign_change_of_Y(problem, t, Q, samples: int = 400) -> float | None:
    """The first time (of ``samples`` along ``(t, Q)``) where ``det Y`` has the other sign than at the start, or
    None: a BVP iterate that crosses ``Y = 0`` asks for the control singularity."""
    index = np.unique(np.linspace(0, t.size - 1, samples).astype(int))
    if not np.all(np.isfinite(Q[index])):
        return None
    signs = np.array([np.sign(np.linalg.det(problem.decoupling_matrix(Q[i]))) for i in index])
    changed = np.flatnonzero(signs != signs[0])
    return float(t[index[changed[0]]]) if changed.size else None


class StableInversionPlan(Plan):
    """DAE (15) by the trapezoidal rule on the extended interval, all points at once (see the module)."""

    route = "stable-inversion"

    def __init__(self, problem, analysis, options):
        super().__init__(problem, analysis, options)
        self.method = METHOD
        inversion = options.inversion
        self.pre, self.post = inversion.pre, inversion.post
        self.tolerance = DEFAULT_TOLERANCE if inversion.tolerance is None else inversion.tolerance
        start = self._rests(problem)[0]
        partition = choose_partition(problem, start[0], options.partition)
        self.form = BUILDERS["projection"](problem, analysis.index, partition)
        self.discretisation = collocation.build(self.form.template, problem.compiled, self.form.f, self.form.m)

    def _rests(self, problem):
        """The static equilibria with the outputs at their start and end values, and those in between."""
        equilibria = equilibria_along_motion(problem, GUESS_SAMPLES)
        if any(e is None for e in equilibria):
            raise ModelError(
                f"Stable inversion of '{problem.name}' needs the static equilibria with the outputs along the "
                f"maneuver, but the branch of equilibria it starts on does not reach its end (it folds or ends on "
                f"the way). Choose another maneuver."
            )
        return equilibria[0], equilibria[-1], equilibria

    def _solve(self, problem, initial_state, progress, start, check=False):
        if initial_state is not None:
            raise OptionError(
                "formulation='stable-inversion' computes the initial state itself (the pre-actuation puts the "
                "internal dynamics where the maneuver needs it): leave initial_state=None."
            )
        form, disc, dt = self.form, self.discretisation, self.options.dt
        f = form.f
        rest_start, rest_end, equilibria = self._rests(problem)
        free = self.analysis.internal_dynamics_dim
        before, after = split_modes(problem, rest_start, free), split_modes(problem, rest_end, free)
        pre = horizon(before.unstable, self.tolerance) if self.pre is None else self.pre
        post = horizon(after.stable, self.tolerance) if self.post is None else self.post
        trajectory = problem.trajectory
        t0, tf = trajectory.t_start, trajectory.t_end
        n_pre, n_post = math.ceil(pre / dt - 1e-9), math.ceil(post / dt - 1e-9)
        n_maneuver = math.ceil((tf - t0) / dt - 1e-9)
        t = t0 + dt * (np.arange(n_pre + n_maneuver + n_post + 1) - n_pre)
        W = exogenous_function(problem)(t)
        n = disc.n

        def rows(block):  # over (q, v, u) -> over x = (q, v, u, a)
            return np.hstack([block, np.zeros((block.shape[0], n - block.shape[1]))])

        def rest_state(equilibrium):
            q, u = equilibrium
            return form.assemble(q, np.zeros(f), u, np.zeros(f))

        boundary = collocation.Boundary(
            rows(before.stable_rows), rest_state(rest_start), rows(after.unstable_rows), rest_state(rest_end)
        )
        system = collocation.TrapezoidSystem(disc, t, W, problem.parameter_vector, boundary)
        try:
            try:
                guess = self._guess(problem, t, equilibria)
                solution = self._on_branch(problem, t, system.solve(guess, DIRECT_ITERATIONS))
            except ConvergenceError:
                solution = self._continued(problem, system, rest_start, rest_state)
        except ConvergenceError as error:
            crossing = _sign_change_of_Y(problem, t, form.split(error.iterate)[0])
            if crossing is None:
                raise
            raise ConvergenceError(
                f"{error} The last iterate passes through Y = H M^-1 B = 0 at t = {crossing:.4g} s: the inverse of "
                f"this maneuver probably needs the control singularity.{limit_note(problem)}"
            ) from error
        Q, V, U = form.split(solution.X)
        result, terms = self._result(problem, t, Q, V, U, solution, start, check)
        result.provenance.update(
            pre_actuation=float(t0 - t[0]),
            post_actuation=float(t[-1] - tf),
            tolerance=self.tolerance,
            eigenvalues_start=[complex(z) for z in np.concatenate([before.stable, before.unstable])],
            eigenvalues_end=[complex(z) for z in np.concatenate([after.stable, after.unstable])],
            boundary_residuals=list(solution.boundary_residuals),
            newton_residual=solution.residual,
        )
        return result, terms

    def _continued(self, problem, system, rest_start, rest_state):
        """Newton along the maneuver scaled by ``s`` from 0 (rest: solved exactly by the start's rest state) to 1,
        each solution the guess of the next, where Newton from the quasi-static guess fails (the arm with d = 0.2
        N m s/rad, whose inverse passes within 0.3 deg of the singular beta, needs it).  The boundary rows stay
        those of the full maneuver: the intermediate solutions are only guesses."""
        m = problem.n_inputs
        W, boundary = system.W, system.bc
        y0 = W[0, :m]
        # Each solution is the next guess as it is: a linear predictor from the last two was tried and led the arm
        # at d = 0.2 to a second solution, through Y = 0 (beta beyond 48 deg).
        X = np.tile(boundary.start, (system.t.size, 1))
        q_end = rest_start[0]
        done, step = 0.0, CONTINUATION_FIRST_STEP
        while True:
            s = min(1.0, done + step)
            scaled = copy.copy(system)
            scaled.W = np.hstack([y0 + s * (W[:, :m] - y0), s * W[:, m:]])
            rest = None if s == 1.0 else static_equilibrium(problem, scaled.W[-1, :m], q_guess=q_end)
            if rest is not None:
                scaled.bc = dataclasses.replace(boundary, end=rest_state(rest))
            try:
                solution = self._on_branch(problem, system.t, scaled.solve(X))
            except ConvergenceError:
                step /= 2
                if step < CONTINUATION_SMALLEST_STEP:
                    raise
                continue
            if s == 1.0:
                return solution
            done, X, step = s, solution.X, 1.5 * step
            q_end = q_end if rest is None else rest[0]

    def _on_branch(self, problem, t, solution):
        """``solution``, unless it passes through ``Y = 0``: the discrete BVP has further solutions beyond the
        control singularity (the arm at d = 0.2 N m s/rad has one with beta up to 63 deg), and a Newton step that
        lands there has left the branch of the stable inverse.  Such a solution raises :class:`ConvergenceError`,
        so that the continuation takes a smaller step, whatever the rounding that led Newton there."""
        crossing = _sign_change_of_Y(problem, t, self.form.split(solution.X)[0])
        if crossing is not None:
            error = ConvergenceError(
                f"Stable inversion left the branch of the bounded inverse: its solution passes through "
                f"Y = H M^-1 B = 0 at t = {crossing:.4g} s."
            )
            error.iterate = solution.X
            raise error
        return solution

    def _guess(self, problem, t, equilibria) -> np.ndarray:
        """Newton's first guess: the static equilibria along the maneuver, interpolated in time (the rest states
        before and after it), velocities and accelerations by differences."""
        trajectory = problem.trajectory
        samples = np.linspace(trajectory.t_start, trajectory.t_end, len(equilibria))
        Qs = np.array([e[0] for e in equilibria])
        Us = np.array([e[1] for e in equilibria])
        Q = np.column_stack([np.interp(t, samples, column) for column in Qs.T])
        U = np.column_stack([np.interp(t, samples, column) for column in Us.T])
        V = np.gradient(Q, t, axis=0)
        A = np.gradient(V, t, axis=0)
        return np.hstack([Q, V, U, A])

    def _result(self, problem, t, Q, V, U, solution, start, check=False):
        Phi, H, h, A, terms = motion_terms(problem, Q, V, U, t, check=riding(check))
        M, _, _, B = terms
        try:
            check_along(problem, t, Q, H, M, B, needed_rank(self.analysis, "projection"), self.form.actuated,
                        decoupling=terms.decoupling)  # fmt: skip
        except ControlSingularityError as error:
            raise ControlSingularityError(f"{error}{limit_note(problem)}") from error
        stats = SolverStats(
            steps=t.size - 1, newton_iterations=solution.iterations, jacobian_evaluations=solution.iterations,
            wall_time=time.perf_counter() - start,
        )  # fmt: skip
        names = problem.model.coordinate_names
        details = {
            "adaptive": False,
            "index": self.form.system.index,
            "loop": "sparse Newton on all points",
            "partition": [names[i] for i in self.form.actuated],
        }
        info = self.provenance(problem, self.method, float(t[0]), float(t[-1]), **details)
        result = build_result(problem, t, Q, V, U, stats, info, batched=(Phi, H, h, A), terms=terms)
        finite_or_raise(result, terms)
        return result, terms
