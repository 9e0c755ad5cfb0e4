"""servocon's progress bars: one policy for every bar (off with ``progress=False``, on with ``True``, and by
default when standard error is a terminal), drawn by tqdm on standard error."""

from __future__ import annotations

import sys


def progress_bar(enabled: bool | None, total: float, **options):
    """A tqdm bar over ``total``, or None when the bar is off.

    Parameters
    ----------
    enabled : bool or None
        True: a bar; False: none; None: a bar when standard error is a terminal.
    total : float
        The count the bar completes at.
    **options
        tqdm's options (``desc``, ``unit``, ``initial``, ...).

    Returns
    -------
    tqdm.tqdm or None
    """
    if enabled is None:
        enabled = sys.stderr.isatty()
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, **options)


def time_bar(enabled: bool | None, t0: float, t_end: float, desc: str = "servocon solve"):
    """A bar over the simulated time from ``t0`` to ``t_end`` and its update function ``update(t)``, or
    ``(None, None)`` when the bar is off (see :func:`progress_bar`)."""
    bar = progress_bar(enabled, t_end - t0, unit="s", unit_scale=True, desc=desc, leave=False)
    if bar is None:
        return None, None

    def update(t):
        bar.update(t - t0 - bar.n)

    return bar, update
