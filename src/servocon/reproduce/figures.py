"""The case studies in the layout of the paper's Figs. 5, 7, 8 and 10, and the chain of Sect. 5.

Built with matplotlib's object interface (:class:`matplotlib.figure.Figure`, no pyplot state), so they draw
headless and are saved with :func:`servocon.files.atomic.save_figure_atomic`.  Every axis carries its unit; every
figure explains its line styles and the dotted end-of-maneuver line in a legend.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Errors below this are drawn at this value: a logarithmic axis has no zero.
ERROR_FLOOR = 1e-17
#: Error curves are drawn as the envelope (maximum) over this many windows: rounding noise that alternates
#: between 0 and 1e-15 at every step would otherwise fill the panel.
ENVELOPE_WINDOWS = 250
TAU_STYLE = {"color": "0.45", "linestyle": ":", "linewidth": 1.2}
TAU_LABEL = "end of maneuver, t = τ"
TIME_LABEL = "t [s]"
DPI = 100


@dataclass(frozen=True)
class PaperFigure:
    """A figure of the report: its file name, the paper's figure it follows, a caption and the figure."""

    name: str
    paper_figure: str
    title: str
    caption: str
    figure: object


def _new_figure(rows: int, cols: int, width: float, height: float, title: str):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=DPI, layout="constrained")
    axes = fig.subplots(rows, cols, sharex=True, squeeze=False)
    fig.suptitle(title, fontsize=12)
    return fig, axes


def _mark_tau(axes, tau: float) -> None:
    for ax in np.ravel(axes):
        ax.axvline(tau, **TAU_STYLE)
        ax.grid(True, linewidth=0.4, alpha=0.5)


def _legend_handles(styles: dict[str, str]):
    """Legend entries for the line styles of the cases and for the end-of-maneuver line."""
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color="k", linestyle=style, label=label) for label, style in styles.items()]
    return [*handles, Line2D([], [], label=TAU_LABEL, **TAU_STYLE)]


def _finish(fig, axes, tau: float, styles: dict[str, str]) -> None:
    _mark_tau(axes, tau)
    for ax in axes[-1]:
        ax.set_xlabel(TIME_LABEL)
    fig.legend(handles=_legend_handles(styles), loc="outside lower center", ncols=len(styles) + 1, frameon=False)


def _panel(ax, t, columns, names, style: str, ylabel: str, scale: float = 1.0) -> None:
    for i, (column, name) in enumerate(zip(np.atleast_2d(columns.T), names, strict=True)):
        ax.plot(t, scale * column, linestyle=style, color=f"C{i}", label=name)
    ax.set_ylabel(ylabel)


def _name_legend(ax) -> None:
    """The coordinates' names (colours), once per panel, without repeating the line styles."""
    seen = {}
    for line in ax.get_lines():
        label = line.get_label()
        if not label.startswith("_") and label not in seen:
            seen[label] = line
    if len(seen) > 1:
        ax.legend(seen.values(), seen.keys(), fontsize=8, loc="best")


