"""The result of an inverse-dynamics solution: states, inputs, residuals, provenance."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from servocon.solvers.base import SolverStats

__all__ = ["Result", "SolverStats", "table_columns"]


def table_columns(coordinate_names, input_names, output_names) -> list[str]:
    """``t``, coordinates, ``<coordinate>_dot``, inputs, outputs: the columns of a Result's table (CSV header),
    known before the solve."""
    coordinates = [str(c) for c in coordinate_names]
    return ["t", *coordinates, *(f"{c}_dot" for c in coordinates), *map(str, input_names), *map(str, output_names)]


@dataclass(frozen=True, eq=False)
class Result:
    """States ``q(t)``, ``v(t)``, feedforward inputs ``u(t)`` realizing ``y~(t)``.

    Arrays have one row per time point.  The residuals are those of the
    servo-constraints at position level ``Phi(q) - y~`` (eq. 2), velocity
    level ``H v - y~'`` (eq. 3) and acceleration level ``H a + h - y~''``
    (eq. 4) with the accelerations ``a = M^-1 (g - k + B u)`` of eq. (1), so
    the accuracy of every point is visible.
    """

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    u: np.ndarray
    y: np.ndarray
    y_ref: np.ndarray
    position_residual: np.ndarray
    velocity_residual: np.ndarray
    acceleration_residual: np.ndarray
    coordinate_names: list[str]
    input_names: list[str]
    output_names: list[str]
    stats: SolverStats = field(default_factory=SolverStats)
    provenance: dict[str, Any] = field(default_factory=dict)
    # The independent a-posteriori check of this Result (servocon.verification.Verification), or None where
    # none was made.
    verification: Any = None

    # -- tables ------------------------------------------------------------------
    @property
    def columns(self) -> list[str]:
        """``t``, coordinates, ``<coordinate>_dot``, inputs, outputs: the CSV header."""
        return table_columns(self.coordinate_names, self.input_names, self.output_names)

    def as_array(self) -> np.ndarray:
        """The table of :attr:`columns` as one array."""
        return np.column_stack([self.t, self.q, self.v, self.u, self.y])

    def to_dataframe(self):
        """A pandas DataFrame with the columns of :attr:`columns`."""
        import pandas as pd

        return pd.DataFrame(self.as_array(), columns=self.columns)

    def to_csv(self, path) -> None:
        """Write the table to ``path`` atomically (a partial file never appears)."""
        from servocon.io import write_csv

        write_csv(path, self.columns, self.as_array())

    def plot(self, **kwargs):
        """Figure of states, velocities and inputs over time; see :func:`servocon.plotting.plot_result`."""
        from servocon.plotting import plot_result

        return plot_result(self, **kwargs)

    # -- summaries -------------------------------------------------------------
    def max_residuals(self) -> dict[str, float]:
        """Largest absolute servo-constraint residual at each level."""
        return {
            "position": float(np.max(np.abs(self.position_residual))),
            "velocity": float(np.max(np.abs(self.velocity_residual))),
            "acceleration": float(np.max(np.abs(self.acceleration_residual))),
        }

    def __repr__(self) -> str:
        p = self.provenance
        res = self.max_residuals()
        final = ", ".join(f"{n}={x:.6g}" for n, x in zip(self.coordinate_names, self.q[-1], strict=True))
        inputs = ", ".join(f"{n}={x:.6g}" for n, x in zip(self.input_names, self.u[-1], strict=True))
        return (
            f"Result({p.get('model', '?')}: formulation={p.get('formulation', '?')}, method={p.get('method', '?')}, "
            f"dt={p.get('dt', '?')}, {len(self.t)} points on [{self.t[0]:.6g}, {self.t[-1]:.6g}] s\n"
            f"  final q: {final}\n  final u: {inputs}\n"
            f"  max residuals: position {res['position']:.2e}, velocity {res['velocity']:.2e}, "
            f"acceleration {res['acceleration']:.2e}\n"
            f"  steps {self.stats.steps}, rejected {self.stats.rejected_steps}, "
            f"Newton iterations {self.stats.newton_iterations}, wall time {self.stats.wall_time:.3f} s"
            + ("" if self.verification is None else f"\n  {self.verification}")
            + ")"
        )
