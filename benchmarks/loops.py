#!/usr/bin/env python
"""Closed kinematic loops: how far the passive constraints drift over a 20 s run in each formulation, and what a
step of the crane written in Cartesian coordinates (rope as a constraint) costs against crane2d.

    python benchmarks/loops.py [--repeats 7] [--out benchmarks/results-loops.md]
    python benchmarks/loops.py --only drift            # or --only speed
    python benchmarks/loops.py --process cartesian --runs 40   # one process: prepare, then 40 runs (for timing
                                                                # whole processes against --process crane2d)

* Drift: the four-bar of examples/loops/four_bar.py swinging its tool for 20 s (``swinging()``), dt = 1 ms, in the
  stabilised forms (the coordinate DAE 18, which holds the passive constraints at position, velocity and
  acceleration level, and projection DAE 15 at position and acceleration level), the pure index-3 form (DAE 11:
  position level only) and the ODE (13) (acceleration level only: its positions are integrated, nothing pulls
  them back).  For each: the largest |c(q)| [m] (the gap at the
  loop's pin) and |C v| [m/s] over the run, |c| at 20 s, and the wall time of the solve.
* Speed: examples/loops/cartesian_crane.py (n = 4 coordinates, one rope constraint, inputs F, Mw and the rope
  force) against crane2d (n = 3, the rope angle as a coordinate) on the paper's maneuver (4.5 s at dt = 1 ms),
  the same formulation and method for both; each plan prepared once (compiled as servocon's default chooses),
  then the two run in turn, A B A B ..., the median of N runs each; microseconds per step = the run's CPU time
  (``time.process_time``: on a shared machine, the wall time also counts the waits for a core) / steps.

Writes the markdown atomically and prints it.
"""

from __future__ import annotations

import argparse
import runpy
import sys
import time
import warnings
from pathlib import Path

import numpy as np

import servocon
from servocon.files.atomic import write_text_atomic
from servocon.model.constraints import constraint_functions

HERE = Path(__file__).resolve().parent
LOOPS = HERE.parent / "examples" / "loops"
sys.path.insert(0, str(HERE))
from common import machine_info  # noqa: E402

DRIFT_DT = 1e-3
# (formulation, method) of the drift table: the stabilised forms, the pure index-3 form and the ODE (13).
DRIFT_FORMS = [
    ("projection", "euler"),
    ("projection", "bdf4"),
    ("coordinates", "bdf4"),
    ("index3", "euler"),
    ("index3", "bdf4"),
    ("ode", "bdf4"),
    ("ode", "cvodes"),
]
SPEED_DT = 1e-3
# (formulation, method, compiled): machine code ("jit", compiled before the runs) and the CasADi virtual machine
# (True) for the fixed-step forms; the flat route has its own pointwise loop.
SPEED_FORMS = [
    ("projection", "euler", "jit"),
    ("projection", "euler", True),
    ("projection", "bdf4", "jit"),
    ("coordinates", "bdf4", "jit"),
    ("flat", None, None),
]


def _example(name: str) -> dict:
    return runpy.run_path(str(LOOPS / f"{name}.py"))


def constraint_drift(problem, result) -> dict:
    """``max |c(q)|``, ``|c(q(t_end))|`` and ``max |C v|`` of ``result`` along its time grid."""
    function = constraint_functions(problem.model)
    p = np.array([float(v) for v in problem.model.parameters.values()])
    gaps, rates = [], []
    for q, v in zip(result.q, result.v, strict=True):
        c, C = function(q, p)
        gaps.append(float(np.max(np.abs(np.asarray(c, float)))))
        rates.append(float(np.max(np.abs(np.asarray(C, float) @ v))))
    return {"max_c": max(gaps), "end_c": gaps[-1], "max_cv": max(rates)}


