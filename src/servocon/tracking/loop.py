"""``servocon.track``: the servo-constraint solution as feedforward, a feedback controller on the measured
states, and the plant it acts on, simulated together (the paper's Figs. 2 and 3)."""

from __future__ import annotations

import dataclasses
import time
import warnings

import numpy as np

from servocon.checks import keyword_options
from servocon.exceptions import ConvergenceError, OptionError
from servocon.model.units import column_units
from servocon.results.postprocess import build_result, provenance
from servocon.results.progress import time_bar
from servocon.results.result import Result, SolverStats
from servocon.routes.base import output_grid
from servocon.routes.options import SolveOptions
from servocon.tracking import controllers
from servocon.tracking.design import check_admissible, choose_controller, design
from servocon.tracking.jet import OutputJet, jet_scales
from servocon.tracking.metrics import tracking_metrics
from servocon.tracking.options import check_track_options
from servocon.tracking.plant import Plant
from servocon.tracking.result import TrackingResult
from servocon.tracking.state_feedback import StateFeedback
from servocon.verification.plant import input_interpolant

# The closed loop has diverged when a state leaves this many times the feedforward's largest excursion.
DIVERGENCE_FACTOR = 1e3
# DAE (11) of this index (orthogonal realization) gives DAE (15) of index 1, where BDF4 keeps its order.
ORTHOGONAL_INDEX = 3


def _feedforward(problem, analysis, feedforward, dt: float, t_end: float | None, exact: bool) -> Result:
    """The servo-constraint solution the controllers start from: given, or solved here.  Where its inputs
    are what the plant gets (``exact``: the feedforward controller) a flat problem takes the flat
    parametrisation (exact up to its Newton tolerance) and one of orthogonal realization (DAE (15) of index
    1) BDF4; the feedback controllers take only its start and its magnitudes from it, and the problem's
    default (compiled) route."""
    if feedforward is not None:
        if not isinstance(feedforward, Result):
            raise OptionError(f"feedforward must be a servocon Result, got {type(feedforward).__name__}.")
        return feedforward
    if analysis.internal_dynamics == "unstable":  # the bounded, non-causal inverse over its extended interval
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return problem.solve(formulation="stable-inversion", dt=dt, progress=False)
    formulation = "flat" if analysis.flat and exact else None
    method = "bdf4" if exact and not analysis.flat and analysis.index <= ORTHOGONAL_INDEX else None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the analysis' warnings were decided on already
        return problem.solve(formulation=formulation, method=method, dt=dt, t_end=t_end, progress=False)


def _initial_jet(problem, analysis, level: int) -> np.ndarray:
    """``(z, Y)`` at the start of the maneuver: the consistent derivative-array point of the feedforward's
    start and the reference jet there."""
    t0 = problem.trajectory.t_start
    n = 2 * problem.n_coordinates + problem.n_inputs
    start = problem.consistent_start(t0, max(analysis.index, level))
    z = np.asarray(start.array_point)[: (level + 2) * n]
    Y = problem.trajectory.derivatives(np.array([t0]), level)[:, 0, :].reshape(-1)
    return np.concatenate([z, Y])


_CLASSES = {
    "feedforward": controllers.Feedforward,
    "computed-input": controllers.ComputedInput,
    "flat-feedback": controllers.FlatFeedback,
    "dae": controllers.DAEControl,
    "state-feedback": StateFeedback,
}


def _make_controller(name, problem, analysis, ff: Result, dynamics):
    if name == "feedforward":
        return controllers.Feedforward(problem, ff, dynamics, input_interpolant(ff))
    if name == "computed-input":
        return controllers.ComputedInput(problem, ff, dynamics)
    if name == "state-feedback":
        return StateFeedback(problem, ff, dynamics)
    rate = max(abs(p) for p in dynamics.poles)
    rate = max(rate, 2 * np.pi / (problem.trajectory.t_end - problem.trajectory.t_start))
    w0 = _initial_jet(problem, analysis, dynamics.order)
    jet = OutputJet(problem, dynamics.order, dynamics.gains, w0, jet_scales(problem, ff, dynamics.order, rate))
    if name == "flat-feedback":
        return controllers.FlatFeedback(problem, ff, dynamics, jet)
    return controllers.DAEControl(problem, ff, dynamics, jet, analysis)


