"""A plan: what a solve builds once (formulation, compiled code, the analysis it rests on), run on data.

``plan = problem.prepare(...)`` chooses a route (:mod:`servocon.routes.choose`) and builds its plan; ``plan.run(
parameters=..., trajectory=..., initial_state=...)`` solves for those data and returns a :class:`Result`.
Every route is a :class:`Plan` subclass in its own module and implements :meth:`Plan._solve` only; what all
of them share (the data of a run, initial values, checks, verification, summaries) is here.

A plan rests on the analysis of the problem it was prepared on: realization, index, flatness and the
internal dynamics are properties of the model's structure, so runs with other parameter values or maneuvers
reuse them, while the rank of ``Y`` is checked along every run (:func:`servocon.analysis.singularity.check_along`).
"""

from __future__ import annotations

import copy
import dataclasses
import sys
import time
import warnings
from abc import ABC, abstractmethod
from collections.abc import Callable

import numpy as np

from servocon.analysis.along import ADOPTED, decide_route_keys, route_key
from servocon.analysis.initial import at_rest, consistent_initial_state, rest_start, static_equilibrium
from servocon.exceptions import OptionError, ServoconError, TrajectoryError, VerificationWarning
from servocon.model.conditions import check_prescribed_conditions
from servocon.model.units import column_units
from servocon.results.result import Result
from servocon.routes import smoothness
from servocon.routes.options import SolveOptions, time_grid
from servocon.routes.summary import RunSummary, summarize
from servocon.symbolic.memory import MemoryCache


