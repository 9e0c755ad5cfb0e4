"""Section 1: the paper's models with backward Euler (scheme 19 on DAE 15), dt = 1 ms.

servocon's machine-code, virtual-machine and Python loops against the baselines of ``baselines.py``, all measured
in this run on the same grid from the same initial state; the accuracy against each model's reference.
"""

from __future__ import annotations

import re

import numpy as np
from common import (
    AGREEMENT_RTOL,
    DT,
    EXPECTED_LOOPS,
    build_problem,
    fmt_time,
    fmt_us,
    log,
    relative_difference,
    repeat_solve,
    run_child,
    table,
)

PAPER_ROWS = [  # (model, t_end): two-mass with its default d = 0
    ("two-mass", 6.0),
    ("crane2d", 3.0),
    ("arm", 6.0),
]
VARIANTS = [  # (key of the loop, method column)
    ("jit", 'machine code (`compiled="jit"`)'),
    ("vm", "CasADi VM (`compiled=True`)"),
    ("python", "Python loop (`compiled=False`)"),
]


def disk_child(problem, spec, timer, build) -> dict:
    """In a fresh process: one machine-code solve, its block loaded from the disk cache."""
    result, total, loop = timer.solve(problem, **spec["solve"])
    return {
        "build": build,
        "total": total,
        "loop": loop,
        "loop_kind": result.provenance.get("loop"),
        "u_max": float(np.max(np.abs(result.u))),
    }


def reference_for(name, problem, result, idas):
    """(label, reference u on the grid, reference q or None)."""
    t = result.t
    if name == "two-mass" and problem.parameters.get("d", 0.0) == 0.0:
        from servocon.reproduce.closed_forms import chain_flat

        closed = chain_flat(problem, t)  # the report of `servocon reproduce` checks the same closed form
        return "closed form eq. (32)", closed.u, closed.q
    if name == "crane2d":
        flat = problem.solve(formulation="flat", dt=DT, t_end=float(t[-1]))
        if flat.t.shape == t.shape and np.allclose(flat.t, t, rtol=0, atol=1e-12):
            return "servocon formulation='flat' (eq. 21, no discretization error)", flat.u, flat.q
    if idas is not None:
        return f"CasADi IDAS, rtol {idas.info['rtol']:g}, atol {idas.info['atol']:g}", idas.u, idas.q
    return None, None, None


def _servocon_runs(bench, name, problem, kwargs, notes):
    """servocon's three loops: ``{key: repeat_solve data}``, the cold machine-code call and the disk child."""
    import servocon.solvers.compiled as blocks

    timer, repeats = bench.timer, bench.repeats
    log(f"{name}: servocon Python loop (x{repeats})")
    python = repeat_solve(timer, problem, repeats, compiled=False, **kwargs)
    cache_files = list(blocks.cache_directory().glob("*")) if blocks.cache_directory().exists() else []
    log(f"{name}: servocon virtual machine (x{repeats}, disk cache holds {len(cache_files)} files)")
    vm = repeat_solve(timer, problem, repeats, compiled=True, **kwargs)
    log(f"{name}: servocon machine code, cold (empty cache) then x{repeats} warm in memory")
    _, cold_total, cold_loop = timer.solve(problem, compiled="jit", **kwargs)
    jit = repeat_solve(timer, problem, repeats, compiled="jit", **kwargs)
    jit["loop"] = min(jit["loop"], cold_loop)
    log(f"{name}: servocon machine code, warm from the disk cache (fresh process)")
    try:
        disk = run_child({"kind": "warm-jit", "model": name, "solve": dict(kwargs, compiled="jit")}, bench.work)
    except Exception as exc:  # noqa: BLE001 - reported in the table
        disk = None
        notes.append(f"{name}: warm-from-disk child failed: {exc}")
    return {"jit": jit, "vm": vm, "python": python}, (cold_total, cold_loop), disk


