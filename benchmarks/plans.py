"""Section 5: prepare once, solve many (``problem.prepare(...)`` and the plan's ``run`` / ``run_many``).

On the paper's models with backward Euler on DAE (15), dt = 1 ms, machine code: the plan's loop time against the
warm ``problem.solve()`` call (with and without the check); on crane2d, a changed parameter through
``with_parameters(...).solve()`` and through ``plan.run(parameters=...)`` against the warm call, with the
compilations they cause; and the throughput of 1000 seeded random crane maneuvers through ``plan.run_many``.

Skipped, with a note in the report, while ``servocon.ServoConstraintProblem`` has no ``prepare``.
"""

from __future__ import annotations

import gc
import os
import time
import traceback

import numpy as np
from common import (
    AGREEMENT_RTOL,
    DT,
    EXPECTED_LOOPS,
    build_problem,
    first_line,
    fmt_time,
    log,
    relative_difference,
    table,
)
from paper import PAPER_ROWS

TITLE = "## 5. Prepare once, solve many: backward Euler (scheme 19) on DAE (15), dt = 1 ms, machine code"
CRANE = "crane2d"
# Target of a warm solve() call: its loop plus half of it plus a fixed 0.3 ms for everything else.
LOOP_FACTOR, CALL_ALLOWANCE = 1.5, 0.3e-3
CHANGED = {"mL": 110.0}  # the crane's load mass, 100 kg in the model
CHANGE_TARGET = 1.5  # a changed parameter may cost at most this times a warm call, without compiling
MANEUVERS = 1000
SEED = 20261216
THROUGHPUT_BUDGET = 120.0  # s: the throughput is repeated (up to N times) only while it has taken less than this
LOAD_MASS = (80.0, 120.0)  # kg, drawn uniformly
DAMPING = (0.0, 100.0)  # N s/m: ds and dl drawn uniformly (the model has 0; the README's example 50)
VERIFIED_MANEUVERS = 100  # the verified throughput: each run builds its Result and checks it
X_END = (3.0, 5.0)  # m, the load's horizontal end point
Z_SPREAD = 0.1  # the load's depth at the end within ±10 % of the model's


def missing_api() -> str | None:
    """Why the section cannot run in this servocon, or None where the plan API is there."""
    import servocon

    if not hasattr(servocon.ServoConstraintProblem, "prepare"):
        return "`servocon.ServoConstraintProblem` has no attribute `prepare`"
    return None


def _options(t_end: float) -> dict:
    return {"formulation": "projection", "method": "euler", "dt": DT, "t_end": t_end, "compiled": "jit"}


def _best(function, repeats: int, budget: float = float("inf")):
    """``(best seconds, last value, calls)`` of ``repeats`` calls of ``function()``, fewer (at least one) once
    ``budget`` seconds are spent."""
    best, value, spent, calls = float("inf"), None, 0.0, 0
    while calls < repeats and (calls == 0 or spent < budget):
        gc.collect()
        start = time.perf_counter()
        value = function()
        seconds = time.perf_counter() - start
        best, spent, calls = min(best, seconds), spent + seconds, calls + 1
    return best, value, calls


def _check_loop(bench, label: str, result) -> None:
    """Flags ``result`` where it ran another loop than the machine code asked for."""
    loop = result.provenance.get("loop")
    if loop != EXPECTED_LOOPS["jit"]:
        bench.flags.append(f"prepare once / {label}: ran the {loop} loop")


def _check(bench, label: str, result, reference) -> float:
    """Flags ``result`` where it ran another loop than machine code or differs from ``reference``; the difference."""
    _check_loop(bench, label, result)
    agree = relative_difference(result, reference)
    if agree > AGREEMENT_RTOL:
        bench.flags.append(f"prepare once / {label}: differs from solve() by {agree:.1e}")
    return agree


def _model_row(bench, name: str, t_end: float):
    """``(row, problem, plan)``: prepare, the plan's best loop time and the warm solve() calls of one model."""
    repeats = bench.repeats
    problem, _ = build_problem(name)
    options = _options(t_end)
    log(f"prepare once: {name}, warm solve() and prepare()")
    problem.solve(**options)  # warm: the block is compiled (or loaded), the start and the trajectory built
    prepare, plan, _ = _best(lambda: problem.prepare(**options), 1)
    plan.run(verify=False)  # warm run of the plan
    loop = float("inf")
    for _ in range(repeats):
        ran = plan.run(verify=False)
        loop = min(loop, plan.loop_seconds)
    log(f"prepare once: {name}, warm solve() and plan.run() (x{repeats} each)")
    checked, solved, _ = _best(lambda: problem.solve(**options, verify=True), repeats)
    unchecked, _, _ = _best(lambda: problem.solve(**options, verify=False), repeats)
    run_checked, _, _ = _best(lambda: plan.run(verify=True), repeats)
    _check_loop(bench, f"{name} solve()", solved)
    budget = LOOP_FACTOR * loop + CALL_ALLOWANCE
    row = {
        "problem": f"{name} (f={problem.n_coordinates}, m={problem.n_inputs})",
        "steps": len(solved.t) - 1,
        "prepare": prepare,
        "loop": loop,
        "solve_checked": checked,
        "solve_unchecked": unchecked,
        "run_checked": run_checked,
        "ratio_checked": checked / budget,
        "ratio_unchecked": unchecked / budget,
        "loops": f"{solved.provenance.get('loop')} / {ran.provenance.get('loop')}",
        "agree": _check(bench, f"{name} plan.run()", ran, solved),
    }
    return row, problem, plan


