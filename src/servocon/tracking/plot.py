"""Figures of closed-loop runs: per output ``y~`` against ``y`` and the tracking error, per input ``u`` (and the
feedforward ``u~`` it corrects), for one run or several controllers on the same scenario."""

from __future__ import annotations

from collections.abc import Sequence

from servocon.exceptions import OptionError
from servocon.model.units import with_unit


def plot_tracking(
    results: Sequence, labels: Sequence[str] | None = None, title: str | None = None, managed: bool = True
):
    """Three rows of panels, one column per output / input: ``y~`` (dashed) and ``y`` of each run, the
    error ``y~ - y``, and the inputs with the feedforward ``u~`` (dotted); axes in the units of the model.  A
    dotted vertical line marks the end of the maneuver.  ``managed``: through pyplot (``plt.show()``,
    Jupyter), else a bare Figure (as :func:`servocon.results.plotting.plot_result`)."""
    from servocon.results.plotting import new_figure

    results = list(results)
    labels = list(labels) if labels is not None else [r.controller for r in results]
    if len(labels) != len(results):
        raise OptionError(f"got {len(labels)} labels for {len(results)} runs: give one label per run.")
    first = results[0]
    units = dict(first.units)
    outputs, inputs = list(first.output_names), list(first.input_names)
    columns = max(len(outputs), len(inputs))
    fig = new_figure((4.2 * columns, 7.5), managed)
    axes = fig.subplots(3, columns, sharex=True, squeeze=False)
    end = first.provenance.get("maneuver_end")
    for j, name in enumerate(outputs):
        ax = axes[0, j]
        ax.plot(first.t, first.y_ref[:, j], "k--", lw=1.2, label="prescribed y~")
        for r, label in zip(results, labels, strict=True):
            ax.plot(r.t, r.y[:, j], lw=1.0, label=label)
            axes[1, j].plot(r.t, r.error[:, j], lw=1.0, label=label)
        ax.set_ylabel(with_unit(name, units.get(name, "")))
        axes[1, j].set_ylabel(with_unit(f"error {name}", units.get(name, "")))
        axes[1, j].axhline(0.0, color="0.6", lw=0.6)
    for j, name in enumerate(inputs):
        ax = axes[2, j]
        ax.plot(first.t, first.u_feedforward[:, j], ":", color="0.3", lw=1.2, label="feedforward u~")
        for r, label in zip(results, labels, strict=True):
            ax.plot(r.t, r.u[:, j], lw=1.0, label=label)
        ax.set_ylabel(with_unit(name, units.get(name, "")))
    for row in range(3):
        for j in range(columns):
            ax = axes[row, j]
            if not ax.lines:
                ax.set_visible(False)
                continue
            if end is not None:
                ax.axvline(end, color="0.5", ls=":", lw=0.8, label="end of maneuver")
            ax.grid(True, alpha=0.3)
        visible = [ax for ax in axes[row] if ax.get_visible()]
        if visible:
            visible[0].legend(fontsize=7, loc="best")
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle(title if title is not None else f"{first.provenance.get('model', '')}: closed-loop tracking")
    return fig


def comparison_table(results: Sequence, labels: Sequence[str] | None = None):
    """A pandas DataFrame of the metrics, one row per run (``labels``, default the controllers)."""
    import pandas as pd

    labels = list(labels) if labels is not None else [r.controller for r in results]
    rows = [
        {"controller": label, **r.metrics, "wall_time": r.stats.wall_time}
        for r, label in zip(results, labels, strict=True)
    ]
    return pd.DataFrame(rows).set_index("controller")