def _baselines(bench, name, problem, analysis, reference):
    """``(numpy model, its error against servocon's, {key: BaselineResult}, IDAS result or None, IDAS note)``."""
    import baselines as bl

    repeats = bench.repeats
    steps = len(reference.t) - 1
    q0, v0, u0 = reference.q[0], reference.v[0], reference.u[0]
    actuated = [problem.model.coordinate_names.index(c) for c in reference.provenance["partition"]]
    model = bl.model_for(problem)
    model_error = bl.check_model(model, problem)
    if model_error > 1e-12:
        bench.flags.append(f"{name}: hand-written numpy model differs from servocon's by {model_error:.1e}")
    results = {}
    for key, function in (("fsolve", bl.fsolve_euler), ("newton", bl.newton_euler)):
        log(f"{name}: baseline {key} (x{repeats})")
        runs = [function(model, problem, actuated, DT, steps, q0, v0, u0) for _ in range(repeats)]
        results[key] = min(runs, key=lambda r: r.loop_time)
    idas, idas_note = None, None
    if analysis.realization == "orthogonal" and hasattr(model, "casadi_terms"):
        log(f"{name}: baseline CasADi IDAS (x{repeats})")
        try:
            runs = [bl.idas_index1(model, problem, DT, steps, q0, v0, u0) for _ in range(repeats)]
            idas = min(runs, key=lambda r: r.loop_time)
            results["idas"] = idas
        except Exception as exc:  # noqa: BLE001 - IDAS failure is reported, not fatal
            idas_note = f"IDAS failed: {str(exc).splitlines()[0][:120]}"
    else:
        idas_note = f"n/a ({analysis.realization} realization: no index-1 form)"
    return model, model_error, results, idas, idas_note


def _accuracy(u, u_ref) -> str:
    if u_ref is None:
        return "n/a"
    err = float(np.max(np.abs(u - u_ref)))
    return f"{err:.2e} ({err / max(float(np.max(np.abs(u_ref))), 1e-300):.1e} rel.)"


def measure(bench) -> dict:
    """Every paper model: servocon's rows, the baselines' rows and the notes on references and checks."""
    rows, baseline_rows, notes = [], [], []
    for name, t_end in PAPER_ROWS:
        log(f"paper model {name}: build")
        problem, build = build_problem(name)
        analysis = problem.analysis()
        kwargs = {"formulation": "projection", "method": "euler", "dt": DT, "t_end": t_end}
        runs, (cold_total, cold_loop), disk = _servocon_runs(bench, name, problem, kwargs, notes)
        reference = runs["jit"]["result"]
        _, model_error, results, idas, idas_note = _baselines(bench, name, problem, analysis, reference)
        label, u_ref, _ = reference_for(name, problem, reference, idas)

        for key, label_method in VARIANTS:
            data = runs[key]
            result = data["result"]
            agree = relative_difference(result, reference)
            row_flags = []
            if agree > AGREEMENT_RTOL:
                row_flags.append(f"differs from machine code by {agree:.1e}")
            if data["loop_kind"] != EXPECTED_LOOPS[key]:
                row_flags.append(f"ran the {data['loop_kind']} loop")
            per_step = data["loop"] / data["steps"]
            if key == "jit":
                setup = f"cold {fmt_time(cold_total - cold_loop)}"
                if disk is not None:
                    kind = "" if disk["loop_kind"] == "machine code" else f" ({disk['loop_kind']}!)"
                    setup += f", disk {fmt_time(disk['total'] - disk['loop'])}{kind}"
                setup += f", memory {fmt_time(data['overhead'])}"
            else:
                setup = f"{fmt_time(data['overhead'])}"
            cells = {}
            for bkey in ("fsolve", "newton", "idas"):
                if bkey in results:
                    b = results[bkey]
                    cells[bkey] = f"{fmt_us(b.time_per_step)} (×{b.time_per_step / per_step:.3g})"
                else:
                    cells[bkey] = idas_note if bkey == "idas" else "n/a"
            if row_flags:
                bench.flags.append(f"{name} / {key}: " + "; ".join(row_flags))
            rows.append(
                {
                    "problem": f"{name} (f={problem.n_coordinates}, m={problem.n_inputs}, {analysis.realization})",
                    "method": f"BE/DAE 15, {label_method}",
                    "dt": f"{DT:g}",
                    "steps": data["steps"],
                    "accuracy": _accuracy(result.u, u_ref),
                    "agree": f"{agree:.1e}" + (" **FLAGGED**" if row_flags else ""),
                    "per_step": fmt_us(per_step),
                    "per_step_raw": per_step,
                    "call_per_step": fmt_us(data["total"] / data["steps"]),
                    "build": fmt_time(build),
                    "setup": setup,
                    **cells,
                }
            )
        for bkey, b in results.items():
            same_scheme = bkey != "idas"
            if b.t.shape != reference.t.shape or np.max(np.abs(b.t - reference.t)) > 1e-12:
                bench.flags.append(f"{name} / {b.name}: time grid differs from servocon's")
            agree = relative_difference(b, reference)
            flagged = same_scheme and agree > AGREEMENT_RTOL
            if flagged:
                bench.flags.append(f"{name} / {b.name}: differs from servocon by {agree:.1e}")
            info = ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in b.info.items())
            baseline_rows.append(
                {
                    "problem": name,
                    "baseline": b.name,
                    "per_step": fmt_us(b.time_per_step),
                    "loop": fmt_time(b.loop_time),
                    "accuracy": "(is the reference)"
                    if (bkey == "idas" and label.startswith("CasADi IDAS"))
                    else _accuracy(b.u, u_ref),
                    "agree": f"{agree:.1e}"
                    + (" **FLAGGED**" if flagged else "" if same_scheme else " (different scheme: exact DAE)"),
                    "info": info,
                }
            )
        notes.append(
            f"{name}: reference = {label}; partition q_a = {reference.provenance['partition']}; "
            f"DAE (15) index {reference.provenance['index']}; hand-written numpy model matches servocon's "
            f"M, k, g, B, Phi, H, h to {model_error:.1e}"
            + (f"; disk-cache child: model build {fmt_time(disk['build'])}" if disk else "")
        )
    return {"rows": rows, "baselines": baseline_rows, "notes": notes}


