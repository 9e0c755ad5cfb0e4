#!/usr/bin/env python
"""Serial-arm compile study: how long the machine code of the built-in ``serial-arm`` (closed-form M, k, g)
takes to be ready at n = 10 and 20 links, with the long functions of its loop cut into pieces
(:mod:`servocon.symbolic.split_compile`, servocon's default) and uncut, each in a fresh process with an
empty cache.

    python benchmarks/serial_arm_compile.py [--sizes 10 20] [--out benchmarks/results-serial-arm-compile.md]

Reports ``prepare(compiled="jit")`` after the analysis (wall and CPU seconds, the compilers included), the loop's
microseconds per step (best of 5 warm runs, the default plan: 3 s at the model's step), whether the virtual
machine gives the machine code's q, v, u bitwise, and the operations of the step residual and its Jacobian.
Writes the markdown atomically.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from urdf_size import run_fresh

from servocon.files.atomic import write_text_atomic

HERE = Path(__file__).resolve().parent
STUDY = """
import json, os, time, warnings
import numpy as np
warnings.simplefilter("ignore")
import servocon
import servocon.symbolic.jit as jit
n, cut = {n}, {cut!r}
if not cut:
    jit.SPLIT_LINES = jit.SPLIT_LONGER = 10**9
problem = servocon.load("serial-arm", n=n)
problem.analyze()
start, cpu0 = time.perf_counter(), os.times()
plan = problem.prepare(compiled="jit")
ready, cpu1 = time.perf_counter() - start, os.times()
loop = np.inf
for _ in range(5):
    result = plan.run()
    loop = min(loop, plan.loop_seconds)
vm = problem.prepare(compiled=True).run()
(eq, _), = plan._equations.values()
print(json.dumps({{
    "n": n, "cut": cut, "ready": ready, "ready_cpu": sum(cpu1[:4]) - sum(cpu0[:4]),
    "loop_us": 1e6 * loop / (len(result.t) - 1), "loop": result.provenance.get("loop", ""),
    "bitwise": all(np.array_equal(getattr(result, k), getattr(vm, k)) for k in ("q", "v", "u")),
    "residual_ops": eq.G.n_instructions(), "jacobian_ops": eq.J.n_instructions(),
}}))
"""


def markdown(rows: list[dict], load: str) -> str:
    lines = [
        "# Serial-arm compile study",
        "",
        "`python benchmarks/serial_arm_compile.py`: the built-in `serial-arm` (closed-form M, k, g), its default",
        "plan. Each row in a fresh process with an empty cache. ready = `prepare(compiled='jit')` after the",
        "analysis (wall; CPU: this process and its compilers). cut = the loop's long functions compiled in",
        "pieces (servocon's default) or whole. Loop µs/step: best of 5 warm runs. bitwise: the virtual machine's",
        f"q, v, u equal the machine code's. Load average when the study started: {load}.",
        "",
        "| links | cut | ready (s) | ready CPU (s) | loop µs/step | bitwise | residual ops | Jacobian ops |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['n']} | {'yes' if r['cut'] else 'no'} | {r['ready']:.2f} | {r['ready_cpu']:.1f} "
            f"| {r['loop_us']:.1f} | {'yes' if r['bitwise'] else 'no'} | {r['residual_ops']} | {r['jacobian_ops']} |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[10, 20])
    parser.add_argument("--out", type=Path, default=HERE / "results-serial-arm-compile.md")
    args = parser.parse_args()
    load = " ".join(f"{x:.1f}" for x in os.getloadavg())
    rows = []
    for n in args.sizes:
        for cut in (True, False):
            rows.append(run_fresh(STUDY.format(n=n, cut=cut)))
            print(json.dumps(rows[-1]), flush=True)
    text = markdown(rows, load)
    write_text_atomic(args.out, text)
    print(text)


if __name__ == "__main__":
    main()
