"""``servocon.sweep``: many servo-constraint problems of one structure, solved through one plan per worker."""

from __future__ import annotations

import numpy as np

from servocon.checks import flag
from servocon.exceptions import OptionError
from servocon.results.progress import progress_bar
from servocon.routes.options import SolveOptions
from servocon.sweeps import executors, table, worker
from servocon.sweeps.metrics import metric_columns, metric_set
from servocon.sweeps.points import check_names, check_size, grid_points, sample_points

# Points per task: enough that a task is many runs through plan.run_many (batches of 32 there) and that the
# per-task overhead of a Dask scheduler is small against its work; few enough that a sweep
# of some hundred points still feeds two workers and that an interrupted task loses little.
CHUNK = 128


def sweep(
    problem,
    grid: dict | None = None,
    samples: dict | None = None,
    count: int | None = None,
    seed: int = 0,
    design: str = "lhs",
    metrics=None,
    executor=None,
    workers: int | None = None,
    chunk_size: int = CHUNK,
    out=None,
    progress: bool | None = None,
    verify: bool = False,
    duplicates: bool = False,
    **prepare_options,
):
    """Solve ``problem`` at every point of a grid or of seeded samples; one row per point.

    Parameters
    ----------
    problem : ServoConstraintProblem, str, tuple or callable
        The problem; a built-in model's name or a model file (``"crane2d"``), ``(name, {parameter: value})``,
        or a module-level function returning the problem.  Other processes need one of the last three
        where they are not forked from this one (Dask, spawned processes).
    grid : dict, optional
        Names and their values, ``{"kappa": [1/3, 0.5], "s2": np.linspace(0.1, 0.9, 9)}``: every
        combination (the first name varies slowest).  A name is a model parameter, ``tau`` (the duration of
        the rest-to-rest maneuver), ``start_<output>`` or ``end_<output>``; on a Waypoints path ``t@<i>`` (the
        time of waypoint ``i``) or ``<output>@<i>`` (its coordinate, e.g. ``z@2``).
    samples, count, seed, design : optional
        Instead of a grid: ``count`` points in the box ``samples`` (names to ``(low, high)``), a Latin
        hypercube (``design="lhs"``) or uniform draws (``"random"``), reproducible from ``seed``.
    metrics : list, optional
        Built-in metric names (:mod:`servocon.sweeps.metrics`) and functions of the Result; default:
        realization, p, internal_dynamics, peak, final_error (and verified with ``verify``).
    executor : None, "processes", "serial", concurrent.futures.Executor, dask.distributed.Client or str
        Where the chunks run: local processes (default, ``workers`` of them, default one per core), this
        process, the given executor, or a Dask cluster (a Client or a scheduler address).
    chunk_size : int
        Points per task (every task is one ``plan.run_many`` of that many points).
    out : path, optional
        The table's file (.parquet or .csv), rewritten atomically as chunks finish; when it exists, the sweep
        resumes from it and computes only its missing points.
    progress : bool, optional
        A progress bar over the points (default: on a terminal).
    verify : bool
        Check every run independently (slower: each point then builds its Result).
    duplicates : bool
        Allow a value to appear more than once among one name's grid values (refused by default: a repeat
        solves the same points again).
    **prepare_options
        Options of ``problem.prepare`` (formulation, method, dt, t_end, compiled, ...).  Where ``tau`` is
        swept and ``t_end`` not given, every point runs to the longest point's default end (its maneuver's
        end plus half its duration), so that every run stays on the batched machine-code route.

    Raises
    ------
    OptionError
        A grid value that is not a real finite number (or repeated, without ``duplicates``), an unknown name or
        metric, an executor that is neither of the above, or a scheduler address where no Dask scheduler
        answers; all before any point is solved.
    ResourceLimitError
        More than :data:`~servocon.sweeps.points.MAX_POINTS` points, or a table that would need more than
        :data:`~servocon.sweeps.points.MAX_TABLE_BYTES`; refused before anything is allocated.

    Returns
    -------
    pandas.DataFrame
        Columns: the swept names, the metrics, ``ok``, ``error``, ``solve_time``; one row per point, in point
        order (index ``point``).  ``attrs["computed"]``: the points computed by this call (the others were
        read from ``out``).
    """
    names, values = _points(grid, samples, count, seed, design, duplicates)
    check_chunk(chunk_size)
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise OptionError(f"workers must be a positive number of processes, got {workers!r}.")
    table.check_format(out)
    chosen = metric_set(metrics, flag("verify", verify))
    executors.check_executor(executor)  # a scheduler address must answer as one, before any work
    source = _source(problem)
    base = worker.problem_of(source)
    check_names(base, names)
    columns = metric_columns(chosen, base.model.input_names, names)
    check_size(len(values), len(names), len(columns))
    prepare_options = _common_end(base, names, values, dict(prepare_options))
    job = worker.Job(source, prepare_options, tuple(names), chosen, bool(verify), tuple(base.model.input_names))
    plan = worker.prepared(job)[1]  # the options checked here, once; forked workers inherit the plan
    rows = table.read_done(out, names, values)
    done = {int(row["point"]) for row in rows}
    todo = [(i, [float(v) for v in values[i]]) for i in range(len(values)) if i not in done]
    # One decision for the whole sweep, before any chunk: where the points' predicted virtual-machine time exceeds
    # the compile's, machine code is built now, on disk for every worker (Dask's included) and in this process's
    # plan for the forked ones; a chunk's own run_many would weigh only its own points.
    decision = plan.compile_if_pays(len(todo)) if todo else ""
    chunks = [todo[k : k + chunk_size] for k in range(0, len(todo), chunk_size)]
    writer = table.PartialWriter(out, names, columns)
    bar = progress_bar(progress, len(values), initial=len(done), unit="point", desc="servocon sweep")
    try:
        for finished in executors.run_chunks(job, chunks, executor, workers):
            rows += finished
            writer.maybe_write(rows)
            if bar is not None:
                bar.update(len(finished))
    finally:
        if bar is not None:
            bar.close()
        if chunks and rows:
            result = writer.write(rows)  # the partial table of whatever finished, on any way out (none: no file)
    if not (chunks and rows):
        result = table.frame(rows, names, columns)
    result = result.set_index("point")
    result.attrs["computed"] = len(todo)
    result.attrs["compile"] = decision  # what compiled="auto" chose for the sweep ("" where nothing to choose)
    return result