def machine_code_points(data) -> list[dict]:
    """``{name, f, per_step}`` of each model's machine-code row (the triangles of the scaling plot)."""
    points = []
    for r in data["rows"]:
        if "machine code" in r["method"]:
            match = re.match(r"(\S+) \(f=(\d+)", r["problem"])
            points.append({"name": match.group(1), "f": int(match.group(2)), "per_step": r["per_step_raw"]})
    return points


def render(data, bench) -> list[str]:
    lines = ["## 1. Paper models: backward Euler (scheme 19) on DAE (15), dt = 1 ms", ""]
    lines += table(
        [
            "problem",
            "method",
            "dt",
            "steps",
            "max |u − u_ref| (ref. below)",
            "rel. diff. to machine code (q, v, u)",
            "servocon µs/step",
            "call µs/step",
            "model build",
            "servocon setup",
            "fsolve script µs/step (×)",
            "numpy Newton µs/step (×)",
            "CasADi IDAS µs/step (×)",
        ],
        [
            [
                r["problem"],
                r["method"],
                r["dt"],
                r["steps"],
                r["accuracy"],
                r["agree"],
                r["per_step"],
                r["call_per_step"],
                r["build"],
                r["setup"],
                r["fsolve"],
                r["newton"],
                r["idas"],
            ]
            for r in data["rows"]
        ],
    )
    lines += ["", "Baselines (`benchmarks/baselines.py`, same grid and initial state as servocon):", ""]
    lines += table(
        ["problem", "baseline", "µs/step", "loop", "max |u − u_ref|", "rel. diff. to servocon (q, v, u)", "work"],
        [
            [r["problem"], r["baseline"], r["per_step"], r["loop"], r["accuracy"], r["agree"], r["info"]]
            for r in data["baselines"]
        ],
    )
    lines += ["", "References and checks:", ""] + [f"- {n}" for n in data["notes"]]
    return lines
