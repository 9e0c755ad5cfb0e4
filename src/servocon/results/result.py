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
    # The independent a-posteriori check of this Result (servocon.verification.checks.Verification), or None where
    # none was made.
    verification: Any = None
    # The unit of each column of :attr:`columns` (servocon.model.units.unit_of); empty where the model gives none.
    units: dict[str, str] = field(default_factory=dict)
    # The reactions lambda(t) of a model's passive constraints c(q) = 0 (M q'' + k + C^T lambda = g + B u), one
    # column per constraint, named by reaction_names (the constraints' names); N x 0 for a model without any.
    reactions: np.ndarray | None = None
    reaction_names: list[str] = field(default_factory=list)

    def __post_init__(self):
        if self.reactions is None:  # a frozen dataclass sets its own derived field so
            object.__setattr__(self, "reactions", np.zeros((len(self.t), 0)))

    @property
    def solved_inputs(self) -> np.ndarray:
        """``[u, lambda]``: the inputs of the system the solve stepped (the actuators and the reactions), in the
        order of the augmented model's inputs (:meth:`servocon.MechanicalModel.augmented`)."""
        return np.column_stack([self.u, self.reactions]) if self.reaction_names else self.u

    # -- tables ------------------------------------------------------------------
    @property
    def columns(self) -> list[str]:
        """``t``, coordinates, ``<coordinate>_dot``, inputs, reactions, outputs: the CSV header."""
        return table_columns(self.coordinate_names, [*self.input_names, *self.reaction_names], self.output_names)

    def as_array(self) -> np.ndarray:
        """The table of :attr:`columns` as one array."""
        return np.column_stack([self.t, self.q, self.v, self.u, self.reactions, self.y])

    def to_dataframe(self):
        """A pandas DataFrame with the columns of :attr:`columns`; ``frame.attrs["units"]`` holds their units."""
        import pandas as pd

        frame = pd.DataFrame(self.as_array(), columns=self.columns)
        frame.attrs["units"] = dict(self.units)
        return frame

    def to_csv(self, path) -> None:
        """Write the table to ``path`` as CSV whatever its extension, atomically (a partial file never appears);
        units and provenance go to the sidecar ``path + ".json"`` (see :meth:`save`)."""
        from servocon.files.tables import write_table

        write_table(path, self.columns, self.as_array(), self.units, self.provenance, suffix=".csv")

    def save(self, path) -> None:
        """Write the table, its units and provenance to ``path`` in the format of its extension.

        Parameters
        ----------
        path : str or os.PathLike
            ``.csv`` (plain CSV, read by ``pandas.read_csv(path)``; units and provenance in the sidecar
            ``NAME.csv.json``), ``.mat`` (MATLAB: one column vector per column, structs
            ``units`` and ``provenance``), ``.nc`` (netCDF by xarray, dimension ``t``, units and provenance as
            attributes) or ``.parquet``.  ``.nc`` and ``.parquet`` need the ``servocon[files]`` extra.

        Notes
        -----
        The file is replaced atomically; see :mod:`servocon.files.tables`.
        """
        from servocon.files.tables import write_table

        write_table(path, self.columns, self.as_array(), self.units, self.provenance)

    def plot(self, **kwargs):
        """Figure of coordinates, velocities, inputs and outputs over time, managed by pyplot (``plt.show()``
        shows it, Jupyter displays it); see :func:`servocon.results.plotting.plot_result` for the options."""
        from servocon.results.plotting import plot_result

        return plot_result(self, **kwargs)

    # -- summaries -------------------------------------------------------------
    def max_residuals(self) -> dict[str, float]:
        """Largest absolute servo-constraint residual at each level."""
        return {
            "position": float(np.max(np.abs(self.position_residual))),
            "velocity": float(np.max(np.abs(self.velocity_residual))),
            "acceleration": float(np.max(np.abs(self.acceleration_residual))),
        }

    @property
    def limits_ok(self) -> bool:
        """Whether the motion stays within every actuator limit of its model (True for a model without limits;
        see :mod:`servocon.model.limits`)."""
        return all(record["first"] is None for record in self.provenance.get("limits", {}).values())

    def check_limits(self) -> Result:
        """This Result where it stays within its model's actuator limits; else :class:`PhysicalValidityError`
        naming each exceeded limit, when it is first exceeded and by how much (the strict form of the warning
        the solve gives).  Returns the Result, so that ``problem.solve().check_limits()`` reads as one call."""
        from servocon.exceptions import PhysicalValidityError
        from servocon.model.limits import violations

        found = violations(self.provenance.get("limits", {}))
        if found:
            raise PhysicalValidityError(
                f"The result of '{self.provenance.get('model', '?')}' exceeds its actuator limits: {'; '.join(found)}."
                " Lengthen or soften the maneuver (servocon.fastest finds the shortest duration within the limits)."
            )
        return self

    def __repr__(self) -> str:
        p = self.provenance
        res = self.max_residuals()
        final = _named_values(self.coordinate_names, self.q)
        inputs = _named_values(self.input_names, self.u)
        if self.reaction_names:
            inputs += f"\n  final reactions: {_named_values(self.reaction_names, self.reactions)}"
        return (
            f"Result({p.get('model', '?')}: formulation={p.get('formulation', '?')}, method={p.get('method', '?')}, "
            f"dt={p.get('dt', '?')}, {len(self.t)} points on [{self.t[0]:.6g}, {self.t[-1]:.6g}] s\n"
            f"  final q: {final}\n  final u: {inputs}\n"
            f"  max residuals: position {res['position']:.2e}, velocity {res['velocity']:.2e}, "
            f"acceleration {res['acceleration']:.2e}\n"
            f"  steps {self.stats.steps}, rejected {self.stats.rejected_steps}, {_newton_text(self)}, "
            f"wall time {self.stats.wall_time:.3f} s"
            + ("" if self.verification is None else f"\n  {self.verification}")
            + ")"
        )

    def _repr_html_(self) -> str:
        """A small HTML table for Jupyter: the run, the final values with units, the residuals."""
        from servocon.results.display import html_table

        p = self.provenance
        run = [
            ("model", p.get("model", "?")),
            ("formulation, method", f"{p.get('formulation', '?')}, {p.get('method', '?')}"),
            ("time", f"{len(self.t)} points on [{self.t[0]:.6g}, {self.t[-1]:.6g}] s, dt = {p.get('dt', '?')} s"),
            *((f"max residual, {level}", f"{value:.2e}") for level, value in self.max_residuals().items()),
            ("verification", "not made" if self.verification is None else str(self.verification)),
        ]
        final = [
            (self._labelled(name), f"{value:.6g}")
            for names, table in (
                (self.coordinate_names, self.q),
                (self.input_names, self.u),
                (self.reaction_names, self.reactions),
            )
            for name, value in zip(names, _final_values(table), strict=True)
        ]
        return html_table("Result", run) + html_table("final values", final)

    def _labelled(self, name: str) -> str:
        unit = self.units.get(name, "")
        return f"{name} [{unit}]" if unit else name


def _final_values(table: np.ndarray) -> np.ndarray:
    """The last row of ``table`` (rows x columns) with rounding noise relative to each column's largest
    magnitude set to 0 (:func:`servocon.results.display.without_noise`)."""
    from servocon.results.display import without_noise

    table = np.asarray(table, dtype=float).reshape(len(table), -1)
    return without_noise(table[-1], np.max(np.abs(table), axis=0))


def _named_values(names, table) -> str:
    return ", ".join(f"{n}={x:.6g}" for n, x in zip(names, _final_values(table), strict=True))


def _newton_text(result: Result) -> str:
    """What is known of the Newton iterations: a count, or that the compiled loop does not count them."""
    stats = result.stats
    if stats.newton_iterations == 0 and result.provenance.get("loop") == "machine code":
        return f"Newton iterations not counted by the compiled loop, Jacobian evaluations {stats.jacobian_evaluations}"
    return f"Newton iterations {stats.newton_iterations}"