class Plan(ABC):
    """A prepared solve of one problem structure.  Subclasses implement :meth:`_solve`."""

    route: str = "plan"
    rest_starts: bool = False  # see initial_state

    def __init__(self, problem, analysis, options: SolveOptions):
        self.problem = problem
        self.prepared = problem  # the problem it was prepared on (its start guides the starts of other data)
        self.analysis = analysis
        self.options = options
        self.formulation = options.formulation
        self.loop_seconds = 0.0  # the time-stepping loop of the last run
        # Which parameters are zero: a damper or an offset that vanishes can change the index and the internal
        # dynamics (the chain: index 9 undamped, 6 with dampers), so runs with another pattern are prepared anew.
        self.pattern = zero_pattern(problem)
        self.parameter_names = [s.name for s in problem.model.parameters]
        # The options as asked ("auto" chooses again), and what prepares them for another structure (set by
        # servocon.routes.choose, which this module cannot import).
        self.requested: SolveOptions = options
        self.replan: Callable[[object, SolveOptions], Plan] | None = None
        self.note = None  # why this plan was prepared for a run, in the provenance
        # The verdicts of the prepared values that the route rests on (servocon.analysis.along.route_key; set by
        # servocon.routes.choose): a run whose own values give others is prepared anew, never answered here.
        self.route_key: tuple | None = None
        # The examination along the motion of the values the plan was prepared on: its samples start the cheap
        # check of each run's values (servocon.analysis.along.quick_route_key).
        self.along = None
        self.functions = MemoryCache()  # what its runs build from its functions (e.g. mapped over a batch)

    def on(self, problem) -> Plan:
        """This plan (sharing everything it built) with ``problem`` as its data: a problem of the same
        structure, e.g. one derived by ``with_parameters`` (derived problems share their plans)."""
        if problem is self.problem:
            return self

        def view():
            other = copy.copy(self)
            other.problem = self.adopt(problem)
            return self, other  # the plan is kept so that its id is not reused

        return problem.data_cache.get(("plan view", id(self)), view)[1]  # one view per plan and problem

    def with_verify(self, verify: bool) -> Plan:
        """This plan (sharing everything it built) with another default for ``run(verify=...)``."""
        other = copy.copy(self)
        other.options = dataclasses.replace(self.options, verify=verify)
        other.requested = dataclasses.replace(self.requested, verify=verify)
        return other

    # -- running ---------------------------------------------------------------------------------------
    def run(self, parameters=None, trajectory=None, initial_state=None, verify=None, progress=None) -> Result:
        """Solve for the given data, compiling nothing.

        Parameters
        ----------
        parameters : dict, optional
            Some parameter values; the rest as prepared.
        trajectory : Trajectory, optional
            Another prescribed motion of the same outputs.
        initial_state : tuple, optional
            ``(q0, v0)`` for non-flat problems; default: the consistent start from rest.
        verify : bool, optional
            Check the result independently; default: as prepared.
        progress : bool, optional
            Show a progress bar; default: on a terminal for long runs.

        Returns
        -------
        Result
            The states, velocities and inputs with their residuals and provenance.
        """
        return self.run_on(self.data_problem(parameters, trajectory), initial_state, verify, progress)

    def run_on(self, problem, initial_state=None, verify=None, progress=None) -> Result:
        """Solve ``problem`` (this plan's problem with other data: see :meth:`data_problem`)."""
        if zero_pattern(problem) != self.pattern or self._verdicts_differ(problem):
            return self._replanned(problem).run_on(problem, initial_state, verify, progress)
        start = time.perf_counter()
        problem, record = self._smoothness(problem)
        check_prescribed_conditions(problem)  # conditions that the outputs fix, on y~ before any work
        verify = self.options.verify if verify is None else verify
        result, terms = self._solve(problem, initial_state, progress, start, check=verify is True)
        result = dataclasses.replace(result, units=column_units(problem, result.columns))
        result.provenance["smoothness"] = record
        if self.note:
            result.provenance["plan"] = self.note
        return verified(problem, result, verify, terms)

    def compile_if_pays(self, runs: int, steps: int | None = None) -> str:
        """Compile to machine code before ``runs`` runs where that pays
        (:class:`~servocon.routes.compiled_bdf.CompiledPlan` with ``compiled="auto"``); the decision, "" where
        there is none to take (this route compiles nothing)."""
        return ""

    def run_many(self, parameter_sets=None, trajectories=None, summary: bool = True, verify=None) -> list:
        """Many runs of this plan, batched where their data allow.

        Parameters
        ----------
        parameter_sets : list of dict, optional
            Parameter values of each run.
        trajectories : list of Trajectory, optional
            The prescribed motion of each run; of the length of ``parameter_sets`` where both are given.
        summary : bool
            Return a :class:`~servocon.routes.summary.RunSummary` per run (a failed run is a summary with its
            error) rather than the Results (where a failure raises).
        verify : bool, optional
            Check each result independently; default: as prepared.

        Returns
        -------
        list
            One :class:`~servocon.routes.summary.RunSummary` or :class:`Result` per run, in order.
        """
        sets, maneuvers = pair_runs(parameter_sets, trajectories)
        out = []
        for parameters, trajectory in zip(sets, maneuvers, strict=True):
            start = time.perf_counter()
            if not summary:
                out.append(self.run(parameters, trajectory, verify=verify))
                continue
            try:
                result = self.run(parameters, trajectory, verify=verify)
            except ServoconError as error:
                out.append(RunSummary(dict(parameters or {}), error=f"{type(error).__name__}: {error}"))
                continue
            out.append(summarize(result, parameters, time.perf_counter() - start))
        return out

    @abstractmethod
    def _solve(self, problem, initial_state, progress, start: float, check: bool = False) -> tuple[Result, tuple]:
        """The Result for ``problem`` and the model's terms ``(M, k, g, B)`` along it; ``check``: the independent
        check follows, and the route may evaluate its row terms with its own (``stepping.finish``)."""

    # -- data -------------------------------------------------------------------------------------------
    def data_problem(self, parameters=None, trajectory=None):
        """This plan's problem with other parameter values and/or another trajectory, sharing its compiled
        functions and its analysis (nothing is derived again)."""
        problem = self.problem
        if parameters:
            if not isinstance(parameters, dict):
                raise OptionError(f"parameters must be a dict of parameter values, got {type(parameters).__name__}.")
            problem = problem.with_parameters(**parameters)
        if trajectory is not None:
            problem = problem.with_trajectory(trajectory)
        return self.adopt(problem)

    def adopt(self, problem):
        """``problem`` (this plan's, or one derived from it with other data) on this plan's analysis, where its
        parameters have the plan's structure (see :func:`zero_pattern`)."""
        if problem is not self.problem and problem._analysis is None and zero_pattern(problem) == self.pattern:
            problem._analysis = self.analysis
            problem.data_cache.get(ADOPTED, lambda: True)  # not its own: a new route is chosen on its own analysis
        return problem

    def _verdicts_differ(self, problem) -> bool:
        """Whether ``problem``'s own values give other verdicts than the route rests on (internal dynamics at the
        rests and along the motion, a control singularity on the way)."""
        return self.route_key is not None and route_key(problem, self.analysis, self.along) != self.route_key

    def _decide_verdicts(self, problems: list) -> None:
        """Decide :meth:`_verdicts_differ` for many runs' problems at once (those of this plan's structure), by
        the batched quick check of :func:`~servocon.analysis.along.decide_route_keys`; what it leaves open
        each run's own check decides."""
        if self.route_key is not None:
            same = [problem for problem in problems if zero_pattern(problem) == self.pattern]
            decide_route_keys(same, self.analysis, self.along)

    def _replanned(self, problem) -> Plan:
        """The plan of ``problem``, whose parameters change the structure: its own analysis and route (kept
        with the problem's plans), with a note in the provenance of its results."""
        if self.replan is None:
            raise OptionError("This plan cannot be prepared again for parameters of another structure.")
        plan = self.replan(problem, self.requested)
        changes = [
            f"{name} {'= 0' if now else '!= 0'}"
            for name, before, now in zip(self.parameter_names, self.pattern, plan.pattern, strict=True)
            if before != now
        ]
        if changes:
            plan.note = (
                f"prepared for these parameters: {', '.join(changes)} can change the structure (index "
                f"{self.analysis.index} there, {plan.analysis.index} here)"
            )
        else:
            plan.note = (
                f"prepared for these parameter values: their internal dynamics is {plan.route_key[0]} (the other "
                f"plan's values gave {self.route_key[0]})"
            )
        return plan

    def _smoothness(self, problem):
        """The problem on a trajectory of the smoothness the method needs (where it is "auto"), and why."""
        solved, record = smoothness.for_solve(
            problem, self.analysis, self.formulation, self.options.method, self.options.error_control.adaptive
        )
        check_smoothness(solved, self.analysis)
        return solved, record

    def time_span(self, problem) -> tuple[float, float]:
        """``(t0, t_end)`` of a run (``t_end``: the plan's, else the problem's default)."""
        t0, t_end, _ = time_grid(problem, self.options.t_end, self.options.dt, keep_history=False, fixed_steps=False)
        return t0, t_end

    def initial_state(self, problem, t0: float, initial_state):
        """The consistent state at ``t0``: from ``initial_state`` (``(q0, v0)``), else from rest.  Routes that
        step from the state alone (:attr:`rest_starts`) take a start from rest as the static equilibrium, by
        Newton from the run's own static equilibrium (:func:`~servocon.analysis.initial.rest_start`): a new parameter
        set then costs a few Newton iterations, not the search on the derivative array."""
        index = self.analysis.index
        if initial_state is not None:
            q, v = initial_state
            return consistent_initial_state(problem, t0, index, q, v)
        if self.rest_starts and at_rest(problem, t0, index):
            # From the run's own equilibrium (followed from the nominal configuration), never from another run's
            # start: the state, to its last bit, depends on this run's data only.
            guess = static_equilibrium(problem, problem.trajectory(t0))
            state = None if guess is None else rest_start(problem, t0, *guess)
            if state is not None:
                return state
        return problem.consistent_start(t0, index)

    def provenance(self, problem, method, t0: float, t_end: float, **details) -> dict:
        from servocon.results.postprocess import provenance

        details.setdefault("route", self.route)
        return provenance(problem, self.formulation, method, self.options.dt, t0, t_end, **details)


