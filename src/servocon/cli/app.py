"""The ``servocon`` command.  No mathematics here: it parses, calls the library, prints."""

from __future__ import annotations

import atexit
import os
import sys
import threading
import warnings
from typing import Annotated

import typer
from typer.core import TyperGroup

from servocon.cli import errors as cli_errors
from servocon.cli.allocation import AllocationOption, BoundOption, PreferredOption, WeightOption, parsed_allocation
from servocon.cli.cache import cache_command
from servocon.cli.common import (
    ManeuverOptions,
    ModelArgument,
    ProgressOption,
    RobotOptions,
    SetOption,
    check_columns,
    check_outputs,
    fail,
    load_model,
    maneuver_options,
    parse_settings,
    robot_options,
)
from servocon.cli.errors import EXIT_CODES_HELP, EXIT_VERIFICATION_FAILED, reporting_errors
from servocon.cli.limits import LimitOption, RateLimitOption, VelocityLimitOption, fastest_command, parsed_limits
from servocon.cli.sweep import sweep_command
from servocon.cli.track import track_command
from servocon.model.limits import with_limits
from servocon.routes.options import SolveOptions


class _PlainHelpGroup(TyperGroup):
    """The command group whose options without a metavar show their name (``--poles POLES``), flags and
    arguments nothing, instead of typer's type tags (``<list[str]>``, ``<bool>``, ``<str>``), in every
    command's help."""

    def get_command(self, ctx, cmd_name):
        command = super().get_command(ctx, cmd_name)
        for param in getattr(command, "params", ()):
            if param.param_type_name == "option" and param.metavar is None:
                flag = getattr(param, "is_flag", False) or param.secondary_opts
                param.metavar = "" if flag else max(param.opts, key=len).lstrip("-").replace("-", "_").upper()
            elif param.param_type_name == "argument":
                # Typer prints "MODEL <str>" for arguments whatever their metavar: the name says enough.
                param.display_type_rich = lambda ctx: None
        return command


app = typer.Typer(
    cls=_PlainHelpGroup,
    help="Inverse dynamics of underactuated mechanical systems with servo-constraints.",
    epilog=EXIT_CODES_HELP,
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    # Plain help text: rich markup would read "[s]" in "Time step [s]" as a style tag and drop it.
    rich_markup_mode=None,
)


def _print_version(value: bool) -> None:
    if value:
        typer.echo(f"servocon {installed_version()}")
        raise typer.Exit()


