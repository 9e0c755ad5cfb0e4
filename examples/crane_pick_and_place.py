#!/usr/bin/env python
"""The paper's crane (Sect. 4.2) as a pick-and-place: the load visits three stations and passes an obstacle
between the first two through two via points, with the feedforward inputs that make it do so.

    python examples/crane_pick_and_place.py [--plot crane-pick-and-place.png] [--dt 0.005]

The load's position (x, z), z the depth below the trolley, passes through every waypoint at its time and rests
at the three stations (stops), a path of scipy B-splines (``servocon.Waypoints``).  The figure shows the path
with the obstacle and the stations, and the trolley force F and winch torque Mw.

Expected outcome: the solve verifies (equations of motion, tracking, forward simulation of the plant); the load
clears the obstacle's top by about 1.1 m; at the end it rests at station C (velocities below 1e-9 m/s) and the
inputs are the static ones, F = 0 and Mw = mL g rW = 98.1 N m (to 1e-6 relative).
"""

from __future__ import annotations

import argparse

import servocon

# Waypoints of the load: t [s], x [m], z [m] (depth below the trolley; the rope is 4 m long at station A).
STATIONS = {"A": (0.0, 0.0, 4.0), "B": (7.0, 5.0, 3.5), "C": (10.0, 8.0, 3.0)}
VIA = [(2.5, 1.5, 2.2), (4.5, 3.5, 2.2)]  # lifted over the obstacle between A and B
# The obstacle between A and B: x from 2 m to 3 m, its top 2.8 m below the trolley's rail.
OBSTACLE = {"x": (2.0, 3.0), "top": 2.8}


def waypoints() -> servocon.Waypoints:
    """The path A -> via -> via -> B -> C, resting at the stations (rows 0, 3 and 4)."""
    a, b, c = STATIONS.values()
    rows = [a, *VIA, b, c]
    times = [row[0] for row in rows]
    points = [row[1:] for row in rows]
    return servocon.Waypoints(times, points, stops=[0, 3, 4])


def clearance(result) -> float:
    """How far the load stays above the obstacle's top while it is over the obstacle [m] (< 0: it hits)."""
    x, z = result.y[:, 0], result.y[:, 1]
    over = (x >= OBSTACLE["x"][0]) & (x <= OBSTACLE["x"][1])
    return float(OBSTACLE["top"] - z[over].max())


def solve(dt: float = 0.005):
    """The crane's inverse dynamics on the pick-and-place path, verified; returns the Result."""
    problem = servocon.load("crane2d").with_trajectory(waypoints(), default_t_end=STATIONS["C"][0] + 1.0)
    return problem.solve(dt=dt)


def plot(result, path: str) -> None:
    """The load's path with the obstacle and the stations, and the inputs over time, saved to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    figure, (space, inputs) = plt.subplots(1, 2, figsize=(11, 4), layout="constrained")
    (x0, x1), top = OBSTACLE["x"], OBSTACLE["top"]
    space.add_patch(Rectangle((x0, -4.5), x1 - x0, 4.5 - top, color="0.7", label="obstacle"))
    space.plot(result.y[:, 0], -result.y[:, 1], label="load")
    for name, (_, x, z) in STATIONS.items():
        space.plot(x, -z, "ks")
        space.annotate(name, (x, -z), textcoords="offset points", xytext=(4, -12))
    space.plot([v[1] for v in VIA], [-v[2] for v in VIA], "o", color="C1", label="via points")
    space.set(xlabel="x [m]", ylabel="height below the rail, -z [m]", title="load path", ylim=(-4.5, 0))
    space.legend(loc="lower right")
    inputs.plot(result.t, result.u[:, 0], label="F [N]")
    inputs.plot(result.t, result.u[:, 1], label="Mw [N m]")
    inputs.set(xlabel="t [s]", title="feedforward inputs")
    inputs.legend()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plot", default="crane-pick-and-place.png")
    parser.add_argument("--dt", type=float, default=0.005)
    arguments = parser.parse_args()
    result = solve(arguments.dt)
    print(result)
    print(f"clearance over the obstacle: {clearance(result):.3f} m; final inputs F, Mw = {result.u[-1].round(6)}")
    plot(result, arguments.plot)
    print(f"figure written to {arguments.plot}")


if __name__ == "__main__":
    main()
