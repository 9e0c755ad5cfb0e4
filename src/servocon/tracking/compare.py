"""Several controllers on the same scenario: one feedforward, one plant, a table of their metrics."""

from __future__ import annotations

from servocon.tracking.design import CONTROLLERS
from servocon.tracking.loop import track
from servocon.tracking.plot import comparison_table


def compare(problem, controllers=CONTROLLERS, **options):
    """Run :func:`~servocon.tracking.track` for each of ``controllers`` with the same ``options`` (plant,
    poles, rate, ...) and the same feedforward; return ``(results, table)``, the table a pandas DataFrame of
    the metrics with one row per controller.  A controller the problem does not admit is left out, and its
    reason is the table's ``refused`` attribute."""
    from servocon.exceptions import RealizationError

    results, refused = [], {}
    feedforward = options.pop("feedforward", None)
    for name in controllers:
        try:
            result = track(problem, controller=name, feedforward=feedforward, **_options_for(name, options))
        except RealizationError as exc:
            refused[name] = str(exc)
            continue
        results.append(result)
    table = comparison_table(results)
    table.attrs["refused"] = refused
    return results, table


def _options_for(name: str, options: dict) -> dict:
    """The feedforward takes no poles."""
    if name == "feedforward":
        return {k: v for k, v in options.items() if k not in ("poles", "bandwidth")}
    return options
