#!/usr/bin/env python
"""Cost of ``servocon.fastest`` on the crane against one solve of the same maneuver, in the same process.

    python benchmarks/fastest.py [--repeats N] [--out benchmarks/results-fastest.md]

The crane's move between the paper's stations with ``|F| <= 2000 N`` and the cable tension > 0, searched over
durations 1 s to 10 s (12 grid points, refined to 0.1 %).  Interleaved in one process, after one warm-up of
each (compiled once, started once): a *solve* of the paper's maneuver (``problem.solve()``, verified, the
baseline) and a whole *fastest* search, each the median of N calls, with the number of plan runs the search
made (its own count, which tests/test_limits.py checks against a count of the plan's runs).  The coarse scan
is one batched ``run_many`` of unverified runs and the refinement verified runs one by one.  The ratio per run
stays above 1: the scan's runs at the shortest durations fail, and a failing run is run again alone, which
costs more than a solve; and a batch of runs of one length costs about what the runs cost one by one here.
Writes the markdown table to ``--out`` atomically and prints it.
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

import servocon
from servocon.files.atomic import write_text_atomic

LIMITS = {"F": (-2000.0, 2000.0)}
BETWEEN = (1.0, 10.0)
MAX_RUNS = 40  # what issue's target allows one search


def measure(repeats: int) -> dict:
    crane = servocon.load("crane2d")
    crane.solve()  # warm: analysed, compiled, started
    found = servocon.fastest(crane, limits=LIMITS, between=BETWEEN)
    times = {"solve": [], "fastest": []}
    counts = []
    for _ in range(repeats):
        start = time.perf_counter()
        crane.solve()
        times["solve"].append(time.perf_counter() - start)
        start = time.perf_counter()
        found = servocon.fastest(crane, limits=LIMITS, between=BETWEEN)
        times["fastest"].append(time.perf_counter() - start)
        counts.append(found.runs)
    solve, search = (statistics.median(times[k]) for k in ("solve", "fastest"))
    return {"solve": solve, "fastest": search, "runs": max(counts), "duration": found.duration, "found": found}


def table(row: dict, repeats: int) -> str:
    per_run = row["fastest"] / row["runs"] / row["solve"]
    return "\n".join(
        [
            "# Cost of the fastest-maneuver search",
            "",
            f"{datetime.date.today()}, {platform.processor() or platform.machine()}, Python "
            f"{platform.python_version()}, servocon {servocon.__version__}; medians of {repeats} calls each, "
            "interleaved in one process after a warm-up; the crane (Sect. 4.2), |F| <= 2000 N and cable tension "
            f"> 0, durations {BETWEEN[0]:g} s to {BETWEEN[1]:g} s, default solve options (DAE 15, dt = 1 ms).",
            "",
            "| one solve [s] | fastest [s] | plan runs | fastest / solve | per run / solve | shortest duration [s] |",
            "|---|---|---|---|---|---|",
            f"| {row['solve']:.3f} | {row['fastest']:.3f} | {row['runs']} | {row['fastest'] / row['solve']:.1f} | "
            f"{per_run:.2f} | {row['duration']:.5g} |",
            "",
            f"Target: at most {MAX_RUNS} plan runs.",
            "",
        ]
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--out", default=str(Path(__file__).resolve().parent / "results-fastest.md"))
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    with tempfile.TemporaryDirectory() as cache:
        os.environ["SERVOCON_CACHE"] = cache  # machine code compiled in this run, not found from earlier ones
        row = measure(args.repeats)
    text = table(row, args.repeats)
    write_text_atomic(Path(args.out), text)
    print(text)
    return 0 if row["runs"] <= MAX_RUNS else 1


if __name__ == "__main__":
    sys.exit(main())
