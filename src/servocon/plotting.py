"""Figures of inverse-dynamics results.

:func:`plot_result` draws coordinates, velocities and inputs over time in the
layout of the figures of Blajer, Seifried & Kołodziejczyk (2015), Figs. 5, 8
and 10; :func:`plot_residuals` draws the servo-constraint residuals.

matplotlib is imported inside the functions only, so ``import servocon`` stays
light, and figures are built as :class:`matplotlib.figure.Figure` objects
without pyplot: no global figure state, so plotting works headless and from
several threads.  Save them with :func:`servocon.io.save_figure_atomic`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:
    from matplotlib.figure import Figure


class PlottedResult(Protocol):
    """What the figures read of a :class:`servocon.result.Result`.

    Not the class itself: servocon.result imports this module (``Result.plot``), and an import back, even for
    type checking only, would make an import circle."""

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    u: np.ndarray
    position_residual: np.ndarray
    velocity_residual: np.ndarray
    acceleration_residual: np.ndarray
    coordinate_names: Sequence[str]
    input_names: Sequence[str]
    output_names: Sequence[str]
    provenance: Mapping


__all__ = ["plot_residuals", "plot_result"]

#: Residuals below this are drawn at this value: exact zeros have no logarithm.
RESIDUAL_FLOOR = 1e-18

_TIME_LABEL = "t [s]"


def _table(values: np.ndarray, n_rows: int, n_cols: int, what: str) -> np.ndarray:
    """``values`` as an ``(n_rows, n_cols)`` array; a 1-D array is accepted for a single column."""
    a = np.asarray(values, dtype=float)
    if a.shape == (n_rows,) and n_cols == 1:
        return a.reshape(n_rows, 1)
    if a.shape != (n_rows, n_cols):
        raise ValueError(f"{what} has shape {a.shape}, expected ({n_rows}, {n_cols}): one row per time point.")
    return a


def _default_title(provenance: dict) -> str | None:
    keys = ("model", "formulation", "method", "dt")
    if all(k in provenance for k in keys):
        p = provenance
        return f"{p['model']} — {p['formulation']}, {p['method']}, dt = {p['dt']} s"
    if "model" in provenance:
        return str(provenance["model"])
    return None


def _mark_maneuver_end(ax, provenance: dict) -> None:
    end = provenance.get("maneuver_end")
    if end is not None:
        # Leading underscore: matplotlib keeps the marker out of legends.
        ax.axvline(float(end), color="0.45", linestyle=":", linewidth=0.9, label="_maneuver_end")


def _figure_legend(fig, handles, labels, outside: str, inside: str, **kwargs) -> None:
    """A figure legend at ``"outside <outside>"`` in a constrained layout, else at ``inside``."""
    from matplotlib.layout_engine import ConstrainedLayoutEngine

    # Only the constrained layout makes room for an "outside" legend; a caller's figure may use another.
    constrained = isinstance(fig.get_layout_engine(), ConstrainedLayoutEngine)
    fig.legend(handles, labels, loc=f"outside {outside}" if constrained else inside, frameon=False, **kwargs)


def _set_time_limits(ax, results: Sequence[PlottedResult]) -> None:
    start = min(float(r.t[0]) for r in results)
    stop = max(float(r.t[-1]) for r in results)
    if stop > start:
        ax.set_xlim(start, stop)


def plot_result(
    result: PlottedResult,
    others: Sequence[PlottedResult] = (),
    labels: Sequence[str] | None = None,
    fig: Figure | None = None,
    title: str | None = None,
) -> Figure:
    """Draw the coordinates, velocities and inputs of ``result`` over time; return the Figure.

    The grid has three rows -- the coordinates ``q_i(t)``, the velocities
    ``v_i(t)`` (labelled ``<coordinate>_dot``) and the inputs ``u_j(t)`` -- and
    ``max(f, m)`` columns, one component per subplot; grid cells without a
    component are left out.  All subplots share the time axis, labelled at the
    bottom of each column.  A dotted vertical line marks
    ``result.provenance["maneuver_end"]`` when it is given.

    ``others`` are further Results of the same model, drawn dashed into the
    same subplots (e.g. undamped against damped, as in Fig. 8 of the paper);
    ``labels`` names ``result`` and then each of ``others`` in a legend.
    The subplots are added to ``fig`` if given (pass an empty figure), else to
    a new constrained-layout Figure.  ``title`` defaults to
    ``"<model> — <formulation>, <method>, dt = <dt> s"`` from the provenance;
    pass ``""`` for no title.
    """
    from matplotlib.figure import Figure

    others = list(others)
    results = [result, *others]
    names = (list(result.coordinate_names), list(result.input_names))
    for k, other in enumerate(others, start=1):
        if (list(other.coordinate_names), list(other.input_names)) != names:
            raise ValueError(
                f"others[{k - 1}] has coordinates {list(other.coordinate_names)} and inputs "
                f"{list(other.input_names)}, but result has {names[0]} and {names[1]}: "
                "only Results of the same model can share a figure."
            )
    if labels is not None:
        labels = [str(label) for label in labels]
        if len(labels) != len(results):
            raise ValueError(
                f"got {len(labels)} labels for {len(results)} results: give one label for result "
                "and one for each of others."
            )

    coordinates, inputs = names
    f, m = len(coordinates), len(inputs)
    ncols = max(f, m)
    rows = [
        ("q", coordinates),
        ("v", [f"{c}_dot" for c in coordinates]),
        ("u", inputs),
    ]
    counts = [len(row_names) for _, row_names in rows]

    if fig is None:
        fig = Figure(figsize=(3.2 * ncols, 7.5), layout="constrained")
    grid = fig.add_gridspec(len(rows), ncols)
    first = None
    for r, (attr, row_names) in enumerate(rows):
        tables = [
            _table(
                getattr(res, attr), len(res.t), counts[r], f"{attr} of " + ("result" if i == 0 else f"others[{i - 1}]")
            )
            for i, res in enumerate(results)
        ]
        for c, ylabel in enumerate(row_names):
            ax = fig.add_subplot(grid[r, c], sharex=first)
            if first is None:
                first = ax
            for i, (res, data) in enumerate(zip(results, tables, strict=True)):
                ax.plot(
                    res.t,
                    data[:, c],
                    color=f"C{i}",
                    linestyle="-" if i == 0 else "--",
                    linewidth=1.2,
                    label=labels[i] if labels is not None else f"_result{i}",
                )
            _mark_maneuver_end(ax, result.provenance)
            ax.set_ylabel(ylabel)
            ax.grid(True, linewidth=0.4, alpha=0.4)
            if any(c < counts[below] for below in range(r + 1, len(rows))):
                ax.tick_params(labelbottom=False)
            else:
                ax.set_xlabel(_TIME_LABEL)
    if first is not None:
        _set_time_limits(first, results)

    if labels is not None and first is not None:
        _figure_legend(
            fig, first.get_lines()[: len(results)], labels, "lower center", "lower center", ncols=len(results)
        )

    title = _default_title(result.provenance) if title is None else title
    if title:
        fig.suptitle(title)
    return fig


def plot_residuals(result: PlottedResult, fig: Figure | None = None, title: str | None = None) -> Figure:
    """Draw the servo-constraint residuals of ``result`` over time on a log scale; return the Figure.

    One subplot per level -- position ``|Phi(q) - y~|``, velocity
    ``|H v - y~'|`` and acceleration ``|H a + h - y~''|`` -- with one line per
    output.  Values below :data:`RESIDUAL_FLOOR` (in particular exact zeros)
    are drawn at the floor.  ``fig`` and ``title`` are as for :func:`plot_result`.
    """
    from matplotlib.figure import Figure

    levels = [
        ("position", result.position_residual, "position\n" r"$|\Phi(q) - y_\mathrm{ref}|$"),
        ("velocity", result.velocity_residual, "velocity\n" r"$|H\,v - \dot{y}_\mathrm{ref}|$"),
        ("acceleration", result.acceleration_residual, "acceleration\n" r"$|H\,a + h - \ddot{y}_\mathrm{ref}|$"),
    ]
    n = len(result.t)
    outputs = list(result.output_names)

    if fig is None:
        fig = Figure(figsize=(6.4, 6.5), layout="constrained")
    axes = fig.subplots(len(levels), 1, sharex=True, squeeze=False)[:, 0]
    for ax, (level, values, ylabel) in zip(axes, levels, strict=True):
        residual = np.abs(_table(values, n, len(outputs), f"{level} residual"))
        for j, name in enumerate(outputs):
            ax.plot(result.t, np.maximum(residual[:, j], RESIDUAL_FLOOR), color=f"C{j}", linewidth=1.0, label=name)
        ax.set_yscale("log")
        _mark_maneuver_end(ax, result.provenance)
        ax.set_ylabel(ylabel)
        ax.grid(True, which="major", linewidth=0.4, alpha=0.4)
    axes[-1].set_xlabel(_TIME_LABEL)
    _set_time_limits(axes[0], [result])
    if outputs:
        _figure_legend(fig, *axes[0].get_legend_handles_labels(), "right upper", "upper right")

    model = result.provenance.get("model")
    default = f"{model} — servo-constraint residuals" if model is not None else "servo-constraint residuals"
    title = default if title is None else title
    if title:
        fig.suptitle(title)
    return fig