def drift_study() -> list[str]:
    swinging = _example("four_bar")["swinging"]()
    lines = [
        "## Drift of the passive constraints over 20 s",
        "",
        f"The four-bar of `examples/loops/four_bar.py` swinging its tool for 20 s (`swinging()`), dt = {DRIFT_DT:g} s; "
        "c is the loop's gap at the pin D [m], C v its rate [m/s]. cvodes: the ODE (13) with SUNDIALS' error "
        "control at servocon's default tolerances, output on the same grid.",
        "",
        "| formulation | method | max \\|c\\| [m] | \\|c\\| at 20 s [m] | max \\|C v\\| [m/s] | solve [s] |",
        "|---|---|---|---|---|---|",
    ]
    for formulation, method in DRIFT_FORMS:
        started = time.perf_counter()
        try:
            # verify=False: the table is about the constraints; the verification's plant simulation is a separate
            # concern (and costs more than the solve on 20 s).
            result = swinging.solve(formulation=formulation, method=method, dt=DRIFT_DT, verify=False)
        except servocon.ServoconError as error:
            lines.append(f"| {formulation} | {method} | refused: {type(error).__name__} | | | |")
            continue
        wall = time.perf_counter() - started
        d = constraint_drift(swinging, result)
        lines.append(
            f"| {formulation} | {method} | {d['max_c']:.2e} | {d['end_c']:.2e} | {d['max_cv']:.2e} | {wall:.1f} |"
        )
    return lines


def _problem(model: str):
    """The Cartesian crane or crane2d on the paper's maneuver."""
    return _example("cartesian_crane")["build_problem"]() if model == "cartesian" else servocon.load("crane2d")


def _plans(formulation: str, method: str | None, compiled=None, models=("cartesian", "crane2d")):
    options = {"formulation": formulation, "dt": SPEED_DT, "verify": False}
    if method:
        options |= {"method": method, "compiled": compiled}
    return [_problem(model).prepare(**options) for model in models]


def speed_study(repeats: int) -> list[str]:
    lines = [
        "## Cost per step: the Cartesian crane against crane2d",
        "",
        f"The paper's maneuver (4.5 s, dt = {SPEED_DT:g} s); both plans prepared once, then run in turn "
        f"(A B A B ...), median of {repeats} runs each; CPU time of the run (process time) per step.",
        "",
        "| formulation | method | Cartesian crane [µs/step] | crane2d [µs/step] | ratio | loop |",
        "|---|---|---|---|---|---|",
    ]
    for formulation, method, compiled in SPEED_FORMS:
        try:
            plans = _plans(formulation, method, compiled)
            results = [plan.run() for plan in plans]  # warm: the first run may finish a background compile
        except servocon.ServoconError as error:
            reason = str(error).split(". ")[0].replace("|", "/")
            lines.append(f"| {formulation} | {method or '-'} | failed: {type(error).__name__}: {reason} | | | |")
            continue
        times = [[], []]
        for _ in range(repeats):
            for i, plan in enumerate(plans):
                started = time.process_time()
                results[i] = plan.run()
                times[i].append(time.process_time() - started)
        per_step = [np.median(t) / (len(r.t) - 1) * 1e6 for t, r in zip(times, results, strict=True)]
        loop = results[0].provenance.get("loop", "-")
        lines.append(
            f"| {formulation} | {method or '-'} | {per_step[0]:.1f} | {per_step[1]:.1f} | "
            f"{per_step[0] / per_step[1]:.2f} | {loop} |"
        )
    return lines


def one_process(model: str, runs: int) -> None:
    """Prepare one plan (projection, BDF4, machine code) and run it ``runs`` times: a whole process to time."""
    (plan,) = _plans("projection", "bdf4", "jit", models=(model,))
    for _ in range(runs):
        plan.run()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--only", choices=["drift", "speed"])
    parser.add_argument("--out", type=Path)
    parser.add_argument("--process", choices=["cartesian", "crane2d"])
    parser.add_argument("--runs", type=int, default=40)
    args = parser.parse_args()
    warnings.simplefilter("ignore")
    if args.process:
        one_process(args.process, args.runs)
        return
    lines = ["# Closed kinematic loops: drift and cost per step", "", *machine_info(), ""]
    if args.only != "speed":
        lines += [*drift_study(), ""]
    if args.only != "drift":
        lines += [*speed_study(args.repeats), ""]
    text = "\n".join(lines)
    if args.out:
        write_text_atomic(args.out, text)
    print(text)


if __name__ == "__main__":
    main()
