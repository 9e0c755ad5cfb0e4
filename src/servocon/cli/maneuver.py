"""The path of ``--waypoints``, ``--samples`` or ``--expression`` (cli/common.py defines the options)."""

from __future__ import annotations

import functools
from pathlib import Path

from servocon.exceptions import ModelError, OptionError

# The stops of --stops that are words; anything else is a list of row indices.
_NAMED_STOPS = ("ends", "all")


def with_path(problem, options, t_end: float | None = None):
    """``problem`` following the path of ``options`` (a :class:`~servocon.cli.common.ManeuverOptions`).

    Parameters
    ----------
    problem : ServoConstraintProblem
        The problem of MODEL.
    options : ManeuverOptions
        The options as typed, one path among them (checked by ``options.check``).
    t_end : float, optional
        The end of the run (``--t-end``); an expression's path ends there, by default at the model's end.

    Returns
    -------
    ServoConstraintProblem
        ``problem.with_trajectory(...)``.

    Raises
    ------
    TrajectoryError
        For a CSV file that is not a path table of the problem's outputs (servocon.models.files.path_table).
    OptionError
        For an expression or --stops that cannot be read (a usage error, exit code 2).
    """
    import servocon
    from servocon.models.files.path_table import read_path_table

    outputs = problem.output_names
    if options.expression:
        end = problem.default_t_end if t_end is None else t_end
        expressions = _expressions(problem, options.expression)
        # The parameters stay symbols: the problem gives them their values (and --set, sweeps change only those).
        used = sorted({s.name for e in expressions.values() for s in e.free_symbols} - {"t"})
        trajectory = servocon.Expression(expressions, t_end=end, parameters=used)
        return problem.with_trajectory(trajectory, default_t_end=end)
    if options.samples is not None:
        times, values = read_path_table(options.samples, outputs)
        return problem.with_trajectory(servocon.Samples(times, values))
    times, points = read_path_table(options.waypoints, outputs)
    stops = _stops(options.stops, len(times))
    return problem.with_trajectory(servocon.Waypoints(times, points, stops=stops))


def path_source(source, options, t_end: float | None = None):
    """What a sweep builds its problem from in every worker: ``source`` itself without a path option, else a
    picklable function that loads ``source`` and puts it on the path of ``options``."""
    if not options.given():
        return source
    return functools.partial(_on_path, source, options, t_end)


def _on_path(source, options, t_end):
    from servocon.sweeps.worker import problem_of

    return options.apply(problem_of(source), t_end)


def check_sampled_path(text: str | None) -> None:
    """``servocon sweep --samples N`` meant N drawn points before --samples became the sampled path's file: a
    whole number that names no file is refused with the new spelling."""
    if text is not None and text.strip().isdigit() and not Path(text).exists():
        raise OptionError(
            f"--samples {text}: --samples is the CSV file of a sampled path; to draw {text.strip()} "
            f"Latin-hypercube points in the --grid ranges, give --count {text.strip()}."
        )


def _expressions(problem, items: list[str]) -> dict:
    """``{output name: sympy expression in t}`` of the --expression items, with the parameters' values."""
    import sympy as sp

    from servocon.symbolic.expressions import declared_symbols, parse_expression

    outputs = problem.output_names
    t = sp.Symbol("t", real=True)
    parameters = declared_symbols(problem.model.parameters)
    if "t" in parameters:
        raise OptionError("--expression: the model has a parameter named t, the time of an expression; rename it.")
    expressions = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or not name or not text.strip():
            raise OptionError(f"--expression expects OUTPUT=TEXT, e.g. {outputs[0]}='2*sin(pi*t/4)**6', got '{item}'.")
        if name not in outputs:
            raise OptionError(f"--expression {name}: not an output; the outputs are {', '.join(outputs)}.")
        if name in expressions:
            raise OptionError(f"--expression {name} is given twice; give one expression per output.")
        try:
            expression = parse_expression(text, {**parameters, "t": t}, what=f"--expression {name}")
        except ModelError as exc:
            raise OptionError(str(exc)) from None
        expressions[name] = expression
    missing = [name for name in outputs if name not in expressions]
    if missing:
        raise OptionError(f"--expression gives no path for {', '.join(missing)}; give one expression per output.")
    return {name: expressions[name] for name in outputs}


def _stops(text: str | None, count: int):
    """``ends``, ``all`` or the row indices of --stops, each a row of the waypoints."""
    if text is None or text.strip() in _NAMED_STOPS:
        return "ends" if text is None else text.strip()
    stops = []
    for item in text.split(","):
        try:
            stop = int(item.strip())
        except ValueError:
            raise OptionError(f"--stops expects ends, all or row indices such as 0,2,4, got '{text}'.") from None
        if not 0 <= stop < count:
            raise OptionError(f"--stops {stop}: the waypoints have rows 0 ... {count - 1}.")
        stops.append(stop)
    return stops
