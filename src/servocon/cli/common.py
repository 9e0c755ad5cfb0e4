"""What the ``servocon`` commands share: parsing ``--set``, loading a model, checking output paths first."""

from __future__ import annotations

import functools
import inspect
import math
from dataclasses import dataclass
from typing import Annotated

import typer

MODEL_HELP = (
    "Built-in model name (see `servocon models`), model file (.yaml, .yml, .toml; see docs/model-files.md) or URDF "
    "robot (.urdf with --actuated and --output; see docs/urdf.md)."
)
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


def parse_settings(settings: list[str] | None, option: str = "--set", metavar: str = "NAME=VALUE", value=None) -> dict:
    """``NAME=VALUE`` items of a repeatable ``option`` as ``{name: value}``; a usage error otherwise.  ``value(text,
    name)`` reads a value (default: any float, which the library then checks)."""
    values: dict = {}
    for item in settings or []:
        name, sep, text = item.partition("=")
        if not sep or not name.strip():
            fail(f"{option} expects {metavar}, got '{item}'.")
        values[name.strip()] = (value or _float(option))(text, name.strip())
    return values


def pair(text: str, usage: str) -> tuple[float, float]:
    """``A:B`` as two floats; a usage error saying ``usage`` otherwise."""
    first, sep, second = text.partition(":")
    try:
        if sep:
            return float(first), float(second)
    except ValueError:
        pass
    fail(f"{usage}, got '{text}'.")


def _float(option: str):
    def read(text: str, name: str) -> float:
        try:
            return float(text)
        except ValueError:
            fail(f"{option} {name}: '{text}' is not a number.")

    return read


def load_model(
    model: str,
    settings: list[str] | None,
    robot: RobotOptions | None = None,
    maneuver: ManeuverOptions | None = None,
    t_end: float | None = None,
):
    """The problem of MODEL with --set (and for a URDF robot its options, see :class:`RobotOptions`), on the
    path of --waypoints, --samples or --expression (:class:`ManeuverOptions`; an expression ends at ``t_end``,
    default the model's end of the run)."""
    from servocon.models import load

    robot, maneuver = robot or RobotOptions(), maneuver or ManeuverOptions()
    maneuver.check(robot)
    problem = robot.with_maneuver(load(model, parameters=parse_settings(settings), **robot.load_arguments(model)))
    return maneuver.apply(problem, t_end)


def check_outputs(out: str | None, plot: str | None) -> None:
    """Refuse unwritable --out / --plot paths before any work (an empty name is refused, not skipped)."""
    from servocon.files.output_paths import check_output_path

    if out is not None:
        from servocon.files.tables import check_format_available

        check_output_path(out, "table", option="--out")
        check_format_available(out)  # .nc and .parquet need the servocon[files] extra
    if plot is not None:
        check_output_path(plot, "figure", option="--plot")


def check_columns(problem) -> None:
    """The CSV header of the problem's result must be writable, which is known before the solve."""
    from servocon.files.output_paths import check_column_names
    from servocon.results.result import table_columns

    check_column_names(table_columns(problem.model.coordinate_names, problem.model.input_names, problem.output_names))


# The options of URDF robots (docs/urdf.md, "Command line"), defined once for every command that takes a MODEL:
# parameter name -> (flag, metavar, type, help).  They reach the command as one RobotOptions argument `robot`.
_LIST = list[str] | None
_ROBOT_OPTIONS = {
    "actuated": ("--actuated", "JOINTS", _LIST, "URDF robot: the driven joints, comma-separated (j1,j2) or repeated."),
    "passive": ("--passive", "JOINTS", _LIST, "URDF robot: the joints without an input (instead of --actuated)."),
    "output": (
        "--output",
        "EXPR",
        _LIST,
        "URDF robot: the outputs, one per driven joint: joint names, link.x|y|z (a link frame's origin in the root "
        "frame) or expressions in them; comma-separated outside parentheses (atan2(-tip.x, -tip.z) is one), or "
        "repeated.",
    ),
    "spring": (
        "--spring",
        "JOINT=K[:REST]",
        _LIST,
        "URDF robot: a spring on a joint, stiffness K [N m/rad or N/m] and rest position (default 0); repeatable.",
    ),
    "damper": (
        "--damper",
        "JOINT=D",
        _LIST,
        "URDF robot: a damper on a joint [N m s/rad or N s/m], instead of the URDF's <dynamics damping>; repeatable.",
    ),
    "configuration": (
        "--configuration",
        "JOINT=VALUE",
        _LIST,
        "URDF robot: joint values of the nominal configuration (the start of searches; keep it off singular "
        "configurations such as a stretched arm), comma-separated or repeated; other joints at 0.",
    ),
    "gravity": (
        "--gravity",
        "GX,GY,GZ",
        str | None,
        "URDF robot: gravity in the root frame, default 0,0,-9.81 [m/s^2].",
    ),
    "start": (
        "--start",
        "Y1,Y2,...",
        str | None,
        "URDF robot: the outputs at the start of the rest-to-rest maneuver, in --output order; default: their values "
        "at the nominal configuration.",
    ),
    "end": ("--end", "Y1,Y2,...", str | None, "URDF robot: the outputs at the end of the maneuver; default: --start."),
    "tau": ("--tau", "SECONDS", float | None, "URDF robot: the duration of the maneuver [s]; default 1."),
}


