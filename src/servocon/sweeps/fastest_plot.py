"""The figure of a :func:`servocon.fastest` search: the limited quantities and the conditions against the duration.

One panel per quantity: an input (or its rate, or a joint velocity), its smallest and largest value over each
run, with the limits as horizontal lines; a condition's minimum over the run, with its zero line.  Feasible
runs are dots, infeasible ones crosses; the fastest feasible duration is a vertical line in every panel.
"""

from __future__ import annotations

import numpy as np

from servocon.exceptions import OptionError


def plot_fastest(found, quantities=None, managed: bool = True):
    """Draw the runs of ``found`` (a :class:`~servocon.sweeps.fastest.Fastest`).

    ``quantities``: the names to draw (default: every limited quantity and every condition whose minimum varies
    with the duration).  Returns the figure (through pyplot when ``managed``; a bare Figure for files otherwise).
    """
    names = _names(found, quantities)
    if managed:
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(len(names), 1, sharex=True, figsize=(6.4, 2.4 * len(names) + 0.8), squeeze=False)
    else:
        from matplotlib.figure import Figure

        fig = Figure(figsize=(6.4, 2.4 * len(names) + 0.8))
        axes = fig.subplots(len(names), 1, sharex=True, squeeze=False)
    limits = _limits(found)
    for ax, name in zip(axes[:, 0], names, strict=True):
        runs = [(tau, values[name], ok) for tau, values, ok in found.evaluated if name in values]
        taus, ok = np.array([r[0] for r in runs]), np.array([r[2] for r in runs], dtype=bool)
        # A limited quantity's largest and smallest value over each run; a condition's minimum.
        values = np.array([np.atleast_1d(r[1]) for r in runs])
        for j, column in enumerate(values.T):
            ax.plot(taus, column, color="0.6", lw=1, zorder=1)
            ax.plot(taus[ok], column[ok], "o", color="tab:green", ms=4, label="feasible" if j == 0 else None)
            ax.plot(taus[~ok], column[~ok], "x", color="tab:red", ms=5, label="infeasible" if j == 0 else None)
        for bound in limits.get(name, (0.0,)):
            ax.axhline(bound, color="k", lw=0.8, ls="--")
        if name in limits:  # runs far beyond the limits (near a singular duration) would flatten the rest
            lo, hi = limits[name]
            width = hi - lo or max(abs(hi), 1.0)
            ax.set_ylim(max(np.min(values), lo - width / 2), min(np.max(values), hi + width / 2))
        if found.duration is not None:
            ax.axvline(found.duration, color="tab:blue", lw=1, label=f"fastest: {found.duration:.4g} s")
        ax.set_ylabel(f"{name}: smallest, largest" if name in limits else f"smallest {name}")
        ax.set_xscale("log")
    axes[0, 0].legend(fontsize="small")
    axes[-1, 0].set_xlabel("duration of the maneuver [s]")
    title = "no feasible duration" if found.duration is None else f"limited by {found.limiting}"
    axes[0, 0].set_title(title)
    fig.tight_layout()
    return fig


def _limits(found) -> dict:
    """``{quantity: (lo, hi)}`` of the limits of the search's verified result."""
    records = {} if found.result is None else found.result.provenance.get("limits", {})
    return {name: (r["lo"], r["hi"]) for name, r in records.items()}


def _names(found, quantities) -> list[str]:
    seen = {name for _, values, _ in found.evaluated for name in values}
    if quantities is not None:
        unknown = sorted(set(quantities) - seen)
        if unknown or not quantities:
            raise OptionError(
                f"The search has no values of {', '.join(unknown) or '(none given)'}; it has {', '.join(sorted(seen))}."
            )
        return list(quantities)
    limited = set(_limits(found))

    def varies(name: str) -> bool:
        values = np.array([np.min(v[name]) for _, v, _ in found.evaluated if name in v])
        return values.size > 1 and np.ptp(values) > 1e-9 * max(np.max(np.abs(values)), 1e-300)

    names = [n for n in sorted(seen) if n in limited] + [n for n in sorted(seen) if n not in limited and varies(n)]
    if not names:
        raise OptionError("The search made no run with a result: there is nothing to draw.")
    return names