def _envelope(t: np.ndarray, error: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The maximum of ``error`` over windows of the grid, at each window's start and end (a step curve)."""
    edges = np.unique(np.linspace(0, t.size, ENVELOPE_WINDOWS + 1).astype(int))
    peaks = np.maximum(np.maximum.reduceat(error, edges[:-1]), ERROR_FLOOR)
    times = np.column_stack([t[edges[:-1]], t[edges[1:] - 1]]).ravel()
    return times, np.repeat(peaks, 2)


def _log_error(ax, t, error, **style) -> None:
    ax.semilogy(*_envelope(t, error), **style)
    low, high = ax.get_ylim()
    ax.set_ylim(ERROR_FLOOR / 3, max(high, 1e-12))


def _error_panel(ax, runs, styles) -> None:
    """``max |u - u_closed|`` and ``max |q - q_closed|`` of each run against its closed form, over time."""
    for run, style in zip(runs, styles, strict=True):
        closed = run.reference
        if closed is None:
            continue
        result = run.result
        for name, a, b, color in (("u", result.u, closed.u, "C3"), ("q", result.q, closed.q, "C0")):
            error = np.max(np.abs(a - b), axis=1)
            _log_error(ax, result.t, error, linestyle=style, color=color, label=f"max |{name} - {name} closed form|")
    ax.set_ylabel("error [m, N]")
    ax.set_title(f"against the closed forms (maximum over {ENVELOPE_WINDOWS} windows)", fontsize=9)
    _name_legend(ax)


def fig5_arm(runs) -> PaperFigure:
    """Fig. 5: the arm, d = 0 (left) and d = 0.2 N m s/rad (right): angles, elbow angle, rates, torque."""
    cases = [runs["arm"], runs["arm-damped"]]
    fig, axes = _new_figure(4, 2, 11, 10, "Fig. 5: arm executing the rest-to-rest motion γ~(t), κ = 1/3")
    deg = 180.0 / np.pi
    for col, run in enumerate(cases):
        r = run.result
        axes[0, col].set_title(run.case.label, fontsize=10)
        axes[0, col].plot(r.t, deg * r.y_ref[:, 0], color="k", linewidth=2.5, alpha=0.35, label="γ~ (prescribed)")
        _panel(axes[0, col], r.t, np.column_stack([r.y[:, 0], r.q]), ["γ", "θ1", "θ2"], "-", "angle [deg]", deg)
        axes[1, col].plot(r.t, deg * (r.q[:, 1] - r.q[:, 0]), color="C4", label="β = θ2 - θ1")
        axes[1, col].set_ylabel("β = θ2 - θ1 [deg]")
        _panel(axes[2, col], r.t, r.v, ["θ1'", "θ2'"], "-", "angular velocity [deg/s]", deg)
        _panel(axes[3, col], r.t, r.u, ["T"], "-", "torque T [N m]")
        for row in range(4):
            if col:
                axes[row, col].sharey(axes[row, 0])  # the two damping cases on the same scale
            _name_legend(axes[row, col])
    _finish(fig, axes, cases[0].tau, {"servocon, DAE (15), backward Euler, Δt = 1 ms": "-"})
    caption = (
        "The arm of Sect. 4.1 (P at the mass centre of link 2, κ = 1/3). Left: d = 0, the internal dynamics stays "
        "bounded; right: d = 0.2 N m s/rad, the arm settles towards its final position after τ = 6 s."
    )
    return PaperFigure("fig5_arm", "Fig. 5", "Fig. 5: the arm (Sect. 4.1)", caption, fig)


def fig7_crane_load(runs) -> PaperFigure:
    """Fig. 7: the specified load motion x~(t), z~(t) and the resulting path, with rope snapshots."""
    from matplotlib.figure import Figure

    run = runs["crane"]
    r = run.result
    fig = Figure(figsize=(11, 4.6), dpi=DPI, layout="constrained")
    left, right = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1, 1.3]})
    fig.suptitle("Fig. 7: specified motion of the load and its trajectory", fontsize=12)
    left.plot(r.t, r.y_ref[:, 0], color="C0", label="x~(t)")
    left.plot(r.t, r.y_ref[:, 1], color="C1", label="z~(t)")
    left.axvline(run.tau, label=TAU_LABEL, **TAU_STYLE)
    left.set_xlabel(TIME_LABEL)
    left.set_ylabel("load position [m]")
    left.grid(True, linewidth=0.4, alpha=0.5)
    left.legend(fontsize=8)
    right.plot(r.y[:, 0], r.y[:, 1], color="C2", linewidth=2, label="load path (x, z)")
    for k, time in enumerate(np.linspace(0.0, run.tau, 7)):
        i = int(np.argmin(np.abs(r.t - time)))
        trolley = r.q[i, 0]
        right.plot([trolley, r.y[i, 0]], [0.0, r.y[i, 1]], color="0.3", linewidth=0.8,
                   label="rope at t = 0, 0.5, ..., 3 s" if k == 0 else None)  # fmt: skip
        right.plot([trolley], [0.0], marker="s", color="C3", markersize=7, label="trolley" if k == 0 else None)
        right.plot([r.y[i, 0]], [r.y[i, 1]], marker="o", color="C2", markersize=5)
    right.invert_yaxis()  # z is measured downward from the trolley
    right.set_aspect("equal")
    right.set_xlabel("x [m]")
    right.set_ylabel("z [m] (downward from the trolley)")
    right.grid(True, linewidth=0.4, alpha=0.5)
    right.legend(fontsize=8, loc="lower left")
    caption = (
        "The crane's prescribed load motion (Sect. 4.2): from (0, 4) m to (5, 1.5) m in τ = 3 s (eq. 26), and the "
        "path it follows, with the trolley and the rope every 0.5 s (d_s = d_l = 0)."
    )
    return PaperFigure("fig7_crane_load", "Fig. 7", "Fig. 7: the crane's load motion (Sect. 4.2)", caption, fig)