def zero_pattern(problem) -> tuple[bool, ...]:
    """Which of the problem's parameters are zero: the part of the parameter values that a plan's structure
    (the analysis it rests on) depends on."""
    return tuple(bool(v == 0.0) for v in problem.parameter_vector)


def pair_runs(parameter_sets, trajectories) -> tuple[list, list]:
    if parameter_sets is None and trajectories is None:
        raise OptionError("run_many needs parameter_sets, trajectories or both.")
    sets = list(parameter_sets) if parameter_sets is not None else None
    maneuvers = list(trajectories) if trajectories is not None else None
    if sets is not None and maneuvers is not None and len(sets) != len(maneuvers):
        raise OptionError(f"{len(sets)} parameter sets but {len(maneuvers)} trajectories: give as many of each.")
    count = len(sets if sets is not None else maneuvers)
    return sets or [None] * count, maneuvers or [None] * count


def output_grid(t0: float, t_end: float, dt: float) -> np.ndarray:
    """``t0 + i dt`` up to ``t_end``, and ``t_end`` itself when it is off that grid."""
    times = t0 + dt * np.arange(int(np.floor((t_end - t0) / dt + 1e-9)) + 1)
    return np.append(times, t_end) if t_end - times[-1] > 1e-9 * dt else times


def needed_rank(analysis, formulation: str) -> int:
    """The rank of Y the route's structure is built on: m for ODE (13), else the analysed p (index and
    internal dynamics change where rank Y drops below it)."""
    return analysis.solved_inputs if formulation == "ode" else analysis.solved_rank


