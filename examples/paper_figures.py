"""The case studies of Sect. 4 in the layout of the paper's Figs. 5, 8 and 10.

Each figure overlays the undamped (solid) and damped (dashed) solution:
arm (d = 0 / 0.2 N m s/rad), crane (ds = dl = 0 / 50 N s/m), two-mass system
(d = 0 / 10 N s/m).  Run: ``python examples/paper_figures.py [OUTDIR]``.
"""

import sys
from pathlib import Path

import servocon
from servocon.io import save_figure_atomic

CASES = {
    "fig5_arm": ("arm", {"d": 0.2}, "d = 0", "d = 0.2 N m s/rad"),
    "fig8_crane": ("crane2d", {"ds": 50.0, "dl": 50.0}, "ds = dl = 0", "ds = dl = 50 N s/m"),
    "fig10_two_mass": ("two-mass", {"d": 10.0}, "d = 0", "d = 10 N s/m"),
}


def main(outdir: str = ".") -> None:
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    for filename, (model, damping, undamped_label, damped_label) in CASES.items():
        undamped = servocon.load(model).solve(method="bdf3")
        damped = servocon.load(model, **damping).solve(method="bdf3")
        fig = undamped.plot(others=[damped], labels=[undamped_label, damped_label])
        save_figure_atomic(fig, out / f"{filename}.png", dpi=110)
        print(f"{out / filename}.png: {model}, {undamped_label} vs {damped_label}")


if __name__ == "__main__":
    main(*sys.argv[1:])
