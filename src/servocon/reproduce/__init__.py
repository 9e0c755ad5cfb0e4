"""The paper reproduced in one command: ``servocon reproduce [--out DIR]`` or :func:`run`.

Runs every case study of Blajer, Seifried & Kołodziejczyk (2015) through the public API
(:mod:`servocon.reproduce.cases`), compares each number the paper states with servocon's
(:mod:`servocon.reproduce.numbers`), checks each solve against closed forms derived independently
(:mod:`servocon.reproduce.closed_forms`), draws the figures in the layout of the paper's Figs. 5, 7, 8 and 10
(:mod:`servocon.reproduce.figures`) and writes a report in Markdown and as a self-contained HTML page
(:mod:`servocon.reproduce.report`).

>>> import servocon.reproduce
>>> reproduction = servocon.reproduce.run("out", progress=False)  # doctest: +SKIP
>>> reproduction.ok  # doctest: +SKIP
True
"""

from servocon.reproduce.runner import DEFAULT_OUT, Reproduction, run

__all__ = ["DEFAULT_OUT", "Reproduction", "run"]
