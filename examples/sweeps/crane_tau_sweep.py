#!/usr/bin/env python
"""How short can the crane's maneuver be (Sect. 4.2)?  The peak trolley force and the minimum cable tension
against the maneuver time tau.

    python examples/sweeps/crane_tau_sweep.py [--out crane-tau.csv] [--workers N]

The paper's maneuver (load from (0, 4) m to (5, 1.5) m) with tau from 1.5 s to 6 s; t_end = 1.5 tau.  The
cable tension comes from the model's validity condition (its minimum over the run is in the Result's
provenance), so this sweep runs each point alone (a Result each) instead of summaries.
"""

from __future__ import annotations

import argparse

import numpy as np

import servocon

FORCE_LIMIT = 1000.0  # N: an example limit of the trolley drive


def min_cable_tension(result) -> float:
    """The smallest cable tension over the run, N (module level: worker processes pickle it by name)."""
    return result.provenance["conditions"]["cable tension"]["minimum"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="crane-tau.csv")
    parser.add_argument("--workers", type=int, default=None)
    arguments = parser.parse_args()
    table = servocon.sweep(
        "crane2d",
        grid={"tau": np.linspace(1.5, 6.0, 19)},
        metrics=["peak", min_cable_tension],
        workers=arguments.workers,
        out=arguments.out,
        progress=True,
    )
    print(table[["tau", "peak_F", "peak_Mw", "min_cable_tension", "ok"]].to_string(float_format="%.4g"))
    fast = table[table.ok & (table.peak_F <= FORCE_LIMIT)]
    if len(fast):
        print(f"shortest tau with peak |F| <= {FORCE_LIMIT:g} N: {fast.tau.min():.3g} s")
    failed = table[~table.ok]
    for row in failed.itertuples():
        print(f"tau = {row.tau:.3g} s failed: {row.error[:120]}")


if __name__ == "__main__":
    main()
