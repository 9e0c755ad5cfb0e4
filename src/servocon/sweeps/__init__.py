"""Design studies: one servo-constraint problem solved at every point of a grid or of samples.

``servocon.sweep(problem, grid={...}, metrics=[...], executor=...)`` returns a pandas DataFrame, one row per
point (:func:`servocon.sweeps.run.sweep`); :func:`plot_map` draws a metric over two swept names.  The points
are cut into chunks; each chunk is one ``plan.run_many`` in a worker that prepared its plan once (local
processes, any ``concurrent.futures.Executor`` or a Dask cluster).  See docs/sweeps.md.
"""

from servocon.sweeps.run import sweep


def plot_map(*args, **kwargs):
    """See :func:`servocon.sweeps.plot.plot_map` (imports matplotlib)."""
    from servocon.sweeps.plot import plot_map as plot

    return plot(*args, **kwargs)


__all__ = ["plot_map", "sweep"]
