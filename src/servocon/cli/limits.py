"""Actuator limits on the command line (``--limit``, ``--rate-limit``, ``--velocity-limit``) and the ``servocon
fastest`` command."""

from __future__ import annotations

from typing import Annotated

import typer

from servocon.cli.allocation import AllocationOption, BoundOption, PreferredOption, WeightOption, parsed_allocation
from servocon.cli.common import (
    ManeuverOptions,
    ModelArgument,
    RobotOptions,
    SetOption,
    check_outputs,
    load_model,
    maneuver_options,
    pair,
    parse_settings,
    robot_options,
)

LimitOption = Annotated[
    list[str] | None,
    typer.Option(
        "--limit",
        metavar="INPUT=LO:HI",
        help="An actuator limit LO <= INPUT <= HI (SI units, e.g. F=-2000:2000), checked on the result (a "
        "warning; an error with --strict); repeatable.",
    ),
]
RateLimitOption = Annotated[
    list[str] | None,
    typer.Option(
        "--rate-limit", metavar="INPUT=R", help="A limit on the input's rate, |dINPUT/dt| <= R [unit/s]; repeatable."
    ),
]
VelocityLimitOption = Annotated[
    list[str] | None,
    typer.Option(
        "--velocity-limit", metavar="COORDINATE=R", help="A joint-velocity limit, |dq/dt| <= R [unit/s]; repeatable."
    ),
]


def _band(text: str, name: str) -> tuple[float, float]:
    return pair(text, f"--limit {name}: expected LO:HI (two numbers, e.g. {name}=-2000:2000)")


def parsed_limits(limit, rate_limit, velocity_limit) -> dict:
    """The keyword arguments of :func:`servocon.model.limits.with_limits` from the options (the library checks
    the names and values)."""
    return {
        "limits": parse_settings(limit, "--limit", "INPUT=LO:HI", _band) if limit else None,
        "rate_limits": parse_settings(rate_limit, "--rate-limit", "INPUT=R") if rate_limit else None,
        "velocity_limits": parse_settings(velocity_limit, "--velocity-limit", "COORDINATE=R")
        if velocity_limit
        else None,
    }


def _between(text: str | None):
    return None if text is None else pair(text, "--between expects TAU_LO:TAU_HI in seconds (e.g. 0.5:10)")


@robot_options
@maneuver_options
def fastest_command(
    model: ModelArgument,
    limit: LimitOption = None,
    rate_limit: RateLimitOption = None,
    velocity_limit: VelocityLimitOption = None,
    between: Annotated[
        str | None,
        typer.Option(
            metavar="TAU_LO:TAU_HI",
            help="The durations searched [s]; default: a quarter to five times the maneuver's own duration.",
        ),
    ] = None,
    conditions: Annotated[
        bool,
        typer.Option(
            "--conditions/--no-conditions", help="Whether the model's conditions (e.g. cable tension > 0) must hold."
        ),
    ] = True,
    grid: Annotated[
        int | None, typer.Option(metavar="N", help="Durations of the coarse scan (default: that of servocon.fastest).")
    ] = None,
    set_: SetOption = None,
    allocation: AllocationOption = None,
    weight: WeightOption = None,
    bound: BoundOption = None,
    preferred: PreferredOption = None,
    plot: Annotated[
        str | None,
        typer.Option("--plot", metavar="FILE", help="Save the figure of the limited quantities against the duration."),
    ] = None,
    robot: RobotOptions = None,
    maneuver: ManeuverOptions = None,
) -> None:
    """The shortest duration of the maneuver (rest-to-rest, or a waypoint path scaled in time) within the
    actuator limits and the model's conditions: what limits it, when, and every feasible interval found."""
    from servocon.model.limits import with_limits
    from servocon.sweeps.fastest import fastest

    check_outputs(None, plot)
    problem = with_limits(load_model(model, set_, robot, maneuver), **parsed_limits(limit, rate_limit, velocity_limit))
    chosen = parsed_allocation(allocation, weight, bound, preferred)
    scan = {} if grid is None else {"grid": grid}  # the library's own default otherwise
    found = fastest(problem, conditions=conditions, between=_between(between), **scan, **chosen)
    if found.duration is None:
        typer.echo(f"no feasible duration in the interval; {found.limiting} fails worst", nl=False)
        typer.echo("" if found.time is None else f" (at t = {found.time:.6g} s)")
    else:
        typer.echo(f"fastest duration: {found.duration:.6g} s")
        where = "" if found.time is None else f" at t = {found.time:.6g} s"
        typer.echo(f"limited by: {found.limiting}{where}")
        intervals = ", ".join(f"[{a:.6g}, {b:.6g}] s" for a, b in found.feasible)
        typer.echo(f"feasible durations: {intervals}")
    if found.note:
        typer.echo(f"note: {found.note}")
    typer.echo(f"plan runs: {found.runs}")
    if plot is not None:
        from servocon.files.atomic import save_figure_atomic

        save_figure_atomic(found.plot(managed=False), plot, dpi=120)
        typer.echo(f"figure written to {plot}")
