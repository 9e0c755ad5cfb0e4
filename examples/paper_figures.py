"""The case studies of Sects. 4 and 5 in the layout of the paper's Figs. 5, 7, 8 and 10, with the report.

The same as ``servocon reproduce --out OUTDIR``: every case study solved through the public API, the figures
(arm d = 0 / 0.2 N m s/rad, the crane's load motion, the crane ds = dl = 50 / 0 N s/m, the two-mass system
d = 0 / 10 N s/m, the three-mass chain of Sect. 5) and the report comparing each number the paper states.
Run: ``python examples/paper_figures.py [OUTDIR]``.
"""

import sys

import servocon.reproduce


def main(outdir: str = "paper-figures") -> None:
    reproduction = servocon.reproduce.run(outdir)
    for path in reproduction.figures:
        print(path)
    print(f"report: {reproduction.html}, {reproduction.markdown}")
    print(reproduction.summary())


if __name__ == "__main__":
    main(*sys.argv[1:])