def fig8_crane(runs) -> PaperFigure:
    """Fig. 8: xT, l, theta, their rates, F and Mw; d_s = d_l = 50 N s/m solid, 0 dashed (as in the paper)."""
    damped, undamped = runs["crane-damped"], runs["crane"]
    fig, axes = _new_figure(3, 3, 12, 9, "Fig. 8: 2D overhead crane executing the prescribed load motion")
    deg = 180.0 / np.pi
    units = (("xT", "m", 1.0), ("l", "m", 1.0), ("θ", "deg", deg))
    for run, style in ((damped, "-"), (undamped, "--")):
        r = run.result
        for j, (name, unit, scale) in enumerate(units):
            axes[0, j].plot(r.t, scale * r.q[:, j], linestyle=style, color=f"C{j}")
            axes[0, j].set_ylabel(f"{name} [{unit}]")
            axes[1, j].plot(r.t, scale * r.v[:, j], linestyle=style, color=f"C{j}")
            axes[1, j].set_ylabel(f"{name}' [{unit}/s]")
        axes[2, 0].plot(r.t, r.u[:, 0], linestyle=style, color="C3")
        axes[2, 1].plot(r.t, r.u[:, 1], linestyle=style, color="C4")
    axes[2, 0].set_ylabel("trolley force F [N]")
    axes[2, 1].set_ylabel("winch torque Mw [N m]")
    gap = np.max(np.abs(damped.result.q - undamped.result.q), axis=1)
    _log_error(axes[2, 2], damped.result.t, gap, color="C5")
    axes[2, 2].set_ylabel("max |q(d = 50) - q(d = 0)| [m, rad]")
    axes[2, 2].set_title("the damping does not change q", fontsize=9)
    _finish(fig, axes, damped.tau, {damped.case.label: "-", undamped.case.label: "--"})
    caption = (
        "The crane of Sect. 4.2 solved with DAE (15) and backward Euler, Δt = 1 ms. Solid: d_s = d_l = 50 N s/m; "
        "dashed: no damping. xT, l and θ do not depend on the damping (bottom right: their difference is "
        "rounding); F and Mw compensate it. The rest state is reached exactly at τ = 3 s (flat, r = 4)."
    )
    return PaperFigure("fig8_crane", "Fig. 8", "Fig. 8: the crane (Sect. 4.2)", caption, fig)


def _chain_figure(runs, keys, title: str, styles: dict[str, str]):
    fig, axes = _new_figure(2, 2, 11, 7.5, title)
    first = runs[keys[0]]
    names = first.result.coordinate_names
    for key, style in zip(keys, styles.values(), strict=True):
        r = runs[key].result
        _panel(axes[0, 0], r.t, r.q, names, style, "position [m]")
        _panel(axes[0, 1], r.t, r.v, [f"{n}'" for n in names], style, "velocity [m/s]")
        _panel(axes[1, 0], r.t, r.u, ["F"], style, "force F on m1 [N]")
    _error_panel(axes[1, 1], [runs[k] for k in keys], list(styles.values()))
    for ax in np.ravel(axes)[:2]:
        _name_legend(ax)
    _finish(fig, axes, first.tau, styles)
    return fig


def fig10_two_mass(runs) -> PaperFigure:
    """Fig. 10: the two-mass system, d = 0 solid, d = 10 N s/m dashed; and the error against eq. (32)."""
    styles = {runs["two-mass"].case.label: "-", runs["two-mass-damped"].case.label: "--"}
    fig = _chain_figure(runs, ["two-mass", "two-mass-damped"], "Fig. 10: two-mass system, prescribed x2(t)", styles)
    caption = (
        "The two-mass system of Sect. 4.3 (DAE 15, backward Euler, Δt = 1 ms). Without damping (solid) it is flat "
        "and at rest exactly at τ = 6 s; with d = 10 N s/m (dashed) internal dynamics remains after τ. Bottom "
        "right: the error against eq. (32) (d = 0) and against the internal dynamics integrated by DOP853 "
        "(d = 10)."
    )
    return PaperFigure("fig10_two_mass", "Fig. 10", "Fig. 10: the two-mass system (Sect. 4.3)", caption, fig)


def sect5_three_mass(runs) -> PaperFigure:
    """Sect. 5 (no figure in the paper): the three-mass chain, flat of order 6, and its closed-form error."""
    styles = {"servocon, flat parametrisation (eq. 21)": "-"}
    fig = _chain_figure(runs, ["three-mass"], "Sect. 5: three-mass chain, prescribed x3(t), r = 6", styles)
    caption = (
        "The three-mass chain of Sect. 5 (Fig. 11), which the paper analyses but does not simulate: flat of order "
        "r = 6, so F needs the sixth derivative of x3~ (a rest-to-rest polynomial of smoothness 6). Bottom right: "
        "the error against the closed form derived from Newton's laws."
    )
    return PaperFigure(
        "sect5_three_mass", "Sect. 5 (Fig. 11)", "Sect. 5: the three-mass chain (no figure in the paper)", caption, fig
    )


FIGURES = (fig5_arm, fig7_crane_load, fig8_crane, fig10_two_mass, sect5_three_mass)
