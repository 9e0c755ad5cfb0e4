#!/usr/bin/env python
"""The two other cases of the paper's Table 1: a fully actuated arm and an overactuated point mass.

    python examples/actuation.py [--plot actuation.png] [--dt 0.001]

1. Fully actuated (m = f): the pendubot of examples/robots with both joints driven; its tip moves 1.2 m
   sideways in 2 s.  The tip's two coordinates fix both joint angles, so servocon solves eqs. (4)-(7) pointwise
   (inverse kinematics, then the torques) with nothing integrated.
2. Overactuated (m > f): a 2 kg point mass in the vertical plane under three thrusters at 90, 210 and 330
   degrees, moved 1 m right and 0.5 m up in 2 s.  Three inputs for two coordinates: the minimum-norm allocation
   asks some thrusters to pull (negative thrust); push-only bounds make every thrust >= 0.  A thruster 1 capped
   below what the climb needs is refused at the first time it falls short.

Expected outcome: every solve verifies; the arm's shoulder torque peaks at about 11.3 N m and the elbow's at
4.2 N m; the minimum-norm thrusts go down to about -10 N (pulling), the bounded ones stay >= 0 with the same
net force; thruster 1 capped at 20.5 N is refused from t = 0.209 s, when the climb needs more.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

import servocon

ROBOTS = Path(__file__).resolve().parent / "robots"
# The pointwise solve needs only y~ in C^2 (continuous inputs); C^4 lets the independent check's finite
# differences resolve the motion to ~1e-6 (at C^2 its own error bound near the ends is large).
SMOOTHNESS = 4


def arm() -> servocon.ServoConstraintProblem:
    """The pendubot with both joints driven (passive=[]), the tip's x and z as outputs."""
    return servocon.from_urdf(
        ROBOTS / "pendubot.urdf",
        passive=[],
        outputs=["tip.x", "tip.z"],
        trajectory=servocon.RestToRest([0.6, -1.5], [-0.6, -1.5], 2.0, smoothness=SMOOTHNESS),
        configuration={"shoulder": -0.5, "elbow": 1.0},
    )


def thrusters() -> servocon.ServoConstraintProblem:
    """A point mass moved by three thrusters of fixed directions (columns of B)."""
    angles = np.deg2rad([90.0, 210.0, 330.0])
    model = servocon.MechanicalModel.from_matrices(
        coordinates=["x", "y"],
        inputs=["u1", "u2", "u3"],
        mass_matrix=[["m", 0], [0, "m"]],
        dynamic_forces=[0, 0],
        applied_forces=[0, "-m*g"],
        input_matrix=[np.cos(angles).tolist(), np.sin(angles).tolist()],
        parameters={"m": 2.0, "g": 9.81},
        units={"x": "m", "y": "m", "u1": "N", "u2": "N", "u3": "N", "m": "kg", "g": "m/s^2"},
        name="thrusters",
    )
    trajectory = servocon.RestToRest([0.0, 0.0], [1.0, 0.5], 2.0, smoothness=SMOOTHNESS)
    return servocon.ServoConstraintProblem(model, ["x", "y"], trajectory, output_names=["px", "py"])


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plot", help="write a figure of the torques and thrusts to this file")
    parser.add_argument("--dt", type=float, default=1e-3, help="the output grid's step [s] (exact at any step)")
    args = parser.parse_args(argv)

    robot = arm()
    print(robot.analyze())
    torques = robot.solve(dt=args.dt)
    print(f"arm: peak |tau| {np.max(np.abs(torques.u), axis=0).round(3).tolist()} N m; {torques.verification}")

    mass = thrusters()
    pushing_only = servocon.Allocation(bounds={name: (0.0, math.inf) for name in ("u1", "u2", "u3")})
    free = mass.solve(dt=args.dt, allocation="minimum-norm")
    bounded = mass.solve(dt=args.dt, allocation=pushing_only)
    print(f"thrusters, minimum-norm: least thrust {free.u.min():.3f} N; {free.verification}")
    print(f"thrusters, push only:    least thrust {bounded.u.min():.3f} N; {bounded.verification}")
    capped = servocon.Allocation(bounds={"u1": (0.0, 20.5), "u2": (0.0, math.inf), "u3": (0.0, math.inf)})
    try:
        mass.solve(dt=args.dt, allocation=capped)
    except servocon.RealizationError as refusal:
        print(f"thruster 1 capped at 20.5 N: {refusal}")

    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        figure, axes = plt.subplots(1, 2, figsize=(10, 3.5), layout="constrained")
        for j, name in enumerate(torques.input_names):
            axes[0].plot(torques.t, torques.u[:, j], label=name)
        axes[0].set(xlabel="t [s]", ylabel="torque [N m]", title="fully actuated arm")
        for j, name in enumerate(free.input_names):
            line = axes[1].plot(free.t, free.u[:, j], "--", label=f"{name} minimum-norm")[0]
            axes[1].plot(bounded.t, bounded.u[:, j], color=line.get_color(), label=f"{name} push only")
        axes[1].set(xlabel="t [s]", ylabel="thrust [N]", title="overactuated point mass")
        for ax in axes:
            ax.legend(fontsize="small")
        figure.savefig(args.plot)
        print(f"wrote {args.plot}")


if __name__ == "__main__":
    main()