def _parameter_change(bench, problem, plan, options: dict, warm_call: float) -> list[dict]:
    """The crane with ``CHANGED``: a new problem's solve() and the plan's run, against the warm call."""
    import servocon.routes.plans

    repeats = bench.repeats
    log(f"prepare once: {CRANE} with {CHANGED} (x{repeats} each)")
    before = servocon.routes.plans.compilations()
    changed, solved, _ = _best(lambda: problem.with_parameters(**CHANGED).solve(**options), repeats)
    solve_compilations = servocon.routes.plans.compilations() - before
    before = servocon.routes.plans.compilations()
    run, ran, _ = _best(lambda: plan.run(parameters=dict(CHANGED)), repeats)
    run_compilations = servocon.routes.plans.compilations() - before
    _check(bench, f"{CRANE} plan.run(parameters={CHANGED})", ran, solved)
    changes = ", ".join(f"{k}={v:g}" for k, v in CHANGED.items())
    return [
        {"call": f"`{CRANE}.solve(...)` (warm)", "time": warm_call, "compilations": None},
        {
            "call": f"`{CRANE}.with_parameters({changes}).solve(...)`",
            "time": changed,
            "compilations": solve_compilations,
        },
        {"call": f"`plan.run(parameters={CHANGED})`", "time": run, "compilations": run_compilations},
    ]


def draw_maneuvers(problem, count: int, seed: int):
    """``(parameter sets, trajectories)``: seeded random crane maneuvers around the model's own."""
    import servocon

    rng = np.random.default_rng(seed)
    trajectory = problem.trajectory
    x, z = problem.output_names.index("x"), problem.output_names.index("z")
    smoothness = "auto" if getattr(trajectory, "auto_smoothness", False) else trajectory.smoothness
    parameter_sets, trajectories = [], []
    for _ in range(count):
        parameter_sets.append(
            {
                "mL": float(rng.uniform(*LOAD_MASS)),
                "ds": float(rng.uniform(*DAMPING)),
                "dl": float(rng.uniform(*DAMPING)),
            }
        )
        end = np.array(trajectory.end, dtype=float)
        end[x] = rng.uniform(*X_END)
        end[z] *= rng.uniform(1 - Z_SPREAD, 1 + Z_SPREAD)
        trajectories.append(
            servocon.RestToRest(
                trajectory.start, end, trajectory.duration, t0=trajectory.t_start, smoothness=smoothness
            )
        )
    return parameter_sets, trajectories


def _throughput(bench, problem, plan, crane_loop: float, verify: bool) -> dict:
    """Random crane maneuvers through ``plan.run_many`` with summaries, against the loop floor: ``MANEUVERS``
    unverified (the batched route), ``VERIFIED_MANEUVERS`` verified (each run alone, with its Result checked)."""
    repeats = bench.repeats
    count = VERIFIED_MANEUVERS if verify else MANEUVERS
    parameter_sets, trajectories = draw_maneuvers(problem, count, SEED)
    log(f"prepare once: {count} {CRANE} maneuvers by run_many, verify={verify} (x{repeats})")
    total, summaries, calls = _best(
        lambda: plan.run_many(parameter_sets, trajectories, summary=True, verify=verify), repeats, THROUGHPUT_BUDGET
    )
    failed = [s for s in summaries if s.error is not None]
    cores = os.cpu_count() or 1
    floor = count * crane_loop / cores
    return {
        "count": count,
        "verify": verify,
        "total": total,
        "repeats": calls,
        "per_maneuver": total / count,
        "median_wall": float(np.median([s.wall_time for s in summaries])),
        "cores": cores,
        "floor": floor,
        "failed": len(failed),
        "first_error": failed[0].error if failed else None,
        "unverified": sum(1 for s in summaries if s.verified is False),
    }


