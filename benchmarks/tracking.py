#!/usr/bin/env python
"""Closed-loop tracking benchmark: what a ``servocon.track`` run of the crane maneuver costs, against baselines
measured in the same run, and what the loop does with a perturbed plant and with measurement noise.

    python benchmarks/tracking.py [--repeats N] [--out benchmarks/results-tracking.md]

* Cost: each controller on the paper's crane maneuver (4.5 s, a 10 % heavier load and a 5 cm trolley offset),
  warm (the compiled functions built by a first run), best of N; the baselines are the warm inverse solve
  ``crane.solve()`` (what the feedforward costs) and the open-loop plant simulation of that feedforward
  (``servocon.verification.simulate.simulate``, the same plant without a controller).
* Tracking: the metrics of each controller on that scenario.
* Noise: the RMS tracking error of the flat feedback against the standard deviation of the measurement noise.

Writes the markdown atomically and prints it.
"""

from __future__ import annotations

import argparse
import time
import warnings
from pathlib import Path

import numpy as np

import servocon
from servocon.files.atomic import write_text_atomic
from servocon.tracking.compare import compare
from servocon.verification.simulate import simulate

HERE = Path(__file__).resolve().parent
PLANT = {"parameters": {"mL": 110.0}, "offset": {"xT": 0.05}}
BANDWIDTH = 10.0  # 1/s: fast against the pendulum (sqrt(g / l) = 1.6..2.6 1/s), slow against 1 kHz
NOISE_LEVELS = (0.0, 1e-5, 1e-4, 1e-3, 3e-3)


def best_of(repeats: int, run) -> tuple[float, object]:
    times, value = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        value = run()
        times.append(time.perf_counter() - start)
    return min(times), value


def measure(repeats: int) -> dict:
    crane = servocon.load("crane2d")
    feedforward = crane.solve(formulation="flat", progress=False)
    data = {"rows": []}
    data["solve"], _ = best_of(repeats, lambda: crane.solve(progress=False))
    data["simulate"], _ = best_of(repeats, lambda: simulate(crane, feedforward))
    for name in ("feedforward", "flat-feedback", "dae"):
        options = {"plant": PLANT, "feedforward": feedforward}
        if name != "feedforward":
            options["bandwidth"] = BANDWIDTH
        servocon.track(crane, controller=name, **options)  # warm: the compiled functions are built
        seconds, result = best_of(
            repeats, lambda name=name, options=options: servocon.track(crane, controller=name, **options)
        )
        data["rows"].append(
            {
                "controller": name,
                "seconds": seconds,
                "points": result.t.size,
                "loop": result.provenance["loop"],
                "metrics": result.metrics,
            }
        )
    _, table = compare(crane, ("feedforward", "flat-feedback", "dae"), plant=PLANT, bandwidth=BANDWIDTH)
    data["table"] = table
    data["noise"] = []
    for sigma in NOISE_LEVELS:
        result = servocon.track(crane, controller="flat-feedback", bandwidth=5.0, plant={"noise": sigma, "seed": 1})
        data["noise"].append(
            (sigma, result.metrics["rms_error_x"], result.metrics["rms_error_z"], result.metrics["peak_rate_F"])
        )
    return data


def render(data: dict, repeats: int) -> str:
    lines = [
        "# Closed-loop tracking benchmark",
        "",
        f"Machine: see `benchmarks/results.md`. Best of {repeats} warm runs; crane2d, the paper's maneuver "
        f"(3 s, run to 4.5 s), plant mL = 110 kg (model 100 kg) and a 5 cm trolley offset, "
        f"bandwidth {BANDWIDTH:g} 1/s.",
        "",
        f"Baselines in the same run: warm `crane.solve()` {data['solve'] * 1e3:.1f} ms; open-loop plant "
        f"simulation of the feedforward (`servocon.verification.simulate.simulate`, DOP853) "
        f" {data['simulate'] * 1e3:.1f} ms.",
        "",
        "| controller | loop | points | wall time | per point | vs simulate |",
        "|---|---|---|---|---|---|",
    ]
    for r in data["rows"]:
        lines.append(
            f"| {r['controller']} | {r['loop']} | {r['points']} | {r['seconds']:.2f} s | "
            f"{r['seconds'] / r['points'] * 1e6:.0f} µs | {r['seconds'] / data['simulate']:.1f}x |"
        )
    table = data["table"]
    lines += ["", "## Tracking on the perturbed plant", "", "| metric | " + " | ".join(table.index) + " |"]
    lines.append("|---" * (len(table.index) + 1) + "|")
    lines += [f"| {c} | " + " | ".join(f"{v:.3g}" for v in table[c]) + " |" for c in table.columns]
    lines.append("")
    lines += ["## Measurement noise (flat feedback, bandwidth 5 1/s, 1 kHz, seed 1)", ""]
    lines += ["| noise σ | RMS error x [m] | RMS error z [m] | peak rate of F [N/s] |", "|---|---|---|---|"]
    lines += [f"| {s:g} | {x:.3g} | {z:.3g} | {r:.3g} |" for s, x, z, r in data["noise"]]
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default=str(HERE / "results-tracking.md"))
    args = parser.parse_args()
    warnings.simplefilter("ignore", servocon.ServoconWarning)
    text = render(measure(args.repeats), args.repeats)
    write_text_atomic(args.out, text)
    print(text)
    return 0


if __name__ == "__main__":
    np.set_printoptions(precision=4)
    raise SystemExit(main())