def _common_end(problem, names: list[str], values, options: dict) -> dict:
    """Where ``tau`` is swept and no ``t_end`` given: one end for every point, the longest point's default
    (the maneuver's end plus half its duration) rounded up to the step.  Each point's own default would end
    most runs off the step grid, which the machine-code route of ``run_many`` does not batch (such a run goes
    through the Python loop, ~100 times slower); after its maneuver a point only rests a little longer."""
    if options.get("t_end") is not None:
        return options
    last = _last_waypoint_time(problem, names)
    if last is not None:
        # A path whose last waypoint moves ends where the latest point's does, plus the problem's rest after it.
        times = values[:, names.index(last)]
        times = times[np.isfinite(times)]
        if times.size:
            dt = float(options.get("dt", SolveOptions.dt))
            after = float(problem.default_t_end) - float(problem.trajectory.t_end)
            options["t_end"] = dt * np.ceil((float(times.max()) + max(after, 0.0)) / dt - 1e-9)
        return options
    if "tau" not in names:
        return options
    durations = values[:, names.index("tau")]
    durations = durations[np.isfinite(durations) & (durations > 0)]
    if durations.size == 0:
        return options
    dt = float(options.get("dt", SolveOptions.dt))
    t0 = float(problem.trajectory.t_start)
    options["t_end"] = t0 + dt * np.ceil(1.5 * float(durations.max()) / dt - 1e-9)
    return options


def _last_waypoint_time(problem, names: list[str]) -> str | None:
    """The swept name of a Waypoints path's last time (``t@<n-1>``), if it is swept."""
    times = getattr(problem.trajectory, "times", None)
    name = None if times is None else f"t@{len(times) - 1}"
    return name if name in names else None


def check_chunk(chunk_size) -> None:
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1:
        raise OptionError(f"chunk_size must be a positive number of points, got {chunk_size!r}.")


def _points(grid, samples, count, seed, design, duplicates):
    if (grid is None) == (samples is None):
        raise OptionError("Give either grid={name: values} or samples={name: (low, high)} with count=N.")
    if grid is not None:
        if count is not None:
            raise OptionError("count goes with samples=..., not with grid=... (a grid has all its points).")
        return grid_points(grid, duplicates=flag("duplicates", duplicates))
    if count is None:
        raise OptionError("samples=... needs count=N, the number of points to draw.")
    return sample_points(samples, count, seed, design)


def _source(problem):
    """What workers build the problem from: the problem, ``(name, overrides)`` or a function."""
    from servocon.problem.definition import ServoConstraintProblem

    if isinstance(problem, ServoConstraintProblem) or callable(problem):
        return problem
    if isinstance(problem, str) or hasattr(problem, "__fspath__"):
        return (str(problem), {})
    if isinstance(problem, tuple) and len(problem) == 2 and isinstance(problem[1], dict):
        return (str(problem[0]), dict(problem[1]))
    raise OptionError(
        f"problem must be a ServoConstraintProblem, a model name or file, (name, parameters) or a function "
        f"returning the problem; got {type(problem).__name__}."
    )
