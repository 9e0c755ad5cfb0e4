"""A metric of a sweep over two swept names, as a heat map with the regions that matter marked.

The points where the analysis finds unstable internal dynamics are hatched, the points where ``Y`` becomes
singular during the run (a ``ControlSingularityError``) are ringed, the points that failed otherwise are
crossed; a metric that takes both signs gets its zero contour (for ``Y_start``: the curve ``Y = 0`` at rest, eq. 24).
"""

from __future__ import annotations

import numpy as np

from servocon.exceptions import OptionError

SINGULAR = "ControlSingularityError"


def plot_map(table, x: str, y: str, metric: str, ax=None, managed: bool = True, title: str | None = None):
    """Draw ``metric`` of ``table`` (a :func:`servocon.sweep` table) over the swept names ``x`` and ``y``.

    A text metric (``internal_dynamics``, ``realization``) is drawn by category.  Other swept names must be
    fixed in ``table`` (select the rows first, e.g. ``table[table.kappa == 0.5]``).  Returns the figure
    (through pyplot when ``managed``, as the other figures of servocon; a bare Figure for files otherwise).
    """
    for name in (x, y, metric):
        if name not in table.columns:
            raise OptionError(f"The sweep table has no column '{name}' (columns: {', '.join(table.columns)}).")
    rows = table.drop_duplicates([x, y], keep="last")
    if len(rows) != len(table):
        raise OptionError(
            f"Several rows share values of '{x}' and '{y}': fix the other swept names first "
            f"(e.g. table[table.NAME == value])."
        )
    fig, ax = _axes(ax, managed)
    xs, ys = np.unique(rows[x].to_numpy(float)), np.unique(rows[y].to_numpy(float))
    values, labels = _values(rows[metric])
    grid = np.full((len(ys), len(xs)), np.nan)
    grid[np.searchsorted(ys, rows[y].to_numpy(float)), np.searchsorted(xs, rows[x].to_numpy(float))] = values
    if labels is None:
        mesh = ax.pcolormesh(xs, ys, grid, shading="nearest", cmap="viridis")
    else:  # one colour per category, the colour bar's ticks at their middles
        import matplotlib

        colours = matplotlib.colormaps["Set2"].resampled(max(len(labels), 2))
        mesh = ax.pcolormesh(xs, ys, grid, shading="nearest", cmap=colours, vmin=-0.5, vmax=len(labels) - 0.5)
    colorbar = fig.colorbar(mesh, ax=ax, label=metric)
    if labels is not None:
        colorbar.set_ticks(range(len(labels)), labels=labels)
    elif np.nanmin(grid) < 0 < np.nanmax(grid) and min(grid.shape) > 1:
        ax.contour(xs, ys, grid, levels=[0.0], colors="k", linewidths=1.5)
    _marks(ax, rows, x, y)
    ax.set_xlabel(x)
    ax.set_ylabel(y)
    ax.set_title(title or f"{metric} over {x} and {y}")
    return fig


def _axes(ax, managed: bool):
    if ax is not None:
        return ax.figure, ax
    if managed:
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6.4, 4.8))
        return fig, ax
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.8))
    return fig, fig.add_subplot()


def _values(column):
    """Numbers to draw, and the category labels of a text or boolean metric (else None)."""
    if column.dtype.kind in "fiu" or str(column.dtype) in ("Int64", "Float64"):
        return column.to_numpy(dtype=float, na_value=np.nan), None
    text = column.astype(str)
    labels = sorted(text.unique())
    return text.map({label: i for i, label in enumerate(labels)}).to_numpy(float), labels


def _marks(ax, rows, x: str, y: str) -> None:
    error = rows["error"].astype(str) if "error" in rows else None
    marks = []
    if "internal_dynamics" in rows:
        unstable = rows["internal_dynamics"] == "unstable"
        marks.append(
            (
                unstable,
                dict(marker="s", s=60, facecolors="none", edgecolors="r", hatch="///"),
                "unstable internal dynamics",
            )
        )
    singular = error.str.startswith(SINGULAR) if error is not None else None
    if singular is not None:
        marks.append((singular, dict(marker="o", s=40, facecolors="none", edgecolors="k"), "singular Y"))
    if error is not None:
        failed = (error != "") & ~error.str.startswith(SINGULAR)
        marks.append((failed, dict(marker="x", s=40, c="k"), "failed"))
    for mask, style, label in marks:
        mask = np.asarray(mask, dtype=bool)
        if mask.any():
            ax.scatter(rows[x][mask], rows[y][mask], label=label, **style)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize="small")
