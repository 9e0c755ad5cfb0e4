#!/usr/bin/env python
"""Sweep throughput: crane maneuvers per second through ``servocon.sweep`` with summaries, on one and two
local processes, in this process, and on a Dask LocalCluster of two workers (the overhead of Dask against
the local executor on the same sweep); and the cost of the per-point analysis.

    python benchmarks/sweep.py [--points N] [--out benchmarks/results-sweep.md]

The sweep: crane2d (Sect. 4.2) over the load mass mL in [80, 120] kg and the load's end point x in [3, 5] m,
the paper's tau = 3 s run to t_end = tau (as benchmarks/plans.py: the crane is flat, after the maneuver it
rests exactly), backward Euler on DAE (15), dt = 1 ms, machine code, metrics peak |u| and the final error
(``plan.run_many`` summaries).  A second table: the same on the model's default t_end = 4.5 s, whose
1.5 s of rest cost more per step than the maneuver (measured and reported, not hidden).  A warm-up sweep
first (plans prepared, the disk cache filled), then each executor timed once; the time includes starting
the workers, which is part of what a sweep costs.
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
from servocon.files.atomic import write_text_atomic

HERE = Path(__file__).resolve().parent
OPTIONS = {"formulation": "projection", "method": "euler", "dt": 1e-3, "compiled": "jit", "t_end": 3.0}
METRICS = ["peak", "final_error"]


def grid(points: int) -> dict:
    side = max(int(round(np.sqrt(points))), 1)
    return {"mL": np.linspace(80.0, 120.0, side), "end_x": np.linspace(3.0, 5.0, max(points // side, 1))}


def timed(executor, workers, axes, **changes) -> tuple[float, object]:
    start = time.perf_counter()
    options = {**OPTIONS, **changes}
    table = servocon.sweep("crane2d", grid=axes, metrics=METRICS, executor=executor, workers=workers, **options)
    return time.perf_counter() - start, table


def measure(points: int) -> dict:
    axes = grid(points)
    count = int(np.prod([len(v) for v in axes.values()]))
    rows = []
    timed("serial", None, grid(64))  # warm: the disk cache of derivations and machine code
    rows.append(_direct(axes, count))
    print(rows[-1], flush=True)
    for label, executor, workers in (
        ("this process (serial)", "serial", None),
        ("local processes, 1 worker", "processes", 1),
        ("local processes, 2 workers", "processes", 2),
    ):
        seconds, table = timed(executor, workers, axes)
        rows.append(_row(label, seconds, table, count))
        print(rows[-1], flush=True)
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
    tail_axes = grid(points // 4)
    seconds, table = timed("processes", 2, tail_axes, t_end=4.5)
    tail = _row("local processes, 2 workers, t_end = 4.5 s", seconds, table, len(table))
    analysis = _analysis_cost()
    memory = _worker_memory()
    return {"count": count, "rows": rows, "analysis": analysis, "cores": os.cpu_count(), "tail": tail, "memory": memory}


def _direct(axes: dict, count: int) -> dict:
    """The floor: the same points through one ``plan.run_many`` call in this process, no sweep around it."""
    from servocon.sweeps.points import grid_points, point_data

    crane = servocon.load("crane2d")
    plan = crane.prepare(**OPTIONS, verify=False)
    names, values = grid_points(axes)
    data = [point_data(crane, names, v) for v in values]
    plan.run_many([d[0] for d in data[:64]], [d[1] for d in data[:64]], summary=True, verify=False)  # warm
    start = time.perf_counter()
    summaries = plan.run_many([d[0] for d in data], [d[1] for d in data], summary=True, verify=False)
    seconds = time.perf_counter() - start
    failed = sum(1 for s in summaries if s.error is not None)
    median = float(np.median([s.wall_time for s in summaries]))
    return {"count": count, "label": "plan.run_many in this process (no sweep)", "seconds": seconds,
            "rate": count / seconds, "failed": failed, "median": median, "started": None}  # fmt: skip


def len_points(row: dict) -> int:
    return row["count"]


def _row(label, seconds, table, count, started=None) -> dict:
    return {
        "count": count,
        "label": label,
        "seconds": seconds,
        "rate": count / seconds,
        "failed": int((~table["ok"]).sum()),
        "median": float(np.median(table["solve_time"])),
        "started": started,
    }


WORKER_MEMORY = """
import json, sys, time
import numpy as np
from servocon.sweeps import worker
from servocon.sweeps.metrics import metric_set
options = json.loads(sys.argv[1])
job = worker.Job(("crane2d", {}), options, ("mL", "end_x"), metric_set(["peak", "final_error"], False), False,
                 ("F", "Mw"))
def peak():  # VmHWM (kB): the peak RSS of this program (ru_maxrss would keep the forking parent's across exec)
    return next(int(line.split()[1]) for line in open("/proc/self/status") if line.startswith("VmHWM"))
worker.prepared(job)
prepared = peak()
rng = np.random.default_rng(0)
chunk = [(i, [float(rng.uniform(80, 120)), float(rng.uniform(3, 5))]) for i in range(1000)]
start = time.perf_counter()
worker.evaluate_chunk(job, chunk)
seconds = time.perf_counter() - start
print(json.dumps([prepared / 1024, peak() / 1024, seconds]))
"""


def _worker_memory() -> dict:
    """Peak RSS (MB) of a fresh worker process after preparing the crane's plan and after a 1000-point chunk."""
    import json
    import subprocess
    import sys

    output = subprocess.run(
        [sys.executable, "-c", WORKER_MEMORY, json.dumps(OPTIONS)], capture_output=True, text=True, check=True
    ).stdout
    prepared, after, seconds = json.loads(output.strip().splitlines()[-1])
    return {"prepared": prepared, "after": after, "chunk_seconds": seconds}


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
        f"`python benchmarks/sweep.py` on {data['cores']} cores (shared with other jobs while measured): crane2d "
        f"over mL in [80, 120] kg and the end point x in [3, 5] m, tau = 3 s, t_end = 3 s, {data['count']} points, "
        "backward Euler on DAE (15), dt = 1 ms, machine code, metrics "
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
    tail = data["tail"]
    lines += [
        "",
        f"To the model's default t_end = 4.5 s (1.5 s of rest after the maneuver), 2 local workers: "
        f"{tail['rate']:.0f} maneuvers/s ({len_points(tail)} points, median solve_time "
        f"{tail['median'] * 1e3:.1f} ms): the steps at rest with the rope vertical cost several times the "
        "steps of the maneuver.",
    ]
    analysis, memory = data["analysis"], data["memory"]
    lines += [
        "",
        f"The analysis metrics (realization, p, internal dynamics) cost {analysis['per_point'] * 1e3:.0f} ms per "
        f"point on top (crane2d, {analysis['points']} points, one process): they are made per point.",
        "",
        f"A fresh worker process: {memory['prepared']:.0f} MB peak RSS after preparing the crane's plan, "
        f"{memory['after']:.0f} MB after a 1000-point chunk, which took {memory['chunk_seconds']:.2f} s "
        f"({memory['chunk_seconds']:.2f} ms per point).",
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
