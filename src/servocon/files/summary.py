"""The summary ``servocon show`` prints of a saved result table: file, format, time span, columns with their
units and ranges, provenance."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from servocon.files.tables import FORMATS, SavedTable, flat_provenance

__all__ = ["describe"]


def describe(saved: SavedTable) -> str:
    """The summary ``servocon show`` prints: file, format, time span, columns with units, provenance."""
    t = saved.column("t") if "t" in saved.columns else None
    lines = [f"{saved.path}: {FORMATS[saved.path.suffix.lower()]}, {len(saved.values)} rows"]
    if t is not None and len(t):
        lines.append(f"time span: {t[0]:.6g} s to {t[-1]:.6g} s")
    width = max(len(c) for c in saved.columns)
    units = {name: f"[{saved.units.get(name, '') or '-'}]" for name in saved.columns}
    unit_width = max(len(u) for u in units.values())
    lines.append("columns:")
    for j, name in enumerate(saved.columns):
        column = saved.values[:, j]
        span = f"{np.min(column):.6g} .. {np.max(column):.6g}" if len(column) else "empty"
        lines.append(f"  {name:<{width}}  {units[name]:<{unit_width}}  {span}")
    flat = flat_provenance(saved.provenance)
    if flat:
        lines.append("provenance:")
        lines.extend(f"  {key}: {_shown(value)}" for key, value in flat.items())
    return "\n".join(lines)


def _shown(value: Any) -> str:
    if isinstance(value, float) and math.isfinite(value):
        return f"{value:.6g}"
    return str(value)
