"""The fastest maneuver within the actuator limits and the model's conditions: :func:`fastest`.

The problem's maneuver (a :class:`~servocon.model.trajectory.RestToRest` move, or a
:class:`~servocon.model.waypoints.Waypoints` path scaled in time) is run at durations ``tau`` of an interval.
A run is feasible when every actuator limit of the model and of the call (:mod:`servocon.model.limits`) holds and,
with ``conditions=True``, every condition the model declares (:mod:`servocon.model.conditions`, such as the
crane's cable tension > 0) is positive along the whole returned motion.

The search scans a coarse geometric grid of durations with one plan (compiled once), then refines every change
of feasibility between neighbouring grid points by Brent's method (scipy's ``brentq``, a bracketing method that
keeps bisection's guarantee) on the smallest normalised margin of the run, with verified runs.  Feasibility need
not be monotone in the duration (a shorter move can avoid a resonance that a longer one excites), so every
feasible interval the grid sees is reported; an interval narrower than the grid's spacing can be missed, which
a finer ``grid`` finds.

The coarse scan is one :meth:`~servocon.routes.base.Plan.run_many` call on the scaled maneuvers, unverified
(batched through the compiled loop where the plan has one); its :class:`~servocon.routes.summary.RunSummary` keeps
what the margins need (each input's range, each rate's and joint velocity's peak, each condition's minimum,
with their times).  The scan's durations are rounded onto the plan's step (``1.5 tau`` a whole number of steps)
so that every run ends on the plan's time grid.  The refinement runs each duration through the one prepared
plan (:meth:`~servocon.routes.base.Plan.run_on`), verified, and judges the Result's own records of the limits
and conditions.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import brentq

from servocon.checks import integer, real
from servocon.exceptions import OptionError, PhysicalValidityWarning, ServoconError, VerificationWarning
from servocon.model.limits import summary_limits, with_limits
from servocon.model.trajectory import RestToRest
from servocon.model.waypoints import Waypoints

GRID = 12  # durations of the coarse scan: spaced by (hi / lo)^(1/11), 1.32 for a factor 20
RTOL = 1e-3  # the relative width to which each change of feasibility is refined
MAX_RUNS = 40  # plan runs allowed in one search; the refinements stop there and report their brackets
MAX_GRID = 1000  # a scan of more durations is a sweep (servocon.sweep), not a search
FAILED = -1.0  # the margin of a run that raised (the normalised margins are clipped to [-1, 1])
SOLVE_FAILED = "solve failed"  # the limiting "quantity" where the runs failed (Fastest.note says why)


@dataclass
class Fastest:
    """What :func:`fastest` found.

    Attributes
    ----------
    duration : float or None
        The shortest feasible duration found (s), None where none is.
    limiting : str or None
        The quantity that binds there: an input (``"F"``), an input's rate (``"rate of F"``), a joint velocity
        (``"velocity of xT"``), or a condition of the model (``"cable tension"``); where nothing is feasible,
        the quantity that fails worst at the least infeasible duration.
    time : float or None
        When in the maneuver it binds (s).
    result : Result or None
        The verified Result at ``duration`` (where nothing is feasible: at the least infeasible duration).
    feasible : list of (float, float)
        Every feasible interval of durations found, in order.
    runs : int
        The plan runs the search made.
    evaluated : list of (float, dict, bool)
        Every run of the search in order of duration: ``(tau, {quantity: value}, feasible)`` with ``(min, max)``
        of each limited quantity over the run and the minimum of each condition (for plots).
    margins : dict
        ``{quantity: margin}`` at ``duration``, each normalised to its limit's range (negative: exceeded).
    note : str
        Where a run just below ``duration`` (or every run) failed rather than exceeded a limit: why (then
        ``limiting`` is ``"solve failed"``): the maneuver may be feasible there for a finer step.
    """

    duration: float | None
    limiting: str | None
    time: float | None
    result: object
    feasible: list = field(default_factory=list)
    runs: int = 0
    margins: dict = field(default_factory=dict)
    note: str = ""
    evaluated: list = field(default_factory=list)

    def plot(self, quantities=None, managed: bool = True):
        """Each limited quantity and each varying condition against the duration, the limits and the fastest
        duration marked (:func:`servocon.sweeps.fastest_plot.plot_fastest`); returns the figure."""
        from servocon.sweeps.fastest_plot import plot_fastest

        return plot_fastest(self, quantities, managed)

    def __repr__(self) -> str:
        intervals = ", ".join(f"[{a:.6g}, {b:.6g}]" for a, b in self.feasible) or "none"
        if self.duration is None:
            return (
                f"Fastest(nothing feasible; {self.limiting} fails worst at t = {_text(self.time)} s; {self.runs} runs)"
            )
        return (
            f"Fastest(duration={self.duration:.6g} s, limiting={self.limiting!r} at t = {_text(self.time)} s, "
            f"feasible {intervals}, {self.runs} runs)"
        )


def _text(value) -> str:
    return "?" if value is None else f"{value:.6g}"


@dataclass
class _Point:
    tau: float
    margins: dict  # quantity -> normalised margin, clipped to [-1, 1]
    times: dict  # quantity -> when its margin is smallest
    values: dict = field(default_factory=dict)  # quantity -> (min, max) over the run (a limit's), or the minimum
    result: object = None
    error: str | None = None
    verified: bool = False
    below: _Point | None = None  # the nearest infeasible duration found next to it (set by the refinement)

    @property
    def margin(self) -> float:
        return FAILED if self.error else min(self.margins.values(), default=1.0)

    @property
    def ok(self) -> bool:
        return self.error is None and self.margin >= 0

    @property
    def worst(self) -> str | None:
        if self.error:
            return SOLVE_FAILED
        return min(self.margins, key=self.margins.get) if self.margins else None


def scaled(trajectory, tau: float):
    """The trajectory's maneuver in ``tau`` seconds (same start time, end points and smoothness setting); of a
    constrained problem's the user's maneuver (its problem holds the constraints again)."""
    trajectory = getattr(trajectory, "prescribed", trajectory)  # servocon.model.held_constraints.HeldConstraints
    if isinstance(trajectory, RestToRest):
        smoothness = "auto" if trajectory.auto_smoothness else trajectory.smoothness
        return RestToRest(trajectory.start, trajectory.end, tau, trajectory.t_start, smoothness)
    if isinstance(trajectory, Waypoints):
        times = trajectory.times
        stretched = times[0] + (times - times[0]) * (tau / (times[-1] - times[0]))
        smoothness = "auto" if trajectory.auto_smoothness else trajectory.smoothness
        return Waypoints(stretched, trajectory.points, trajectory.stops, smoothness)
    raise OptionError(
        f"fastest scales a RestToRest move or a Waypoints path in time; the problem's trajectory is a "
        f"{type(trajectory).__name__}. Give the maneuver as RestToRest(start, end, duration) or Waypoints(...)."
    )


def _between(between, trajectory) -> tuple[float, float]:
    if between is None:  # a factor 20 around the problem's own duration
        duration = trajectory.t_end - trajectory.t_start
        return duration / 4, duration * 5
    if isinstance(between, str | bytes) or not hasattr(between, "__len__") or len(between) != 2:
        raise OptionError(f"between must be a pair (tau_lo, tau_hi) of durations in seconds, got {between!r}.")
    lo, hi = (real(name, v, positive=True) for name, v in zip(("tau_lo", "tau_hi"), between, strict=True))
    if not lo < hi:
        raise OptionError(f"between = ({lo:g}, {hi:g}): tau_lo must be shorter than tau_hi.")
    return lo, hi


def fastest(
    problem,
    limits=None,
    rate_limits=None,
    velocity_limits=None,
    conditions: bool = True,
    between=None,
    grid: int = GRID,
    rtol: float = RTOL,
    max_runs: int = MAX_RUNS,
    **solve_options,
) -> Fastest:
    """The shortest duration of the problem's maneuver within the actuator limits and the model's conditions.

    Parameters
    ----------
    problem : ServoConstraintProblem
        Its trajectory (a RestToRest move or a Waypoints path) is scaled in time; its model's own limits apply.
    limits, rate_limits, velocity_limits : dict, optional
        Limits besides the model's: ``{input: (lo, hi)}``, ``{input: r}`` (``|du/dt| <= r``), ``{coordinate:
        r}`` (``|q'| <= r``).
    conditions : bool
        Whether the model's conditions (``expression > 0``, e.g. the cable tension) must hold too.
    between : (float, float), optional
        The durations searched (s); default a quarter to five times the problem's own duration.
    grid : int
        Durations of the coarse scan (geometric), at least 3.
    rtol : float
        Relative width to which each change of feasibility is refined.
    max_runs : int
        The most plan runs the search may make.
    **solve_options
        Options of :meth:`~servocon.ServoConstraintProblem.prepare` (``method``, ``dt``, ``formulation``...);
        not ``t_end``, which follows each duration.

    Returns
    -------
    Fastest

    Raises
    ------
    OptionError
        A trajectory that cannot be scaled, nothing to limit, a bad ``between``, ``grid``, ``rtol`` or
        ``max_runs``, or ``t_end`` among the solve options.
    ModelError
        Limits for unknown inputs or coordinates, ``lo > hi``, non-finite values.
    """
    problem = with_limits(problem, limits, rate_limits, velocity_limits)
    model = problem.model
    if not (model.limits or model.rate_limits or model.velocity_limits or (conditions and model.conditions)):
        raise OptionError(
            f"Model '{model.name}' has no actuator limits and no conditions to hold: give limits={{input: (lo, "
            f"hi)}}, rate_limits or velocity_limits."
        )
    if "t_end" in solve_options:
        raise OptionError("fastest sets each run's t_end from its duration (half a maneuver of rest after it).")
    if not isinstance(conditions, bool):
        raise OptionError(f"conditions must be True or False, got {conditions!r}.")
    scaled(problem.trajectory, 1.0)  # refuses a trajectory it cannot scale, before any work
    lo, hi = _between(between, problem.trajectory)
    grid = integer("grid", grid, 3, MAX_GRID)
    rtol = real("rtol", rtol, positive=True)
    if not rtol < 0.5:
        raise OptionError(f"rtol = {rtol:g} is no refinement: give a relative width below 0.5, e.g. 1e-3.")
    max_runs = integer("max_runs", max_runs, grid, MAX_GRID * 100)
    search = _Search(problem.prepare(**solve_options), problem.trajectory, conditions, max_runs)
    points = search.scan(search.on_grid(np.geomspace(lo, hi, grid)))
    intervals = []
    for i, point in enumerate(points):
        if not point.ok or (i > 0 and points[i - 1].ok):
            continue
        start = point if i == 0 else search.refine(points[i - 1], point, rtol)
        j = i
        while j + 1 < len(points) and points[j + 1].ok:
            j += 1
        end = points[j] if j == len(points) - 1 else search.refine(points[j + 1], points[j], rtol)
        intervals.append((start, end, None if i == 0 else points[i - 1]))
    return search.answer(intervals, points)


class _Search:
    """The runs of one search: one plan, counted runs, each run's margins."""

    def __init__(self, plan, trajectory, conditions: bool, max_runs: int):
        self.plan, self.trajectory, self.conditions, self.max_runs = plan, trajectory, conditions, max_runs
        self.runs = 0
        self.scales: dict = {}
        self.points: list[_Point] = []  # every run that gave a result

    def on_grid(self, taus) -> list[float]:
        """``taus`` rounded so that each run (``1.5 tau``: the maneuver and half of it at rest) is a whole number
        of the plan's steps, within the search's interval, without repeats."""
        dt, lo, hi = self.plan.options.dt, taus[0], taus[-1]
        rounded = [min(max(round(1.5 * tau / dt) * dt / 1.5, lo), hi) for tau in taus]
        return sorted(set(rounded))

    def scan(self, taus) -> list[_Point]:
        """Unverified runs at the durations ``taus``, in one :meth:`~servocon.routes.base.Plan.run_many`."""
        self.runs += len(taus)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", PhysicalValidityWarning)  # judged here, from the summaries
            summaries = self.plan.run_many(trajectories=[scaled(self.trajectory, tau) for tau in taus], verify=False)
        points = []
        for tau, summary in zip(taus, summaries, strict=True):
            if summary.error:
                points.append(_Point(tau, {}, {}, error=summary.error))
                continue
            limits = summary_limits(self.plan.problem.model, summary)
            conditions = {name: {"minimum": v, "at": t} for name, (v, t) in summary.condition_minima.items()}
            points.append(self._point(tau, limits, conditions, None, verify=False))
        return points

    def run(self, tau: float, verify: bool) -> _Point:
        self.runs += 1
        with warnings.catch_warnings():
            # The limits and conditions are judged here from the result's records, not by their warnings.
            warnings.simplefilter("ignore", PhysicalValidityWarning)
            warnings.simplefilter("ignore", VerificationWarning)
            try:
                result = self.plan.run_on(self._problem(tau), verify=verify)
            except ServoconError as error:
                return _Point(tau, {}, {}, error=f"{type(error).__name__}: {error}")
        limits, conditions = result.provenance.get("limits", {}), result.provenance.get("conditions", {})
        point = self._point(tau, limits, conditions, result, verify)
        if verify and result.verification is not None and not result.verification.ok:
            point.error = f"the independent check failed at tau = {tau:.6g} s: {'; '.join(result.verification.reasons)}"
        return point

    def _point(self, tau: float, limits: dict, conditions: dict, result, verify: bool) -> _Point:
        """The point of a run from its records of the limits (as :func:`~servocon.model.limits.check_limits`'s)
        and of the conditions (``{name: {"minimum", "at"}}``)."""
        margins, times, values = {}, {}, {}
        for quantity, record in limits.items():
            width = record["hi"] - record["lo"] if record["kind"] == "input" else record["hi"]
            margins[quantity] = record["margin"] / max(width, abs(record["hi"]), abs(record["lo"]), 1e-300)
            times[quantity] = record["at"]
            # An input's range; a rate's or velocity's peak magnitude (what a run's summary keeps of it).
            span = (record["min"], record["max"])
            values[quantity] = span if record["kind"] == "input" else max(-span[0], span[1])
        if self.conditions:
            # A condition's margin relative to the largest magnitude of its minimum seen in the search (the
            # crane's tension: m_L g of slow moves); the scale shapes the refinement's steps, never a sign.
            for name, record in conditions.items():
                self.scales[name] = max(self.scales.get(name, 0.0), abs(record["minimum"]), 1e-300)
                margins[name] = record["minimum"] / self.scales[name]
                times[name], values[name] = record["at"], record["minimum"]
        margins = {k: float(np.clip(v, -1.0, 1.0)) if math.isfinite(v) else FAILED for k, v in margins.items()}
        point = _Point(tau, margins, times, values, result, verified=verify)
        self.points.append(point)
        return point

    def _problem(self, tau: float):
        """The plan's problem on the maneuver of duration ``tau``, run to half a maneuver of rest after it, that
        end rounded up onto the plan's time grid (a compiled loop runs whole steps only)."""
        trajectory = scaled(self.trajectory, tau)
        dt = self.plan.options.dt
        rest = math.ceil(1.5 * tau / dt - 1e-9) * dt
        problem = self.plan.problem.with_trajectory(trajectory, default_t_end=trajectory.t_start + rest)
        return self.plan.adopt(problem)

    def refine(self, bad: _Point, good: _Point, rtol: float) -> _Point:
        """The feasible point nearest the change of feasibility between ``bad`` and ``good``, found by brentq on
        the run's margin with verified runs, within ``rtol``; the bracket's feasible end where the runs run out.
        The infeasible point next to it is kept on the result as ``below``."""
        evaluated = {bad.tau: bad, good.tau: good}

        def margin(tau: float) -> float:
            if tau not in evaluated:
                if self.runs >= self.max_runs:
                    raise _OutOfRuns
                evaluated[tau] = self.run(tau, verify=True)
            return evaluated[tau].margin

        xtol = rtol * min(bad.tau, good.tau)
        try:
            brentq(margin, bad.tau, good.tau, xtol=xtol, rtol=max(rtol / 4, 4 * np.finfo(float).eps))
        except _OutOfRuns:
            pass
        # The change lies between the nearest evaluated infeasible and feasible durations.
        side = 1.0 if good.tau > bad.tau else -1.0
        feasible = [p for p in evaluated.values() if p.ok]
        best = min(feasible, key=lambda p: side * p.tau)
        beyond = [p for p in evaluated.values() if not p.ok and side * (best.tau - p.tau) > 0]
        nearest_bad = max(beyond, key=lambda p: side * p.tau)
        if not best.verified and self.runs < self.max_runs:
            best = self.run(best.tau, verify=True)  # the bracket's own end: verified before it is reported
        best.below = nearest_bad
        return best

    def answer(self, intervals, points) -> Fastest:
        found = self._answer(intervals, points)
        found.evaluated = [(p.tau, dict(p.values), p.ok) for p in sorted(self.points, key=lambda p: p.tau)]
        return found

    def _answer(self, intervals, points) -> Fastest:
        feasible = [(float(a.tau), float(b.tau)) for a, b, _ in intervals]
        if not intervals:
            least = max(points, key=lambda p: p.margin)
            if least.result is None and least.error is None and self.runs < self.max_runs:
                least = self.run(least.tau, verify=True)  # a scanned run keeps no Result: the one reported
            time = least.times.get(least.worst)
            return Fastest(None, least.worst, time, least.result, [], self.runs, least.margins, least.error or "")
        first = intervals[0][0]
        if not first.verified and self.runs < self.max_runs:
            first = self.run(first.tau, verify=True)
        below = first.below
        # The quantity that fails just below the duration binds (or the failure of that run); at the search's
        # lower end, the quantity nearest its limit.
        limiting = below.worst if below is not None else first.worst
        time = first.times.get(limiting)
        note = (below.error or "") if below is not None else ""
        if not first.ok:  # its verified run failed where the unverified one passed
            note = f"the verified run at the shortest feasible duration found failed: {first.error}"
        return Fastest(float(first.tau), limiting, time, first.result, feasible, self.runs, first.margins, note)


class _OutOfRuns(Exception):
    """The search's budget of runs is spent."""
