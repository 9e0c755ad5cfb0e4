"""Many runs of one compiled plan at once (:meth:`CompiledPlan.run_many`): the block of steps mapped over a
batch of data sets (CasADi ``map`` with threads), and compact summaries instead of full Results.

Each batch shares the plan's block and partition; what differs per run (parameter values, maneuver, scales,
start) are columns of the mapped block's inputs.  The starts from rest are found by one batched Newton on the
static equilibrium, from the prepared problem's start, as :meth:`Plan.initial_state` does for one run.  A run
that does not fit the batch (another trajectory kind or length, a start not at rest, a partition or static-LU
row order that does not serve its data, a failed step) is run on its own by :meth:`Plan.run`, which reports
its errors; a failed run is a summary with its error, never a lost batch.  A run whose own values give other
verdicts than the plan rests on (:meth:`Plan._verdicts_differ`: the internal dynamics at the rests, a control
singularity along the motion) is answered by the plan of those verdicts, as :meth:`Plan.run` answers it, or
refused there with the reason in its summary's ``error``.

Every batch is prepared (its starts, scales and history) before any marches: where ``compiled="auto"`` compiles
the job's block now (:meth:`~servocon.routes.compiled_bdf.CompiledPlan.compile_if_pays` with ``beside``), the
preparation runs beside the compile, and the batches march in its machine code.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from servocon.analysis.along import route_key
from servocon.analysis.initial import at_rest, rest_newton
from servocon.exceptions import ServoconError
from servocon.formulations.base import PARTITION_RTOL
from servocon.model.conditions import check_prescribed_conditions, compiled_conditions
from servocon.routes.base import pair_runs, zero_pattern
from servocon.routes.summary import RunningLargest, RunSummary, summarize
from servocon.solvers import compiled as blocks
from servocon.solvers import compiled_auto
from servocon.solvers.bdf import bdf_coefficients
from servocon.solvers.compiled_step import FRESH_AFTER_FAILURE
from servocon.solvers.static_lu import MAX_GROWTH, growth_factors

# Runs per mapped call: enough to share the call overhead and feed two threads, few enough that a batch's
# arrays stay in cache (crane: 32 x 11 x 512 states, 1.4 MB per block).
BATCH = 32
THREADS = 2
# The longest run of a batch over its shortest: the steps a batch spends on its finished runs are at most a
# quarter of its work (a fastest scan's durations differ by ~1.3 from one to the next).
LENGTH_SPREAD = 1.25


@dataclass
class _Run:
    index: int
    parameters: dict | None
    trajectory: object
    problem: object
    t0: float
    t_end: float
    steps: int
    started: float


def run_many_compiled(plan, parameter_sets, trajectories, verify) -> list:
    """Summaries of the runs of ``plan`` (a :class:`~servocon.routes.compiled_bdf.CompiledPlan`) on the data
    sets; see the module docstring."""
    verify = plan.options.verify if verify is None else verify
    sets, maneuvers = pair_runs(parameter_sets, trajectories)
    out: list = [None] * len(sets)
    nominal = plan._cached_setup(*_nominal(plan))
    alone, batchable, others = [], [], {}
    problems = [
        _data_problem(plan, parameters, trajectory) for parameters, trajectory in zip(sets, maneuvers, strict=True)
    ]
    plan._decide_verdicts([problem for problem in problems if not isinstance(problem, ServoconError)])
    for i, (parameters, trajectory) in enumerate(zip(sets, maneuvers, strict=True)):
        started = time.perf_counter()
        try:
            problem = problems[i]
            if isinstance(problem, ServoconError):
                raise problem
            pattern = zero_pattern(problem)
            if pattern != plan.pattern:  # another structure: the runs of its own plan, batched there
                others.setdefault(pattern, (problem, []))[1].append(i)
                continue
            if plan._verdicts_differ(problem):  # other verdicts (stability, a crossing): the plan of its own
                others.setdefault((pattern, route_key(problem, plan.analysis, plan.along)), (problem, []))[1].append(i)
                continue
            problem = problem._with_data(analysis=plan.analysis)  # the plan's structure: its analysis
            problem, _ = plan._smoothness(problem)
            check_prescribed_conditions(problem)
            t0, t_end = plan.time_span(problem)
        except ServoconError as error:
            out[i] = RunSummary(dict(parameters or {}), error=f"{type(error).__name__}: {error}")
            continue
        steps = int(round((t_end - t0) / plan.options.dt))
        run = _Run(i, parameters, trajectory, problem, t0, t_end, steps, started)
        fits = (
            nominal is not None
            and not verify
            and (nominal[0].carries_accelerations or compiled_conditions(plan.problem) is None)  # see _march
            and problem.trajectory.structure == plan.problem_trajectory_structure
            and abs(t0 + steps * plan.options.dt - t_end) <= 1e-9 * plan.options.dt
            and steps >= plan.depth
            and at_rest(problem, t0, plan.analysis.index)
        )
        (batchable if fits else alone).append(run)
    batches = _by_length(batchable)
    # Every batch's start, scales and history first: beside the compile where compiled="auto" compiles the job's
    # block now (compiled_auto.compile_beside), whose machine code then marches them all.  A batch in the
    # virtual machine meanwhile would buy little: a crane step takes ~10x as long there as in machine code.
    prepared = [_prepare_batch(plan, nominal, batch) for batch in batches]
    if nominal is not None:
        compiled_auto.wait_beside(nominal[1])
    for batch, ready in zip(batches, prepared, strict=True):
        nominal = plan.refreshed(nominal)  # machine code once a compile has finished
        alone += batch if ready is None else _run_batch(plan, nominal, batch, out, ready)
    for run in alone:
        out[run.index] = _run_alone(plan, run, verify)
    for problem, indices in others.values():
        try:
            other = plan._replanned(problem)
        except ServoconError as error:
            for i in indices:
                out[i] = RunSummary(dict(sets[i] or {}), error=f"{type(error).__name__}: {error}")
            continue
        summaries = other.run_many([sets[i] for i in indices], [maneuvers[i] for i in indices], True, verify)
        for i, summary in zip(indices, summaries, strict=True):
            out[i] = summary
    return out


def _data_problem(plan, parameters, trajectory):
    """The run's problem, or the error that refuses its data (reported in its summary)."""
    try:
        return plan.problem._with_data(parameters, trajectory)
    except ServoconError as error:
        return error


