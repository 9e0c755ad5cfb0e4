"""compiled="auto" on a fresh cache: what the default costs and gains, as ratios measured in the same run.

    python benchmarks/auto.py [--out benchmarks/results-auto.md] [--repeats 5] [--only cli|many] [--before SRC]

Every measurement that needs a fresh cache runs in its own Python process with an empty ``SERVOCON_CACHE``.

1. ``crane.solve()`` (the paper's crane, 3000 steps, the defaults) in one process: the first and second calls
   against the same calls with ``compiled=True`` (CasADi's virtual machine only) in another fresh process;
   then, after the background compile has finished, a warm call against the fsolve script of
   ``benchmarks/baselines.py`` on the same 3000 steps, and the warm call without verification (the check's
   share of a machine-code solve).
2. ``plan.run_many`` of 1000 random crane maneuvers (``benchmarks/plans.py``'s draw; ``AUTO_MANEUVERS`` sets the
   number) with the defaults, compile included, each job in a process of its own with a fresh cache, against the
   same job in the virtual machine (``compiled=True``); with ``--before SRC`` the default job of that version too,
   alternated with this tree's (``MANY_REPEATS`` pairs, medians of wall and processor time, the compiler's
   included).  ``--only many`` runs this section alone and replaces it in the results file.
3. ``servocon solve crane2d --out FILE`` as a whole process on a warm cache against ``python -c "import
   servocon"``, alternated, medians of wall and processor time; with ``--before SRC`` (the ``src`` directory of
   another version, e.g. from ``git archive``) the same pairs for that version too, alternated with this tree's
   in the same run.  ``--only cli`` runs this section alone and replaces it in the results file, keeping the
   others from their last run.

``--before SRC`` also runs the crane's calls of 1. with that source tree in the same run, for before/after figures
of the warm call.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
SRC = HERE.parent / "src"
STEPS = 3000  # the crane's maneuver (tau = 3 s) at dt = 1 ms, as in benchmarks/results.md
MANEUVERS = int(os.environ.get("AUTO_MANEUVERS", 1000))
COMPILE_TIMEOUT = 600.0

SOLVE_CHILD = r"""
import json, sys, time
import numpy as np
import servocon
from servocon.symbolic import background
compiled, repeats = sys.argv[1], int(sys.argv[2])
options = {} if compiled == "auto" else {"compiled": True}
import servocon.solvers.compiled as blocks
loops = []  # the time-stepping loop's own seconds per call (blocks.run_blocks), for the loop's share
run_blocks = blocks.run_blocks
def timed_run_blocks(*args, **kwargs):
    started = time.perf_counter()
    try:
        return run_blocks(*args, **kwargs)
    finally:
        loops.append(time.perf_counter() - started)
blocks.run_blocks = timed_run_blocks
crane = servocon.load("crane2d")
crane.analysis()
out = {}
for name in ("first", "second"):
    started = time.perf_counter()
    result = crane.solve(t_end=3.0, **options)
    out[name] = time.perf_counter() - started
    out[name + " loop"] = result.provenance["loop"]
started = time.perf_counter()
out["compile finished"] = background.wait(float(sys.argv[3]))
out["waited"] = time.perf_counter() - started
for verify in (True, False):
    for _ in range(6):  # warm: the loop switched to machine code, the terms it computes after compiled too
        crane.solve(t_end=3.0, verify=verify, **options)
        background.wait(float(sys.argv[3]))
    times = []
    del loops[:]
    for _ in range(repeats):
        started = time.perf_counter()
        result = crane.solve(t_end=3.0, verify=verify, **options)
        times.append(time.perf_counter() - started)
    out[f"warm verify={verify}"] = float(np.median(times))
    out[f"warm verify={verify} loop seconds"] = float(np.median(loops)) if loops else float("nan")
    out[f"warm verify={verify} loop"] = result.provenance["loop"]
if compiled == "auto":
    sys.path.insert(0, sys.argv[4])
    import baselines as bl
    reference = crane.solve(t_end=3.0, verify=False)
    actuated = [crane.model.coordinate_names.index(c) for c in reference.provenance["partition"]]
    model = bl.model_for(crane)
    runs = [bl.fsolve_euler(model, crane, actuated, 1e-3, len(reference.t) - 1, reference.q[0], reference.v[0],
                            reference.u[0]) for _ in range(3)]
    out["fsolve"] = float(np.median([run.loop_time for run in runs]))
