"""How well a closed loop tracked: per output the error (max, RMS, at the end of the maneuver and of the
run) and its settling, the settling of the internal motion, and per input the peak and the peak rate."""

from __future__ import annotations

import numpy as np

# An output has settled once its error stays below this fraction of the output's travel in the maneuver (or
# of 1 unit for an output that does not travel), the motion once every velocity stays below this fraction of
# its peak.
SETTLING_FRACTION = 0.02


def _last_exceedance(t: np.ndarray, exceeds: np.ndarray, after: float) -> float:
    """Seconds after ``after`` until ``exceeds`` is false for good (0 if it already is, inf if never)."""
    late = t >= after
    hits = np.flatnonzero(exceeds & late)
    if hits.size == 0:
        return 0.0
    if hits[-1] == t.size - 1:
        return float("inf")
    return float(t[hits[-1] + 1] - after)


def tracking_metrics(t, y, y_ref, v, u, output_names, input_names, maneuver_end: float, travel) -> dict:
    """The metrics of one closed-loop run as a flat dict (one value per key, for a table)."""
    error = y_ref - y
    end = int(np.argmin(np.abs(t - maneuver_end)))
    metrics: dict[str, float] = {}
    for j, name in enumerate(output_names):
        e = error[:, j]
        band = SETTLING_FRACTION * (float(travel[j]) or 1.0)
        metrics[f"max_error_{name}"] = float(np.max(np.abs(e)))
        metrics[f"rms_error_{name}"] = float(np.sqrt(np.mean(e**2)))
        metrics[f"end_error_{name}"] = float(abs(e[end]))
        metrics[f"final_error_{name}"] = float(abs(e[-1]))
        metrics[f"settling_{name}"] = _last_exceedance(t, np.abs(e) > band, maneuver_end)
    peaks = np.max(np.abs(v), axis=0)
    moving = np.any(np.abs(v) > SETTLING_FRACTION * np.maximum(peaks, np.finfo(float).tiny), axis=1)
    metrics["internal_settling"] = _last_exceedance(t, moving, maneuver_end)
    rates = np.abs(np.diff(u, axis=0)) / np.diff(t)[:, None] if t.size > 1 else np.zeros((1, u.shape[1]))
    for j, name in enumerate(input_names):
        metrics[f"peak_{name}"] = float(np.max(np.abs(u[:, j])))
        metrics[f"peak_rate_{name}"] = float(np.max(rates[:, j]))
    return metrics