def _by_length(runs: list[_Run]) -> list[list[_Run]]:
    """The runs in batches of at most :data:`BATCH` of similar numbers of steps: a batch marches every run
    until its longest ends, so a batch's longest is at most :data:`LENGTH_SPREAD` times its shortest."""
    batches: list[list[_Run]] = []
    for run in sorted(runs, key=lambda r: r.steps):
        if not batches or len(batches[-1]) == BATCH or run.steps > LENGTH_SPREAD * batches[-1][0].steps:
            batches.append([])
        batches[-1].append(run)
    return batches


def _nominal(plan):
    solved, _ = plan._smoothness(plan.problem)
    return (solved, None, *plan.time_span(solved))


def _run_alone(plan, run: _Run, verify) -> RunSummary:
    run.started = time.perf_counter()
    try:
        result = plan.run(run.parameters, run.trajectory, verify=verify)
    except ServoconError as error:
        return RunSummary(dict(run.parameters or {}), error=f"{type(error).__name__}: {error}")
    return summarize(result, run.parameters, time.perf_counter() - run.started)


@dataclass
class _Batch:
    """What a batch's march starts from (:func:`_prepare_batch`): the runs' parameters ``P``, trajectory data,
    start times, history, block data (parameters and scales), numbers of steps, start records
    (:func:`_start_records`) and the seconds it took to find them."""

    P: np.ndarray
    trajectories: np.ndarray
    t0: np.ndarray
    history: np.ndarray
    data: np.ndarray
    steps: np.ndarray
    starts: tuple
    seconds: float


def _prescribed(plan, loop, trajectories, times):
    """``y~, y~', y~''`` of every run of a batch (its ``trajectories``' data), each at its own time."""
    exogenous = _mapped(plan, "exogenous", loop.exogenous, len(times))
    return np.array(exogenous(times[None, :], trajectories.T)).T


