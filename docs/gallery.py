"""Draw the figures of docs/gallery.md into docs/gallery/: one of each kind of figure servocon draws.

Run from the repository root: ``python docs/gallery.py``.  The steps are coarse and the resolution low, so
that the committed PNG files stay small; the figures look the same at the default step.
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import servocon  # noqa: E402
from servocon.routes.stable_inversion.plot import causal_until_failure, plot_stable_inversion  # noqa: E402
from servocon.sweeps import plot_map  # noqa: E402

DPI = 60


def save(figure, directory: Path, name: str) -> None:
    figure.savefig(directory / name, dpi=DPI)
    plt.close(figure)


def main(directory: Path) -> None:
    directory.mkdir(parents=True, exist_ok=True)
    crane = servocon.load("crane2d")
    save(crane.solve(dt=1e-2).plot(), directory, "result-crane2d.png")

    plant = servocon.Plant(parameters={"mL": 110}, offset={"xT": 0.05})
    run = servocon.track(crane, controller="flat-feedback", plant=plant, bandwidth=10, dt=1e-2, progress=False)
    save(run.plot(), directory, "tracking-crane2d.png")

    arm = servocon.load("arm", kappa=0.5)
    stable = arm.solve(formulation="stable-inversion", dt=1e-2)
    causal, _ = causal_until_failure(arm, dt=1e-2)
    save(plot_stable_inversion(stable, causal), directory, "stable-inversion-arm.png")

    table = servocon.sweep(
        "arm", grid={"kappa": [0.5], "s2": np.linspace(0.1, 0.9, 5), "JC2": np.linspace(0.02, 0.5, 5)},
        metrics=["Y_start"], executor="serial", dt=1e-2, progress=False,
    )  # fmt: skip
    save(plot_map(table, "s2", "JC2", "Y_start"), directory, "sweep-arm.png")
    fastest_figure(directory)


def fastest_figure(directory: Path) -> None:
    """The crane's shortest move within |F| <= 2000 N and a taut rope (examples/crane_fastest.py)."""
    found = servocon.fastest(servocon.load("crane2d"), limits={"F": (-2000, 2000)}, between=(1.0, 10.0), grid=16)
    save(found.plot(["F", "cable tension"]), directory, "fastest-crane2d.png")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parent / "gallery")