@dataclass(frozen=True)
class RobotOptions:
    """The URDF options of one command as typed, and what they mean for its MODEL."""

    actuated: list[str] | None = None
    passive: list[str] | None = None
    output: list[str] | None = None
    spring: list[str] | None = None
    damper: list[str] | None = None
    configuration: list[str] | None = None
    gravity: str | None = None
    start: str | None = None
    end: str | None = None
    tau: float | None = None

    def given(self) -> list[str]:
        """The flags of the options that were given."""
        return [flag for name, (flag, *_) in _ROBOT_OPTIONS.items() if getattr(self, name) not in (None, [])]

    def load_arguments(self, model: str) -> dict:
        """The keyword arguments of :func:`servocon.models.load` for ``model``: none but for a URDF robot."""
        from servocon.models import is_urdf_file

        if not is_urdf_file(model):
            if self.given():
                flags = self.given()
                verb = "applies" if len(flags) == 1 else "apply"
                fail(f"{', '.join(flags)} {verb} to URDF robots only (a .urdf file); '{model}' is not one.")
            return {}
        if self.actuated is None and self.passive is None:
            fail(
                f"URDF robot '{model}' needs --actuated (the driven joints, e.g. --actuated j1,j2) or --passive "
                "(the joints without an input)."
            )
        if self.actuated is not None and self.passive is not None:
            fail("--actuated and --passive exclude each other: name the driven joints or the others, not both.")
        if not self.output:
            fail(
                f"URDF robot '{model}' needs --output: one output per driven joint, e.g. --output j1,j2 or "
                "--output tool0.x,tool0.z."
            )
        driven = "actuated" if self.actuated is not None else "passive"
        arguments = {driven: split_items(getattr(self, driven), f"--{driven}"), "outputs": split_items(self.output)}
        if self.spring:
            arguments["springs"] = self._settings("spring", lambda text, joint: _stiffness_and_rest(joint, text))
        if self.damper:
            arguments["dampers"] = self._settings("damper", lambda text, joint: _number(text, "--damper", joint))
        if self.configuration:
            arguments["configuration"] = self._settings(
                "configuration", lambda text, joint: _number(text, "--configuration", joint)
            )
        if self.gravity is not None:
            arguments["gravity"] = numbers(self.gravity, "--gravity", 3)
        return arguments

    def _settings(self, name: str, value) -> dict:
        """The JOINT=... items of option ``name`` (comma-separated or repeated), each read by ``value``."""
        flag, metavar, *_ = _ROBOT_OPTIONS[name]
        return parse_settings(split_items(getattr(self, name), flag), flag, metavar, value)

    def given_maneuver(self) -> bool:
        return any(value is not None for value in (self.start, self.end, self.tau))

    def with_maneuver(self, problem):
        """``problem`` with the rest-to-rest maneuver of --start, --end and --tau (the problem's where not given)."""
        if not self.given_maneuver():
            return problem
        from servocon.model.trajectory import RestToRest
        from servocon.sweeps.points import point_data

        # A constrained problem holds its constraints' zeros beside the user's maneuver (HeldConstraints.prescribed).
        if not isinstance(getattr(problem.trajectory, "prescribed", problem.trajectory), RestToRest):
            fail(f"--start, --end and --tau change a rest-to-rest maneuver; '{problem.name}' has another trajectory.")
        outputs = problem.output_names[: problem.n_outputs - len(problem.model.reactions)]  # not the c(q) = 0
        changes = {}
        for flag, text in (("start", self.start), ("end", self.end if self.end is not None else self.start)):
            if text is not None:
                values = numbers(text, f"--{flag}", len(outputs), what=f", one per output ({', '.join(outputs)})")
                changes.update({f"{flag}_{y}": value for y, value in zip(outputs, values, strict=True)})
        if self.tau is not None:
            changes["tau"] = self.tau
        _, trajectory = point_data(problem, list(changes), list(changes.values()))
        return problem.with_trajectory(trajectory)

    def sweep_source(self, model: str, settings: dict[str, float]) -> tuple[str, dict]:
        """What :func:`servocon.sweep` builds the problem from in every worker, ``(model, arguments of load)``;
        the maneuver of --start, --end and --tau goes along as a URDF robot's ``trajectory``."""
        arguments = {"parameters": settings, **self.load_arguments(model)}
        if self.given_maneuver():
            from servocon.models import load

            arguments["trajectory"] = self.with_maneuver(load(model, **arguments)).trajectory
        return model, arguments


