"""How summaries show values: small HTML tables for Jupyter (``_repr_html_`` of Result, Analysis and the
problem) and numbers without rounding noise."""

from __future__ import annotations

import html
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
    body = "".join(
        f"<tr><th style='text-align:left'>{html.escape(str(name))}</th>"
        f"<td style='text-align:left'>{html.escape(str(value))}</td></tr>"
        for name, value in rows
    )
    return f"<table><caption style='text-align:left'><b>{html.escape(title)}</b></caption>{body}</table>"
