#!/usr/bin/env python
"""servocon benchmarks: time per step, setup, accuracy and memory, against baselines measured in the same run.

    python benchmarks/run.py [--quick] [--out benchmarks/results.md] [--repeats N]

Writes the markdown table to ``--out``, the cost-per-step plot next to it
(same name, ``.png``) and the adaptive route's work-precision plot
(``-adaptive.png``), all atomically (temporary file + ``os.replace``), and
prints the table.  Every timing is the best of N repeats (N = 3 with
``--quick``, 5 otherwise).  See ``benchmarks/README.md`` for what is measured.

Sections, one module each (``measure(bench)`` and ``render(data, bench)``):

1. ``paper.py``: the paper's models with backward Euler (scheme 19 on DAE 15),
   dt = 1 ms: servocon's machine-code, virtual-machine and Python loops against
   the baselines of ``benchmarks/baselines.py``;
2. ``scaling.py``: serial-arm n = 2, 5, 10, 20 (40 unless ``--quick``): cost per
   step against f;
3. ``memory.py``: peak memory of a 10^6-step run;
4. ``adaptive.py``: the adaptive orthogonal route (CVODES on ODE 13) against
   CasADi IDAS on the index-1 DAE, work-precision on serial-arm n = 3, 10, 20;
5. ``plans.py``: prepare once, solve many (skipped, with a note in the report,
   while servocon has no ``ServoConstraintProblem.prepare``);
6. ``trajectories.py``: µs/step of Waypoints and Expression paths against
   RestToRest on the crane's machine-code loop (also a script of its own, which
   writes ``results-trajectories.md``).

``common.py`` holds what they share.  This file is the command line and the order.

Exit status 1 if a row is flagged (methods that solve the same scheme disagree
by more than 1e-6 relative, a loop other than the requested one ran, the
adaptive route is slower than IDAS at equal accuracy, or a section failed).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import shutil
import sys
import tempfile
import time
import traceback
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))  # the section modules are siblings of this script

import adaptive  # noqa: E402
import memory  # noqa: E402
import paper  # noqa: E402
import plans  # noqa: E402
import scaling  # noqa: E402
import trajectories  # noqa: E402
from common import Bench, LoopTimer, build_problem, log, machine_info  # noqa: E402

from servocon.files.atomic import write_text_atomic  # noqa: E402

# The sections in the order they run (memory, in a fresh process, after the in-process ones) and in the order
# of the report; each is a module with measure(bench) and render(data, bench), its results kept by name.
RUN_ORDER = (paper, scaling, adaptive, memory, plans, trajectories)
REPORT_ORDER = (paper, scaling, memory, adaptive, plans, trajectories)
CHILDREN = {"warm-jit": paper.disk_child, "memory": memory.child}  # fresh processes: run_child(spec, work)


def section_name(module) -> str:
    return module.__name__.rsplit(".", 1)[-1]


def child_main(spec: dict) -> None:
    """A fresh process: build the model, run one child of a section, print its measurements as one JSON line."""
    timer = LoopTimer()
    problem, build = build_problem(spec["model"], **spec.get("load", {}))
    if spec["kind"] not in CHILDREN:
        raise SystemExit(f"unknown child kind {spec['kind']}")
    print(json.dumps(CHILDREN[spec["kind"]](problem, spec, timer, build)))


def header(bench, info, elapsed) -> list[str]:
    repeats = bench.repeats
    return [
        "# servocon benchmarks",
        "",
        f"Generated {datetime.datetime.now().isoformat(timespec='seconds')} by `python benchmarks/run.py"
        + (" --quick" if bench.quick else "")
        + f"` in {elapsed:.0f} s. **Every timing is the best of {repeats} repeats**"
        + (f" (serial-arm n > 20: best of {min(repeats, 3)})" if repeats > 3 and not bench.quick else "")
        + "; the machine is shared, so single numbers can be off by tens of percent. The 10^6-step memory run "
        "is a single run.",
        "",
        *info,
        "",
        "Definitions: *µs/step* is the time of the time-stepping loop divided by the steps (servocon: "
        "`run_blocks` of the compiled loop or `Solver.run` of the Python loop, timed by wrapping them; "
        "baselines: their loop). *call µs/step* is the whole `problem.solve()` call per step. *setup* is the "
        "call minus the loop (initial values, formulation, step function, compile/cache load, result "
        "post-processing); for machine code: *cold* = first call with an empty `SERVOCON_CACHE`, *disk* = a "
        "fresh process loading the block from that cache, *memory* = later calls in the same process. "
        "*model build* = `servocon.load` + CasADi functions + `analysis()`, once per problem. *× n* = "
        "baseline µs/step / servocon µs/step of the row (> 1: servocon is faster). "
        "The VM rows use `compiled=True`, which runs CasADi's virtual machine whatever is cached; the default "
        '`compiled="auto"` runs machine code once it is cached (benchmarks/auto.py).',
        "",
    ]


def render_flags(flags) -> list[str]:
    lines = ["", "## Flags", ""]
    if flags:
        return lines + [f"- **{f}**" for f in flags]
    return lines + [
        "None: every method agrees with servocon's machine code to 1e-6 relative, and every loop was the one requested."
    ]


def report(bench, info, started) -> str:
    """The markdown report; the sections write their plots while rendering, before the report is written."""
    bench.out.parent.mkdir(parents=True, exist_ok=True)
    sections = [line for module in REPORT_ORDER for line in module.render(bench.results[section_name(module)], bench)]
    lines = header(bench, info, time.perf_counter() - started) + sections + render_flags(bench.flags)
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="serial-arm up to n = 20, best of 3")
    parser.add_argument("--out", default=str(HERE / "results.md"), help="markdown output (plot: same name, .png)")
    parser.add_argument("--repeats", type=int, default=None, help="best of N (default 3 with --quick, else 5)")
    parser.add_argument("--_child", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args._child is not None:
        child_main(json.loads(args._child))
        return 0
    repeats = args.repeats or (3 if args.quick else 5)
    out = Path(args.out).resolve()
    started = time.perf_counter()
    origin = os.getcwd()
    work = Path(tempfile.mkdtemp(prefix="servocon-bench-"))
    # A fresh, empty compile cache (cold machine-code setup); CasADi's compiler temporaries go to the
    # working directory, so run in the scratch directory.
    os.environ["SERVOCON_CACHE"] = str(work / "cache")
    os.chdir(work)
    try:
        info = machine_info()
        bench = Bench(quick=args.quick, repeats=repeats, work=work, out=out, timer=LoopTimer())
        if not bench.timer.available:
            bench.flags.append("servocon's loop functions were not found: µs/step are whole calls")
        for module in RUN_ORDER:
            bench.results[section_name(module)] = module.measure(bench)
        text = report(bench, info, started)
        write_text_atomic(out, text)
        print(text)
        log(f"wrote {', '.join(str(path) for path in [out, *bench.written])}")
    except Exception:
        traceback.print_exc()
        return 2
    finally:
        os.chdir(origin)
        shutil.rmtree(work, ignore_errors=True)
    return 1 if bench.flags else 0


if __name__ == "__main__":
    sys.exit(main())
