#!/usr/bin/env python
"""How fast can the crane move its load between the paper's stations (Sect. 4.2) without exceeding its trolley
drive and without slackening the rope?

    python examples/crane_fastest.py [--limit 2000] [--out crane-fastest.png]

The load goes from (0, 4) m to (5, 1.5) m on the rest-to-rest polynomial of eq. (26), scaled to a duration tau.
servocon.fastest scans tau, refines the shortest feasible one within the trolley force limit |F| <= LIMIT and the
model's condition cable tension > 0, and says what binds and when.  The figure shows the trolley force's range
and the smallest cable tension of every run against tau, with the limits and the fastest duration marked.
"""

from __future__ import annotations

import argparse

import matplotlib

matplotlib.use("Agg")

import servocon  # noqa: E402
from servocon.files.atomic import save_figure_atomic  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--limit", type=float, default=2000.0, help="trolley force limit |F| <= LIMIT [N]")
    parser.add_argument("--out", default="crane-fastest.png")
    arguments = parser.parse_args()
    crane = servocon.load("crane2d")
    found = servocon.fastest(crane, limits={"F": (-arguments.limit, arguments.limit)}, between=(1.0, 10.0), grid=16)
    print(found)
    print(f"fastest duration {found.duration:.4g} s, limited by {found.limiting} at t = {found.time:.3g} s")
    tension = found.result.provenance["conditions"]["cable tension"]["minimum"]
    print(f"at that duration: smallest cable tension {tension:.4g} N, {found.runs} plan runs")
    save_figure_atomic(found.plot(["F", "cable tension"], managed=False), arguments.out, dpi=100)
    print(f"figure written to {arguments.out}")


if __name__ == "__main__":
    main()
