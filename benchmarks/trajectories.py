#!/usr/bin/env python
"""Cost per step of a Waypoints and an Expression path against RestToRest in the crane's machine-code loop.

    python benchmarks/trajectories.py [--repeats N] [--out benchmarks/results-trajectories.md]

The trajectory is an input of the compiled step: its template (RestToRest's Bernstein form, the waypoints'
interval lookup by ``casadi.low`` and Horner sums, the expression's symbolic derivatives) is part of the
step's graph.  For each path, all over the same 4.5 s with backward Euler on DAE (15) at
dt = 1 ms (4500 steps) and ``compiled="jit"``, one plan is prepared and warmed; then, in one process and
interleaved (so they share the machine's load), ``plan.run(verify=False)`` is timed N times.  The loop's
own seconds (servocon's compiled ``run_blocks``, clocked as in benchmarks/common.py) divided by the steps give
the microseconds per step; the row is the median and the minimum of the N runs, and the ratios are against
RestToRest in the same round (their median) and of the minima.  "Waypoints (2 points)" is RestToRest's own
move as a waypoint path: the same motion, only the template differs.  Target: at most 1.2 x RestToRest.
Writes the markdown table to ``--out`` atomically and prints it.

It is also section 6 of ``benchmarks/run.py`` (``measure(bench)`` and ``render(data, bench)``), so that
``results.md`` carries it; run alone, the same section is the whole of ``results-trajectories.md``.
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
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import LoopTimer  # noqa: E402

import servocon  # noqa: E402
from servocon.files.atomic import write_text_atomic  # noqa: E402

OPTIONS = {"formulation": "projection", "method": "euler", "dt": 1e-3, "compiled": "jit"}
T_END = 4.5
TARGET = 1.2  # a general path: at most this times RestToRest's cost per step
TITLE = "## 6. General paths: Waypoints and Expression against RestToRest, crane2d, machine code"
ROUNDS = 41  # interleaved rounds (each about 0.1 s)
QUICK_ROUNDS = 11  # with run.py --quick


def paths() -> dict:
    """The three paths of the load, each from (0, 4) to near (5, 1.5) within 3 s, then at rest."""
    return {
        "RestToRest": servocon.RestToRest([0.0, 4.0], [5.0, 1.5], duration=3.0),
        # The same motion as RestToRest's (two points at rest are that polynomial): only the template differs.
        "Waypoints (2 points, the same move)": servocon.Waypoints([0.0, 3.0], [[0.0, 4.0], [5.0, 1.5]]),
        "Waypoints (5 points)": servocon.Waypoints(
            [0.0, 0.8, 1.5, 2.2, 3.0], [[0.0, 4.0], [0.8, 3.5], [2.5, 2.8], [4.2, 1.8], [5.0, 1.5]]
        ),
        "Expression (sin^6)": servocon.Expression({"x": "5*sin(pi*t/6)**6", "z": "4 - 2.5*sin(pi*t/6)**6"}, t_end=3.0),
    }


def template_cost(path, repeats: int) -> float:
    """Best-of-``repeats`` µs per step of the path's template alone, mapped over a block of steps and compiled
    as the loop compiles it (the part of a step that differs between the paths)."""
    import casadi as ca

    from servocon.solvers.compiled import BLOCK
    from servocon.symbolic.jit import jit_options

    template = path.symbolic_template(2)
    times, data = ca.MX.sym("T", 1, BLOCK), ca.MX.sym("trajectory", path.data().size)
    values = template.map(BLOCK)(times, ca.repmat(data, 1, BLOCK))
    with tempfile.TemporaryDirectory() as scratch:
        function = ca.Function("template_block", [times, data], [ca.sum2(values)], jit_options(scratch))
        grid, numbers = np.linspace(0.0, path.t_end, BLOCK)[None, :], path.data()
        function(grid, numbers)
        best = np.inf
        for _ in range(repeats):
            start = time.perf_counter()
            for _ in range(20):
                function(grid, numbers)
            best = min(best, (time.perf_counter() - start) / 20 / BLOCK * 1e6)
        del function  # its compiled library lives in the scratch directory
    return best


def measure(bench) -> dict:
    """Section 6 of run.py: the rows, ``ROUNDS`` interleaved rounds (``QUICK_ROUNDS`` with --quick); a path
    over the target is reported, not flagged (as section 5's targets); a loop other than machine code is."""
    rounds = QUICK_ROUNDS if bench.quick else ROUNDS
    try:
        rows = measure_rows(rounds, bench.timer)
    except Exception as exc:  # the report says what failed, the run goes on
        bench.flags.append(f"section 6 (general paths) failed: {type(exc).__name__}: {exc}")
        return {"failed": f"{type(exc).__name__}: {exc}"}
    return {"rows": rows, "rounds": rounds}


def render(data, bench) -> list[str]:
    lines = ["", TITLE, ""]
    if "failed" in data:
        return lines + [f"Failed: {data['failed']} (flagged below)."]
    return lines + section_lines(data["rows"], data["rounds"])


def measure_rows(repeats: int, timer: LoopTimer) -> list[dict]:
    crane = servocon.load("crane2d")
    plans = {}
    for name, path in paths().items():
        plan = crane.with_trajectory(path, default_t_end=T_END).prepare(t_end=T_END, **OPTIONS)
        plan.run(verify=False)  # warm: compiled and started
        plans[name] = plan
    per_step = {name: [] for name in plans}
    ratios = {name: [] for name in plans}
    for _ in range(repeats):
        round_ = {}
        for name, plan in plans.items():
            timer.loop = 0.0
            result = plan.run(verify=False)
            if result.provenance.get("loop") != "machine code":
                raise RuntimeError(f"{name} ran the loop {result.provenance.get('loop')!r}, not machine code")
            round_[name] = timer.loop / (result.t.size - 1) * 1e6
            steps = result.t.size - 1
        for name, value in round_.items():
            per_step[name].append(value)
            ratios[name].append(value / round_["RestToRest"])
    return [
        {
            "path": name,
            "steps": steps,
            "us_per_step": statistics.median(per_step[name]),
            "spread": (min(per_step[name]), max(per_step[name])),
            "ratio": statistics.median(ratios[name]),
            "ratio_of_minima": min(per_step[name]) / min(per_step["RestToRest"]),
            "template": template_cost(path, 7),
        }
        for name, path in paths().items()
    ]


def table(rows: list[dict], repeats: int) -> str:
    """The standalone report: a title, the machine, and the section's lines."""
    lines = [
        "# Cost per step of general paths in the compiled loop",
        "",
        f"{datetime.date.today()}, {platform.processor() or platform.machine()}, Python {platform.python_version()}, "
        f"servocon {servocon.__version__}.",
        "",
    ]
    return "\n".join(lines + section_lines(rows, repeats)) + "\n"


def section_lines(rows: list[dict], repeats: int) -> list[str]:
    """The section's text and table (the same in results.md and in results-trajectories.md)."""
    met = max(min(r["ratio"], r["ratio_of_minima"]) for r in rows) <= TARGET
    lines = [
        f"crane2d, backward Euler on DAE (15), dt = 1 ms, {rows[0]['steps']} "
        f"steps, machine code; `plan.run(verify=False)` of a warmed plan, the loop's own time, medians of "
        f"{repeats} rounds, the paths interleaved in each round; the ratio is the median of each round's ratio "
        "to RestToRest.",
        "",
        "| path | µs/step (median) | min – max | / RestToRest (median of rounds) | / RestToRest (minima) "
        "| template alone [µs/step] |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        low, high = r["spread"]
        lines.append(
            f"| {r['path']} | {r['us_per_step']:.2f} | {low:.2f} – {high:.2f} | {r['ratio']:.2f} | "
            f"{r['ratio_of_minima']:.2f} | {r['template']:.3f} |"
        )
    lines += [
        "",
        f"Target: at most {TARGET:g} x RestToRest.  On a shared machine the minimum is the cost of the loop "
        "itself (the load only adds); the median of the rounds' ratios says how the paths compare under the "
        "same load.  *Template alone*: the path's template mapped over a block and compiled by itself, best of 7 "
        "(what the paths' steps differ by).",
        "",
        f"Target (every path within {TARGET:g} x RestToRest by the median of the rounds' ratios or by the "
        f"minima): {'met' if met else 'not met in this run'}.",
    ]
    return lines


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=ROUNDS)
    parser.add_argument("--out", default=str(Path(__file__).resolve().parent / "results-trajectories.md"))
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    with tempfile.TemporaryDirectory() as cache:
        os.environ["SERVOCON_CACHE"] = cache  # machine code compiled in this run, not found from earlier ones
        rows = measure_rows(args.repeats, LoopTimer())
    text = table(rows, args.repeats)
    write_text_atomic(Path(args.out), text)
    print(text)
    return 0 if max(min(r["ratio"], r["ratio_of_minima"]) for r in rows) <= TARGET else 1


if __name__ == "__main__":
    np.seterr(all="ignore")
    sys.exit(main())
