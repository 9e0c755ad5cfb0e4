"""The Result of a closed-loop run: the usual Result interface (the plant's states, the applied inputs, the
outputs against y~) plus the tracking metrics, the feedforward it started from, and a figure."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from servocon.results.result import Result


@dataclass(frozen=True, eq=False)
class TrackingResult(Result):
    """A :class:`~servocon.results.result.Result` of the plant under a controller.

    ``q``, ``v`` are the plant's true states, ``u`` the controller's inputs (the disturbances come on top:
    :attr:`disturbance`), ``y`` the plant's outputs, ``y_ref`` the prescribed ``y~``; the residuals are the
    tracking errors at position, velocity and acceleration level.  :attr:`metrics` holds the numbers of
    :func:`servocon.tracking.metrics.tracking_metrics`.
    """

    metrics: dict[str, float] = field(default_factory=dict)
    controller: str = ""
    u_feedforward: np.ndarray | None = None
    disturbance: np.ndarray | None = None
    feedforward: Any = None

    @property
    def error(self) -> np.ndarray:
        """``y~ - y`` per output, one row per time point."""
        return self.y_ref - self.y

    def plot(self, **kwargs):
        """Figure of ``y~`` against ``y``, the tracking error and the inputs over time (see
        :func:`servocon.tracking.plot.plot_tracking`)."""
        from servocon.tracking.plot import plot_tracking

        return plot_tracking([self], **kwargs)

    def __repr__(self) -> str:
        p = self.provenance
        errors = ", ".join(
            f"{n}: max {self.metrics[f'max_error_{n}']:.3g}, end {self.metrics[f'end_error_{n}']:.3g}"
            for n in self.output_names
        )
        peaks = ", ".join(f"{n} {self.metrics[f'peak_{n}']:.4g}" for n in self.input_names)
        return (
            f"TrackingResult({p.get('model', '?')}: controller={self.controller}, {p.get('error_dynamics', '')}, "
            f"{p.get('loop', '')}, {len(self.t)} points on [{self.t[0]:.6g}, {self.t[-1]:.6g}] s\n"
            f"  tracking error: {errors}\n  peak |u|: {peaks}\n"
            f"  wall time {self.stats.wall_time:.3f} s)"
        )
