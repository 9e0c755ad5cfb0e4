"""Section 4: the adaptive orthogonal route (CVODES on ODE 13) against CasADi IDAS on the index-1 DAE.

Work-precision on serial-arm n = 3, 10, 20, output every 0.01 s, both at rtol 1e-6 .. 1e-10 (atol = rtol / 100);
the plot goes to ``results-adaptive.png`` (next to the report).
"""

from __future__ import annotations

import time

import numpy as np
from common import fmt_time, log, pyplot, save_plot, table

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


def _sweep_point(problem, kwargs, rtol, repeats, idas, reference, n) -> dict:
    """servocon's CVODES and IDAS at one rtol: best times, errors and steps (IDAS NaN where it failed)."""
    nan = float("nan")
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
    return point


def measure(bench) -> list[dict]:
    """Work-precision of servocon ``method="cvodes"`` and of IDAS on serial-arm n = 3, 10, 20.

    Both run at rtol 1e-6 .. 1e-10 (atol = rtol / 100); accuracy is against servocon's CVODES at rtol 1e-12,
    itself checked against IDAS at REFERENCE_CHECK_RTOL.  The target's comparison: IDAS at rtol 1e-8 reaches
    some error; servocon at the loosest rtol of the sweep that is at least as accurate must not take longer.
    """
    import servocon

    rows = []
    for n in ADAPTIVE_N:
        log(f"adaptive: serial-arm n = {n}")
        problem = servocon.load("serial-arm", n=n)
        problem.analysis()
        kwargs = {"formulation": "ode", "method": "cvodes", "dt": ADAPTIVE_DT}
        reference = problem.solve(rtol=1e-12, atol=1e-14, **kwargs)
        idas = _idas_serial_arm(problem, reference)
        check = idas(REFERENCE_CHECK_RTOL, 1)
        reference_check = float("nan") if check is None else _relative_error(check[2][:, :n], check[3], reference)
        sweep = [_sweep_point(problem, kwargs, rtol, bench.repeats, idas, reference, n) for rtol in ADAPTIVE_RTOLS]
        target = next(p for p in sweep if p["rtol"] == ADAPTIVE_RTOL)
        matching = [p for p in sweep if p["error"] <= target["idas_error"]]  # none if IDAS failed (NaN)
        match = max(matching, key=lambda p: p["rtol"]) if matching else None
        row = {"n": n, "sweep": sweep, "target": target, "match": match, "reference_check": reference_check}
        if match is None:
            bench.flags.append(
                f"adaptive route: no comparison at IDAS's accuracy on serial-arm n = {n} (see section 4)"
            )
        else:
            row["run_ratio"] = target["idas_run"] / match["run"]
            row["call_ratio"] = (target["idas_build"] + target["idas_run"]) / match["call"]
            if row["run_ratio"] < 1:
                bench.flags.append(
                    f"adaptive route slower than IDAS at equal accuracy on serial-arm n = {n} ({row['run_ratio']:.2f}x)"
                )
        rows.append(row)
    return rows


def plot_work_precision(rows, path, repeats: int) -> bool:
    plt = pyplot()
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
    save_plot(plt, fig, path)
    return True


def _servocon_cells(point) -> list:
    """rtol, error, CVODES steps, run and solve() time of one point of the sweep."""
    return [
        f"{point['rtol']:g}",
        f"{point['error']:.1e}",
        point["steps"],
        fmt_time(point["run"]),
        fmt_time(point["call"]),
    ]


def _comparison_row(r) -> list:
    """One n at equal accuracy: IDAS at rtol 1e-8 against servocon's matching point (dashes where none)."""
    t, m = r["target"], r["match"]
    idas = [r["n"], f"{t['idas_error']:.1e}", t["idas_steps"], fmt_time(t["idas_run"])]
    if m is None:
        return [*idas, *["—"] * 8, f"{r['reference_check']:.0e}"]
    return [
        *idas,
        fmt_time(t["idas_build"] + t["idas_run"]),
        *_servocon_cells(m),
        f"**{r['run_ratio']:.1f}**",
        f"{r['call_ratio']:.1f}",
        f"{r['reference_check']:.0e}",
    ]


def render(adaptive, bench) -> list[str]:
    """The section's tables; writes the work-precision plot (``-adaptive.png`` next to the report) first."""
    png = bench.out.with_name(bench.out.stem + "-adaptive.png")
    if plot_work_precision(adaptive, png, bench.repeats):
        bench.written.append(png)
    else:
        png = None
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
        [_comparison_row(r) for r in adaptive],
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
