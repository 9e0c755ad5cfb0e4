#!/usr/bin/env python
"""servocon benchmarks: time per step, setup, accuracy and memory, against baselines measured in the same run.

    python benchmarks/run.py [--quick] [--out benchmarks/results.md] [--repeats N]

Writes the markdown table to ``--out``, the cost-per-step plot next to it
(same name, ``.png``) and the adaptive route's work-precision plot
(``-adaptive.png``), all atomically (temporary file + ``os.replace``), and
prints the table.  Every timing is the best of N repeats (N = 3 with
``--quick``, 5 otherwise).  See ``benchmarks/README.md`` for what is measured.

Sections:

1. the paper's models with backward Euler (scheme 19 on DAE 15), dt = 1 ms:
   servocon's machine-code, virtual-machine and Python loops against the
   baselines of ``benchmarks/baselines.py``;
2. serial-arm n = 2, 5, 10, 20 (40 unless ``--quick``): cost per step against f;
3. peak memory of a 10^6-step run;
4. the adaptive orthogonal route (CVODES on ODE 13) against CasADi IDAS on the
   index-1 DAE, work-precision on serial-arm n = 3, 10, 20.

Exit status 1 if a row is flagged (methods that solve the same scheme disagree
by more than 1e-6 relative, a loop other than the requested one ran, or the
adaptive route is slower than IDAS at equal accuracy).
"""

from __future__ import annotations

import argparse
import datetime
import gc
import json
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path

import numpy as np

from servocon.io import save_figure_atomic, write_text_atomic

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

AGREEMENT_RTOL = 1e-6  # methods solving the same scheme (19) must agree to this, relative
DT = 1e-3
PAPER_ROWS = [  # (model, t_end): two-mass with its default d = 0
    ("two-mass", 6.0),
    ("crane2d", 3.0),
    ("arm", 6.0),
]
SCALING_N_QUICK = [2, 5, 10, 20]
SCALING_N_FULL = [2, 5, 10, 20, 40]
# Steps of the scaling runs: one compiled block of servocon (BLOCK = 1024 steps).  Fewer steps
# would still cost a whole block (the padding steps are computed and discarded).
SCALING_STEPS = 1024
MEMORY_STEPS = 1_000_000
MEMORY_DT = 1e-5
EXPECTED_LOOPS = {"jit": "machine code", "vm": "CasADi virtual machine", "python": "Python"}


