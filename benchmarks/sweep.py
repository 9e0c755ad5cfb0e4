#!/usr/bin/env python
"""Sweep throughput: crane maneuvers per second through ``servocon.sweep`` with summaries, on one and two
local processes, in this process, and on a Dask LocalCluster of two workers (the overhead of Dask against
the local executor on the same sweep); and the cost of the per-point analysis.

    python benchmarks/sweep.py [--points N] [--out benchmarks/results-sweep.md]

The sweep: crane2d (Sect. 4.2) over the load mass mL in [80, 120] kg and the maneuver's duration tau in
[2.5, 4] s (t_end = 1.5 tau), backward Euler on DAE (15), dt = 1 ms, machine code, metrics peak |u| and the
final error (``plan.run_many`` summaries).  Each executor runs the sweep once warm-up (plans prepared, the
disk cache filled) and then timed; the time includes starting the workers, which is part of what a sweep costs.
Writes the markdown atomically and prints it.
"""

from __future__ import annotations

import argparse
import os
import time
import warnings
from pathlib import Path

import numpy as np

import servocon
from servocon.io import write_text_atomic

HERE = Path(__file__).resolve().parent
OPTIONS = {"formulation": "projection", "method": "euler", "dt": 1e-3, "compiled": "jit"}
METRICS = ["peak", "final_error"]


def grid(points: int) -> dict:
    side = max(int(round(np.sqrt(points))), 1)
    return {"mL": np.linspace(80.0, 120.0, side), "tau": np.linspace(2.5, 4.0, max(points // side, 1))}


def timed(executor, workers, axes) -> tuple[float, object]:
    start = time.perf_counter()
    table = servocon.sweep("crane2d", grid=axes, metrics=METRICS, executor=executor, workers=workers, **OPTIONS)
    return time.perf_counter() - start, table


def measure(points: int) -> dict:
    axes = grid(points)
    count = int(np.prod([len(v) for v in axes.values()]))
    rows = []
    timed("serial", None, grid(64))  # warm: the disk cache of derivations and machine code
    for label, executor, workers in (
        ("this process (serial)", "serial", None),
        ("local processes, 1 worker", "processes", 1),
        ("local processes, 2 workers", "processes", 2),
    ):
        seconds, table = timed(executor, workers, axes)
        rows.append(_row(label, seconds, table, count))
    try:
        import distributed
    except ImportError:
        rows.append({"label": "Dask LocalCluster, 2 workers", "skipped": "servocon[dask] is not installed"})
    else:
        start = time.perf_counter()
        with (
            distributed.LocalCluster(
                n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
            ) as cluster,
            distributed.Client(cluster) as client,
        ):
            started = time.perf_counter() - start
            timed(client, None, grid(16))  # the workers prepare their plans
            seconds, table = timed(client, None, axes)
        rows.append(_row("Dask LocalCluster, 2 workers (plans prepared)", seconds, table, count, started))
    analysis = _analysis_cost()
    return {"count": count, "rows": rows, "analysis": analysis, "cores": os.cpu_count()}


def _row(label, seconds, table, count, started=None) -> dict:
    return {
        "label": label,
        "seconds": seconds,
        "rate": count / seconds,
        "failed": int((~table["ok"]).sum()),
        "median": float(np.median(table["solve_time"])),
        "started": started,
    }


def _analysis_cost() -> dict:
    """Seconds per point of the analysis metrics (realization, p, internal dynamics), 16 crane points."""
    axes = {"mL": np.linspace(80.0, 120.0, 16)}
    start = time.perf_counter()
    servocon.sweep(
        "crane2d", grid=axes, metrics=["realization", "p", "internal_dynamics"], executor="serial", **OPTIONS
    )
    with_analysis = time.perf_counter() - start
    start = time.perf_counter()
    servocon.sweep("crane2d", grid=axes, metrics=METRICS, executor="serial", **OPTIONS)
    return {"points": 16, "per_point": (with_analysis - (time.perf_counter() - start)) / 16}


def render(data: dict) -> str:
    lines = [
        "# Sweep throughput",
        "",
        f"`python benchmarks/sweep.py` on {data['cores']} cores: crane2d over mL in [80, 120] kg and tau in "
        f"[2.5, 4] s, {data['count']} points, backward Euler on DAE (15), dt = 1 ms, machine code, metrics "
        "peak |u| and final error (summaries of `plan.run_many`). Wall time of the whole `servocon.sweep` call, "
        "worker start included (the Dask row: on a running cluster whose workers have prepared their plans).",
        "",
        "| executor | wall time | maneuvers/s | × 1 worker | median solve_time | failed |",
        "|---|---|---|---|---|---|",
    ]
    base = next((r["rate"] for r in data["rows"] if r["label"].endswith("1 worker")), None)
    for row in data["rows"]:
        if "skipped" in row:
            lines.append(f"| {row['label']} | skipped: {row['skipped']} | | | | |")
            continue
        ratio = f"{row['rate'] / base:.2f}" if base else "-"
        lines.append(
            f"| {row['label']} | {row['seconds']:.2f} s | {row['rate']:.0f} | {ratio} | "
            f"{row['median'] * 1e3:.2f} ms | {row['failed']} |"
        )
    local = next((r for r in data["rows"] if r["label"].endswith("2 workers")), None)
    dask = next((r for r in data["rows"] if r["label"].startswith("Dask") and "skipped" not in r), None)
    if local and dask:
        lines += [
            "",
            f"Dask against the local executor (2 workers each): {dask['seconds'] / local['seconds']:.2f} × the "
            f"wall time; the LocalCluster itself took {dask['started']:.1f} s to start.",
        ]
    analysis = data["analysis"]
    lines += [
        "",
        f"The analysis metrics (realization, p, internal dynamics) cost {analysis['per_point'] * 1e3:.0f} ms per "
        f"point on top (crane2d, {analysis['points']} points, one process): they are made per point.",
        "",
    ]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=2000)
    parser.add_argument("--out", default=str(HERE / "results-sweep.md"))
    arguments = parser.parse_args()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        text = render(measure(arguments.points))
    write_text_atomic(arguments.out, text)
    print(text)


if __name__ == "__main__":
    main()