def measure(bench) -> dict:
    """``{"skipped": why}`` without the plan API, ``{"failed": why}`` where the section broke, else its data."""
    missing = missing_api()
    if missing is not None:
        log(f"prepare once: skipped, {missing}")
        return {"skipped": missing}
    try:
        rows, crane = [], None
        for name, t_end in PAPER_ROWS:
            row, problem, plan = _model_row(bench, name, t_end)
            rows.append(row)
            if name == CRANE:
                crane = (row, problem, plan, _options(t_end))
        row, problem, plan, options = crane
        change = _parameter_change(bench, problem, plan, options, row["solve_checked"])
        throughput = [_throughput(bench, problem, plan, row["loop"], verify) for verify in (False, True)]
    except Exception as exc:  # noqa: BLE001 - the plan API is new: a failure is reported and flagged
        traceback.print_exc()  # to stderr, for whoever fixes it; the report keeps the first line
        bench.flags.append(f"prepare once: the section failed: {first_line(exc)}")
        return {"failed": first_line(exc, 500)}
    return {"rows": rows, "change": change, "throughput": throughput}


def _against(ratio: float, target: float) -> str:
    return f"{ratio:.2f} " + ("(met)" if ratio <= target else f"(**over {target:g}**)")


def render(data, bench) -> list[str]:
    lines = ["", TITLE, ""]
    if "skipped" in data:
        return lines + [
            f"Skipped: {data['skipped']} in this servocon (the prepared-plan API, `problem.prepare(...)`); "
            "the section runs once it has."
        ]
    if "failed" in data:
        return lines + [f"Failed: {data['failed']} (flagged below)."]
    budget = f"{LOOP_FACTOR:g} · loop + {CALL_ALLOWANCE * 1e3:g} ms"
    lines += [
        "*loop*: `plan.loop_seconds` after `plan.run(verify=False)`; *solve()*: the whole warm "
        "`problem.solve(formulation='projection', method='euler', dt=1e-3, t_end=..., compiled='jit')` call; "
        f"*ratio*: solve() / ({budget}), target ≤ 1. *loops*: `provenance['loop']` of solve() / plan.run(). "
        f"Best of {bench.repeats}.",
        "",
    ]
    lines += table(
        [
            "problem",
            "steps",
            "prepare()",
            "loop",
            "solve() verify=True",
            "ratio",
            "solve() verify=False",
            "ratio",
            "plan.run() verify=True",
            "loops",
            "plan.run() vs solve() (q, v, u)",
        ],
        [
            [
                r["problem"],
                r["steps"],
                fmt_time(r["prepare"]),
                fmt_time(r["loop"]),
                fmt_time(r["solve_checked"]),
                _against(r["ratio_checked"], 1.0),
                fmt_time(r["solve_unchecked"]),
                _against(r["ratio_unchecked"], 1.0),
                fmt_time(r["run_checked"]),
                r["loops"],
                f"{r['agree']:.1e}",
            ]
            for r in data["rows"]
        ],
    )
    warm = data["change"][0]["time"]
    lines += [
        "",
        f"A changed parameter on {CRANE} (verify=True; target ≤ {CHANGE_TARGET:g} × the warm call, 0 compilations; "
        "compilations: `servocon.routes.plans.compilations()` after − before, over all repeats):",
        "",
    ]
    lines += table(
        ["call", "time", "× warm solve()", "compilations"],
        [
            [
                c["call"],
                fmt_time(c["time"]),
                "1" if c["compilations"] is None else _against(c["time"] / warm, CHANGE_TARGET),
                "—" if c["compilations"] is None else c["compilations"],
            ]
            for c in data["change"]
        ],
    )
    lines += _render_throughput(data["throughput"])
    return lines


def _render_throughput(runs: list[dict]) -> list[str]:
    lines = [
        "",
        f"Throughput: {CRANE} maneuvers by `plan.run_many(..., summary=True, verify=...)`, seed {SEED}: "
        f"mL in [{LOAD_MASS[0]:g}, {LOAD_MASS[1]:g}] kg, ds and dl in [{DAMPING[0]:g}, {DAMPING[1]:g}] N s/m, "
        f"RestToRest from the model's start to x in [{X_END[0]:g}, {X_END[1]:g}] m and z within ±{Z_SPREAD:.0%} "
        f"of the model's end. Unverified, the runs go through the block mapped over batches of data sets (threads); "
        f"verified, each run builds its Result and checks it. *Floor*: maneuvers × the crane's loop time / cores. "
        f"Best of the repeats shown (fewer where one took over {THROUGHPUT_BUDGET:g} s).",
        "",
    ]
    lines += table(
        [
            "maneuvers",
            "verify",
            "repeats",
            "wall time",
            "per maneuver",
            "median summary wall_time",
            "floor",
            "wall / floor",
            "failed",
            "verified False",
        ],
        [
            [
                t["count"],
                t["verify"],
                t["repeats"],
                fmt_time(t["total"]),
                fmt_time(t["per_maneuver"]),
                fmt_time(t["median_wall"]),
                f"{fmt_time(t['floor'])} ({t['cores']} cores)",
                f"{t['total'] / t['floor']:.2f}",
                t["failed"],
                t["unverified"],
            ]
            for t in runs
        ],
    )
    for t in runs:
        if t["first_error"]:
            lines += ["", f"First failure (verify={t['verify']}): {t['first_error']}"]
    return lines