def log(message: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {message}", file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------
# Timing of servocon's loop inside a solve() call
# ---------------------------------------------------------------------------


class LoopTimer:
    """Wraps servocon's loop functions (compiled ``run_blocks`` and the Python ``Solver.run``) with a clock,
    so a solve() call splits into loop time and everything else (setup: initial values, formulation,
    step-function build, compile or cache load, post-processing of the result)."""

    def __init__(self):
        self.loop = 0.0
        self.residuals = None
        self.jacobians = float("nan")
        self.available = True
        timer = self
        try:
            import servocon.solvers.base as base
            import servocon.solvers.compiled as blocks

            run_blocks, run = blocks.run_blocks, base.Solver.run

            def timed_run_blocks(*args, **kwargs):
                start = time.perf_counter()
                try:
                    output = run_blocks(*args, **kwargs)
                    timer.residuals = np.asarray(output.errors)  # backward error of each step after Newton
                    timer.jacobians = float(np.mean(output.jacobians))  # Jacobian evaluations per step
                    return output
                finally:
                    timer.loop += time.perf_counter() - start

            def timed_run(self_, *args, **kwargs):
                start = time.perf_counter()
                try:
                    return run(self_, *args, **kwargs)
                finally:
                    timer.loop += time.perf_counter() - start

            blocks.run_blocks = timed_run_blocks
            base.Solver.run = timed_run
        except (ImportError, AttributeError):  # servocon refactored: total time only
            self.available = False

    def solve(self, problem, **kwargs):
        """``(result, total seconds, loop seconds)`` of one ``problem.solve(**kwargs)``."""
        self.loop = 0.0
        self.residuals = None
        gc.collect()
        start = time.perf_counter()
        result = problem.solve(**kwargs)
        total = time.perf_counter() - start
        return result, total, (self.loop if self.available else total)


def repeat_solve(timer, problem, repeats, **kwargs):
    """Best-of-``repeats`` loop and total time; the first call's numbers are returned too."""
    runs = [timer.solve(problem, **kwargs) for _ in range(repeats)]
    result = runs[0][0]
    return {
        "result": result,
        "loop": min(r[2] for r in runs),
        "total": min(r[1] for r in runs),
        "overhead": min(r[1] - r[2] for r in runs),
        "first_total": runs[0][1],
        "first_loop": runs[0][2],
        "loop_kind": result.provenance.get("loop", "?"),
        "steps": len(result.t) - 1,
    }


# ---------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------


def relative_difference(a, b) -> float:
    """max over q, v, u of max|a - b| / max|b| (b: servocon's machine-code result)."""
    worst = 0.0
    for x, y in ((a.q, b.q), (a.v, b.v), (a.u, b.u)):
        if x.shape != y.shape:
            return float("inf")
        worst = max(worst, float(np.max(np.abs(x - y)) / max(float(np.max(np.abs(y))), 1e-300)))
    return worst


def fmt_time(seconds: float) -> str:
    if seconds is None or not np.isfinite(seconds):
        return "n/a"
    if seconds >= 10:
        return f"{seconds:.0f} s"
    if seconds >= 1:
        return f"{seconds:.1f} s"
    if seconds >= 1e-3:
        return f"{seconds * 1e3:.0f} ms" if seconds >= 0.1 else f"{seconds * 1e3:.1f} ms"
    return f"{seconds * 1e6:.0f} µs"


def fmt_us(seconds_per_step: float) -> str:
    us = seconds_per_step * 1e6
    if us >= 100:
        return f"{us:.0f}"
    if us >= 10:
        return f"{us:.1f}"
    return f"{us:.2f}"


def machine_info() -> list[str]:
    import casadi
    import scipy

    import servocon

    cpu = platform.processor() or "(empty)"
    model_name = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                model_name = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        gcc = subprocess.run(
            [os.environ.get("CC", "gcc"), "--version"], capture_output=True, text=True, timeout=10
        ).stdout.splitlines()[0]
    except (OSError, IndexError, subprocess.SubprocessError):
        gcc = "not found"
    try:
        commit = subprocess.run(
            ["git", "-C", str(HERE.parent), "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=10
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(HERE.parent), "status", "--porcelain", "--untracked-files=no", "src"],
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.strip()
        commit = f"{commit}" + (" + uncommitted changes in src/" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        commit = "?"
    try:
        load = " / ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        load = "?"
    return [
        f"- machine: `platform.processor()` = {cpu}; CPU: {model_name or '?'}; `os.cpu_count()` = {os.cpu_count()}; "
        f"{platform.system()} {platform.release()} {platform.machine()}; load average at start {load}",
        f"- Python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}, "
        f"casadi {casadi.__version__}, servocon {servocon.__version__} (git {commit}), C compiler: {gcc}",
    ]


def run_child(spec: dict, work: Path) -> dict:
    """Run ``spec`` in a fresh Python process (same cache directory); the child prints one JSON line."""
    completed = subprocess.run(
        [sys.executable, str(Path(__file__).resolve()), "--_child", json.dumps(spec)],
        capture_output=True,
        text=True,
        cwd=work,
        env=os.environ.copy(),
        timeout=1800,
    )
    lines = [line for line in completed.stdout.splitlines() if line.startswith("{")]
    if completed.returncode != 0 or not lines:
        raise RuntimeError(f"child {spec['kind']} failed: {completed.stderr.strip()[-2000:]}")
    return json.loads(lines[-1])


# ---------------------------------------------------------------------------
# Children (fresh processes)
# ---------------------------------------------------------------------------


def child_main(spec: dict) -> None:
    import servocon

    timer = LoopTimer()
    start = time.perf_counter()
    problem = servocon.load(spec["model"], **spec.get("load", {}))
    _ = problem.compiled  # build the CasADi functions
    problem.analysis()
    build = time.perf_counter() - start
    if spec["kind"] == "warm-jit":
        result, total, loop = timer.solve(problem, **spec["solve"])
        print(
            json.dumps(
                {
                    "build": build,
                    "total": total,
                    "loop": loop,
                    "loop_kind": result.provenance.get("loop"),
                    "u_max": float(np.max(np.abs(result.u))),
                }
            )
        )
    elif spec["kind"] == "memory":
        import resource
        import tracemalloc

        kwargs = dict(spec["solve"])
        # Compile (or load) the block first with a short run on the same dt, so that only the
        # long run is measured.
        warm = dict(kwargs, t_end=kwargs["dt"] * 2048)
        problem.solve(**warm)
        gc.collect()
        # Run A: time and peak RSS, without tracemalloc (it slows the loop: CasADi's DM -> numpy
        # conversion allocates one Python float per number).
        rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
        result, total, loop = timer.solve(problem, **kwargs)
        rss_after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
        del result
        gc.collect()
        # Run B: Python/numpy allocations with tracemalloc.
        tracemalloc.start()
        base_current, _ = tracemalloc.get_traced_memory()
        result, total_traced, _ = timer.solve(problem, **kwargs)
        timer.residuals = None  # the benchmark's own copy of the per-step residuals: not servocon's
        current, peak = tracemalloc.get_traced_memory()
        names = (
            "t",
            "q",
            "v",
            "u",
            "y",
            "y_ref",
            "position_residual",
            "velocity_residual",
            "acceleration_residual",
        )
        arrays = {name: getattr(result, name).nbytes for name in names}
        # The buffers the arrays keep alive (a view keeps its whole base array).
        bases, views = {}, []
        for name in names:
            array = getattr(result, name)
            root = array
            while isinstance(root.base, np.ndarray):
                root = root.base
            bases[id(root)] = root.nbytes
            if root is not array and root.nbytes > array.nbytes:
                views.append(f"{name} {array.shape} is a view of a {root.shape} array")
        steps = len(result.t) - 1
        loop_kind = result.provenance.get("loop")
        f, m = problem.n_coordinates, problem.n_inputs
        del result, root, array
        gc.collect()
        after_delete, _ = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        print(
            json.dumps(
                {
                    "steps": steps,
                    "f": f,
                    "m": m,
                    "total": total,
                    "loop": loop,
                    "total_traced": total_traced,
                    "loop_kind": loop_kind,
                    "traced_retained": current - base_current,
                    "traced_peak": peak - base_current,
                    "traced_after_delete": after_delete - base_current,
                    "rss_before": rss_before,
                    "rss_after": rss_after,
                    "arrays": arrays,
                    "bases": sum(bases.values()),
                    "views": views,
                }
            )
        )
    else:
        raise SystemExit(f"unknown child kind {spec['kind']}")


# ---------------------------------------------------------------------------
# 1. Paper models
# ---------------------------------------------------------------------------


def reference_for(name, problem, result, baselines_module, idas):
    """(label, reference u on the grid, reference q or None)."""
    t = result.t
    if name == "two-mass" and problem.parameters.get("d", 0.0) == 0.0:
        model = baselines_module.TwoMass(problem.parameters)
        q, _, F = model.closed_form(problem.trajectory.derivatives(t, 4))
        return "closed form eq. (32)", F, q
    if name == "crane2d":
        flat = problem.solve(formulation="flat", dt=DT, t_end=float(t[-1]))
        if flat.t.shape == t.shape and np.allclose(flat.t, t, rtol=0, atol=1e-12):
            return "servocon formulation='flat' (eq. 21, no discretization error)", flat.u, flat.q
    if idas is not None:
        return f"CasADi IDAS, rtol {idas.info['rtol']:g}, atol {idas.info['atol']:g}", idas.u, idas.q
    return None, None, None


def paper_rows(timer, repeats, work: Path, flags: list[str]):
    import baselines as bl

    import servocon
    import servocon.solvers.compiled as blocks

    rows, baseline_rows, notes = [], [], []
    for name, t_end in PAPER_ROWS:
        log(f"paper model {name}: build")
        start = time.perf_counter()
        problem = servocon.load(name)
        _ = problem.compiled  # build the CasADi functions
        analysis = problem.analysis()
        build = time.perf_counter() - start
        kwargs = {"formulation": "projection", "method": "euler", "dt": DT, "t_end": t_end}

        log(f"{name}: servocon Python loop (x{repeats})")
        python = repeat_solve(timer, problem, repeats, compiled=False, **kwargs)
        cache_files = list(blocks.cache_directory().glob("*")) if blocks.cache_directory().exists() else []
        log(f"{name}: servocon virtual machine (x{repeats}, disk cache holds {len(cache_files)} files)")
        vm = repeat_solve(timer, problem, repeats, compiled=None, **kwargs)
        log(f"{name}: servocon machine code, cold (empty cache) then x{repeats} warm in memory")
        _, cold_total, cold_loop = timer.solve(problem, compiled="jit", **kwargs)
        jit = repeat_solve(timer, problem, repeats, compiled="jit", **kwargs)
        jit["loop"] = min(jit["loop"], cold_loop)
        log(f"{name}: servocon machine code, warm from the disk cache (fresh process)")
        try:
            disk = run_child({"kind": "warm-jit", "model": name, "solve": dict(kwargs, compiled="jit")}, work)
        except Exception as exc:  # noqa: BLE001 - reported in the table
            disk = None
            notes.append(f"{name}: warm-from-disk child failed: {exc}")
        reference = jit["result"]
        steps = jit["steps"]
        q0, v0, u0 = reference.q[0], reference.v[0], reference.u[0]
        actuated = [problem.model.coordinate_names.index(c) for c in reference.provenance["partition"]]

        model = bl.model_for(problem)
        model_error = bl.check_model(model, problem)
        if model_error > 1e-12:
            flags.append(f"{name}: hand-written numpy model differs from servocon's by {model_error:.1e}")
        results = {}
        for key, function in (("fsolve", bl.fsolve_euler), ("newton", bl.newton_euler)):
            log(f"{name}: baseline {key} (x{repeats})")
            runs = [function(model, problem, actuated, DT, steps, q0, v0, u0) for _ in range(repeats)]
            best = min(runs, key=lambda r: r.loop_time)
            results[key] = best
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

        label, u_ref, q_ref = reference_for(name, problem, reference, bl, idas)
        u_scale = max(float(np.max(np.abs(u_ref))), 1e-300) if u_ref is not None else None

        def accuracy(u, u_ref=u_ref, u_scale=u_scale):
            if u_ref is None:
                return "n/a"
            err = float(np.max(np.abs(u - u_ref)))
            return f"{err:.2e} ({err / u_scale:.1e} rel.)"

        variants = [
            ("jit", 'machine code (`compiled="jit"`)', jit, reference),
            ("vm", "CasADi VM (`compiled=None`)", vm, vm["result"]),
            ("python", "Python loop (`compiled=False`)", python, python["result"]),
        ]
        for key, label_method, data, result in variants:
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
                flags.append(f"{name} / {key}: " + "; ".join(row_flags))
            rows.append(
                {
                    "problem": f"{name} (f={problem.n_coordinates}, m={problem.n_inputs}, {analysis.realization})",
                    "method": f"BE/DAE 15, {label_method}",
                    "dt": f"{DT:g}",
                    "steps": data["steps"],
                    "accuracy": accuracy(result.u),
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
                flags.append(f"{name} / {b.name}: time grid differs from servocon's")
            agree = relative_difference(b, reference)
            flagged = same_scheme and agree > AGREEMENT_RTOL
            if flagged:
                flags.append(f"{name} / {b.name}: differs from servocon by {agree:.1e}")
            info = ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in b.info.items())
            baseline_rows.append(
                {
                    "problem": name,
                    "baseline": b.name,
                    "per_step": fmt_us(b.time_per_step),
                    "loop": fmt_time(b.loop_time),
                    "accuracy": "(is the reference)"
                    if (bkey == "idas" and label.startswith("CasADi IDAS"))
                    else accuracy(b.u),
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
    return rows, baseline_rows, notes


# ---------------------------------------------------------------------------
# 2. Scaling
# ---------------------------------------------------------------------------


def scaling_rows(timer, repeats, sizes, flags):
    import servocon

    rows, skipped = [], []
    kwargs = {"formulation": "projection", "method": "euler", "dt": DT, "t_end": SCALING_STEPS * DT}
    for n in sizes:
        log(f"serial-arm n = {n}: build")
        try:
            start = time.perf_counter()
            problem = servocon.load("serial-arm", n=n)
            _ = problem.compiled  # build the CasADi functions
            problem.analysis()
            build = time.perf_counter() - start
        except Exception as exc:  # noqa: BLE001 - the model may still be in progress
            skipped.append(f"serial-arm n = {n} skipped: {type(exc).__name__}: {str(exc).splitlines()[0][:200]}")
            log(skipped[-1])
            continue
        n_rep = repeats if n <= 20 else min(repeats, 3)
        try:
            log(f"serial-arm n = {n}: virtual machine (x{n_rep})")
            vm = repeat_solve(timer, problem, n_rep, compiled=None, **kwargs)
            log(f"serial-arm n = {n}: machine code, cold compile + x{n_rep} warm")
            _, cold_total, cold_loop = timer.solve(problem, compiled="jit", **kwargs)
            jit = repeat_solve(timer, problem, n_rep, compiled="jit", **kwargs)
            residual = float(np.median(timer.residuals)) if timer.residuals is not None else float("nan")
            jacobians = timer.jacobians
        except Exception as exc:  # noqa: BLE001
            skipped.append(
                f"serial-arm n = {n} failed in solve: {type(exc).__name__}: {str(exc).splitlines()[0][:200]}"
            )
            log(skipped[-1])
            continue
        jit["loop"] = min(jit["loop"], cold_loop)
        agree = relative_difference(vm["result"], jit["result"])
        row_flags = []
        if agree > AGREEMENT_RTOL:
            row_flags.append(f"VM differs from machine code by {agree:.1e}")
        for key, data in (("vm", vm), ("jit", jit)):
            if data["loop_kind"] != EXPECTED_LOOPS[key]:
                row_flags.append(f"{key} ran the {data['loop_kind']} loop")
        if row_flags:
            flags.append(f"serial-arm n = {n}: " + "; ".join(row_flags))
        rows.append(
            {
                "n": n,
                "f": problem.n_coordinates,
                "m": problem.n_inputs,
                "steps": jit["steps"],
                "build": build,
                "vm_step": vm["loop"] / vm["steps"],
                "vm_setup_first": vm["first_total"] - vm["first_loop"],
                "vm_call": vm["overhead"],
                "jit_step": jit["loop"] / jit["steps"],
                "jit_setup_cold": cold_total - cold_loop,
                "jit_call": jit["overhead"],
                "agree": agree,
                "residual": residual,
                "jacobians": jacobians,
                "flagged": bool(row_flags),
            }
        )
    return rows, skipped


# ---------------------------------------------------------------------------
# 4. Adaptive orthogonal route: CVODES on ODE (13) against CasADi IDAS on the index-1 DAE
# ---------------------------------------------------------------------------

ADAPTIVE_N = [3, 10, 20]
ADAPTIVE_RTOL = 1e-8  # the target's tolerance
ADAPTIVE_RTOLS = [1e-6, 1e-7, 1e-8, 1e-9, 1e-10]  # work-precision sweep; atol = rtol / 100 throughout
ADAPTIVE_DT = 0.01  # output grid
# IDAS checks the reference at this rtol: at 1e-12 (atol 1e-14) it stalls at the maneuver's midpoint,
# where the accelerations, algebraic in its DAE, cross zero and atol is below their rounding noise.
REFERENCE_CHECK_RTOL = 1e-11


def _relative_error(q, u, reference) -> float:
    """max over the grid of |q - q_ref| / max|q_ref| and |u - u_ref| / max|u_ref|."""
    scale_q, scale_u = np.max(np.abs(reference.q)), np.max(np.abs(reference.u))
    return float(max(np.max(np.abs(q - reference.q)) / scale_q, np.max(np.abs(u - reference.u)) / scale_u))


def _idas_serial_arm(problem, reference):
    """``rtol -> (build s, best run s, error, steps)`` of ``casadi.integrator('idas')`` on the index-1 DAE
    x = (q, v), z = (u, a), built from servocon's CasADi model functions, started where servocon starts."""
    import baselines as bl
    import casadi as ca

    f, m = problem.n_coordinates, problem.n_inputs
    pv = ca.DM(problem.parameter_vector)

    def terms(q, v):
        M, k, g, B = problem.compiled.dynamics(q, v, pv)
        _, H, h = problem.compiled.outputs(q, v, pv)
        return M, k, g, B, H, h

    dae = bl.index1_dae(problem, terms)
    grid = reference.t
    x0 = np.concatenate([reference.q[0], reference.v[0]])
    z0 = np.concatenate([reference.u[0], np.zeros(f)])  # IDAS computes the consistent a0 (calc_ic)

    def run(rtol, repeats):
        """``(build, run, X, U, steps)``, or None where IDAS fails (reported, not fatal)."""
        options = {"reltol": rtol, "abstol": rtol / 100, "max_num_steps": 1_000_000}
        start = time.perf_counter()
        integrator = ca.integrator("idas_serial_arm", "idas", dae, float(grid[0]), list(grid[1:]), options)
        build = time.perf_counter() - start
        best, out = float("inf"), None
        for _ in range(repeats):
            start = time.perf_counter()
            try:
                out = integrator(x0=x0, z0=z0)
            except RuntimeError as exc:
                log(f"IDAS failed at rtol {rtol:g}: {str(exc).splitlines()[-1][:120]}")
                return None
            best = min(best, time.perf_counter() - start)
        X = np.vstack([x0[None, :], np.array(out["xf"]).T])
        U = np.vstack([reference.u[:1], np.array(out["zf"])[:m].T])
        return build, best, X, U, int(integrator.stats().get("nsteps", -1))

    return run


def adaptive_rows(repeats, flags):
    """Work-precision of servocon ``method="cvodes"`` and of IDAS on serial-arm n = 3, 10, 20.

    Both run at rtol 1e-6 .. 1e-10 (atol = rtol / 100); accuracy is against servocon's CVODES at rtol 1e-12,
    itself checked against IDAS at REFERENCE_CHECK_RTOL.  The target's comparison: IDAS at rtol 1e-8 reaches
    some error; servocon at the loosest rtol of the sweep that is at least as accurate must not take longer.
    """
    import servocon

    nan = float("nan")
    rows = []
    for n in ADAPTIVE_N:
        log(f"adaptive: serial-arm n = {n}")
        problem = servocon.load("serial-arm", n=n)
        problem.analysis()
        kwargs = {"formulation": "ode", "method": "cvodes", "dt": ADAPTIVE_DT}
        reference = problem.solve(rtol=1e-12, atol=1e-14, **kwargs)
        idas = _idas_serial_arm(problem, reference)
        check = idas(REFERENCE_CHECK_RTOL, 1)
        reference_check = nan if check is None else _relative_error(check[2][:, :n], check[3], reference)
        sweep = []
        for rtol in ADAPTIVE_RTOLS:
            call, run, result = float("inf"), float("inf"), None
            for _ in range(repeats):
                start = time.perf_counter()
                result = problem.solve(rtol=rtol, atol=rtol / 100, **kwargs)
                call = min(call, time.perf_counter() - start)
                run = min(run, result.provenance["integration_seconds"])
            point = {
                "rtol": rtol,
                "call": call,
                "run": run,
                "error": _relative_error(result.q, result.u, reference),
                "steps": result.stats.steps,
                "idas_build": nan,
                "idas_run": nan,
                "idas_error": nan,
                "idas_steps": -1,
            }
            measured = idas(rtol, repeats)
            if measured is not None:
                build, idas_run, X, U, idas_steps = measured
                point.update(
                    idas_build=build,
                    idas_run=idas_run,
                    idas_error=_relative_error(X[:, :n], U, reference),
                    idas_steps=idas_steps,
                )
            sweep.append(point)
        target = next(p for p in sweep if p["rtol"] == ADAPTIVE_RTOL)
        matching = [p for p in sweep if p["error"] <= target["idas_error"]]  # none if IDAS failed (NaN)
        match = max(matching, key=lambda p: p["rtol"]) if matching else None
        row = {"n": n, "sweep": sweep, "target": target, "match": match, "reference_check": reference_check}
        if match is None:
            flags.append(f"adaptive route: no comparison at IDAS's accuracy on serial-arm n = {n} (see section 4)")
        else:
            row["run_ratio"] = target["idas_run"] / match["run"]
            row["call_ratio"] = (target["idas_build"] + target["idas_run"]) / match["call"]
            if row["run_ratio"] < 1:
                flags.append(
                    f"adaptive route slower than IDAS at equal accuracy on serial-arm n = {n} ({row['run_ratio']:.2f}x)"
                )
        rows.append(row)
    return rows


def _pyplot():
    """matplotlib's pyplot on the Agg backend, or None without matplotlib (the plots are skipped)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    return plt


def _save(plt, fig, path: Path) -> None:
    fig.tight_layout()
    try:
        save_figure_atomic(fig, path, format="png")
    finally:
        plt.close(fig)


def plot_work_precision(rows, path: Path, repeats: int) -> bool:
    plt = _pyplot()
    if plt is None:
        return False
    from matplotlib.ticker import NullFormatter

    fig, axes = plt.subplots(1, len(rows), figsize=(4.2 * len(rows), 4.0), dpi=120, squeeze=False)
    for ax, row in zip(axes[0], rows, strict=True):
        sweep = row["sweep"]
        error = [p["error"] for p in sweep]
        idas_error = [p["idas_error"] for p in sweep]
        ax.loglog([p["run"] * 1e3 for p in sweep], error, "o-", label="servocon: CVODES run")
        ax.loglog([p["call"] * 1e3 for p in sweep], error, "o--", label="servocon: whole solve()")
        ax.loglog([p["idas_run"] * 1e3 for p in sweep], idas_error, "s-", label="IDAS: run")
        ax.loglog(
            [(p["idas_build"] + p["idas_run"]) * 1e3 for p in sweep], idas_error, "s--", label="IDAS: build + run"
        )
        target = row["target"]
        ax.annotate(
            "IDAS rtol 1e-8",
            (target["idas_run"] * 1e3, target["idas_error"]),
            fontsize=7,
            textcoords="offset points",
            xytext=(4, 4),
        )
        match = row["match"]
        if match is not None:
            ax.loglog([match["run"] * 1e3], [match["error"]], "k*", ms=10)
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_title(f"serial-arm n = {row['n']}", fontsize=9)
        ax.set_xlabel(f"time [ms] (best of {repeats})")
        ax.grid(True, which="both", alpha=0.3)
    axes[0][0].set_ylabel("max relative error of q and u")
    axes[0][0].legend(fontsize=7)
    fig.suptitle(
        "Work-precision, rtol 1e-6 .. 1e-10 (atol = rtol / 100), output every 0.01 s; "
        "★: servocon's point compared with IDAS at rtol 1e-8",
        fontsize=9,
    )
    _save(plt, fig, path)
    return True


def fit_exponent(f, y):
    f, y = np.asarray(f, float), np.asarray(y, float)
    if f.size < 2:
        return float("nan")
    return float(np.polyfit(np.log(f), np.log(y), 1)[0])


def plot_scaling(rows, paper, path: Path, repeats: int) -> bool:
    plt = _pyplot()
    if plt is None:
        return False
    fig, ax = plt.subplots(figsize=(6.4, 4.6), dpi=120)
    if rows:
        f = np.array([r["f"] for r in rows], float)
        for key, label, marker in (("jit_step", "machine code (jit)", "o"), ("vm_step", "CasADi VM", "s")):
            y = np.array([r[key] for r in rows]) * 1e6
            slope = fit_exponent(f[f >= 5], y[f >= 5]) if np.sum(f >= 5) >= 2 else fit_exponent(f, y)
            ax.loglog(f, y, marker + "-", label=f"serial-arm, {label} (slope {slope:.2f} for f ≥ 5)")
        title = f"servocon, backward Euler on DAE (15), dt = 1 ms, {rows[0]['steps']} steps"
    else:
        title = "servocon, backward Euler on DAE (15), dt = 1 ms (serial-arm unavailable)"
    for p in paper:
        ax.loglog([p["f"]], [p["per_step"] * 1e6], "k^", ms=7)
        ax.annotate(p["name"], (p["f"], p["per_step"] * 1e6), textcoords="offset points", xytext=(5, -10), fontsize=8)
    if rows:
        ax.set_xticks([r["f"] for r in rows])
        ax.set_xticklabels([str(r["f"]) for r in rows])
        ax.minorticks_off()
    ax.set_xlabel("degrees of freedom f")
    ax.set_ylabel(f"loop time per step [µs] (best of {repeats})")
    ax.set_title(title, fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, title="▲: paper models, machine code", title_fontsize=8)
    _save(plt, fig, path)
    return True


# ---------------------------------------------------------------------------
# Report
# ---------------------------------------------------------------------------


def table(header: list[str], rows: list[list]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return lines


def _servocon_cells(point) -> list:
    """rtol, error, CVODES steps, run and solve() time of one point of the sweep."""
    return [
        f"{point['rtol']:g}",
        f"{point['error']:.1e}",
        point["steps"],
        fmt_time(point["run"]),
        fmt_time(point["call"]),
    ]


def render_adaptive(adaptive, png) -> list[str]:
    lines = [
        "",
        f"## 4. Adaptive orthogonal route: serial-arm, work-precision at rtol {ADAPTIVE_RTOLS[0]:g} .. "
        f"{ADAPTIVE_RTOLS[-1]:g} (atol = rtol / 100), output every {ADAPTIVE_DT:g} s",
        "",
        "servocon: `solve(formulation='ode', method='cvodes')`, ODE (13) by CVODES; *run* is the CVODES call "
        "(`result.provenance['integration_seconds']`), *solve()* the whole call (initial state, graph, "
        "integrator, inputs and residuals on the grid). IDAS: `casadi.integrator('idas')` on the index-1 DAE "
        "x = (q, v), z = (u, a) built from servocon's CasADi model functions; *run* is the integrator call, "
        "*build + run* adds its construction. Error: max over the grid of |q - q_ref| / max|q_ref| and "
        "|u - u_ref| / max|u_ref|; reference: servocon's CVODES at rtol 1e-12 (its distance to IDAS at rtol "
        f"{REFERENCE_CHECK_RTOL:g} is in the last column). **Equal accuracy**: IDAS at rtol 1e-8 reaches some "
        "error; servocon runs at the loosest rtol of the sweep that is at least as accurate, and the ratios are "
        "IDAS time / servocon time there. A failed IDAS run shows as n/a.",
        "",
    ]
    body = []
    for r in adaptive:
        t, m = r["target"], r["match"]
        if m is None:
            body.append(
                [
                    r["n"],
                    f"{t['idas_error']:.1e}",
                    t["idas_steps"],
                    fmt_time(t["idas_run"]),
                    "—",
                    "—",
                    "—",
                    "—",
                    "—",
                    "—",
                    "—",
                    "—",
                    f"{r['reference_check']:.0e}",
                ]
            )
            continue
        body.append(
            [
                r["n"],
                f"{t['idas_error']:.1e}",
                t["idas_steps"],
                fmt_time(t["idas_run"]),
                fmt_time(t["idas_build"] + t["idas_run"]),
                *_servocon_cells(m),
                f"**{r['run_ratio']:.1f}**",
                f"{r['call_ratio']:.1f}",
                f"{r['reference_check']:.0e}",
            ]
        )
    lines += table(
        [
            "n",
            "IDAS error (rtol 1e-8)",
            "IDAS steps",
            "IDAS run",
            "IDAS build + run",
            "servocon rtol",
            "servocon error",
            "CVODES steps",
            "servocon run",
            "servocon solve()",
            "run / run",
            "build + run / solve()",
            f"reference vs IDAS {REFERENCE_CHECK_RTOL:g}",
        ],
        body,
    )
    lines += ["", "All points of the sweep (time: best of the repeats):", ""]
    lines += table(
        [
            "n",
            "rtol",
            "servocon error",
            "CVODES steps",
            "servocon run",
            "servocon solve()",
            "IDAS error",
            "IDAS steps",
            "IDAS run",
            "IDAS build",
        ],
        [
            [
                r["n"],
                *_servocon_cells(p),
                f"{p['idas_error']:.1e}",
                p["idas_steps"],
                fmt_time(p["idas_run"]),
                fmt_time(p["idas_build"]),
            ]
            for r in adaptive
            for p in r["sweep"]
        ],
    )
    if png:
        lines += ["", f"![work-precision of the adaptive route]({png.name})"]
    return lines


def render(
    *,
    args,
    repeats,
    info,
    paper,
    baseline_rows,
    paper_notes,
    scaling,
    skipped,
    memory,
    flags,
    elapsed,
    adaptive,
    png,
    adaptive_png,
):
    lines = [
        "# servocon benchmarks",
        "",
        f"Generated {datetime.datetime.now().isoformat(timespec='seconds')} by `python benchmarks/run.py"
        + (" --quick" if args.quick else "")
        + f"` in {elapsed:.0f} s. **Every timing is the best of {repeats} repeats**"
        + (f" (serial-arm n > 20: best of {min(repeats, 3)})" if repeats > 3 and not args.quick else "")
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
        "The VM rows are measured before the machine-code block of the problem exists: once it is cached "
        "(in memory or on disk), `compiled=None` (and `True`) run the machine code instead.",
        "",
        "## 1. Paper models: backward Euler (scheme 19) on DAE (15), dt = 1 ms",
        "",
    ]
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
            for r in paper
        ],
    )
    lines += ["", "Baselines (`benchmarks/baselines.py`, same grid and initial state as servocon):", ""]
    lines += table(
        ["problem", "baseline", "µs/step", "loop", "max |u − u_ref|", "rel. diff. to servocon (q, v, u)", "work"],
        [
            [r["problem"], r["baseline"], r["per_step"], r["loop"], r["accuracy"], r["agree"], r["info"]]
            for r in baseline_rows
        ],
    )
    lines += ["", "References and checks:", ""] + [f"- {n}" for n in paper_notes]
    lines += [
        "",
        f"## 2. Scaling: serial-arm, backward Euler on DAE (15), dt = 1 ms, {SCALING_STEPS} steps (one compiled block)",
        "",
    ]
    if scaling:
        lines += table(
            [
                "n",
                "f",
                "m",
                "steps",
                "model build",
                "VM µs/step",
                "VM setup (first call / later)",
                "machine code µs/step",
                "jit setup cold (compile)",
                "jit setup warm",
                "build + compile",
                "median backward error after Newton",
                "Jacobians/step",
                "VM vs machine code",
            ],
            [
                [
                    r["n"],
                    r["f"],
                    r["m"],
                    r["steps"],
                    fmt_time(r["build"]),
                    fmt_us(r["vm_step"]),
                    f"{fmt_time(r['vm_setup_first'])} / {fmt_time(r['vm_call'])}",
                    fmt_us(r["jit_step"]),
                    fmt_time(r["jit_setup_cold"]),
                    fmt_time(r["jit_call"]),
                    fmt_time(r["build"] + r["jit_setup_cold"]),
                    f"{r['residual']:.1e}",
                    f"{r['jacobians']:.3f}",
                    f"{r['agree']:.1e}" + (" **FLAGGED**" if r["flagged"] else ""),
                ]
                for r in scaling
            ],
        )
        f = np.array([r["f"] for r in scaling], float)
        big = f >= 5
        lines.append("")
        for key, label in (("jit_step", "machine code"), ("vm_step", "CasADi VM")):
            y = np.array([r[key] for r in scaling])
            lines.append(
                f"Fitted cost exponent (log-log slope of µs/step vs f), {label}: {fit_exponent(f, y):.2f} over "
                f"f = {', '.join(str(int(x)) for x in f)}"
                + (f"; {fit_exponent(f[big], y[big]):.2f} over f ≥ 5" if big.sum() >= 2 else "")
                + "."
            )
            lines.append("")
        y = np.array([r["build"] + r["jit_setup_cold"] for r in scaling])
        lines.append(f"Fitted exponent of build + compile: {fit_exponent(f, y):.2f}.")
        try:
            import servocon.solvers.compiled as blocks

            lines += [
                "",
                f"The compiled Newton is simplified Newton: the inverse step Jacobian is reused across steps while "
                f"{blocks.STALE_ITERATIONS} iterations converge, else evaluated at the predictor; a step stops at a "
                f"backward error of 1e-13 or a relative increment of {blocks.STALE_RTOL:g}. *Jacobians/step* is the "
                f"fraction of steps that evaluated the Jacobian.",
            ]
        except (ImportError, AttributeError):
            pass
    for s in skipped:
        lines += ["", f"- {s}"]
    if png:
        lines += ["", f"![cost per step vs f]({png.name})"]
    lines += ["", f"## 3. Memory of a {MEMORY_STEPS:,}-step run (two-mass, machine code, dt = {MEMORY_DT:g} s)", ""]
    if isinstance(memory, dict):
        steps = memory["steps"]
        f, m = memory["f"], memory["m"]
        arrays = sum(memory["arrays"].values())
        rss = memory["rss_after"] - memory["rss_before"]
        lines += table(
            ["quantity", "bytes", "bytes/step"],
            [
                [
                    f"(1 + 2f + m + m) · 8: t, q, v, u, y (f = {f}, m = {m})",
                    f"{(1 + 2 * f + 2 * m) * 8 * (steps + 1):,}",
                    f"{(1 + 2 * f + 2 * m) * 8}",
                ],
                [
                    "(1 + 2f + 6m) · 8: what Result exposes (also y_ref and 3 residual levels), `nbytes`",
                    f"{arrays:,}",
                    f"{arrays / steps:.0f}",
                ],
                [
                    "buffers those arrays keep alive (views keep their base arrays)",
                    f"{memory['bases']:,}",
                    f"{memory['bases'] / steps:.0f}",
                ],
                [
                    "retained after solve() with the Result alive (tracemalloc)",
                    f"{memory['traced_retained']:,}",
                    f"{memory['traced_retained'] / steps:.0f}",
                ],
                [
                    "retained after `del result` (tracemalloc)",
                    f"{memory['traced_after_delete']:,}",
                    f"{memory['traced_after_delete'] / steps:.2f}",
                ],
                [
                    "peak during solve() (tracemalloc: Python and numpy allocations)",
                    f"{memory['traced_peak']:,}",
                    f"{memory['traced_peak'] / steps:.0f}",
                ],
                [
                    "peak RSS growth (ru_maxrss after − before; also CasADi's C++ buffers)",
                    f"{rss:,}",
                    f"{rss / steps:.0f}",
                ],
            ],
        )
        extra = memory["traced_retained"] - arrays
        lines += [
            "",
            f"Beyond the exposed arrays the Result keeps {extra:,} bytes ({extra / steps:.0f} B/step): "
            + ("; ".join(memory["views"]) if memory["views"] else "no views")
            + ". Nothing else survives `del result`.",
            "",
            f"Run: {steps:,} steps, loop `{memory['loop_kind']}`, solve() {memory['total']:.1f} s of which loop "
            f"{memory['loop']:.1f} s ({memory['loop'] / steps * 1e6:.2f} µs/step loop, "
            f"{memory['total'] / steps * 1e6:.2f} µs/step call; one run in a fresh process, without tracemalloc; "
            f"the tracemalloc run took {memory['total_traced']:.1f} s).",
        ]
    else:
        lines.append(f"Memory run failed: {memory}")
    lines += render_adaptive(adaptive, adaptive_png)
    lines += ["", "## Flags", ""]
    lines += (
        [f"- **{f}**" for f in flags]
        if flags
        else [
            "None: every method agrees with servocon's machine code to 1e-6 relative, "
            "and every loop was the one requested."
        ]
    )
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
    png = out.with_suffix(".png")
    started = time.perf_counter()
    origin = os.getcwd()
    work = Path(tempfile.mkdtemp(prefix="servocon-bench-"))
    # A fresh, empty compile cache (cold machine-code setup); CasADi's compiler temporaries go to the
    # working directory, so run in the scratch directory.
    os.environ["SERVOCON_CACHE"] = str(work / "cache")
    os.chdir(work)
    flags: list[str] = []
    try:
        info = machine_info()
        timer = LoopTimer()
        if not timer.available:
            flags.append("servocon's loop functions were not found: µs/step are whole calls")
        paper, baseline_rows, paper_notes = paper_rows(timer, repeats, work, flags)
        sizes = SCALING_N_QUICK if args.quick else SCALING_N_FULL
        scaling, skipped = scaling_rows(timer, repeats, sizes, flags)
        adaptive = adaptive_rows(repeats, flags)
        log("memory: 10^6-step run in a fresh process")
        try:
            memory = run_child(
                {
                    "kind": "memory",
                    "model": "two-mass",
                    "solve": {
                        "formulation": "projection",
                        "method": "euler",
                        "dt": MEMORY_DT,
                        "t_end": MEMORY_STEPS * MEMORY_DT,
                        "compiled": "jit",
                    },
                },
                work,
            )
            if memory["loop_kind"] != "machine code":
                flags.append(f"memory run ran the {memory['loop_kind']} loop")
        except Exception as exc:  # noqa: BLE001
            memory = f"{type(exc).__name__}: {exc}"
        paper_points = []
        for r in paper:
            if "machine code" in r["method"]:
                match = re.match(r"(\S+) \(f=(\d+)", r["problem"])
                paper_points.append({"name": match.group(1), "f": int(match.group(2)), "per_step": r["per_step_raw"]})
        out.parent.mkdir(parents=True, exist_ok=True)
        plotted = plot_scaling(scaling, paper_points, png, repeats)
        adaptive_png = out.with_name(out.stem + "-adaptive.png")
        adaptive_plotted = plot_work_precision(adaptive, adaptive_png, repeats)
        text = render(
            args=args,
            repeats=repeats,
            info=info,
            paper=paper,
            baseline_rows=baseline_rows,
            paper_notes=paper_notes,
            scaling=scaling,
            skipped=skipped,
            memory=memory,
            flags=flags,
            elapsed=time.perf_counter() - started,
            adaptive=adaptive,
            png=png if plotted else None,
            adaptive_png=adaptive_png if adaptive_plotted else None,
        )
        write_text_atomic(out, text)
        print(text)
        log(f"wrote {out}" + (f", {png}" if plotted else "") + (f", {adaptive_png}" if adaptive_plotted else ""))
    except Exception:
        traceback.print_exc()
        return 2
    finally:
        os.chdir(origin)
        shutil.rmtree(work, ignore_errors=True)
    return 1 if flags else 0


if __name__ == "__main__":
    sys.exit(main())
