"""The case studies of the paper, each solved through the public API as the paper solved it.

Sect. 4.1 the arm (kappa = 1/3, d = 0 and 0.2 N m s/rad), Sect. 4.2 the crane (d_s = d_l = 0 and 50 N s/m),
Sect. 4.3 the two-mass system (d = 0 and 10 N s/m) and the three-mass chain of Sect. 5.  The paper's three
simulated cases run with their defaults, which are the paper's: DAE (15), backward Euler (scheme 19),
dt = 1 ms.  The chain of Sect. 5, which the paper does not simulate, runs with servocon's default for it (the
flat parametrisation, eq. 21).
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import servocon
from servocon.reproduce.paper import PAPER_DT


@dataclass(frozen=True)
class Case:
    """One run of a case study: a built-in model with parameters overridden."""

    key: str
    model: str
    parameters: dict[str, float]
    label: str  # the legend of its line in the figures
    section: str


CASES = (
    Case("arm", "arm", {}, "d = 0", "4.1"),
    Case("arm-damped", "arm", {"d": 0.2}, "d = 0.2 N m s/rad", "4.1"),
    Case("crane", "crane2d", {}, "d_s = d_l = 0", "4.2"),
    Case("crane-damped", "crane2d", {"ds": 50.0, "dl": 50.0}, "d_s = d_l = 50 N s/m", "4.2"),
    Case("two-mass", "two-mass", {}, "d = 0", "4.3"),
    Case("two-mass-damped", "two-mass", {"d": 10.0}, "d = 10 N s/m", "4.3"),
    Case("three-mass", "three-mass", {}, "d1 = d2 = 0", "5"),
)


@dataclass
class CaseRun:
    """A case study's problem, analysis and result, and what each took."""

    case: Case
    problem: Any
    analysis: Any
    result: Any
    seconds: dict[str, float] = field(default_factory=dict)  # "load", "analyze", "solve"
    warnings: list[str] = field(default_factory=list)

    @property
    def tau(self) -> float:
        """End of the maneuver [s]."""
        return self.problem.trajectory.t_end

    @cached_property
    def reference(self):
        """The closed form on the result's grid (:func:`servocon.reproduce.closed_forms.reference_for`), computed
        once: the comparisons, the figures and the report all read it."""
        from servocon.reproduce.closed_forms import reference_for

        return reference_for(self)


def run_case(case: Case, dt: float = PAPER_DT) -> CaseRun:
    """Load, analyze and solve one case study (``servocon.load(...).analyze()``, ``.solve(...)``).

    Warnings of the analysis and of the solve are collected into the run rather than printed: the report
    lists them beside the case.
    """
    seconds = {}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        start = time.perf_counter()
        problem = servocon.load(case.model, **case.parameters)
        seconds["load"] = time.perf_counter() - start
        start = time.perf_counter()
        analysis = problem.analyze()
        seconds["analyze"] = time.perf_counter() - start
        start = time.perf_counter()
        result = problem.solve(dt=dt, progress=False)
        seconds["solve"] = time.perf_counter() - start
    messages = list(dict.fromkeys(str(w.message) for w in caught))
    return CaseRun(case, problem, analysis, result, seconds, messages)


def run_cases(dt: float = PAPER_DT, on_done: Callable[[CaseRun], None] | None = None) -> dict[str, CaseRun]:
    """Every case of :data:`CASES`, by key; ``on_done(run)`` after each (the progress bar)."""
    runs = {}
    for case in CASES:
        runs[case.key] = run_case(case, dt)
        if on_done is not None:
            on_done(runs[case.key])
    return runs
