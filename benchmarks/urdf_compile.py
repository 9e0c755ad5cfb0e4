#!/usr/bin/env python
"""URDF compile study: how long the machine code of a robot's compiled loop takes to be ready, and how fast its
steps run against Pinocchio's CRBA + RNEA + frame Jacobian on the same model in the same process.

    python benchmarks/urdf_compile.py [--sizes 6 12] [--variants tree matrices] [--flags auto O3]
                                      [--out benchmarks/results-urdf-compile.md]

The chains of examples/robots/chain.py (as benchmarks/urdf_size.py: joint 2 passive with a spring and a damper,
the other joints outputs, 0 -> 0.3 rad in 2 s, 3 s at dt = 1 ms).  Each (size, variant, flags) runs in a fresh
Python process with a fresh, empty SERVOCON_CACHE, which reports:

* ``analysis``: ``problem.analyze()`` (before any compile);
* ``ready``: ``problem.prepare(compiled="jit")``, the CasADi functions of the loop and their machine code;
* the loop's microseconds per step (best of 7 warm runs, the loop alone, ``plan.loop_seconds``) and the
  whole ``plan.run()``'s (verification included);
* Pinocchio in the same process, timed in turn with the runs: one ``crba`` + ``rnea`` + ``computeFrameJacobian``
  (of ``tool0``) call from Python, best of 7 x 2000, and the ratio loop step / that call;
* whether the virtual machine's loop (``compiled=True``) gives bitwise the q, v, u of the machine code;
* the operations of the step residual and of its Jacobian, and of the Jacobian after ``casadi.cse``.

Variants: ``tree`` (servocon's default for URDF: recursive Newton-Euler from per-link functions) and
``matrices`` (the same model with M, k, g written out, as servocon built it before).  Flags: ``auto`` (servocon's
rule: ``-O3 -march=native``, lower levels for large functions: ``servocon.symbolic.jit.FLAG_LEVELS``), or one
level for every function (``O3``, ``O2``, ``O1``, ``Og``), all with ``-ffp-contract=off``.  Writes the markdown
atomically.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from urdf_size import CHAIN, CHAIN_FILE, run_fresh

from servocon.files.atomic import write_text_atomic

HERE = Path(__file__).resolve().parent
STUDY = """
import dataclasses, importlib.util, json, os, time, timeit, warnings
import numpy as np, casadi as ca
warnings.simplefilter("ignore")
import servocon.symbolic.jit as jit
from servocon import RestToRest
from servocon.models.urdf import from_urdf
from servocon.problem.definition import ServoConstraintProblem
n, variant, level, split = {n}, {variant!r}, {level!r}, {split!r}
if level != "auto":  # one optimisation level for every function (-march=native, -ffp-contract=off stay)
    jit.EXACT_FLAGS, jit.FLAG_LEVELS = [f"-{{level}}", *jit.EXACT_FLAGS[1:]], ()
if split == "none":  # no function is cut into pieces
    jit.SPLIT_LINES = jit.SPLIT_LONGER = 10**9
elif split != "auto":  # the pieces at this level
    jit.SPLIT_LEVEL = split
if level != "auto":  # and the rest of a cut file at the one level
    jit.SPLIT_REST = level
{chain_file}
problem = from_urdf(path, passive=["j2"], springs={{"j2": (20.0, 0.0)}}, dampers={{"j2": 0.5}}, outputs=outputs,
                    trajectory=RestToRest([0.0] * (n - 1), [0.3] * (n - 1), 2.0))
if variant == "matrices":
    compiled = dataclasses.replace(problem.compiled, inverse_dynamics=None, mass_times=None)
    problem = ServoConstraintProblem(problem.model, problem.output_function, problem.trajectory,
                                     output_names=problem.output_names, _compiled=compiled)
start = time.perf_counter()
problem.analyze()
analysed, cpu0 = time.perf_counter(), os.times()
plan = problem.prepare(t_end=3.0, compiled="jit")
ready, cpu1 = time.perf_counter(), os.times()
ready_cpu = sum(cpu1[:4]) - sum(cpu0[:4])  # this process and the compilers it ran
import pinocchio as pin
model = pin.buildModelFromUrdf(path)
data = model.createData()
frame = model.getFrameId("tool0")
q, v, a = (np.full(model.nv, x) for x in (0.1, 0.2, 0.3))
def pinocchio_call():
    pin.crba(model, data, q)
    pin.rnea(model, data, q, v, a)
    pin.computeFrameJacobian(model, data, q, frame)
