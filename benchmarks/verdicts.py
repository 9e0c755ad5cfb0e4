#!/usr/bin/env python
"""Cost of checking a run's own verdicts (servocon.analysis.along.route_key) in ``plan.run(parameters=...)``.

    python benchmarks/verdicts.py [--repeats N] [--out benchmarks/results-verdicts.md]

A plan shares its route between parameter values only where each run's values give the verdicts the route
rests on (internal dynamics at the rests, no control singularity along the motion).  For each model, in the
same process and interleaved (so that the three share the machine's load): ``plan.run(parameters={...},
verify=False)`` with a new value each call

* *no check*: the check switched off by this benchmark (the baseline: what a run cost before it existed),
* *quick check*: as servocon runs it, from the prepared values' samples (one batched Newton, Y in one call,
  the zero dynamics at the two rests),
* *full examination*: the check as the continuation from the nominal configuration (the quick path switched
  off by this benchmark),

each the median of N calls.  Target: the quick check within 1.2 x the baseline.  Writes the markdown table to
``--out`` atomically and prints it.
"""

from __future__ import annotations

import argparse
import datetime
import itertools
import os
import platform
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path

import servocon
import servocon.analysis.along as along
from servocon.files.atomic import write_text_atomic
from servocon.routes.base import Plan

# (model, parameter, prepared value, spread of the values run): the crane's load, the cart-pendulum's and the
# arm's output offsets (on the marginal side of their change of stability).
CASES = [("crane2d", "mL", 100.0, 20.0), ("cart-pendulum", "a", 0.5, 0.05), ("arm", "kappa", 0.3, 0.02)]
OPTIONS = {"formulation": "projection", "method": "euler", "dt": 1e-3, "compiled": "jit"}
TARGET = 1.2  # the quick check: at most this times a run without the check
MODES = ("no check", "quick check", "full examination")


class _Switch:
    """The check as each mode runs it (patched here, never a flag of the library)."""

    def __init__(self):
        self.verdicts_differ = Plan._verdicts_differ
        self.quick = along.quick_route_key

    def set(self, mode: str) -> None:
        Plan._verdicts_differ = (lambda self, problem: False) if mode == "no check" else self.verdicts_differ
        along.quick_route_key = (lambda *args: None) if mode == "full examination" else self.quick


def measure(model: str, name: str, prepared: float, spread: float, repeats: int, switch: _Switch) -> dict:
    problem = servocon.load(model, **{name: prepared})
    plan = problem.prepare(**OPTIONS)
    plan.run(verify=False)  # warm: compiled, started
    values = (prepared + spread * (k % 7 + 1) / 7 for k in itertools.count())  # a new value (a new problem) each call
    times = {mode: [] for mode in MODES}
    for _ in range(repeats + 1):  # the first round warms each mode's functions (mapped evaluators)
        for mode in MODES:
            switch.set(mode)
            start = time.perf_counter()
            plan.run(parameters={name: next(values)}, verify=False)
            times[mode].append(time.perf_counter() - start)
    switch.set("quick check")
    row = {mode: statistics.median(times[mode][1:]) for mode in MODES}
    return {"model": model, "parameter": name, "route": plan.route, **row}


def table(rows: list[dict], repeats: int) -> str:
    lines = [
        "# Cost of checking each run's own verdicts",
        "",
        f"{datetime.date.today()}, {platform.processor() or platform.machine()}, Python {platform.python_version()}, "
        f"servocon {servocon.__version__}; `plan.run(parameters=..., verify=False)` with a new value each call, "
        f"medians of {repeats} calls per mode, the modes interleaved in one process; backward Euler on DAE (15), "
        "dt = 1 ms, machine code.",
        "",
        "| model | parameter | route | no check [ms] | quick check [ms] | full examination [ms] | quick / none "
        "| full / none |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        none = r["no check"]
        lines.append(
            f"| {r['model']} | {r['parameter']} | {r['route']} | {none * 1e3:.1f} | {r['quick check'] * 1e3:.1f} | "
            f"{r['full examination'] * 1e3:.1f} | {r['quick check'] / none:.2f} | {r['full examination'] / none:.2f} |"
        )
    lines += ["", f"Target: the quick check within {TARGET:g} x a run without it."]
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--out", default=str(Path(__file__).resolve().parent / "results-verdicts.md"))
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    switch = _Switch()
    with tempfile.TemporaryDirectory() as cache:
        os.environ["SERVOCON_CACHE"] = cache  # machine code compiled in this run, not found from earlier ones
        rows = [measure(*case, args.repeats, switch) for case in CASES]
    text = table(rows, args.repeats)
    write_text_atomic(Path(args.out), text)
    print(text)
    worst = max(r["quick check"] / r["no check"] for r in rows)
    return 0 if worst <= TARGET else 1


if __name__ == "__main__":
    sys.exit(main())