def _prepare_batch(plan, nominal, runs: list[_Run]) -> _Batch | None:
    """The starts from rest of ``runs``, their history and the block's data, or None where a start is not found
    or the plan's partition or static-LU row order does not serve a run (then each runs alone)."""
    started = time.perf_counter()
    form, loop, _, _, _, _, _ = nominal
    S, n, depth, dt, order = len(runs), form.system.n, plan.depth, plan.options.dt, plan.order
    f, m = form.f, form.m
    P = np.array([run.problem.parameter_vector for run in runs])
    trajectories = np.array([run.problem.trajectory.data() for run in runs])
    t0 = np.array([run.t0 for run in runs])
    start = _rest_starts(plan, runs, P, _prescribed(plan, loop, trajectories, t0)[:, :m])
    if start is None:
        return None
    Q0, U0 = start
    x0 = np.array([form.assemble(q, np.zeros(f), u, np.zeros(f)) for q, u in zip(Q0, U0, strict=True)])
    if not _partition_serves(plan, form, runs, Q0, P):
        return None
    w1 = _prescribed(plan, loop, trajectories, t0 + dt)
    alpha0 = float(bdf_coefficients(order)[0])
    _, step_jacobian = plan._step_equations(form)
    J = _mapped(plan, "jacobian", step_jacobian, S)(x0.T, np.full((1, S), alpha0 / dt), w1.T, P.T)
    J = np.array(J).reshape(n, S, n).transpose(1, 0, 2)  # (S, n, n)
    history = np.repeat(x0[:, None, :], depth, axis=1)  # at rest before t0
    rows, columns, scaled = blocks.batch_scales(J, history)
    if loop.pivots is not None and not np.all(growth_factors(scaled, loop.pivots) <= MAX_GROWTH):
        return None  # a row order that does not serve some run: each runs alone (and rebuilds if it must)
    data = np.concatenate([P, rows, columns], axis=1)
    steps = np.array([run.steps for run in runs])
    starts = _start_records(plan, form, x0, t0, P)
    return _Batch(P, trajectories, t0, history, data, steps, starts, time.perf_counter() - started)


