"""How summaries show values: small HTML tables for Jupyter (``_repr_html_`` of Result, Analysis and the
problem) and numbers without rounding noise."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

__all__ = ["NOISE_FLOOR", "NOISE_FRACTION", "html_table", "without_noise"]

# Values below this fraction of their scale are rounding noise (a few units in the last place of the scale,
# or a denormal such as 4.94e-324 left by a decaying swing) and are shown as 0.
NOISE_FRACTION = 1e-14
# Magnitudes below this are shown as 0 even where the scale is zero.
NOISE_FLOOR = 1e-300


def without_noise(values, scale) -> np.ndarray:
    """``values`` with the entries below ``NOISE_FRACTION * scale`` (per entry, or one scale) set to 0."""
    values = np.array(values, dtype=float, copy=True)
    scale = np.broadcast_to(np.abs(np.asarray(scale, dtype=float)), values.shape)
    values[(np.abs(values) <= NOISE_FRACTION * scale) | (np.abs(values) < NOISE_FLOOR)] = 0.0
    return values


def html_table(title: str, rows: Iterable[tuple[object, object]]) -> str:
    """A two-column table ``name | value`` under a bold caption; every cell escaped."""
    import html  # here: the text summaries (a solve's printed result) need no HTML

    body = "".join(
        f"<tr><th style='text-align:left'>{html.escape(str(name))}</th>"
        f"<td style='text-align:left'>{html.escape(str(value))}</td></tr>"
        for name, value in rows
    )
    return f"<table><caption style='text-align:left'><b>{html.escape(title)}</b></caption>{body}</table>"


def problem_html(problem) -> str:
    """A problem's coordinates, inputs, outputs and parameters with their units, as HTML tables for Jupyter."""
    from servocon.model.units import model_units, with_unit
    from servocon.symbolic.graph import readable

    units = model_units(problem)
    model, names = problem.model, problem.output_names
    rows = [
        ("coordinates", ", ".join(with_unit(c, units.get(str(c), "")) for c in model.coordinate_names)),
        ("inputs", ", ".join(with_unit(u, units.get(str(u), "")) for u in model.input_names)),
        ("outputs", ", ".join(f"{n} = {readable(e)}" for n, e in zip(names, problem.output_function, strict=True))),
        ("trajectory", repr(problem.trajectory)),
    ]
    parameters = [(with_unit(name, units.get(name, "")), f"{value:.6g}") for name, value in problem.parameters.items()]
    return html_table(f"ServoConstraintProblem '{problem.name}'", rows) + html_table("parameters", parameters)