def check_smoothness(problem, analysis) -> None:
    """The inputs depend on y~^(index - 1) (y~^(r) for flat problems): that many derivatives must be continuous."""
    value = problem.trajectory.smoothness
    if value is None:
        return
    required = analysis.index - 1
    if value < required:
        what = f"flat of order r = {required}" if analysis.flat else f"of index {analysis.index}"
        raise TrajectoryError(
            f"The trajectory of '{problem.name}' has {value} continuous derivatives, but the problem is {what}: "
            f"the inputs depend on y~^({required}), which would jump at the ends of the maneuver. Use a "
            f"trajectory with at least {required} continuous derivatives, e.g. RestToRest(..., "
            f"smoothness={required}) or smoothness='auto'."
        )


def riding(check: bool):
    """What :func:`~servocon.results.postprocess.motion_terms` takes as ``check`` to evaluate the independent
    check's row terms with a route's own (:mod:`servocon.verification.riding`) where the check follows, else
    None."""
    if not check:
        return None
    from servocon.verification.riding import riding_check

    return riding_check


def verified(problem, result: Result, verify: bool, terms) -> Result:
    """``result`` with its independent check (:mod:`servocon.verification.checks`), warning when it fails; ``terms``
    are ``(M, k, g, B)`` along the result, as the route evaluated them."""
    if verify is False:
        return result
    if verify is not True:
        raise OptionError(f"verify must be True or False, got {verify!r}.")
    from servocon.verification.checks import verify as check

    verification = check(problem, result, terms=terms)
    if not verification.ok:
        warnings.warn(
            f"The result of '{problem.name}' ({result.provenance.get('formulation')}, "
            f"{result.provenance.get('method')}, dt = {result.provenance.get('dt')}) failed its independent check: "
            f"{'; '.join(verification.reasons)}. {verification.advice}",
            VerificationWarning,
            stacklevel=_caller_level(),
        )
    return dataclasses.replace(result, verification=verification)


def _caller_level() -> int:
    """The stack level of the first frame outside servocon, for warnings that point at the user's line."""
    frame, level = sys._getframe(1), 1
    while frame is not None and "servocon" in frame.f_globals.get("__name__", ""):
        frame, level = frame.f_back, level + 1
    return level


def finite_or_raise(result: Result, terms=None) -> None:
    """Never hand out NaNs.  ``terms``: the :class:`~servocon.results.postprocess.ModelTerms` along the result,
    whose joined motion and contiguous inputs hold its numbers where they were evaluated at its own arrays (read
    along memory: ~10x faster than the Result's column views)."""
    from servocon.exceptions import ConvergenceError

    arrays = (result.q, result.v, result.solved_inputs)
    if terms is not None and terms.evaluated_at(result):
        arrays = (terms.motion[2], terms.inputs[1])
    if not all(np.all(np.isfinite(a)) for a in arrays):
        raise ConvergenceError("The solution contains non-finite values; reduce dt.")
