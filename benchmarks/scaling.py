"""Section 2: serial-arm with n = 2, 5, 10, 20 (and 40 without ``--quick``): cost per step against f.

Both compiled loops (machine code and the CasADi VM) over exactly one compiled block, with the model build and the
compile time, the fitted log-log slope of cost per step against f and the backward error after the compiled Newton.
"""

from __future__ import annotations

import numpy as np
from common import (
    AGREEMENT_RTOL,
    DT,
    EXPECTED_LOOPS,
    build_problem,
    first_line,
    fit_exponent,
    fmt_time,
    fmt_us,
    log,
    pyplot,
    relative_difference,
    repeat_solve,
    save_plot,
    table,
)

SCALING_N_QUICK = [2, 5, 10, 20]
SCALING_N_FULL = [2, 5, 10, 20, 40]
# Steps of the scaling runs: one compiled block of servocon (BLOCK = 1024 steps).  Fewer steps
# would still cost a whole block (the padding steps are computed and discarded).
SCALING_STEPS = 1024


def measure(bench) -> dict:
    """``{"rows": one per n that ran, "skipped": notes on the n that did not}``."""
    timer, repeats, flags = bench.timer, bench.repeats, bench.flags
    rows, skipped = [], []
    kwargs = {"formulation": "projection", "method": "euler", "dt": DT, "t_end": SCALING_STEPS * DT}
    for n in SCALING_N_QUICK if bench.quick else SCALING_N_FULL:
        log(f"serial-arm n = {n}: build")
        try:
            problem, build = build_problem("serial-arm", n=n)
        except Exception as exc:  # noqa: BLE001 - the model may still be in progress
            skipped.append(f"serial-arm n = {n} skipped: {first_line(exc)}")
            log(skipped[-1])
            continue
        n_rep = repeats if n <= 20 else min(repeats, 3)
        try:
            log(f"serial-arm n = {n}: virtual machine (x{n_rep})")
            vm = repeat_solve(timer, problem, n_rep, compiled=True, **kwargs)
            log(f"serial-arm n = {n}: machine code, cold compile + x{n_rep} warm")
            _, cold_total, cold_loop = timer.solve(problem, compiled="jit", **kwargs)
            jit = repeat_solve(timer, problem, n_rep, compiled="jit", **kwargs)
            residual = float(np.median(timer.residuals)) if timer.residuals is not None else float("nan")
            jacobians = timer.jacobians
        except Exception as exc:  # noqa: BLE001
            skipped.append(f"serial-arm n = {n} failed in solve: {first_line(exc)}")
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
    return {"rows": rows, "skipped": skipped}


def plot_scaling(rows, paper, path, repeats: int) -> bool:
    """Cost per step against f (serial-arm, both loops) with the paper models' machine code as triangles."""
    plt = pyplot()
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
    save_plot(plt, fig, path)
    return True


def _fits(scaling) -> list[str]:
    """The fitted cost exponents of both loops and of build + compile."""
    f = np.array([r["f"] for r in scaling], float)
    big = f >= 5
    lines = [""]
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
    return lines


def render(data, bench) -> list[str]:
    """The section's table and fits; writes the plot (``results.png`` next to the report) first."""
    import paper

    scaling = data["rows"]
    png = bench.out.with_suffix(".png")
    if plot_scaling(scaling, paper.machine_code_points(bench.results["paper"]), png, bench.repeats):
        bench.written.append(png)
    else:
        png = None
    lines = [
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
        lines += _fits(scaling)
    for s in data["skipped"]:
        lines += ["", f"- {s}"]
    if png:
        lines += ["", f"![cost per step vs f]({png.name})"]
    return lines