def _run_sampled(plant, controller, times, bound, update):
    X = np.empty((times.size, plant.x0.size))
    U = np.empty((times.size, controller.m))
    x = plant.x0
    controller.start(times)
    for k, t in enumerate(times):
        X[k] = x
        if k == times.size - 1:
            U[k] = U[k - 1] if k else controller.input(t, plant.measure(x), 0.0)
            break
        h = times[k + 1] - t
        U[k] = controller.input(t, plant.measure(x), h)
        x = plant.sample_step(x, U[k], t, h)
        if (np.abs(x) > bound).any():
            raise ConvergenceError(
                f"The closed loop diverged at t = {times[k + 1]:.6g} s: a state left {DIVERGENCE_FACTOR:g} times the "
                "feedforward's largest excursion. Use slower poles, a higher rate or a smaller perturbation."
            )
        if update is not None and k % 50 == 0:
            update(times[k + 1])
    return X, U


@keyword_options
def track(
    problem,
    controller: str = "auto",
    plant: Plant | dict | None = None,
    poles=None,
    bandwidth: float | None = None,
    integral: bool = False,
    rate: float | None = None,
    feedforward: Result | None = None,
    dt: float = SolveOptions.dt,
    t_end: float | None = None,
    progress: bool | None = None,
) -> TrackingResult:
    """Simulate the closed loop: the plant under the controller, tracking the problem's ``y~(t)``.

    Parameters
    ----------
    problem:
        The servo-constraint problem: the controller's model and the prescribed outputs.
    controller:
        ``"feedforward"`` (``u = u~(t)``), ``"computed-input"`` (law (12) with (8), orthogonal realization),
        ``"dae"`` (Fig. 3: one DAE (15) step per sample from the measured state, any realization),
        ``"flat-feedback"`` (law (33), flat problems), ``"state-feedback"`` (``u~ + K (x~ - x)`` with ``K``
        placing ``2 f`` poles for the model linearised along the feedforward: any problem, unstable internal
        dynamics included, where the feedforward is the stable inverse), or ``"auto"`` (computed input where
        the realization is orthogonal, flat feedback where the problem is flat, state feedback where the
        internal dynamics is unstable, else the DAE controller).
    plant:
        A :class:`~servocon.tracking.Plant` (or a mapping of its fields): parameter values that differ from the
        model's, the initial offset, input disturbances, measurement noise, seed and integration tolerances.
        None: the model itself, started exactly on the feedforward.
    poles, bandwidth:
        The closed-loop error dynamics: its poles (as many as its order: 2 for computed input, r for flat
        feedback) or a bandwidth ``omega`` for a multiple pole at ``-omega`` [1/s].  Default: a bandwidth of
        ``4 pi / duration`` of the maneuver.
    integral:
        Integral action: the law adds ``a_I`` times the integral of the output error, one more pole; it
        removes the steady error that a wrong model parameter or a constant disturbance leaves.  The loop
        is then sampled.
    rate:
        Sample rate of the controller [Hz]: the input is computed from the measured state at each sample and
        held.  Default: continuous for the feedforward and computed-input laws (unless there is measurement
        noise), ``1 / dt`` for the flat and DAE controllers (they are discrete by construction).
    feedforward:
        The servo-constraint solution to start from (a Result); default: solved here with step ``dt``.
    dt:
        Step of the feedforward solve [s], and the output grid of a continuous loop.
    t_end:
        End of the run [s]; default: the problem's (after the maneuver, so the settling is seen).
    progress:
        A progress bar (default: on a terminal).

    Returns
    -------
    TrackingResult
        The plant's motion with :attr:`~TrackingResult.metrics`.

    Raises
    ------
    OptionError
        An option or a field of the plant of the wrong type or out of range (a bandwidth that is not positive,
        a pole that is not a finite number, an unknown state or input name, ...), before any work.
    RealizationError
        A controller the problem's structure does not admit (the message names one that it does).
    ConvergenceError
        The closed loop diverged, or the plant's integration failed.
    """
    start = time.perf_counter()
    check_track_options(controller, poles, bandwidth, integral, rate, feedforward, dt, t_end, progress)
    plant = Plant.coerce(plant)
    plant.check_for(problem)
    analysis = problem.analyze()
    name = choose_controller(analysis) if controller == "auto" else controller
    check_admissible(name, analysis)
    # The feedforward covers the maneuver whatever the run's end: the jet's scales are its magnitudes.
    ff_end = None if t_end is None else max(float(t_end), problem.trajectory.t_end)
    ff = _feedforward(problem, analysis, feedforward, dt, ff_end, exact=name == "feedforward")
    t0, t1 = ff.t[0], ff.t[-1] if t_end is None else float(t_end)
    if t1 > ff.t[-1] + 1e-12:
        raise OptionError(f"t_end = {t1:g} s is after the end of the given feedforward ({ff.t[-1]:g} s).")
    sampled = rate is not None or _CLASSES[name].sampled_only or plant.noise not in (0, 0.0, {}) or integral
    interval = (1.0 / rate if rate is not None else dt) if sampled else None
    dynamics = design(name, analysis, problem.trajectory, poles, bandwidth, interval, integral)
    law = _make_controller(name, problem, analysis, ff, dynamics)
    bound = plant.bind(problem, np.concatenate([ff.q[0], ff.v[0]]), t0, t1)
    scale = DIVERGENCE_FACTOR * max(float(np.max(np.abs(np.hstack([ff.q, ff.v])))), 1.0)
    bar, update = time_bar(progress, t0, t1, desc="servocon track")
    try:
        if sampled:
            times = output_grid(t0, t1, interval)
            X, U = _run_sampled(bound, law, times, scale, update)
        else:
            times = output_grid(t0, t1, dt)
            X = bound.run_continuous(lambda t, x: law.input(t, x, 0.0), times)
            U = np.array([law.input(t, x, 0.0) for t, x in zip(times, X, strict=True)])
    finally:
        if bar is not None:
            bar.close()
    reactions = bound.reactions(times, X, U, interval if sampled else 0.0)
    if reactions is not None:  # a constrained plant: the reactions it produced, not the controller's model's
        U = np.hstack([U[:, : bound.m], reactions])
    f = problem.n_coordinates
    stats = SolverStats(steps=int(times.size), wall_time=time.perf_counter() - start)
    loop = f"sampled at {1 / interval:.6g} Hz, input held" if sampled else "continuous"
    info = provenance(
        bound.problem, f"closed loop ({name})", None, interval or dt, t0, t1, route="track", loop=loop,
        error_dynamics=str(dynamics) if dynamics else "no feedback", plant=dataclasses.asdict(plant),
        feedforward=dict(ff.provenance),
    )  # fmt: skip
    base = build_result(bound.problem, times, X[:, :f], X[:, f:], U, stats, info)
    trajectory = problem.trajectory
    travel = np.abs(np.asarray(trajectory.derivatives(np.array([trajectory.t_end]), 0)[0, 0]) - base.y_ref[0])
    names = [*base.input_names, *base.reaction_names]  # a constrained plant's reactions get their peaks too
    metrics = tracking_metrics(
        times, base.y, base.y_ref, base.v, base.solved_inputs, base.output_names, names, trajectory.t_end, travel
    )
    fields = {f.name: getattr(base, f.name) for f in dataclasses.fields(Result)}
    fields["units"] = column_units(bound.problem, base.columns)
    u_feedforward = input_interpolant(ff)(times)[:, : len(base.input_names)]  # the actuators' (ff's lambda: its own)
    return TrackingResult(
        **fields, metrics=metrics, controller=name, u_feedforward=u_feedforward,
        disturbance=bound.disturbance(times), feedforward=ff,
    )  # fmt: skip
