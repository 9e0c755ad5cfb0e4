"""How an overactuated model's inputs are chosen, on the command line: ``--allocation``, ``--weight``, ``--bound``
and ``--preferred`` of ``servocon solve`` and ``servocon fastest`` (:class:`servocon.Allocation`)."""

from __future__ import annotations

from typing import Annotated

import typer

from servocon.cli.common import fail, pair, parse_settings

AllocationOption = Annotated[
    str | None,
    typer.Option(
        "--allocation",
        metavar="NAME",
        help="How an overactuated model (more inputs than coordinates) chooses its inputs: minimum-norm (the "
        "least weighted sum of squares, the default; also with --bound, within the bounds). Default: the model "
        "file's allocation: section, else minimum-norm.",
    ),
]
WeightOption = Annotated[
    list[str] | None,
    typer.Option(
        "--weight", metavar="INPUT=W", help="The allocation's weight of an input (> 0; larger is costlier); repeatable."
    ),
]
BoundOption = Annotated[
    list[str] | None,
    typer.Option(
        "--bound",
        metavar="INPUT=LO:HI",
        help="Bounds the allocation must keep, LO <= INPUT <= HI (inf or -inf for none that way); repeatable.",
    ),
]
PreferredOption = Annotated[
    list[str] | None,
    typer.Option(
        "--preferred",
        metavar="INPUT=V",
        help="The value the allocation keeps an input near (default 0); repeatable.",
    ),
]


def parsed_allocation(allocation, weight, bound, preferred) -> dict:
    """The ``allocation=`` and ``weights=`` of a solve from the options (none given: none, so that the model's own
    allocation applies); the library checks the names, the values and that the model is overactuated."""
    weights = parse_settings(weight, "--weight", "INPUT=W") if weight else None
    bounds = parse_settings(bound, "--bound", "INPUT=LO:HI", _bounds) if bound else None
    preferred = parse_settings(preferred, "--preferred", "INPUT=V") if preferred else None
    if allocation is not None and allocation != "minimum-norm":
        fail(f"--allocation: expected minimum-norm, got '{allocation}'.")
    if bounds is None and preferred is None:
        given = {"allocation": allocation, "weights": weights}
        return {key: value for key, value in given.items() if value is not None}
    from servocon.routes.allocation import Allocation

    return {"allocation": Allocation(weights=weights, bounds=bounds, preferred=preferred)}


def _bounds(text: str, name: str) -> tuple[float, float]:
    return pair(text, f"--bound {name}: expected LO:HI (two numbers, inf for none, e.g. {name}=-10:inf)")