# The loop and Pinocchio in turn, so that both see the same load: the best of each over the same minutes.
loop = run = pinocchio = np.inf
for _ in range(7):
    t0 = time.perf_counter()
    result = plan.run()
    run, loop = min(run, time.perf_counter() - t0), min(loop, plan.loop_seconds)
    pinocchio = min(pinocchio, timeit.timeit(pinocchio_call, number=2000) / 2000)
steps = len(result.t) - 1
pinocchio_us = 1e6 * pinocchio
vm = problem.prepare(t_end=3.0, compiled=True).run()
bitwise = all(np.array_equal(getattr(result, k), getattr(vm, k)) for k in ("q", "v", "u"))
(eq, _), = plan._equations.values()
xi, p = ca.SX.sym("xi", eq.n), ca.SX.sym("p", eq.G.size1_in(1))
cse = ca.Function("cse", [xi, p], [ca.cse(eq.J(xi, p))]).n_instructions()
loop_us = 1e6 * loop / steps
print(json.dumps({{
    "n": n, "variant": variant, "flags": level, "split": split, "analysis": analysed - start,
    "ready": ready - analysed, "ready_cpu": ready_cpu,
    "loop_us": loop_us, "run_us": 1e6 * run / steps, "pinocchio_us": pinocchio_us, "ratio": loop_us / pinocchio_us,
    "bitwise": bitwise, "residual_ops": eq.G.n_instructions(), "jacobian_ops": eq.J.n_instructions(),
    "jacobian_cse_ops": cse, "loop": result.provenance.get("loop", ""), "verified": bool(result.verification.ok),
}}))
"""


def study(n: int, variant: str, level: str, split: str) -> dict:
    chain_file = CHAIN_FILE.format(chain=str(CHAIN))
    return run_fresh(STUDY.format(n=n, variant=variant, level=level, split=split, chain_file=chain_file))


def markdown(rows: list[dict], load: str) -> str:
    lines = [
        "# URDF compile study",
        "",
        "`python benchmarks/urdf_compile.py`: the chains of `examples/robots/chain.py` as in the size study",
        "(3000 steps at dt = 1 ms). Each row in a fresh process with an empty cache. ready = `prepare(compiled=",
        "'jit')` after the analysis: the loop's CasADi functions and their machine code. Loop µs/step: best of 7",
        "warm runs, the compiled loop alone; Pinocchio: one CRBA + RNEA + frame Jacobian call from Python in the",
        "same process, timed in turn with the runs; ratio = loop step / Pinocchio call. bitwise: the virtual",
        "machine's q, v, u equal the",
        f"machine code's. Load average when the study started: {load}.",
        "",
        "| joints | variant | flags | pieces | analysis (s) | ready (s) | ready CPU (s) | loop µs/step | run µs/step "
        "| Pinocchio µs | ratio | bitwise | residual ops | Jacobian ops | Jacobian ops after CSE | verified |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['n']} | {r['variant']} | {r['flags']} | {r['split']} | {r['analysis']:.2f} | {r['ready']:.2f} "
            f"| {r['ready_cpu']:.1f} "
            f"| {r['loop_us']:.1f} | {r['run_us']:.0f} | {r['pinocchio_us']:.1f} | {r['ratio']:.1f} "
            f"| {'yes' if r['bitwise'] else 'no'} | {r['residual_ops']} | {r['jacobian_ops']} "
            f"| {r['jacobian_cse_ops']} | {'yes' if r['verified'] else 'no'} |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[6, 12])
    parser.add_argument("--variants", nargs="+", default=["tree", "matrices"], choices=["tree", "matrices"])
    parser.add_argument("--flags", nargs="+", default=["auto", "O3"], choices=["auto", "O3", "O2", "O1", "Og"])
    parser.add_argument("--split", nargs="+", default=["auto"], choices=["auto", "none", "O3", "O2", "O1", "Og"])
    parser.add_argument("--out", type=Path, default=HERE / "results-urdf-compile.md")
    args = parser.parse_args()
    load = " ".join(f"{x:.1f}" for x in os.getloadavg())
    rows = []
    for n in args.sizes:
        for variant in args.variants:
            for level in args.flags:
                for split in args.split:
                    rows.append(study(n, variant, level, split))
                    print(json.dumps(rows[-1]), flush=True)
    text = markdown(rows, load)
    write_text_atomic(args.out, text)
    print(text)


if __name__ == "__main__":
    main()
