#!/usr/bin/env python
"""Cost of the independent check of a Result (servocon.verification.checks) relative to the warm solve it checks.

    python benchmarks/verification.py [--repeats N] [--out benchmarks/verification.md]

The paper's models with backward Euler on DAE (15), dt = 1 ms, over the default run (the maneuver and half
its length after it).  For each model, in the same process: the warm solve without the check
(``verify=False``) with the default loop (``compiled=None``) and with machine code (``compiled="jit"``), and
the check alone (``verify(problem, result)``), each the median of N repeats.  Writes the markdown table to
``--out`` and prints it.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import statistics
import sys
import tempfile
import time
import warnings

import servocon
from servocon.verification.checks import verify

MODELS = ["arm", "crane2d", "two-mass"]
TARGET = 0.20  # the check may cost at most this fraction of a warm solve


def _median_seconds(function, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def measure(name: str, repeats: int) -> dict:
    problem = servocon.load(name)
    rows = {"model": name}
    for label, compiled in (("default loop", None), ("machine code", "jit")):
        result = problem.solve(compiled=compiled, verify=False)  # warm-up: builds, compiles, caches
        verify(problem, result)
        solve_time = _median_seconds(lambda c=compiled: problem.solve(compiled=c, verify=False), repeats)
        rows[label] = solve_time
    rows["verification"] = _median_seconds(lambda: verify(problem, result), repeats)
    check = verify(problem, result)
    rows["steps"] = result.stats.steps
    rows["simulated"] = check.simulation_error is not None
    rows["ok"] = check.ok
    return rows


def table(rows: list[dict], repeats: int) -> str:
    lines = [
        "# Cost of the verification",
        "",
        f"{datetime.date.today()}, {platform.processor() or platform.machine()}, Python {platform.python_version()}, "
        f"servocon {servocon.__version__}; medians of {repeats} repeats in one process; backward Euler on DAE (15), "
        "dt = 1 ms, default run.  The check: equations of motion with finite-difference derivatives, tracking, "
        "and the compiled RK4 simulation of the plant over the whole returned interval.",
        "",
        "| model | steps | warm solve, default loop [ms] | warm solve, machine code [ms] | verification [ms] "
        "| / default | / machine code | simulated | ok |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        v = r["verification"]
        lines.append(
            f"| {r['model']} | {r['steps']} | {r['default loop'] * 1e3:.1f} | {r['machine code'] * 1e3:.1f} | "
            f"{v * 1e3:.1f} | {v / r['default loop']:.0%} | {v / r['machine code']:.0%} | "
            f"{'yes' if r['simulated'] else 'no'} | {'yes' if r['ok'] else 'NO'} |"
        )
    lines += ["", f"Target: at most {TARGET:.0%} of a warm solve."]
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "verification.md"))
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    with tempfile.TemporaryDirectory() as cache:
        os.environ["SERVOCON_CACHE"] = cache  # machine code compiled in this run, not found from earlier ones
        rows = [measure(name, args.repeats) for name in MODELS]
    text = table(rows, args.repeats)
    temporary = args.out + ".tmp"
    with open(temporary, "w") as handle:
        handle.write(text)
    os.replace(temporary, args.out)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
