"""What a worker does with a chunk of points: its plan prepared once, then many runs through it.

A worker (a local process, a thread of any executor, a Dask worker) keeps the problem and plan of each job it
has seen in :data:`_PREPARED`: the first chunk of a sweep prepares the plan (from the disk cache of the
derivations and machine code, :mod:`servocon.symbolic.cache`), every later chunk only runs it.  A failed point is a
row with its error; only an interruption (``KeyboardInterrupt``) or a broken worker loses a chunk, which a
resumed sweep computes again.
"""

from __future__ import annotations

import hashlib
import pickle
import time
import warnings
from dataclasses import dataclass, field

from servocon.exceptions import ServoconError
from servocon.sweeps.metrics import MetricError, MetricSet, analysis_values, result_values, summary_values
from servocon.sweeps.points import point_data

_PREPARED: dict = {}  # job key -> (problem, plan, analyses by point data)


@dataclass(frozen=True)
class Job:
    """Everything a worker needs besides the points: how to get the problem, the plan's options, the swept
    names and the metrics.  ``source`` is a problem, a model name or file with parameter overrides
    ``(name, {parameter: value})``, or a function returning the problem (picklable for other processes)."""

    source: object
    options: dict
    names: tuple[str, ...]
    metrics: MetricSet
    verify: bool
    input_names: tuple[str, ...] = field(default=())

    @property
    def key(self) -> str:
        try:
            return hashlib.sha256(pickle.dumps((self.source, self.options))).hexdigest()
        except Exception:  # a problem object (not picklable): one key per object in this process
            return f"object-{id(self.source)}-{sorted(self.options.items())!r}"


def problem_of(source):
    """The problem a job's source names."""
    from servocon.problem.definition import ServoConstraintProblem

    if isinstance(source, ServoConstraintProblem):
        return source
    if isinstance(source, tuple):
        from servocon.models import load

        name, overrides = source
        return load(name, **overrides)
    return source()


def prepared(job: Job):
    """``(problem, plan, analyses)`` of the job in this worker, prepared on first use."""
    key = job.key
    if key not in _PREPARED:
        problem = problem_of(job.source)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the analysis warns once in the caller's process, not per worker
            plan = problem.prepare(**job.options, verify=job.verify)
        _PREPARED[key] = (problem, plan, {})
    return _PREPARED[key]


def evaluate_chunk(job: Job, chunk: list[tuple[int, list[float]]]) -> list[dict]:
    """The rows of the points ``chunk`` (``(point number, values)``): swept values, metrics, status."""
    problem, plan, analyses = prepared(job)
    rows, data = [], []
    for index, values in chunk:
        row = {"point": index, **dict(zip(job.names, values, strict=True))}
        try:
            parameters, trajectory = point_data(problem, list(job.names), values)
        except ServoconError as error:
            rows.append(_failed(row, error))
            data.append(None)
            continue
        rows.append(row)
        data.append((parameters, trajectory))
    if job.metrics.needs_analysis:
        for row, datum in zip(rows, data, strict=True):
            if datum is not None:
                _analyse(job, problem, analyses, row, datum)
    runnable = [(row, datum) for row, datum in zip(rows, data, strict=True) if datum is not None]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # validity warnings of single points: the table holds the numbers
        if job.metrics.needs_results:
            for row, (parameters, trajectory) in runnable:
                _run_alone(job, plan, row, parameters, trajectory)
        elif runnable:
            summaries = plan.run_many(
                [d[0] for _, d in runnable], [d[1] for _, d in runnable], summary=True, verify=job.verify
            )
            for (row, _), summary in zip(runnable, summaries, strict=True):
                _record_summary(job, row, summary)
    return rows


def _analyse(job: Job, problem, analyses: dict, row: dict, datum) -> None:
    parameters, trajectory = datum
    key = (tuple(sorted(parameters.items())), None if trajectory is None else tuple(trajectory.data()))
    if key not in analyses:
        try:
            point = problem.with_parameters(**parameters) if parameters else problem
            if trajectory is not None:
                point = point.with_trajectory(trajectory)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                analysis = point.analyze()
            analyses[key] = analysis_values(job.metrics, point, analysis)
        except ServoconError as error:
            analyses[key] = error
    found = analyses[key]
    if isinstance(found, ServoconError):
        _failed(row, found, "analysis: ")
    else:
        row.update(found)


def _run_alone(job: Job, plan, row: dict, parameters, trajectory) -> None:
    from servocon.routes.summary import summarize

    start = time.perf_counter()
    try:
        result = plan.run(parameters, trajectory, verify=job.verify)
        values = result_values(job.metrics, result)
    except (ServoconError, MetricError) as error:
        _failed(row, error)
        row["solve_time"] = time.perf_counter() - start
        return
    seconds = time.perf_counter() - start
    row.update(summary_values(job.metrics, summarize(result, parameters, seconds), job.input_names))
    row.update(values)
    row.setdefault("ok", True)
    row.setdefault("error", "")
    row["solve_time"] = seconds


def _record_summary(job: Job, row: dict, summary) -> None:
    row["solve_time"] = summary.wall_time
    if summary.error is not None:
        row["ok"], row["error"] = False, _joined(row.get("error", ""), summary.error)
        return
    row.update(summary_values(job.metrics, summary, job.input_names))
    row.setdefault("ok", True)
    row.setdefault("error", "")


def _failed(row: dict, error: Exception, prefix: str = "") -> dict:
    text = str(error) if isinstance(error, MetricError) else f"{type(error).__name__}: {error}"
    row["ok"], row["error"] = False, _joined(row.get("error", ""), prefix + text)
    return row


def _joined(before: str, text: str) -> str:
    return f"{before}; {text}" if before else text


def clear() -> None:
    """Forget every prepared plan of this process (for tests)."""
    _PREPARED.clear()
