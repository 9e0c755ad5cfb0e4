"""What a sweep records at each point: the built-in metrics, the user's, and the columns they fill.

Built-in metrics (names for ``metrics=[...]``):

* ``realization``, ``p``, ``index``, ``internal_dynamics``: from the analysis of the point's problem
  (:func:`servocon.analysis.structure.analyze`), which depends on the parameters, so it is made per point (and
  kept per worker for points with the same data).
* ``Y_start``: ``det Y`` (``Y = H M^-1 B``, eq. 9; ``Y`` itself for one output) at rest at the start of the
  maneuver, where its sign decides the realization's side of a singular ``Y`` (the arm's eq. 24).
* ``peak``: the largest ``|u|`` of each input over the run, columns ``peak_<input>``.
* ``final_error``: ``max |y - y~|`` at the end of the run.
* ``residual``: the largest servo-constraint residual ``max |Phi(q) - y~|`` over the whole run (needs full
  Results: every point then runs alone).
* ``verified``: the independent check's verdict (only with ``verify=True``).
* ``limits_ok``: whether the run stays within the model's actuator limits (:mod:`servocon.model.limits`; needs
  full Results: every point then runs alone).

Every table also has ``ok`` (the point solved, and its metrics could be computed), ``error`` (why not, as
``ErrorType: message``; empty when ok) and ``solve_time`` (seconds).  A user metric is a function of the
:class:`~servocon.results.result.Result` returning a number (or a string, or a bool); its points then run alone
through ``plan.run`` (a Result each) instead of ``plan.run_many``'s summaries.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from servocon.exceptions import OptionError
from servocon.files.output_paths import CSV_FORBIDDEN

ANALYSIS_METRICS = ("realization", "p", "index", "internal_dynamics", "Y_start")
SOLVE_METRICS = ("peak", "final_error", "residual", "verified", "limits_ok")
DEFAULT_METRICS = ("realization", "p", "internal_dynamics", "peak", "final_error")
STATUS_COLUMNS = ("ok", "error", "solve_time")
INTEGER_COLUMNS = ("p", "index")
TEXT_COLUMNS = ("realization", "internal_dynamics", "error")


@dataclass(frozen=True)
class MetricSet:
    """The metrics of a sweep, checked: built-in names and ``(column, function)`` pairs of user metrics."""

    builtin: tuple[str, ...]
    user: tuple[tuple[str, Callable], ...]

    @property
    def needs_analysis(self) -> bool:
        return any(name in ANALYSIS_METRICS for name in self.builtin)

    @property
    def needs_results(self) -> bool:
        """Full Results (``plan.run`` per point) rather than ``plan.run_many`` summaries."""
        return bool(self.user) or "residual" in self.builtin or "limits_ok" in self.builtin


def metric_set(metrics, verify: bool) -> MetricSet:
    """Check ``metrics``: None (the defaults, and ``verified`` with ``verify``), or a list of built-in names,
    functions of the Result (the column is the function's ``__name__``) and dicts of names to functions."""
    if metrics is None:
        metrics = [*DEFAULT_METRICS, *(["verified"] if verify else [])]
    if isinstance(metrics, str | dict) or callable(metrics):
        metrics = [metrics]
    builtin, user = [], []
    for item in metrics:
        if isinstance(item, str):
            if item not in ANALYSIS_METRICS + SOLVE_METRICS:
                raise OptionError(
                    f"Unknown metric '{item}'. Built-in metrics: {', '.join(ANALYSIS_METRICS + SOLVE_METRICS)}; "
                    "or pass a function of the Result."
                )
            if item == "verified" and not verify:
                raise OptionError("The metric 'verified' needs verify=True (the check runs only when asked).")
            if item not in builtin:
                builtin.append(item)
        elif isinstance(item, dict):
            user += [(str(name), function) for name, function in item.items()]
        elif callable(item):
            user.append((getattr(item, "__name__", "metric"), item))
        else:
            raise OptionError(f"A metric is a built-in name or a function of the Result, got {item!r}.")
    for name, function in user:
        if not callable(function):
            raise OptionError(f"The metric '{name}' must be a function of the Result, got {function!r}.")
    return MetricSet(tuple(builtin), tuple(user))


def metric_columns(metrics: MetricSet, input_names, swept=()) -> list[str]:
    """The table's metric columns, in order (then the status columns).  A user metric whose name is empty or
    is another column's (two lambdas are both '<lambda>', a swept name, 'ok', 'point') is an OptionError: the
    table would hold one column twice and pandas would fail at the end of the sweep."""
    columns = []
    for name in metrics.builtin:
        columns += [f"peak_{u}" for u in input_names] if name == "peak" else [name]
    taken = ["point", *swept, *columns, *STATUS_COLUMNS]
    for name, _ in metrics.user:
        if not name.strip():
            raise OptionError("A metric's name is empty: pass {'name': function} to name its column.")
        if any(character in name for character in CSV_FORBIDDEN):
            raise OptionError(
                f"The metric name {name!r} has a comma, quote or line break, which a CSV header cannot hold: "
                "rename it, e.g. 'peak_tension'."
            )
        if name in taken:
            raise OptionError(
                f"Two columns of the sweep's table would be named '{name}': name each metric function once, "
                "e.g. metrics={'tension': lambda r: ..., 'energy': lambda r: ...}."
            )
        taken.append(name)
    columns += [name for name, _ in metrics.user]
    return [*columns, *STATUS_COLUMNS]


def analysis_values(metrics: MetricSet, problem, analysis) -> dict:
    """The analysis metrics of a point's problem from its analysis."""
    values = {}
    for name in metrics.builtin:
        if name in ("realization", "p", "index", "internal_dynamics"):
            values[name] = getattr(analysis, name)
        elif name == "Y_start":
            values[name] = start_decoupling(problem, analysis.index)
    return values


def start_decoupling(problem, index: int) -> float:
    """``det Y`` at rest at the start of the maneuver (the consistent start's configuration)."""
    import numpy as np

    t0 = float(problem.trajectory.t_start) if hasattr(problem.trajectory, "t_start") else 0.0
    q0 = problem.consistent_start(t0, index).q
    return float(np.linalg.det(problem.decoupling_matrix(q0)))


def summary_values(metrics: MetricSet, summary, input_names) -> dict:
    values = {}
    for name in metrics.builtin:
        if name == "peak":
            values.update({f"peak_{u}": summary.peak_inputs.get(u, float("nan")) for u in input_names})
        elif name == "final_error":
            values[name] = summary.final_error
        elif name == "verified":
            values[name] = summary.verified
    return values


def result_values(metrics: MetricSet, result) -> dict:
    """``residual`` and the user metrics of a Result; a failing user metric raises :class:`MetricError`."""
    values = {}
    if "residual" in metrics.builtin:
        values["residual"] = result.max_residuals()["position"]
    if "limits_ok" in metrics.builtin:
        values["limits_ok"] = result.limits_ok
    for name, function in metrics.user:
        try:
            values[name] = function(result)
        except Exception as error:  # the user's code: any error is this point's, never the sweep's
            raise MetricError(f"the metric '{name}' raised {type(error).__name__}: {error}") from error
    return values


class MetricError(Exception):
    """A user metric failed at a point (recorded in that row's ``error``)."""
