"""What the ``servocon`` commands share: parsing ``--set``, loading a model, checking output paths first."""

from __future__ import annotations

from typing import Annotated

import typer

MODEL_HELP = "Built-in model name (see `servocon models`) or model file (.yaml, .yml, .toml; see docs/model-files.md)."
SetOption = Annotated[
    list[str] | None,
    typer.Option("--set", metavar="NAME=VALUE", help="Override a model parameter, NAME=VALUE (SI units); repeatable."),
]
ProgressOption = Annotated[
    bool | None, typer.Option("--progress/--no-progress", help="Progress bar; default: on a terminal.")
]
ModelArgument = Annotated[str, typer.Argument(metavar="MODEL", help=MODEL_HELP, show_default=False)]


def fail(message: str) -> None:
    typer.echo(f"servocon: error: {message}", err=True)
    raise typer.Exit(code=2)


def parse_settings(settings: list[str] | None, option: str = "--set") -> dict[str, float]:
    """``NAME=VALUE`` items of a repeatable ``option`` as ``{name: value}``; a usage error otherwise."""
    values: dict[str, float] = {}
    for item in settings or []:
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            fail(f"{option} expects NAME=VALUE, got '{item}'.")
        try:
            values[name.strip()] = float(value)
        except ValueError:
            fail(f"{option} {name.strip()}: '{value}' is not a number.")
    return values


def load_model(model: str, settings: list[str] | None):
    from servocon.models import load

    return load(model, **parse_settings(settings))


def check_outputs(out: str | None, plot: str | None) -> None:
    """Refuse unwritable --out / --plot paths before any work (an empty name is refused, not skipped)."""
    from servocon.output_paths import check_output_path

    if out is not None:
        from servocon.result_files import check_format_available

        check_output_path(out, "table", option="--out")
        check_format_available(out)  # .nc and .parquet need the servocon[files] extra
    if plot is not None:
        check_output_path(plot, "figure", option="--plot")


def check_columns(problem) -> None:
    """The CSV header of the problem's result must be writable, which is known before the solve."""
    from servocon.output_paths import check_column_names
    from servocon.result import table_columns

    check_column_names(table_columns(problem.model.coordinate_names, problem.model.input_names, problem.output_names))