def _run_batch(plan, nominal, runs: list[_Run], out: list, batch: _Batch | None = None) -> list[_Run]:
    """Run ``runs`` through the mapped block from ``batch`` (prepared now where None); returns the runs that must
    run alone."""
    batch = _prepare_batch(plan, nominal, runs) if batch is None else batch
    if batch is None:
        return runs
    started = time.perf_counter()
    form, loop, _, _, _, _, _ = nominal
    S, f, m, P, starts = len(runs), form.f, form.m, batch.P, batch.starts
    extremes, final, failed = _march(loop, batch, plan.options.dt, f, m)
    if failed is None:  # the block failed as a whole (a run's step did): each half again, the failing runs alone
        if S == 1:
            return runs
        return _run_batch(plan, nominal, runs[: S // 2], out) + _run_batch(plan, nominal, runs[S // 2 :], out)
    t_ends = np.array([run.t_end for run in runs])
    Phi = np.array(_mapped(plan, "outputs", _output_function(plan), S)(final[:, :f].T, P.T)).T
    reference = _prescribed(plan, loop, batch.trajectories, t_ends)[:, :m]
    errors = np.max(np.abs(Phi - reference), axis=1)
    model = plan.problem.model
    names, coordinates = model.input_names, model.coordinate_names
    conditions = [c.name for c in getattr(model, "conditions", ())] if starts[3] is not None else []
    rerun = []
    seconds = batch.seconds + time.perf_counter() - started
    for j, run in enumerate(runs):
        if failed[j]:
            rerun.append(run)  # the Python loop re-runs it and reports where and why
            continue
        lows, highs = extremes[0].named(names, j), extremes[1].named(names, j)
        ranges = {n: (-lows[n][0], lows[n][1], *highs[n]) for n in names}
        out[run.index] = RunSummary(
            parameters=dict(run.parameters or {}),
            peak_inputs={n: max(-low, high) for n, (low, _, high, _) in ranges.items()},
            input_ranges=ranges,
            peak_rates=extremes[2].named(names, j),
            peak_velocities=extremes[3].named(coordinates, j),
            condition_minima={n: (-v, t) for n, (v, t) in extremes[4].named(conditions, j).items()},
            final_error=float(errors[j]),
            verified=None,
            wall_time=seconds / S,  # the batch's time (its start and its march), shared
        )
    return rerun


def _march(loop, batch: _Batch, dt, f, m):
    """The mapped block from the batch's ``history`` (``S x depth x n``) over its ``steps`` steps of each run: the
    :class:`RunningLargest` of each run's ``-u``, ``u``, ``|du/dt|``, ``|q'|`` and ``-conditions`` (from its
    ``starts``, those at ``t0``: :func:`_start_records`), its state after its last step and whether a step failed or a
    validity condition (evaluated by the block) fails: such a run is re-run alone, which reports it as a single
    run would.  ``(None, None, None)`` where the block fails as a whole (CasADi reports one failure for all the
    runs it maps)."""
    history, t0, steps, data = batch.history, batch.t0, batch.steps, batch.data
    trajectories, starts = batch.trajectories, batch.starts
    S, depth, n = history.shape
    block = loop.mapped(S, THREADS)
    w0 = np.array(loop.exogenous.map(S)((t0 + dt)[None, :], trajectories.T)).T
    H = np.ascontiguousarray(history.reshape(S, depth * n).T)
    J = np.array(loop.jacobian.map(S)(H, w0.T, np.full((1, S), 1.0 / dt), data.T)).reshape(n, S, n).transpose(1, 0, 2)
    try:
        J_inv = np.linalg.inv(J)
    except np.linalg.LinAlgError:
        return None, None, None
    arguments = [
        np.asfortranarray(H),
        np.asfortranarray(np.tile(np.array([[0.0], [FRESH_AFTER_FAILURE]]), S)),
        np.asfortranarray(J_inv.transpose(1, 0, 2).reshape(n, S * n)),
        np.asfortranarray(np.abs(J).transpose(1, 0, 2).reshape(n, S * n)),
        np.zeros((1, blocks.BLOCK * S), order="F"),
        np.full((1, S), 1.0 / dt, order="F"),
        np.asfortranarray(data.T),
        np.asfortranarray(trajectories.T),
    ]
    outputs = [block.size_out(i) for i in range(block.n_out())]
    results = [np.zeros(shape, order="F") for shape in outputs]
    buffer, evaluate = block.buffer()
    for i, array in enumerate(arguments):
        buffer.set_arg(i, memoryview(array.reshape(-1, order="F")))
    for i, array in enumerate(results):
        buffer.set_res(i, memoryview(array.reshape(-1, order="F")))
    U0, V0, C0 = starts[1], starts[2], starts[3]
    extremes = [RunningLargest(-U0, t0), RunningLargest(U0, t0), RunningLargest(np.full_like(U0, -np.inf), t0)]
    extremes += [RunningLargest(np.abs(V0), t0), RunningLargest(np.zeros((0, S)) if C0 is None else -C0, t0)]
    previous = U0  # u at the step before each block's first (m, S)
    final = np.zeros((S, n))
    failed = np.zeros(S, dtype=bool)
    longest = int(steps.max())
    for first in range(0, longest, blocks.BLOCK):
        index = first + 1 + np.arange(blocks.BLOCK)  # step numbers of this block
        arguments[4][...] = (t0[:, None] + dt * index[None, :]).reshape(1, -1)
        evaluate()
        if buffer.ret() != 0:
            return None, None, None
        X = results[4].reshape(n, S, blocks.BLOCK)  # columns: run-major, then steps
        errors = results[5].reshape(S, blocks.BLOCK)
        used = index[None, :] <= steps[:, None]  # (S, BLOCK): the steps within each run
        failed |= np.any(used & ~(errors <= blocks.FAILURE_RESIDUAL), axis=1)
        U, times = X[2 * f : 2 * f + m], t0[:, None] + dt * index[None, :]  # (m, S, BLOCK), (S, BLOCK)
        rates = np.abs(np.diff(np.concatenate([previous[:, :, None], U], axis=2), axis=2)) / dt
        previous = U[:, :, -1].copy()  # U is a view of the block's output, which the next call overwrites
        whole = bool(used.all())  # every run goes on past this block: nothing to mask
        extremes[0].update(U, times, used, whole, sign=-1.0)
        extremes[1].update(U, times, used, whole)
        extremes[2].update(rates, times, used, whole)
        extremes[3].update(np.abs(X[f : 2 * f]), times, used, whole)
        last = steps - 1 - first
        ends = (last >= 0) & (last < blocks.BLOCK)
        final[ends] = X[:, ends, last[ends]].T
        values = results[7].reshape(-1, S, blocks.BLOCK)  # the validity conditions at each step
        failed |= np.any(used[None] & ~(values > 0), axis=(0, 2))  # NaN violates too
        if C0 is not None:
            extremes[4].update(values, times, used, whole, sign=-1.0)
        for carried, result in zip(arguments[:4], results[:4], strict=True):
            carried[...] = result
    return extremes, final, failed


def _start_records(plan, form, x0, t0, P):
    """``(x0, U0, V0, C0)`` of the batch's starts: the inputs and velocities (``m x S``, ``f x S``) and the values
    of the model's conditions (``k x S``, None where the block does not evaluate them) at ``t0``."""
    f, m = form.f, form.m
    function = compiled_conditions(plan.problem)
    conditions = None
    if function is not None and form.carries_accelerations:
        mapped = _mapped(plan, "conditions", function, len(t0))
        columns = x0.T
        conditions = np.array(
            mapped(columns[:f], columns[f : 2 * f], columns[2 * f : 2 * f + m], columns[2 * f + m : 3 * f + m], P.T)
        )
    return x0, x0[:, 2 * f : 2 * f + m].T, x0[:, f : 2 * f].T, conditions


def _rest_starts(plan, runs, P, y0):
    """``(Q0, U0)`` of the batch's starts from rest by batched Newton on the static equilibrium from the prepared
    problem's start (as :func:`~servocon.analysis.initial.rest_start`), or None where one does not converge."""
    residual, jacobian = plan.problem.compiled.static_equations
    S, f = len(runs), plan.problem.n_coordinates
    guess = plan.prepared.consistent_start(runs[0].t0, plan.analysis.index)
    z = np.tile(np.concatenate([guess.q, guess.u]), (S, 1))
    F_map, J_map = _mapped(plan, "static", residual, S), _mapped(plan, "static_jacobian", jacobian, S)
    k = z.shape[1]

    def evaluate(z):
        F = np.array(F_map(z.T, y0.T, P.T)).T
        return F, np.array(J_map(z.T, y0.T, P.T)).reshape(k, S, k).transpose(1, 0, 2)

    z = rest_newton(evaluate, z)
    return None if z is None else (z[:, :f], z[:, f:])


def _partition_serves(plan, form, runs, Q0, P) -> bool:
    """The prepared partition has ``det H_a != 0`` at every start (see
    :func:`~servocon.formulations.base.choose_partition`)."""
    if not form.actuated:
        return True
    outputs = _mapped(plan, "outputs_jacobian", plan.problem.compiled.outputs, len(runs))
    H = np.array(outputs(Q0.T, np.zeros_like(Q0).T, P.T)[1])
    m, f = form.m, form.f
    H = H.reshape(m, len(runs), f).transpose(1, 0, 2)
    s = np.linalg.svd(H, compute_uv=False)
    sa = np.linalg.svd(H[:, :, list(form.actuated)], compute_uv=False)
    return bool(np.all(sa[:, -1] > PARTITION_RTOL * s[:, 0]))


def _output_function(plan) -> ca.Function:
    compiled = plan.problem.compiled
    Phi, _, _ = compiled.outputs(compiled.q, ca.DM.zeros(compiled.q.numel()), compiled.p)
    return ca.Function("output", [compiled.q, compiled.p], [Phi])


def _mapped(plan, name: str, function: ca.Function, S: int):
    """``function.map(S)``, built once per plan and size."""
    return plan.functions.get(("mapped", name, S), lambda: function.map(S))


__all__ = ["run_many_compiled"]
