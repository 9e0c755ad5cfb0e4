"""The ``servocon sweep`` command: parse the grid, call :func:`servocon.sweep`, write the table and the map."""

from __future__ import annotations

from typing import Annotated

import typer

from servocon.cli.common import (
    ManeuverOptions,
    ModelArgument,
    ProgressOption,
    RobotOptions,
    SetOption,
    maneuver_options,
    robot_options,
)
from servocon.routes.options import SolveOptions

GRID_HELP = (
    "A swept name and its values, NAME=START:STOP:COUNT (COUNT evenly spaced values; with --count the range "
    "START:STOP); NAME is a parameter, tau (the maneuver's duration), start_OUTPUT or end_OUTPUT, or on a "
    "--waypoints path t@I (the time of row I) or OUTPUT@I (its coordinate). Repeatable."
)


def parse_grid(items: list[str]) -> dict[str, tuple[float, float, int | None]]:
    """``NAME=START:STOP:COUNT`` (COUNT optional with --count) as ``{name: (start, stop, count)}``."""
    from servocon.cli.common import fail

    grid = {}
    for item in items:
        name, sep, spec = item.partition("=")
        parts = spec.split(":")
        if not sep or not name.strip() or len(parts) not in (2, 3):
            fail(f"--grid expects NAME=START:STOP:COUNT, got '{item}'.")
        try:
            start, stop = float(parts[0]), float(parts[1])
            count = int(parts[2]) if len(parts) == 3 else None
        except ValueError:
            fail(f"--grid {name.strip()}: START and STOP must be numbers and COUNT an integer, got '{spec}'.")
        if count is not None and count < 1:
            fail(f"--grid {name.strip()}: COUNT must be at least 1, got {count}.")
        if name.strip() in grid:
            fail(f"--grid {name.strip()} is given twice: give each swept name once.")
        grid[name.strip()] = (start, stop, count)
    return grid


@robot_options
@maneuver_options
def sweep_command(
    model: ModelArgument,
    grid: Annotated[list[str], typer.Option("--grid", help=GRID_HELP)],
    out: Annotated[str, typer.Option("--out", help="The table (.parquet or .csv); an existing one is resumed.")],
    set_: SetOption = None,
    count: Annotated[
        int | None,
        typer.Option("--count", help="Draw this many Latin-hypercube points in the --grid ranges instead."),
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of --count.")] = 0,
    metric: Annotated[
        list[str] | None,
        typer.Option(
            "--metric",
            help="A metric: realization, p, index, internal_dynamics, Y_start, peak, final_error, residual, "
            "verified, limits_ok; repeatable (default: realization, p, internal_dynamics, peak, final_error).",
        ),
    ] = None,
    workers: Annotated[int | None, typer.Option(help="Local worker processes (default: one per core).")] = None,
    scheduler: Annotated[
        str | None, typer.Option(help="Run on this Dask scheduler (tcp://HOST:PORT) instead; servocon[dask].")
    ] = None,
    dt: Annotated[float, typer.Option(help="Time step of every solve, s.")] = SolveOptions.dt,
    t_end: Annotated[
        float | None, typer.Option(help="End of every run, s; default: the model's (the longest when tau is swept).")
    ] = None,
    verify: Annotated[bool, typer.Option("--verify", help="Check every solve independently (slower).")] = False,
    plot: Annotated[
        str | None, typer.Option("--plot", help="Save a map of --plot-metric over the two swept names here.")
    ] = None,
    plot_metric: Annotated[
        str | None, typer.Option(help="The metric of --plot (default: the first metric column).")
    ] = None,
    progress: ProgressOption = None,
    robot: RobotOptions = None,
    maneuver: ManeuverOptions = None,
) -> None:
    """Solve the model at every point of a grid (or of drawn points); write one row per point; on the model's
    maneuver or the path of --waypoints, --samples or --expression."""
    import math

    import numpy as np

    from servocon.cli.common import check_outputs, fail, parse_settings
    from servocon.cli.maneuver import check_sampled_path, path_source
    from servocon.sweeps import sweep
    from servocon.sweeps.points import check_size
    from servocon.sweeps.table import check_format

    check_sampled_path(maneuver.samples)
    maneuver.check(robot)
    check_outputs(out, plot)
    check_format(out)
    if workers is not None and scheduler is not None:
        fail("--workers and --scheduler exclude each other: local processes or a Dask cluster.")
    ranges = parse_grid(grid)
    if plot is not None and len(ranges) != 2:
        fail(f"--plot draws a map over two swept names; this sweep has {len(ranges)}.")
    options = dict(metrics=metric or None, verify=verify, dt=dt, t_end=t_end, out=out, progress=progress)
    options.update(executor=scheduler, workers=workers)
    source = path_source(robot.sweep_source(model, parse_settings(set_)), maneuver, t_end)
    if count is None:
        missing = [name for name, (_, _, count) in ranges.items() if count is None]
        if missing:
            fail(f"--grid {missing[0]} needs START:STOP:COUNT (or give --count N).")
        check_size(math.prod(count for _, _, count in ranges.values()), len(ranges))  # before linspace allocates
        axes = {name: np.linspace(start, stop, count) for name, (start, stop, count) in ranges.items()}
        table = sweep(source, grid=axes, **options)
    else:
        boxes = {name: (start, stop) for name, (start, stop, _) in ranges.items()}
        table = sweep(source, samples=boxes, count=count, seed=seed, **options)
    failed = int((~table["ok"]).sum())
    typer.echo(
        f"{len(table)} points ({table.attrs['computed']} computed, {len(table) - table.attrs['computed']} resumed), "
        f"{failed} failed; table written to {out}"
    )
    if plot is not None:
        from servocon.files.atomic import save_figure_atomic
        from servocon.sweeps.plot import plot_map

        x, y = list(ranges)
        name = plot_metric or table.columns[len(ranges)]
        save_figure_atomic(plot_map(table, x, y, name, managed=False), plot, dpi=120)
        typer.echo(f"figure written to {plot}")
