#!/usr/bin/env python
"""The arm's design map (Sect. 4.1): the sign of Y and the internal-dynamics class over the geometry of link 2.

    python examples/sweeps/arm_design_map.py [--out-dir DIR] [--points N]

For kappa = 1/3 and 0.5 (P at the centre of link 2, and halfway to its end), over s2/l in [0.1, 0.9] and
J_C2/(m l^2) in [0.01, 0.25] (l = 1 m, m = 2 kg, the paper's link 1): ``Y_start`` is Y = H M^-1 B at rest at
the start of the maneuver, theta1 = theta2 (gamma = 0, the spring relaxed).  There eq. (24) reads
sign Y = sign((1 - kappa)(J_C2 + m s2^2) - kappa m l s2), so the zero contour drawn is the parabola
J_C2/(m l^2) = kappa/(1 - kappa) s2/l - (s2/l)^2.  Along the maneuver theta2 - theta1 changes and so does Y:
points where it crosses zero fail with a ControlSingularityError (ringed on the map).  The map is checked
against the formula before the figures are written.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import servocon

LENGTH, MASS = 1.0, 2.0  # l1 (link 1) and m2 of the arm model


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out-dir", default=".")
    parser.add_argument("--points", type=int, default=9, help="values per axis")
    arguments = parser.parse_args()
    ratios = np.linspace(0.1, 0.9, arguments.points)
    inertias = np.linspace(0.01, 0.25, arguments.points)
    table = servocon.sweep(
        "arm",
        grid={"kappa": [1 / 3, 0.5], "s2": ratios * LENGTH, "JC2": inertias * MASS * LENGTH**2},
        metrics=["Y_start", "internal_dynamics", "realization"],
        dt=2e-3,
        progress=True,
    )
    numerator = (1 - table.kappa) * (table.JC2 + MASS * table.s2**2) - table.kappa * MASS * LENGTH * table.s2
    clear = numerator.abs() > 1e-9  # on the curve Y = 0 itself the sign is rounding
    agree = (np.sign(table.Y_start) == np.sign(numerator))[clear]
    print(f"sign of Y_start agrees with eq. (24) at {int(agree.sum())} of {int(clear.sum())} points")
    out = Path(arguments.out_dir)
    for kappa, label in ((1 / 3, "kappa-1-3"), (0.5, "kappa-0-5")):
        rows = table[np.isclose(table.kappa, kappa)]
        counts = rows.groupby(["internal_dynamics", "ok"]).size().to_dict()
        print(f"kappa = {kappa:.3g}: {counts}")
        for metric in ("Y_start", "internal_dynamics"):
            figure = servocon.plot_map(rows, "s2", "JC2", metric, managed=False, title=f"{metric}, kappa = {kappa:.3g}")
            figure.savefig(out / f"arm-{label}-{metric}.png", dpi=110)
    if not agree.all():
        raise SystemExit("the design map disagrees with eq. (24)")


if __name__ == "__main__":
    main()
