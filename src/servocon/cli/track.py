"""The ``servocon track`` command: parse, call :func:`servocon.tracking.track` (or ``compare`` for several
controllers), print, write."""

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

ControllerOption = Annotated[
    list[str] | None,
    typer.Option(
        "--controller",
        help="feedforward | computed-input | dae | flat-feedback | state-feedback | auto (default); repeat it to "
        "compare controllers on the same scenario.",
    ),
]


def _poles(text: str | None) -> list[complex] | None:
    from servocon.cli.common import fail

    if text is None:
        return None
    try:
        return [complex(p.strip().replace("i", "j")) for p in text.split(",") if p.strip()]
    except ValueError:
        fail(f"--poles expects comma-separated numbers such as -3,-4,-2+1j,-2-1j; got '{text}'.")


def _steps(items: list[str] | None) -> list:
    """``INPUT=MAGNITUDE@TIME`` (time default 0) as Step disturbances."""
    from servocon.cli.common import fail
    from servocon.tracking import Step

    steps = []
    for item in items or []:
        name, sep, rest = item.partition("=")
        magnitude, _, at = rest.partition("@")
        try:
            steps.append(Step(float(magnitude), float(at) if at else 0.0, name.strip() or None))
        except ValueError:
            fail(f"--step expects INPUT=MAGNITUDE[@TIME], got '{item}'.")
        if not sep:
            fail(f"--step expects INPUT=MAGNITUDE[@TIME], got '{item}'.")
    return steps


@robot_options
@maneuver_options
def track_command(
    model: ModelArgument,
    set_: SetOption = None,
    plant: Annotated[
        list[str] | None,
        typer.Option(
            "--plant", metavar="NAME=VALUE", help="A parameter of the plant that differs from the model; repeatable."
        ),
    ] = None,
    controller: ControllerOption = None,
    poles: Annotated[
        str | None,
        typer.Option(
            metavar="P1,P2,...", help="Closed-loop poles of the error dynamics [1/s], e.g. -3,-4,-2+1j,-2-1j."
        ),
    ] = None,
    bandwidth: Annotated[
        float | None, typer.Option(help="A multiple pole at -BANDWIDTH [1/s] instead of --poles.")
    ] = None,
    rate: Annotated[
        float | None, typer.Option(metavar="HZ", help="Sample rate of the controller [Hz], input held.")
    ] = None,
    offset: Annotated[
        list[str] | None,
        typer.Option(
            "--offset", metavar="STATE=VALUE", help="Initial offset of the plant (a coordinate or COORD_dot)."
        ),
    ] = None,
    noise: Annotated[
        float,
        typer.Option(metavar="SIGMA", help="Standard deviation of the measurement noise on every state, SI units."),
    ] = 0.0,
    step: Annotated[
        list[str] | None,
        typer.Option("--step", metavar="INPUT=VALUE[@T]", help="A step disturbance on an input from T [s] on."),
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of the noise.")] = 0,
    dt: Annotated[float, typer.Option(help="Step of the feedforward solve [s].")] = SolveOptions.dt,
    t_end: Annotated[float | None, typer.Option(help="End of the run [s]; default: the model's.")] = None,
    out: Annotated[
        str | None, typer.Option("--out", help="Write the closed-loop run here (.csv, .mat, .nc, .parquet).")
    ] = None,
    plot: Annotated[
        str | None, typer.Option("--plot", metavar="FIGURE", help="Save the figure (y~ vs y, error, u) here.")
    ] = None,
    progress: ProgressOption = None,
    robot: RobotOptions = None,
    maneuver: ManeuverOptions = None,
) -> None:
    """Close the loop: feedforward plus feedback on a (perturbed) plant; print the tracking metrics."""
    from servocon.cli.common import check_outputs, load_model, parse_settings
    from servocon.tracking import Plant
    from servocon.tracking.compare import compare
    from servocon.tracking.loop import track

    check_outputs(out, plot)
    problem = load_model(model, set_, robot, maneuver, t_end)
    the_plant = Plant(
        parameters=parse_settings(plant, "--plant"), offset=parse_settings(offset, "--offset"),
        disturbances=tuple(_steps(step)), noise=noise, seed=seed,
    )  # fmt: skip
    options = dict(plant=the_plant, poles=_poles(poles), bandwidth=bandwidth, rate=rate, dt=dt, t_end=t_end)
    names = controller or ["auto"]
    if len(names) == 1:
        results = [track(problem, controller=names[0], progress=progress, **options)]
        typer.echo(repr(results[0]))
    else:
        results, table = compare(problem, names, progress=progress, **options)
        for name, reason in table.attrs["refused"].items():
            typer.echo(f"{name}: not admitted: {reason}")
        typer.echo(table.T.to_string(float_format=lambda x: f"{x:.4g}"))
    if out is not None:
        results[0].save(out)
        typer.echo(f"table written to {out}")
    if plot is not None:
        from servocon.files.atomic import save_figure_atomic
        from servocon.tracking.plot import plot_tracking

        save_figure_atomic(plot_tracking(results, managed=False), plot, dpi=120)
        typer.echo(f"figure written to {plot}")