print(json.dumps(out))
"""

MANY_REPEATS = int(os.environ.get("MANY_REPEATS", 3))

MANY_CHILD = r"""
import json, resource, sys, time
import servocon
sys.path.insert(0, sys.argv[2])
from plans import draw_maneuvers
compiled, count = sys.argv[1], int(sys.argv[3])
crane = servocon.load("crane2d")
started = time.perf_counter()
plan = crane.prepare(**({} if compiled == "auto" else {"compiled": True}))
prepared = time.perf_counter() - started
sets, trajectories = draw_maneuvers(crane, count, 0)
started = time.perf_counter()
summaries = plan.run_many(sets, trajectories, verify=False)
seconds = time.perf_counter() - started
usage = [resource.getrusage(who) for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
cpu = sum(u.ru_utime + u.ru_stime for u in usage)  # this process's threads and the compiler it ran
print(json.dumps({"prepare": prepared, "run_many": seconds, "rate": count / seconds, "cpu": cpu,
                  "failed": sum(s.error is not None for s in summaries),
                  "decision": getattr(plan, "last_compile_decision", "")}))
"""


def _child(code: str, cache: Path, *arguments, source: Path = SRC) -> dict:
    environment = {**os.environ, "SERVOCON_CACHE": str(cache), "PYTHONPATH": str(source)}
    done = subprocess.run(
        [sys.executable, "-c", code, *map(str, arguments)], env=environment, capture_output=True, text=True
    )
    if done.returncode != 0:
        raise RuntimeError(f"a benchmark child failed:\n{done.stderr}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def _process_times(command: list[str], environment: dict) -> tuple[float, float]:
    """Wall and processor seconds (user + system, the process and its children) of one run of ``command``."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    started = time.perf_counter()
    subprocess.run(command, env=environment, capture_output=True, check=True)
    wall = time.perf_counter() - started
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def _cli(work: Path, repeats: int, trees: dict[str, Path]) -> dict:
    """Per source tree (label -> ``src``): medians over ``repeats`` alternated pairs of ``servocon solve crane2d
    --out FILE`` and ``python -c "import servocon"``, each tree with a warm cache of its own; the trees take turns
    pair by pair, so that a drift of the machine's speed reaches them alike."""
    runs = {}
    for label, source in trees.items():
        cache = work / f"cli-{label.replace(' ', '-')}"
        environment = {**os.environ, "SERVOCON_CACHE": str(cache), "PYTHONPATH": str(source)}
        solve = [sys.executable, "-m", "servocon.cli", "solve", "crane2d", "--out", f"{cache}.csv"]
        for _ in range(3):  # warm the cache: the second run compiles in the background, the third finds it
            subprocess.run(solve, env=environment, capture_output=True, check=True)
            _wait_for_compiles(cache)
        runs[label] = (solve, environment, [])
    bare = [sys.executable, "-c", "import servocon"]
    for _ in range(repeats):
        for solve, environment, pairs in runs.values():
            pairs.append((_process_times(solve, environment), _process_times(bare, environment)))
    results = {}
    for label, (_, _, pairs) in runs.items():
        results[label] = {
            "solve wall": statistics.median(a[0] for a, _ in pairs),
            "import wall": statistics.median(b[0] for _, b in pairs),
            "added wall": statistics.median(a[0] - b[0] for a, b in pairs),
            "solve cpu": statistics.median(a[1] for a, _ in pairs),
            "import cpu": statistics.median(b[1] for _, b in pairs),
            "added cpu": statistics.median(a[1] - b[1] for a, b in pairs),
        }
    return results


def _cli_lines(cli: dict, repeats: int) -> list[str]:
    """The results file's section of :func:`_cli`."""
    bytecode = "not written (PYTHONDONTWRITEBYTECODE is set)" if sys.dont_write_bytecode else "written and used"
    lines = [
        '## `servocon solve crane2d --out FILE` as a whole process, warm cache, against `python -c "import servocon"`',
        "",
        f"Measured {time.strftime('%Y-%m-%dT%H:%M:%S')}, medians of {repeats} alternated pairs; load average at the "
        f"end {' / '.join(f'{x:.2f}' for x in os.getloadavg())}; Python's bytecode cache {bytecode}.",
        "",
        "| source | solve wall | import wall | added wall (target 0.5 s) | solve processor | import processor | "
        "added processor |",
        "|---|---|---|---|---|---|---|",
    ]
    for label, c in cli.items():
        lines.append(
            f"| {label} | {c['solve wall']:.2f} s | {c['import wall']:.2f} s | {c['added wall']:.2f} s | "
            f"{c['solve cpu']:.2f} s | {c['import cpu']:.2f} s | {c['added cpu']:.2f} s |"
        )
    return [*lines, ""]


def _many(work: Path, trees: dict[str, Path]) -> dict:
    """Per source tree: the fresh-cache default job of :data:`MANY_CHILD`, the trees in turn for
    :data:`MANY_REPEATS` rounds (medians), and the virtual-machine job of this tree once."""
    jobs: dict[str, list] = {label: [] for label in trees}
    for round_ in range(MANY_REPEATS):
        for label, source in trees.items():
            cache = work / f"many-{label.replace(' ', '-')}-{round_}"
            jobs[label].append(_child(MANY_CHILD, cache, "auto", HERE, MANEUVERS, source=source))
    results = {}
    for label, runs in jobs.items():
        middle = sorted(runs, key=lambda r: r["run_many"])[len(runs) // 2]
        results[label] = {
            **middle,
            "cpu": statistics.median(r["cpu"] for r in runs),
            "walls": [r["run_many"] for r in runs],
        }
    results["vm"] = _child(MANY_CHILD, work / "many-vm", "vm", HERE, MANEUVERS)
    return results


def _many_lines(many: dict, before: Path | None) -> list[str]:
    """The results file's section of :func:`_many`."""
    lines = [
        f"## plan.run_many of {MANEUVERS} random crane maneuvers, fresh cache, verify=False",
        "",
        f"Measured {time.strftime('%Y-%m-%dT%H:%M:%S')}; each job a process with a fresh cache; the default jobs "
        f"of the trees in turn, {MANY_REPEATS} rounds, the median job; load average at the end "
        f"{' / '.join(f'{x:.2f}' for x in os.getloadavg())}.",
        "",
        "| source, loop | prepare | run_many (compile included) | each round | maneuvers/s | "
        "processor, whole process (median) | failed | decision |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for label, m in many.items():
        name = "this version, compiled=True (VM)" if label == "vm" else f"{label}, auto (default)"
        rounds = ", ".join(f"{w:.2f}" for w in m.get("walls", [m["run_many"]]))
        lines.append(
            f"| {name} | {m['prepare']:.2f} s | {m['run_many']:.2f} s | {rounds} s | {m['rate']:.0f} | "
            f"{m['cpu']:.2f} s | {m['failed']} | {m['decision']} |"
        )
    if before is not None:
        lines += ["", f'"before": the servocon of `{before}`, timed in turn with this one.']
    return [*lines, ""]


def _replace_section(path: Path, heading: str, section: str) -> None:
    """``section`` in place of the results file's section that starts with ``heading`` (appended if none)."""
    from servocon.files.atomic import write_text_atomic

    kept = path.read_text(encoding="utf-8") if path.exists() else ""
    start = kept.find(heading)
    if start < 0:
        write_text_atomic(path, kept + section)
        return
    end = kept.find("\n## ", start + 1)
    write_text_atomic(path, kept[:start] + section + (f"\n{kept[end + 1 :]}" if end >= 0 else ""))


def _wait_for_compiles(cache: Path) -> None:
    deadline = time.monotonic() + COMPILE_TIMEOUT
    while any(cache.glob("*.lock")) and time.monotonic() < deadline:
        time.sleep(0.2)


def _before_lines(before: dict | None, source: Path | None) -> list[str]:
    """The warm default call of the ``--before`` tree, measured in the same run (nothing without it)."""
    if before is None:
        return []
    return [
        f"- the same warm calls with the servocon of `{source}` (before), in this run: "
        f"{before['warm verify=True']:.4f} s verified ({before['warm verify=True loop']}), "
        f"{before['warm verify=False']:.4f} s with verify=False; warm default call / fsolve ({before['fsolve']:.3f} "
        f"s) = 1/{before['fsolve'] / before['warm verify=True']:.0f}; the verification's share "
        f"{1.0 - before['warm verify=False'] / before['warm verify=True']:.0%}",
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=HERE / "results-auto.md")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--only", choices=["cli", "many"], help="run this section alone; the file keeps the others")
    parser.add_argument("--before", type=Path, help="the src directory of another version, timed alongside")
    arguments = parser.parse_args()
    trees = {"this version": SRC, **({"before": arguments.before.resolve()} if arguments.before else {})}
    sys.path.insert(0, str(SRC))
    from servocon.files.atomic import write_text_atomic

    if arguments.only is not None:
        with tempfile.TemporaryDirectory(prefix="servocon-auto-") as work:
            if arguments.only == "cli":
                heading = "## `servocon solve crane2d"
                section = "\n".join(_cli_lines(_cli(Path(work), arguments.repeats, trees), arguments.repeats))
            else:
                heading = "## plan.run_many of"
                section = "\n".join(_many_lines(_many(Path(work), trees), arguments.before))
        _replace_section(arguments.out, heading, section)
        print(section)
        return
    with tempfile.TemporaryDirectory(prefix="servocon-auto-") as work:
        work = Path(work)
        vm = _child(SOLVE_CHILD, work / "vm", "vm", arguments.repeats, COMPILE_TIMEOUT, HERE)
        auto = _child(SOLVE_CHILD, work / "auto", "auto", arguments.repeats, COMPILE_TIMEOUT, HERE)
        before = None
        if arguments.before is not None:
            before = _child(SOLVE_CHILD, work / "before", "auto", arguments.repeats, COMPILE_TIMEOUT, HERE,
                            source=arguments.before)  # fmt: skip
        many = _many(work, trees)
        cli = _cli(work, arguments.repeats, trees)
    share = 1.0 - auto["warm verify=False"] / auto["warm verify=True"]
    lines = [
        '# compiled="auto" on a fresh cache',
        "",
        f"Generated {time.strftime('%Y-%m-%dT%H:%M:%S')} by `python benchmarks/auto.py` (medians of "
        f"{arguments.repeats}); CPU count {os.cpu_count()}, load average at the end "
        f"{' / '.join(f'{x:.2f}' for x in os.getloadavg())}. The machine is shared: read the ratios.",
        "",
        "## crane.solve(t_end=3.0), 3000 steps, one process, fresh cache",
        "",
        "| call | auto (default) | compiled=True (VM) | auto / VM |",
        "|---|---|---|---|",
        f"| first | {auto['first']:.3f} s ({auto['first loop']}) | {vm['first']:.3f} s | "
        f"{auto['first'] / vm['first']:.2f} |",
        f"| second | {auto['second']:.3f} s ({auto['second loop']}) | {vm['second']:.3f} s | "
        f"{auto['second'] / vm['second']:.2f} |",
        f"| warm, after the background compile ({auto['waited']:.1f} s more) | {auto['warm verify=True']:.4f} s "
        f"({auto['warm verify=True loop']}) | {vm['warm verify=True']:.4f} s | "
        f"{auto['warm verify=True'] / vm['warm verify=True']:.3f} |",
        f"| warm, verify=False | {auto['warm verify=False']:.4f} s | {vm['warm verify=False']:.4f} s | "
        f"{auto['warm verify=False'] / vm['warm verify=False']:.3f} |",
        "",
        f"- fsolve script (benchmarks/baselines.py) on the same 3000 steps: {auto['fsolve']:.3f} s; "
        f"warm default call / fsolve = 1/{auto['fsolve'] / auto['warm verify=True']:.0f} (target: 1/1000); "
        f"without verification 1/{auto['fsolve'] / auto['warm verify=False']:.0f}",
        f"- the time-stepping loop alone (machine code, run_blocks) takes {auto['warm verify=False loop seconds']:.4f}"
        f" s of the warm call = 1/{auto['fsolve'] / auto['warm verify=False loop seconds']:.0f} of fsolve: the "
        f"ratio's ceiling, before the post-processing and the check",
        f"- the verification's share of the warm machine-code call: {share:.0%} (target: 20 %); the check costs "
        f"{auto['warm verify=True'] / auto['warm verify=False'] - 1:.0%} of the warm call without it",
        *_before_lines(before, arguments.before),
        "",
        *_many_lines(many, arguments.before),
        *_cli_lines(cli, arguments.repeats),
    ]
    text = "\n".join(lines)
    write_text_atomic(arguments.out, text)
    print(text)


if __name__ == "__main__":
    main()
