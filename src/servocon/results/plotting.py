"""Figures of inverse-dynamics results.

:func:`plot_result` draws coordinates, velocities, inputs and outputs over time in the layout of the figures
of Blajer, Seifried & Kołodziejczyk (2015), Figs. 5, 8 and 10, plus the outputs ``y`` against the prescribed
``y~`` and the tracking error; :func:`plot_residuals` draws the servo-constraint residuals.  Every axis
carries its unit (``xT [m]``, ``F [N]``, ``t [s]``) from the Result's ``units`` (:mod:`servocon.model.units`).

matplotlib is imported inside the functions only, so ``import servocon`` stays light.  By default the
figures are created through pyplot (``plt.figure``), so ``plt.show()`` shows them and Jupyter displays
them inline; ``managed=False`` builds a bare :class:`matplotlib.figure.Figure` outside pyplot's registry
(headless scripts, threads, the command line).  Save them with :func:`servocon.files.atomic.save_figure_atomic`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Protocol

import numpy as np

from servocon.exceptions import OptionError
from servocon.model.units import with_unit

if TYPE_CHECKING:
    from matplotlib.figure import Figure


class PlottedResult(Protocol):
    """What the figures read of a :class:`servocon.results.result.Result` (``units``, ``y`` and ``y_ref`` are read
    where present).

    Not the class itself: servocon.results.result imports this module (``Result.plot``), and an import back, even for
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


__all__ = ["MAX_COLUMNS", "plot_residuals", "plot_result"]

#: Residuals below this are drawn at this value: exact zeros have no logarithm.
RESIDUAL_FLOOR = 1e-18
#: Panels per row: more components wrap into further rows (serial-arm n = 10 has 10 coordinates).
MAX_COLUMNS = 4
#: Size of one panel in inches (width, height), and the height of the title and legend.
PANEL_SIZE = (3.0, 1.8)
FRAME_HEIGHT = 1.2

_TIME_LABEL = "t [s]"
MANEUVER_END_LABEL = "end of maneuver"
REFERENCE_LABEL = "prescribed y~"


def _table(values: np.ndarray, n_rows: int, n_cols: int, what: str) -> np.ndarray:
    """``values`` as an ``(n_rows, n_cols)`` array; a 1-D array is accepted for a single column."""
    a = np.asarray(values, dtype=float)
    if a.shape == (n_rows,) and n_cols == 1:
        return a.reshape(n_rows, 1)
    if a.shape != (n_rows, n_cols):
        raise OptionError(f"{what} has shape {a.shape}, expected ({n_rows}, {n_cols}): one row per time point.")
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
        # Leading underscore: kept out of automatic legends; the figure legend explains it once.
        ax.axvline(float(end), color="0.45", linestyle=":", linewidth=0.9, label="_maneuver_end")


def new_figure(figsize, managed: bool) -> Figure:
    """A constrained-layout figure: through pyplot (``plt.show()``, Jupyter) or a bare one outside it."""
    if managed:
        import matplotlib.pyplot as plt

        return plt.figure(figsize=figsize, layout="constrained")
    from matplotlib.figure import Figure

    return Figure(figsize=figsize, layout="constrained")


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


def _units(result) -> Mapping[str, str]:
    return getattr(result, "units", None) or {}


def _shared_unit(units: Mapping[str, str], names: Sequence[str]) -> str:
    """The unit of ``names`` where they all have the same one, else their units listed."""
    found = [units.get(n, "") for n in names]
    if len(set(found)) == 1:
        return found[0]
    return ", ".join(u or "-" for u in found) if any(found) else ""


def _panels(result) -> list[list[tuple[str, str, int]]]:
    """Groups of panels ``(kind, name, column)``: coordinates, velocities, inputs, the reactions of passive
    constraints, outputs (+ their error)."""
    coordinates = list(result.coordinate_names)
    groups = [
        [("q", c, j) for j, c in enumerate(coordinates)],
        [("v", f"{c}_dot", j) for j, c in enumerate(coordinates)],
        [("u", name, j) for j, name in enumerate(result.input_names)],
        [("reactions", name, j) for j, name in enumerate(getattr(result, "reaction_names", ()))],
    ]
    outputs = list(result.output_names)
    if outputs and getattr(result, "y", None) is not None:
        # A saved table has no y~: no error panel then.
        error = [("error", "y - y~", -1)] if getattr(result, "y_ref", None) is not None else []
        groups.append([("y", name, j) for j, name in enumerate(outputs)] + error)
    return [g for g in groups if g]


