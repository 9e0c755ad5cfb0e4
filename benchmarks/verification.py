#!/usr/bin/env python
"""Cost of the independent check of a Result (servocon.verification.checks) relative to the warm machine-code
solve it checks.

    python benchmarks/verification.py [--repeats N] [--rounds R] [--compiled jit|auto] [--before SRC] [--out FILE]

The paper's models with backward Euler on DAE (15), dt = 1 ms, over the default run (the maneuver and half its
length after it), the loop in machine code (``--compiled jit``, the default, or ``auto``: compiled in a warm-up,
as are the check's own compiled functions, background compiles waited for; ``auto`` compiles one function at a
time, so the warm-up runs rounds of solves until a round starts no compile).  For each model, in one process:
``solve(verify=True)`` and ``solve(verify=False)`` alternated N times, and the check alone (``verify(problem,
result)``, which also evaluates the model along the result); the check's cost is the median over the pairs of
``T(verify=True) - T(verify=False)``, over the median ``T(verify=False)``.  Times are the process's
processor time (user + system: the machine is shared, and a busy neighbour lengthens wall time, not this), wall
time beside it.

``--before SRC``: the same measurement of another source tree (e.g. the main branch's ``src``) in the same run,
the two trees alternated process by process (``--rounds`` processes of each per model), so that before and
after see the same machine; each figure is the median over the rounds.  Writes the markdown
table to ``--out`` and prints it.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
SRC = HERE.parent / "src"
MODELS = ["arm", "crane2d", "two-mass"]
TARGET = 0.20  # the check may cost at most this fraction of a warm machine-code solve

CHILD = r"""
import json, statistics, sys, time, warnings
import servocon
from servocon.verification.checks import verify
warnings.simplefilter("ignore")
from servocon.symbolic import background
name, repeats, compiled = sys.argv[1], int(sys.argv[2]), sys.argv[3]
compiled = None if compiled == "auto" else compiled
problem = servocon.load(name)
# Warm-up: the loop's block and the check's functions compiled and loaded.  compiled="auto" compiles one
# function at a time in the background and starts the next one on a later call (a block's first run compiles
# nothing): rounds until one starts no compile.
for round in range(20):
    for check in (True, False):
        result = problem.solve(compiled=compiled, verify=check)
    started = bool(background.running())
    background.wait(600.0)
    if round >= 2 and not started:
        break
clocks = {"cpu": time.process_time, "wall": time.perf_counter}
samples = {(clock, check): [] for clock in clocks for check in (True, False)}
for _ in range(repeats):
    for check in (True, False):
        marks = {clock: read() for clock, read in clocks.items()}
        result = problem.solve(compiled=compiled, verify=check)
        for clock, read in clocks.items():
            samples[(clock, check)].append(read() - marks[clock])
alone = []
for _ in range(repeats):
    started = time.process_time()
    check = verify(problem, result)
    alone.append(time.process_time() - started)
out = {"steps": int(result.stats.steps), "loop": result.provenance.get("loop"), "ok": bool(check.ok),
       "simulated": check.simulation_error is not None, "verify alone": statistics.median(alone)}
for clock in clocks:
    out[f"{clock} solve"] = statistics.median(samples[(clock, False)])
    out[f"{clock} verified"] = statistics.median(samples[(clock, True)])
    out[f"{clock} check"] = statistics.median(a - b for a, b in zip(samples[(clock, True)], samples[(clock, False)]))
print(json.dumps(out))
"""


def measure(source: Path, name: str, repeats: int, cache: Path, compiled: str) -> dict:
    """One model's times in a fresh process running the servocon of ``source`` (its own compile cache)."""
    environment = {**os.environ, "PYTHONPATH": str(source), "SERVOCON_CACHE": str(cache)}
    done = subprocess.run(
        [sys.executable, "-c", CHILD, name, str(repeats), compiled], env=environment, capture_output=True, text=True
    )
    if done.returncode != 0:
        raise RuntimeError(f"the benchmark of {name} with {source} failed:\n{done.stderr}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def rows_of(label: str, results: dict) -> list[str]:
    lines = []
    for name, r in results.items():
        share = r["share"]
        lines.append(
            f"| {name} | {label} | {r['steps']} | {r['cpu solve'] * 1e3:.2f} | {r['cpu verified'] * 1e3:.2f} | "
            f"{r['cpu check'] * 1e3:.2f} | **{share:.0%}** | {r['wall check'] / r['wall solve']:.0%} | "
            f"{r['verify alone'] * 1e3:.2f} | {'yes' if r['simulated'] else 'no'} | {'yes' if r['ok'] else 'NO'} |"
        )
    return lines


def table(after: dict, before: dict | None, repeats: int, rounds: int, before_source: str | None, compiled: str) -> str:
    lines = [
        "# Cost of the verification",
        "",
        f"{datetime.date.today()}, {platform.machine()}, Python {platform.python_version()}, {os.cpu_count()} "
        f"processors, load average at the end {' / '.join(f'{x:.2f}' for x in os.getloadavg())}; generated by "
        f"`python benchmarks/verification.py --compiled {compiled}"
        f"{' --before ' + before_source if before_source else ''}`.  Backward Euler on DAE (15), dt = 1 ms, default "
        f"run, the loop in machine code (warm, compiled={compiled!r}, background compiles waited for); medians of "
        f"{repeats} alternated pairs `solve(verify=True)`, `solve(verify=False)` in one process per model, and "
        f"the median of {rounds} such processes per model and tree, the trees alternated.  The "
        "check: equations of motion with finite-difference derivatives, tracking, and the compiled RK4 simulation "
        "of the plant over the whole returned interval.",
        "",
        "| model | servocon | steps | solve, verify=False [ms cpu] | solve, verify=True [ms cpu] | check [ms cpu] "
        "| check / solve (cpu) | check / solve (wall) | verify() alone [ms cpu] | simulated | ok |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    if before is not None:
        lines += rows_of("before", before)
    lines += rows_of("this tree" if before is not None else "", after)
    lines += ["", f"Target: the check at most {TARGET:.0%} of a warm machine-code solve."]
    return "\n".join(lines) + "\n"


def combined(runs: list[dict]) -> dict:
    """The median over rounds of each figure (the verdicts of the last round)."""
    out = dict(runs[-1])
    for key, value in runs[0].items():
        if isinstance(value, float):
            out[key] = statistics.median(run[key] for run in runs)
    out["share"] = statistics.median(run["cpu check"] / run["cpu solve"] for run in runs)
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--compiled", choices=("jit", "auto"), default="jit", help="the solves' compiled= option")
    parser.add_argument("--before", default=None, help="another servocon source tree, measured in the same run")
    parser.add_argument("--out", default=str(HERE / "verification.md"))
    args = parser.parse_args()
    trees = {"after": SRC} | ({"before": Path(args.before)} if args.before else {})
    runs: dict[tuple[str, str], list[dict]] = {}
    with tempfile.TemporaryDirectory(prefix="servocon-verification-") as work:
        for name in MODELS:
            for _ in range(args.rounds):  # the trees alternate round by round: both see the same machine
                for tree, source in trees.items():
                    run = measure(source, name, args.repeats, Path(work) / tree, args.compiled)
                    runs.setdefault((tree, name), []).append(run)
    after = {name: combined(runs[("after", name)]) for name in MODELS}
    before = {name: combined(runs[("before", name)]) for name in MODELS} if args.before else None
    text = table(after, before, args.repeats, args.rounds, args.before, args.compiled)
    sys.path.insert(0, str(SRC))
    from servocon.files.atomic import write_text_atomic

    write_text_atomic(args.out, text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