def installed_version() -> str:
    """The version of the installed distribution (importlib.metadata), else the source tree's."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("servocon")
    except PackageNotFoundError:
        from servocon.version import __version__

        return __version__


@app.callback()
def main_options(
    debug: Annotated[
        bool, typer.Option("--debug", help="On an error, print the full traceback instead of one line.")
    ] = False,
    version: Annotated[
        bool | None,
        typer.Option("--version", help="Print the version and exit.", callback=_print_version, is_eager=True),
    ] = None,
) -> None:
    cli_errors.settings.debug = debug


@app.command()
@reporting_errors
@robot_options
def models(
    describe: Annotated[
        str | None,
        typer.Option(
            "--describe",
            metavar="NAME",
            help="Describe one model (built-in name, model file, or URDF robot with --actuated and --output): its "
            "parameters with units, defaults and bounds, its coordinates, inputs and outputs.",
        ),
    ] = None,
    set_: SetOption = None,
    robot: RobotOptions = None,
) -> None:
    """List the built-in models, or describe one."""
    from servocon.models import available_models

    if set_ and describe is None:
        fail("--set applies to a described model: servocon models --describe NAME --set NAME=VALUE.")
    if robot.given() and describe is None:
        fail(
            f"{', '.join(robot.given())}: the URDF options apply to a described model: servocon models --describe "
            "ROBOT.urdf --actuated ... --output ..."
        )
    if describe is not None:
        from servocon.models.describe import describe as describe_model

        arguments = robot.load_arguments(describe)
        if robot.given_maneuver():
            fail("--start, --end and --tau apply to the commands that solve; --describe shows the default maneuver.")
        typer.echo(describe_model(describe, **parse_settings(set_), **arguments))
        return
    entries = available_models()
    width = max(len(n) for n in entries)
    for name, description in entries.items():
        typer.echo(f"{name:<{width}}  {description}")


@app.command()
@reporting_errors
@robot_options
@maneuver_options
def analyze(
    model: ModelArgument,
    set_: SetOption = None,
    json: Annotated[bool, typer.Option("--json", help="Print the analysis as JSON.")] = False,
    robot: RobotOptions = None,
    maneuver: ManeuverOptions = None,
) -> None:
    """Realization, index, flatness and internal dynamics of a servo-constraint problem."""
    problem = load_model(model, set_, robot, maneuver)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the warnings are part of the printed analysis
        result = problem.analyze()
    typer.echo(result.to_json(indent=2) if json else str(result))


@app.command()
@reporting_errors
@robot_options
@maneuver_options
def solve(
    model: ModelArgument,
    set_: SetOption = None,
    formulation: Annotated[
        str | None,
        typer.Option(
            metavar="NAME",
            help="ode (eq. 13) | projection (DAE 15) | coordinates (DAE 18) | index3 (DAE 11) | flat (eq. 21) | "
            "reduced (reduced derivative array) | stable-inversion (non-causal, for unstable internal dynamics) | "
            "auto; default: the model's (the paper's DAE 15 for its case studies, auto otherwise).",
        ),
    ] = None,
    method: Annotated[
        str | None,
        typer.Option(
            metavar="NAME",
            help="euler | bdf2 ... bdf6 | radau | cvodes (SUNDIALS, adaptive; with --formulation ode); default: "
            "euler (flat takes none).",
        ),
    ] = None,
    dt: Annotated[float, typer.Option(metavar="SECONDS", help="Time step [s].")] = SolveOptions.dt,
    t_end: Annotated[
        float | None,
        typer.Option(metavar="SECONDS", help="End time [s]; default: the model's, after the maneuver."),
    ] = None,
    out: Annotated[
        str | None,
        typer.Option(
            "--out",
            metavar="FILE",
            help="Write t, q, q_dot, u, y with units and provenance; the format by extension: .csv, .mat "
            "(MATLAB), .nc (netCDF), .parquet.",
        ),
    ] = None,
    plot: Annotated[
        str | None,
        typer.Option(
            "--plot", metavar="FILE", help="Save the figure of q, q_dot, u, y to this file (.png, .pdf, .svg, ...)."
        ),
    ] = None,
    progress: ProgressOption = None,
    strict: Annotated[
        bool,
        typer.Option(
            "--strict",
            help=f"Exit with code {EXIT_VERIFICATION_FAILED} when the result fails its check, and as a physical "
            "validity error when it exceeds an actuator limit.",
        ),
    ] = False,
    limit: LimitOption = None,
    rate_limit: RateLimitOption = None,
    velocity_limit: VelocityLimitOption = None,
    allocation: AllocationOption = None,
    weight: WeightOption = None,
    bound: BoundOption = None,
    preferred: PreferredOption = None,
    trust_analysis: Annotated[
        bool,
        typer.Option(
            "--trust-analysis",
            help="Solve even when the analysis is uncertain (its rank decisions too close to call); only when "
            "the structure is known otherwise.",
        ),
    ] = SolveOptions.trust_analysis,
    robot: RobotOptions = None,
    maneuver: ManeuverOptions = None,
) -> None:
    """Solve the inverse dynamics: states q(t), v(t) and feedforward inputs u(t); the result is checked
    independently (equations of motion, tracking, forward simulation) and the check printed."""
    check_outputs(out, plot)
    problem = load_model(model, set_, robot, maneuver, t_end)
    problem = with_limits(problem, **parsed_limits(limit, rate_limit, velocity_limit))
    chosen = parsed_allocation(allocation, weight, bound, preferred)
    if out is not None:
        check_columns(problem)
    result = problem.solve(
        formulation=formulation, method=method, dt=dt, t_end=t_end, progress=progress, trust_analysis=trust_analysis,
        **chosen,
    )  # fmt: skip
    if out is not None:
        result.save(out)
    if plot is not None:
        from servocon.files.atomic import save_figure_atomic

        save_figure_atomic(result.plot(managed=False), plot, dpi=120)
    typer.echo(repr(result))
    for path, what in ((out, "table"), (plot, "figure")):
        if path is not None:
            typer.echo(f"{what} written to {path}")
    verification = result.verification
    if strict and verification is not None and not verification.ok:
        typer.echo(f"servocon: error: {verification}: {'; '.join(verification.reasons)}", err=True)
        raise typer.Exit(code=EXIT_VERIFICATION_FAILED)
    if strict:
        result.check_limits()  # a PhysicalValidityError: one line and its exit code


@app.command("export-c")
@reporting_errors
@robot_options
@maneuver_options
def export_c(
    model: ModelArgument,
    out: Annotated[str, typer.Option("-o", "--out", metavar="DIRECTORY", help="Directory for the C files.")],
    set_: SetOption = None,
    formulation: Annotated[
        str, typer.Option(metavar="NAME", help="projection (scheme 19) | coordinates (scheme 20).")
    ] = "projection",
    dt: Annotated[float, typer.Option(metavar="SECONDS", help="Time step [s].")] = SolveOptions.dt,
    t_end: Annotated[float | None, typer.Option(metavar="SECONDS", help="End time of the harness's run [s].")] = None,
    robot: RobotOptions = None,
    maneuver: ManeuverOptions = None,
) -> None:
    """Write a dependency-free C step function (state, time -> next state, input) and a test harness."""
    from servocon.files.output_paths import check_output_path
    from servocon.routes.c_export import export_c as export

    check_output_path(out, "directory", option="--out")
    paths = export(load_model(model, set_, robot, maneuver, t_end), out, formulation=formulation, dt=dt, t_end=t_end)
    for path in paths:
        typer.echo(f"written {path}")
    typer.echo(f"build and run: make -C {out} && {out}/harness > run.csv")


@app.command()
@reporting_errors
def reproduce(
    out: Annotated[
        str, typer.Option("--out", help="Directory for report.md, report.html (self-contained) and figures/.")
    ] = "servocon-reproduce",
    progress: ProgressOption = None,
    strict: Annotated[
        bool,
        typer.Option("--strict", help=f"Exit with code {EXIT_VERIFICATION_FAILED} when a number or a check disagrees."),
    ] = False,
) -> None:
    """Reproduce the paper: run every case study, compare each number it states, draw Figs. 5, 7, 8 and 10, and
    write the report as Markdown and as a self-contained HTML page."""
    from servocon.reproduce import run

    reproduction = run(out, progress=progress)
    for path in (reproduction.markdown, reproduction.html, *reproduction.figures):
        typer.echo(f"written {path}")
    typer.echo(reproduction.summary())
    if strict and not reproduction.ok:
        typer.echo("servocon: error: the reproduction disagrees with the paper; see the report.", err=True)
        raise typer.Exit(code=EXIT_VERIFICATION_FAILED)


@app.command()
@reporting_errors
def show(
    file: Annotated[
        str,
        typer.Argument(
            metavar="FILE",
            help="A result written by `servocon solve --out` (.csv, .mat, .nc, .parquet).",
            show_default=False,
        ),
    ],
    plot: Annotated[
        str | None, typer.Option("--plot", metavar="FIGURE", help="Also plot the saved result to this file.")
    ] = None,
) -> None:
    """Print the summary of a saved result: columns with units and ranges, time span, provenance."""
    from servocon.files.summary import describe
    from servocon.files.tables import read_table

    if plot is not None:
        check_outputs(None, plot)
    saved = read_table(file)
    typer.echo(describe(saved))
    if plot is not None:
        from servocon.files.atomic import save_figure_atomic
        from servocon.results.plotting import plot_result

        save_figure_atomic(plot_result(saved.as_plotted(), managed=False), plot, dpi=120)
        typer.echo(f"figure written to {plot}")


app.command("track")(reporting_errors(track_command))
app.command("sweep")(reporting_errors(sweep_command))
app.command("fastest")(reporting_errors(fastest_command))
app.command("cache")(reporting_errors(cache_command))


def main() -> None:  # pragma: no cover - console entry point
    app(prog_name="servocon")


def run() -> None:  # pragma: no cover - the process entry point (tests/test_cli_process.py runs it)
    """The ``servocon`` command as a process (``python -m servocon.cli`` and the console script): the command,
    then the end of the process without the interpreter's teardown of every module and object (CasADi's
    functions, sympy's caches), a large share of a warm ``servocon solve`` that serves nothing: every file
    servocon writes is complete and renamed into place before the command returns, and a background compile
    is a process of its own that outlives this one by design."""
    try:
        main()
    except SystemExit as done:
        code = done.code
    else:
        code = 0
    _end_process(code)


def _end_process(code) -> None:
    """Exit with ``code`` (as ``sys.exit`` reads it) after flushing the output and running the exit handlers;
    where another non-daemon thread still runs, by the interpreter's ordinary exit, which waits for it."""
    status = code if isinstance(code, int) else 0 if code is None else 1
    if not isinstance(code, int | None):
        print(code, file=sys.stderr)
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe: the output is lost, as the interpreter says by 120
            status = status or 120
    if any(t.is_alive() and not t.daemon for t in threading.enumerate() if t is not threading.main_thread()):
        sys.exit(status)
    atexit._run_exitfuncs()  # what the interpreter runs at exit before its teardown (e.g. logging's flush)
    os._exit(status)


if __name__ == "__main__":  # pragma: no cover
    run()