# The paths other than the model's own maneuver (docs/command-line.md, "Any path"), defined once for the commands
# that solve: parameter name -> (flag, metavar, type, help).  They reach the command as one ManeuverOptions argument.
_MANEUVER_OPTIONS = {
    "waypoints": (
        "--waypoints",
        "FILE.csv",
        str | None,
        "Follow a path through waypoints: a CSV file with a column t and one column per output (by name); the path "
        "passes through every row at its time and rests at the stops (--stops).",
    ),
    "stops": (
        "--stops",
        "ends|all|I,J,...",
        str | None,
        "With --waypoints: where the path rests: ends (default), all, or the rows' indices (0 is the first).",
    ),
    "samples": (
        "--samples",
        "FILE.csv",
        str | None,
        "Follow a sampled (measured or planned) path: a CSV file as for --waypoints, fitted by a smoothing spline of "
        "the smoothness the solve needs.",
    ),
    "expression": (
        "--expression",
        "OUTPUT=TEXT",
        _LIST,
        "Follow a path given as an expression of time t (and the parameters), one per output, e.g. "
        "--expression x='2*sin(pi*t/4)**6'; repeatable. It runs from t = 0 to the end of the run (--t-end, or the "
        "model's).",
    ),
}


@dataclass(frozen=True)
class ManeuverOptions:
    """The path options of one command as typed; at most one of --waypoints, --samples and --expression."""

    waypoints: str | None = None
    stops: str | None = None
    samples: str | None = None
    expression: list[str] | None = None

    def given(self) -> list[str]:
        """The flags of the paths that were given (not --stops)."""
        return [_MANEUVER_OPTIONS[name][0] for name in ("waypoints", "samples", "expression") if getattr(self, name)]

    def check(self, robot: RobotOptions) -> None:
        """Refuse conflicting maneuver options before any work."""
        given = self.given()
        if len(given) > 1:
            fail(f"{' and '.join(given)} exclude each other: give the path one way.")
        if given and robot.given_maneuver():
            fail(f"{given[0]} replaces the maneuver; --start, --end and --tau change the rest-to-rest one: give one.")
        if self.stops is not None and self.waypoints is None:
            fail("--stops applies to --waypoints (where a path through waypoints rests).")

    def apply(self, problem, t_end: float | None = None):
        """``problem`` on the path of these options (itself when none is given)."""
        if not self.given():
            return problem
        from servocon.cli.maneuver import with_path

        return with_path(problem, self, t_end)


def robot_options(command):
    """Give ``command`` the URDF options: typer sees them as its parameters, ``command`` gets ``robot=``."""
    return _with_options(command, _ROBOT_OPTIONS, RobotOptions, "robot")


def maneuver_options(command):
    """Give ``command`` the path options: typer sees them as its parameters, ``command`` gets ``maneuver=``."""
    return _with_options(command, _MANEUVER_OPTIONS, ManeuverOptions, "maneuver")


def _with_options(command, table: dict, options: type, keyword: str):
    """``command`` with the options of ``table`` as typer parameters, handed to it as one ``options`` object."""
    signature = inspect.signature(command, eval_str=True)
    kept = [parameter for parameter in signature.parameters.values() if parameter.name != keyword]
    added = [
        inspect.Parameter(
            name,
            inspect.Parameter.KEYWORD_ONLY,
            default=None,
            annotation=Annotated[kind, typer.Option(flag, metavar=metavar, help=text, show_default=False)],
        )
        for name, (flag, metavar, kind, text) in table.items()
    ]

    @functools.wraps(command)
    def run(**kwargs):
        given = options(**{name: kwargs.pop(name, None) for name in table})
        return command(**kwargs, **{keyword: given})

    run.__signature__ = signature.replace(parameters=[*kept, *added])
    run.__annotations__ = {p.name: p.annotation for p in run.__signature__.parameters.values()}
    return run


def split_items(items: list[str], option: str = "--output") -> list[str]:
    """The items of a repeatable, comma-separated option; commas inside parentheses or quotes do not split."""
    parts = []
    for item in items:
        depth, quote, current = 0, None, []
        for char in item:
            if quote is not None:
                quote = None if char == quote else quote
            elif char in "\"'":
                quote = char
            elif char in "([{":
                depth += 1
            elif char in ")]}":
                depth = max(depth - 1, 0)
            elif char == "," and depth == 0:
                parts.append("".join(current).strip())
                current = []
                continue
            current.append(char)
        parts.append("".join(current).strip())
    if not all(parts):
        fail(f"{option} has an empty item in '{','.join(items)}'; separate the items by single commas.")
    return parts


def numbers(text: str, option: str, count: int, what: str = "") -> list[float]:
    """``count`` comma-separated numbers of ``option``; a usage error otherwise."""
    values = [_number(item, option) for item in split_items([text], option)]
    if len(values) != count:
        fail(f"{option} expects {count} comma-separated number{'s' if count > 1 else ''}{what}, got '{text}'.")
    return values


def _stiffness_and_rest(joint: str, text: str) -> tuple[float, float]:
    stiffness, _, rest = text.partition(":")
    return _number(stiffness, "--spring", joint), _number(rest, "--spring", joint) if rest else 0.0


def _number(text: str, option: str, name: str = "") -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        fail(f"{option} {name + ': ' if name else ''}'{text}' is not a finite number.")
    return value
