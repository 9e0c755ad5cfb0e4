#!/usr/bin/env python
"""Stable-inversion benchmark: what the arm's end point (kappa = 0.5, the paper's 180 deg in 6 s) costs, from a
fresh process (import, model, analysis, compilation of the residual and its Jacobians) and warm.

    python benchmarks/stable_inversion.py [--repeats N] [--out benchmarks/results-stable-inversion.md]

* Cold: a new Python process runs ``servocon.load("arm", kappa=0.5).solve(formulation="stable-inversion")``;
  the wall time of the whole process and of its steps (import, analysis, prepare, run) as it reports them.
* Warm: ``plan.run()`` of the prepared plan, best of N (the boundary value problem and its verification).
* The size of the problem: grid points, unknowns, Newton iterations, the horizons, the largest torque.

Writes the markdown atomically and prints it.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np

import servocon
from servocon.files.atomic import write_text_atomic

HERE = Path(__file__).resolve().parent
STEPS = (2e-3, 1e-3)
COLD = """
import json, time, warnings
start = time.perf_counter()
import servocon
warnings.simplefilter("ignore")
imported = time.perf_counter()
arm = servocon.load("arm", kappa=0.5)
arm.analysis()
analysed = time.perf_counter()
plan = arm.prepare(formulation="stable-inversion", dt={dt})
prepared = time.perf_counter()
result = plan.run()
ran = time.perf_counter()
print(json.dumps({{"import": imported - start, "analysis": analysed - imported, "prepare": prepared - analysed,
                  "run": ran - prepared, "total": ran - start}}))
"""


def cold(dt: float) -> dict:
    """The steps of a fresh process, and its wall time from the outside."""
    start = time.perf_counter()
    output = subprocess.run([sys.executable, "-c", COLD.format(dt=dt)], capture_output=True, text=True, check=True)
    steps = json.loads(output.stdout.strip().splitlines()[-1])
    steps["process"] = time.perf_counter() - start
    return steps


def warm(dt: float, repeats: int) -> dict:
    arm = servocon.load("arm", kappa=0.5)
    plan = arm.prepare(formulation="stable-inversion", dt=dt)
    result = plan.run()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        result = plan.run()
        times.append(time.perf_counter() - start)
    info = result.provenance
    return {
        "seconds": min(times),
        "points": result.t.size,
        "unknowns": result.t.size * (3 * 2 + 1),
        "newton": result.stats.newton_iterations,
        "pre": info["pre_actuation"],
        "post": info["post_actuation"],
        "peak": float(np.max(np.abs(result.u))),
        "verified": bool(result.verification.ok),
        "verification": result.verification.seconds,
    }


def render(rows: list, repeats: int) -> str:
    lines = [
        "# Stable-inversion benchmark",
        "",
        "Machine: see `benchmarks/results.md` (2 cores, shared). The arm, kappa = 0.5 (P at the end of link 2: "
        "unstable internal dynamics), the paper's maneuver (180 deg in 6 s), default tolerance 1e-8 "
        "(pre- and post-actuation 7.52 s each).",
        "",
        "| dt | points | unknowns | Newton | cold process | import | analysis | prepare | run (cold) | "
        f"warm run (best of {repeats}) | max abs T | verified |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for dt, c, w in rows:
        lines.append(
            f"| {dt * 1e3:g} ms | {w['points']} | {w['unknowns']} | {w['newton']} | {c['process']:.2f} s | "
            f"{c['import']:.2f} s | {c['analysis']:.2f} s | {c['prepare']:.2f} s | {c['run']:.2f} s | "
            f"{w['seconds']:.2f} s | {w['peak']:.3f} N m | {w['verified']} |"
        )
    lines += [
        "",
        "The run includes the static equilibria along the maneuver (Newton's first guess), the boundary rows, the "
        "sparse Newton iterations on all points (CasADi map of the trapezoidal residual and its Jacobian blocks, "
        "scipy's SuperLU), the Result and its independent verification.",
    ]
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default=str(HERE / "results-stable-inversion.md"))
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    rows = [(dt, cold(dt), warm(dt, args.repeats)) for dt in STEPS]
    text = render(rows, args.repeats)
    write_text_atomic(args.out, text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
