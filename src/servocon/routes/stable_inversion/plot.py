"""The figure of a stable inverse: pre- and post-actuation marked, and the causal inverse diverging beside it."""

from __future__ import annotations

from servocon.exceptions import ConvergenceError, RealizationError
from servocon.model.units import with_unit
from servocon.routes.options import SolveOptions

# The causal inverse is tried on shorter spans until one succeeds: each try ends this fraction of the last.
SHORTER = 0.8
# Tries before giving up (0.8^25 = 0.4 % of the maneuver).
MAX_TRIES = 25


def causal_until_failure(problem, formulation: str = "projection", method: str = "euler", dt: float = SolveOptions.dt):
    """The causal (forward-in-time) inverse of ``problem`` up to where it fails: ``(Result or None, message)``;
    the message is the error that stopped the full span (None where it did not fail)."""
    trajectory = problem.trajectory
    t_end, failure = problem.default_t_end, None
    for _ in range(MAX_TRIES):
        try:
            result = problem.solve(formulation=formulation, method=method, dt=dt, t_end=t_end, verify=False)
            return result, failure
        except (RealizationError, ConvergenceError) as error:
            failure = failure or str(error)
            t_end = trajectory.t_start + SHORTER * (t_end - trajectory.t_start)
            if t_end - trajectory.t_start < 2 * dt:
                break
    return None, failure


def plot_stable_inversion(stable, causal=None, title: str | None = None, managed: bool = True):
    """Outputs, inputs and coordinates of the stable inverse ``stable`` (a Result of
    ``formulation="stable-inversion"``) over its extended interval, the pre- and post-actuation shaded, and the
    causal inverse ``causal`` (a Result, e.g. from :func:`causal_until_failure`) dashed beside it, ending where it
    failed.  ``managed``: through pyplot, else a bare Figure."""
    from servocon.results.plotting import new_figure

    units = dict(stable.units)
    info = stable.provenance
    t0 = float(stable.t[0]) + float(info.get("pre_actuation", 0.0))
    tf = float(stable.t[-1]) - float(info.get("post_actuation", 0.0))
    fig = new_figure((8.0, 8.0), managed)
    axes = fig.subplots(3, 1, sharex=True)
    panels = [
        (axes[0], stable.y, None if causal is None else causal.y, stable.output_names),
        (axes[1], stable.u, None if causal is None else causal.u, stable.input_names),
        (axes[2], stable.q, None if causal is None else causal.q, stable.coordinate_names),
    ]
    for ax, values, causal_values, names in panels:
        for j, name in enumerate(names):
            (line,) = ax.plot(stable.t, values[:, j], lw=1.2, label=f"{name}, stable inverse")
            if causal_values is not None:
                ax.plot(causal.t, causal_values[:, j], "--", lw=1.2, color=line.get_color(), label=f"{name}, causal")
        ax.axvspan(stable.t[0], t0, color="0.9", zorder=0)
        ax.axvspan(tf, stable.t[-1], color="0.9", zorder=0)
        unit = units.get(names[0], "") if all(units.get(n, "") == units.get(names[0], "") for n in names) else ""
        ax.set_ylabel(with_unit(", ".join(names), unit))
        ax.legend(loc="best", fontsize="small", frameon=False)
    axes[0].plot(stable.t, stable.y_ref, "k:", lw=1.0)
    bottom = axes[1].get_ylim()
    axes[1].text(stable.t[0], bottom[1], " pre-actuation", va="top", fontsize="small")
    axes[1].text(tf, bottom[1], " post-actuation", va="top", fontsize="small")
    if causal is not None and causal.t[-1] < tf:
        for ax in axes:
            ax.axvline(causal.t[-1], color="r", lw=0.8, ls=":")
    axes[2].set_xlabel(with_unit("t", "s"))
    axes[0].set_title(title or f"{info.get('model', '')}: stable inverse (shaded: pre- and post-actuation)")
    return fig