def plot_result(
    result: PlottedResult,
    others: Sequence[PlottedResult] = (),
    labels: Sequence[str] | None = None,
    fig: Figure | None = None,
    title: str | None = None,
    managed: bool = True,
    max_columns: int = MAX_COLUMNS,
) -> Figure:
    """Draw the coordinates, velocities, inputs and outputs of ``result`` over time; return the Figure.

    Parameters
    ----------
    result : Result
        The result to draw (any object with the attributes of :class:`PlottedResult`).
    others : sequence of Result, optional
        Further Results of the same model, drawn dashed into the same panels (e.g. undamped against damped,
        as in Fig. 8 of the paper).
    labels : sequence of str, optional
        Names of ``result`` and then of each of ``others``, for the legend.
    fig : matplotlib.figure.Figure, optional
        An empty figure to draw into; default: a new constrained-layout figure.
    title : str, optional
        Default ``"<model> — <formulation>, <method>, dt = <dt> s"`` from the provenance; ``""`` for none.
    managed : bool, default True
        Create the figure through pyplot, so that ``plt.show()`` shows it and Jupyter displays it; False
        builds a figure outside pyplot (close nothing, share nothing: headless runs and threads).
    max_columns : int, default 4
        Panels per row; longer groups wrap into further rows.

    Notes
    -----
    The panels come in groups, each starting a new row: the coordinates ``q_i(t)``, the velocities
    ``v_i(t)`` (``<coordinate>_dot``), the inputs ``u_j(t)``, the reactions ``lambda_k(t)`` of a model's
    passive constraints (where it has any) and the outputs ``y_j(t)`` with the prescribed
    ``y~_j(t)`` (dashed, black), followed by one panel of the tracking errors ``y - y~``.  Each y-axis is
    labelled with its name and unit (``xT [m]``) and the time axis ``t [s]`` at the bottom of each column.
    A dotted vertical line marks ``result.provenance["maneuver_end"]``; the figure legend explains it.
    """
    others = list(others)
    results = [result, *others]
    names = (list(result.coordinate_names), list(result.input_names))
    for k, other in enumerate(others, start=1):
        if (list(other.coordinate_names), list(other.input_names)) != names:
            raise OptionError(
                f"others[{k - 1}] has coordinates {list(other.coordinate_names)} and inputs "
                f"{list(other.input_names)}, but result has {names[0]} and {names[1]}: "
                "only Results of the same model can share a figure."
            )
    if labels is not None:
        labels = [str(label) for label in labels]
        if len(labels) != len(results):
            raise OptionError(
                f"got {len(labels)} labels for {len(results)} results: give one label for result "
                "and one for each of others."
            )
    if int(max_columns) < 1:
        raise OptionError(f"max_columns must be at least 1, got {max_columns}.")

    groups = _panels(result)
    ncols = min(int(max_columns), max(len(g) for g in groups))
    places = []  # (row, column, panel) of every panel
    row = 0
    for group in groups:
        for i, panel in enumerate(group):
            places.append((row + i // ncols, i % ncols, panel))
        row += math.ceil(len(group) / ncols)
    nrows = row
    if fig is None:
        fig = new_figure((PANEL_SIZE[0] * ncols + 0.6, PANEL_SIZE[1] * nrows + FRAME_HEIGHT), managed)
    grid = fig.add_gridspec(nrows, ncols)
    bottom = {c: max(r for r, cc, _ in places if cc == c) for c in range(ncols)}
    units = _units(result)
    f, m, n_out = len(names[0]), len(names[1]), len(result.output_names)
    counts = {"q": f, "v": f, "u": m, "y": n_out, "reactions": len(getattr(result, "reaction_names", ()))}
    first = None
    for r, c, (kind, name, j) in places:
        ax = fig.add_subplot(grid[r, c], sharex=first)
        first = first or ax
        if kind == "error":
            _draw_errors(ax, results, n_out)
            ax.set_ylabel(with_unit("y - y~", _shared_unit(units, result.output_names)))
        else:
            for i, res in enumerate(results):
                what = f"{kind} of " + ("result" if i == 0 else f"others[{i - 1}]")
                data = _table(getattr(res, kind), len(res.t), counts[kind], what)
                ax.plot(
                    res.t,
                    data[:, j],
                    color=f"C{i}",
                    linestyle="-" if i == 0 else "--",
                    linewidth=1.2,
                    label=labels[i] if labels is not None else f"_result{i}",
                )
            if kind == "y" and getattr(result, "y_ref", None) is not None:
                reference = _table(result.y_ref, len(result.t), n_out, "y_ref of result")
                ax.plot(result.t, reference[:, j], color="k", linestyle="--", linewidth=0.9, label="_reference")
            ax.set_ylabel(with_unit(name, units.get(name, "")))
        _mark_maneuver_end(ax, result.provenance)
        ax.grid(True, linewidth=0.4, alpha=0.4)
        if r == bottom[c]:
            ax.set_xlabel(_TIME_LABEL)
        else:
            ax.tick_params(labelbottom=False)
    _set_time_limits(first, results)
    _legend(fig, first, results, labels, result)

    title = _default_title(result.provenance) if title is None else title
    if title:
        fig.suptitle(title)
    return fig


def _draw_errors(ax, results, n_out: int) -> None:
    """The tracking errors ``y - y~`` of every output (one colour per output; others dashed)."""
    for i, res in enumerate(results):
        if getattr(res, "y", None) is None or getattr(res, "y_ref", None) is None:
            continue
        error = _table(res.y, len(res.t), n_out, "y") - _table(res.y_ref, len(res.t), n_out, "y_ref")
        for j, name in enumerate(res.output_names):
            ax.plot(
                res.t,
                error[:, j],
                color=f"C{j}",
                linestyle="-" if i == 0 else "--",
                linewidth=1.0,
                label=str(name) if i == 0 else f"_{name}{i}",
            )
    if n_out > 1 and ax.get_legend_handles_labels()[0]:
        # Many outputs (serial-arm n = 10 has 9): a smaller legend in columns, so that the curves stay visible.
        ax.legend(fontsize="small" if n_out <= 4 else "x-small", ncols=1 if n_out <= 4 else 3, frameon=False)


def _legend(fig, first, results, labels, result) -> None:
    """One figure legend: the results' labels, the prescribed outputs, the end-of-maneuver marker."""
    from matplotlib.lines import Line2D

    handles, texts = [], []
    if labels is not None:
        handles += first.get_lines()[: len(results)]
        texts += list(labels)
    if getattr(result, "y_ref", None) is not None and len(result.output_names):
        handles.append(Line2D([], [], color="k", linestyle="--", linewidth=0.9))
        texts.append(REFERENCE_LABEL)
    end = result.provenance.get("maneuver_end")
    if end is not None:
        handles.append(Line2D([], [], color="0.45", linestyle=":", linewidth=0.9))
        texts.append(f"{MANEUVER_END_LABEL} (t = {float(end):.6g} s)")
    if handles:
        _figure_legend(fig, handles, texts, "lower center", "lower center", ncols=len(handles))


def plot_residuals(
    result: PlottedResult, fig: Figure | None = None, title: str | None = None, managed: bool = True
) -> Figure:
    """Draw the servo-constraint residuals of ``result`` over time on a log scale; return the Figure.

    One subplot per level -- position ``|Phi(q) - y~|``, velocity
    ``|H v - y~'|`` and acceleration ``|H a + h - y~''|`` -- with one line per
    output.  Values below :data:`RESIDUAL_FLOOR` (in particular exact zeros)
    are drawn at the floor.  ``fig``, ``title`` and ``managed`` are as for :func:`plot_result`.
    """

    n = len(result.t)
    outputs = list(result.output_names)
    unit = _shared_unit(_units(result), outputs)
    per_second = (lambda k: f" [{unit}/s{'' if k == 1 else '^2'}]") if unit and "," not in unit else (lambda k: "")
    levels = [
        ("position", result.position_residual, "position" + (f" [{unit}]" if unit else "") + "\n"
         r"$|\Phi(q) - y_\mathrm{ref}|$"),
        ("velocity", result.velocity_residual, "velocity" + per_second(1) + "\n" r"$|H\,v - \dot{y}_\mathrm{ref}|$"),
        ("acceleration", result.acceleration_residual, "acceleration" + per_second(2) + "\n"
         r"$|H\,a + h - \ddot{y}_\mathrm{ref}|$"),
    ]  # fmt: skip

    if fig is None:
        fig = new_figure((6.4, 6.5), managed)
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
    handles, texts = axes[0].get_legend_handles_labels()
    end = result.provenance.get("maneuver_end")
    if end is not None:
        from matplotlib.lines import Line2D

        handles.append(Line2D([], [], color="0.45", linestyle=":", linewidth=0.9))
        texts.append(f"{MANEUVER_END_LABEL} (t = {float(end):.6g} s)")
    if handles:
        _figure_legend(fig, handles, texts, "right upper", "upper right")

    model = result.provenance.get("model")
    default = f"{model} — servo-constraint residuals" if model is not None else "servo-constraint residuals"
    title = default if title is None else title
    if title:
        fig.suptitle(title)
    return fig
