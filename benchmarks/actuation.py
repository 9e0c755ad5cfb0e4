#!/usr/bin/env python
"""Cost of the pointwise solve of fully specified problems (servocon.routes.actuated), against its baselines.

    python benchmarks/actuation.py [--repeats N] [--out benchmarks/results-actuation.md]

In one process, interleaved (so that the modes share the machine's load), the median of N calls of
``plan.run(verify=False)`` at dt = 1 ms:

* the pendubot of examples/robots with both joints driven (fully actuated, tool-tip outputs): the inverse
  kinematics *batched* as servocon runs it (129 points walked, the rest predicted and corrected by batched
  Newton), against *walked* point by point (the batching switched off here: the baseline);
* the three-thruster point mass of examples/actuation.py with push-only bounds (overactuated): the bounded
  allocation *warm* (the previous point's active set tried first, kept where its KKT conditions hold) against
  *cold* (lsq_linear at every point whose minimum-norm answer breaks a bound: the baseline); and the
  minimum-norm allocation for scale.

Writes the markdown table to ``--out`` atomically and prints it.
"""

from __future__ import annotations

import argparse
import datetime
import math
import platform
import runpy
import statistics
import sys
import time
import warnings
from pathlib import Path

import servocon
import servocon.analysis.actuated as actuated
import servocon.routes.actuated as route
from servocon.files.atomic import write_text_atomic

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "actuation.py"


def _cold(B, tau, allocation, start, guess=None, _bounded=route.bounded):
    return _bounded(B, tau, allocation, start, None)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--out", type=Path, default=Path(__file__).with_name("results-actuation.md"))
    args = parser.parse_args(argv)
    warnings.simplefilter("ignore", servocon.ServoconWarning)
    example = runpy.run_path(str(EXAMPLE))
    arm, mass = example["arm"](), example["thrusters"]()
    push_only = servocon.Allocation(bounds={name: (0.0, math.inf) for name in ("u1", "u2", "u3")})
    plans = {
        "pendubot": arm.prepare(dt=1e-3),
        "thrusters, push only": mass.prepare(dt=1e-3, allocation=push_only),
        "thrusters, minimum-norm": mass.prepare(dt=1e-3),
    }
    walked_points, bounded = actuated.WALKED_POINTS, route.bounded
    modes = {
        "pendubot": {"batched": {}, "walked": {"WALKED_POINTS": 10**9}},
        "thrusters, push only": {"warm": {}, "cold": {"bounded": _cold}},
        "thrusters, minimum-norm": {"as run": {}},
    }
    seconds = {(case, mode): [] for case, by_mode in modes.items() for mode in by_mode}
    for plan in plans.values():
        plan.run(verify=False)  # warm-up: compiled functions, mapped calls of this grid size
    for _ in range(args.repeats):
        for case, by_mode in modes.items():
            for mode, patch in by_mode.items():
                actuated.WALKED_POINTS = patch.get("WALKED_POINTS", walked_points)
                route.bounded = patch.get("bounded", bounded)
                start = time.perf_counter()
                plans[case].run(verify=False)
                seconds[(case, mode)].append(time.perf_counter() - start)
    actuated.WALKED_POINTS, route.bounded = walked_points, bounded
    rows = []
    for case, by_mode in modes.items():
        names = list(by_mode)
        medians = [statistics.median(seconds[(case, mode)]) * 1e3 for mode in names]
        baseline = f"{medians[1] / medians[0]:.1f}" if len(names) > 1 else "-"
        cells = " / ".join(f"{name} {value:.1f}" for name, value in zip(names, medians, strict=True))
        rows.append(f"| {case} | {cells} | {baseline} |")
    text = "\n".join(
        [
            "# Fully specified problems: the pointwise solve",
            "",
            f"{datetime.date.today()}, {platform.machine()}, Python {platform.python_version()}, servocon "
            f"{servocon.__version__}; `plan.run(verify=False)` at dt = 1 ms (3001 points), medians of "
            f"{args.repeats} calls per mode, the modes interleaved in one process.",
            "",
            "| problem | median per run [ms] | baseline / as run |",
            "|---|---|---|",
            *rows,
            "",
        ]
    )
    write_text_atomic(args.out, text)
    print(text)


if __name__ == "__main__":
    sys.exit(main())
