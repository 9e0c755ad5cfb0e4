#!/usr/bin/env python
"""The paper's two-mass system (Sect. 4.3) following a sampled path: the output s, the position of the second
mass, read from examples/two_mass_path.csv (a column t and a column s, 100 samples per second).

    python examples/two_mass_samples.py [--plot two-mass-samples.png]

The table is a planned path exported at 100 Hz with 12 decimals: s = 0.5 + 1.5 sin^6(pi t / 6) m for
0 <= t <= 6 s (out and back, at rest at both ends); after the table the output holds its last value.
``servocon.Samples`` fits it with a spline of the smoothness the solve needs; the same path given as an
expression of t is the reference.

Expected outcome: the solve verifies; the force F from the samples agrees with the force from the expression
within 1e-2 of its peak (5.8e-3 measured, largest at the two ends of the table, where the interpolating spline
is not held at rest; in between the spline's error is far smaller); the run ends at rest with |F| < 1e-9 N.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import servocon

TABLE = Path(__file__).resolve().parent / "two_mass_path.csv"
PATH = "0.5 + 1.5*sin(pi*t/6)**6"  # what the table samples, for 0 <= t <= 6 s
T_END = 8.0


def solve(dt: float = 0.005):
    """The results on the sampled path and on the same path as an expression: ``(sampled, exact)``."""
    problem = servocon.load("two-mass")
    sampled = problem.with_trajectory(servocon.Samples.from_csv(TABLE, outputs=["s"]), default_t_end=T_END)
    exact = problem.with_trajectory(servocon.Expression({"s": PATH}, t_end=6.0))  # the formula holds to 6 s
    return sampled.solve(dt=dt), exact.solve(dt=dt)


def force_difference(sampled, exact) -> float:
    """The largest difference of the two forces F, relative to the peak of the exact one."""
    n = exact.t.size  # the exact run ends with its formula at 6 s; both runs share the time grid up to there
    peak = np.max(np.abs(exact.u[:, 0]))
    return float(np.max(np.abs(sampled.u[:n, 0] - exact.u[:, 0])) / peak)


def plot(sampled, exact, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, (output, force) = plt.subplots(2, 1, figsize=(7, 5), sharex=True, layout="constrained")
    output.plot(sampled.t, sampled.y[:, 0], label="s from the samples")
    output.set(ylabel="s [m]")
    output.legend()
    force.plot(exact.t, exact.u[:, 0], label="F, path as an expression")
    force.plot(sampled.t, sampled.u[:, 0], "--", label="F, path from the samples")
    force.set(xlabel="t [s]", ylabel="F [N]")
    force.legend()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plot", default="two-mass-samples.png")
    parser.add_argument("--dt", type=float, default=0.005)
    arguments = parser.parse_args()
    sampled, exact = solve(arguments.dt)
    print(sampled)
    print(f"F from the samples against F from the expression: {force_difference(sampled, exact):.2e} of its peak")
    plot(sampled, exact, arguments.plot)
    print(f"figure written to {arguments.plot}")


if __name__ == "__main__":
    main()
