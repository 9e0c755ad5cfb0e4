"""The schema of servocon's model files (docs/model-files.md), as pydantic models that forbid unknown keys.

The schema checks the *shape* of a file: which keys exist, which are required, and which values are text,
numbers or lists.  Expressions stay text here; :mod:`servocon.models.files.problem` reads each with the allow-list
parser of :mod:`servocon.symbolic.expressions`, with the names that quantity may use.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, StrictFloat, StrictInt, StrictStr

# An expression: text for the allow-list parser, or a number (YAML's true/false are not numbers here).
Expression = StrictStr | StrictInt | StrictFloat
# A unit is free text such as "m", "N m" or "kg m^2"; short and on one line.
Unit = Annotated[StrictStr, Field(max_length=40, pattern=r"^[^\n\r]*$")]
Text = Annotated[StrictStr, Field(max_length=2000)]


class Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Coordinate(Section):
    unit: Unit = ""
    nominal: Expression = 0
    description: Text = ""


class Interval(Section):
    low: StrictFloat | StrictInt | None = None
    high: StrictFloat | StrictInt | None = None
    low_inclusive: bool = True
    high_inclusive: bool = True


BoundName = Literal["positive", "nonnegative", "finite"]


class Parameter(Section):
    value: Expression
    unit: Unit = ""
    bounds: BoundName | Interval | None = None
    description: Text = ""


class Input(Section):
    unit: Unit = ""
    description: Text = ""


class Output(Section):
    expression: Expression
    unit: Unit = ""
    description: Text = ""


class Constraint(Section):
    """A passive constraint ``expression = 0`` in the coordinates and parameters; ``unit`` is its reaction's."""

    expression: Expression
    unit: Unit = ""
    description: Text = ""


Vector = list[Expression] | dict[StrictStr, Expression]


class Trajectory(Section):
    kind: Literal["rest-to-rest"] = "rest-to-rest"
    start: Vector
    end: Vector
    duration: Expression
    t0: Expression = 0
    smoothness: StrictInt | Literal["auto"] = "auto"


# A waypoint: its time t and one value per output, by the output's name.
Waypoint = dict[StrictStr, Expression]
Stops = Literal["ends", "all"] | list[StrictInt]


class Maneuver(Section):
    """Any prescribed motion: exactly one of ``waypoints``, ``expression`` and ``samples`` (checked with the
    line by :mod:`servocon.models.files.maneuver`, which also checks that the other keys fit that kind)."""

    waypoints: list[Waypoint] | None = None
    stops: Stops | None = None
    expression: Vector | None = None
    t0: Expression | None = None
    t_end: Expression | None = None
    samples: Annotated[StrictStr, Field(min_length=1, max_length=1000)] | None = None
    # The standard deviation of the samples' noise (a number, or text in the parameters), or "estimate" (by
    # generalised cross-validation, as Samples(noise="estimate")); the word is matched before any expression.
    noise: Literal["estimate"] | Expression | None = None
    smoothness: StrictInt | Literal["auto"] | None = None


class Solve(Section):
    formulation: StrictStr = "auto"
    t_end: Expression | None = None


class Condition(Section):
    name: Annotated[StrictStr, Field(max_length=200)]
    expression: Expression
    severity: Literal["error", "warning"] = "error"
    unit: Unit = ""
    meaning: Text = ""


Number = StrictFloat | StrictInt


class Limit(Section):
    """The limits of one input (``low``, ``high`` together, and ``rate``) or of one coordinate (``velocity``)."""

    low: Number | None = None
    high: Number | None = None
    rate: Number | None = None
    velocity: Number | None = None


class Bounds(Section):
    """An allocation's bounds on one input: ``low <= input <= high`` (either left out: unbounded that way)."""

    low: Number | None = None
    high: Number | None = None


class AllocationSection(Section):
    """How an overactuated model's solves choose the inputs (:class:`servocon.Allocation`), by input name."""

    weights: dict[StrictStr, Number] = {}
    bounds: dict[StrictStr, Bounds] = {}
    preferred: dict[StrictStr, Number] = {}


class ModelFile(Section):
    """A whole model file."""

    name: Annotated[StrictStr, Field(max_length=200)] | None = None
    description: Text = ""
    coordinates: dict[StrictStr, Coordinate | None]
    parameters: dict[StrictStr, Parameter | Expression] = {}
    inputs: dict[StrictStr, Input | None]
    kinetic_energy: Expression
    potential_energy: Expression = 0
    dissipation: Expression = 0
    generalized_forces: dict[StrictStr, Expression]
    outputs: dict[StrictStr, Output | StrictStr]
    constraints: dict[StrictStr, Constraint | Expression] = {}
    trajectory: Trajectory | None = None
    maneuver: Maneuver | None = None
    solve: Solve = Solve()
    conditions: list[Condition] = []
    limits: dict[StrictStr, Limit] = {}
    allocation: AllocationSection | None = None


SECTION_HELP = {
    "coordinates": "a mapping coordinate name -> {unit, nominal, description} (or nothing)",
    "parameters": "a mapping parameter name -> a number, or {value, unit, bounds, description}; bounds are "
    "positive, nonnegative, finite or {low, high, low_inclusive, high_inclusive}",
    "inputs": "a mapping input name -> {unit, description} (or nothing)",
    "kinetic_energy": "an expression in the coordinates, velocities <coordinate>_dot and parameters",
    "potential_energy": "an expression in the coordinates and parameters",
    "dissipation": "Rayleigh's dissipation function, an expression in coordinates, velocities and parameters",
    "generalized_forces": "a mapping coordinate name -> the generalized force of the inputs on it (an expression "
    "in coordinates, velocities, inputs and parameters; coordinates left out get 0)",
    "outputs": "a mapping output name -> an expression in the coordinates and parameters, or {expression, unit, "
    "description}",
    "constraints": "a mapping constraint name -> an expression c(q) in the coordinates and parameters (the "
    "constraint is c(q) = 0; its name is its reaction's), or {expression, unit (of the reaction), description}",
    "trajectory": "{kind: rest-to-rest, start, end, duration, t0, smoothness}; start and end list one value per "
    "output (or map output names to values); smoothness is a positive integer or auto",
    "maneuver": "instead of trajectory, one of: {waypoints: [{t, <output>: value, ...}, ...], stops (ends | all | "
    "[indices]), smoothness}; {expression: {<output>: text in t}, t_end, t0}; {samples: FILE.csv (a column t and one "
    "per output, relative to the model file), noise (a standard deviation >= 0, or estimate), smoothness}",
    "solve": "{formulation, t_end}: the defaults of solve()",
    "conditions": "a list of {name, expression, severity (error | warning), unit, meaning}: expression > 0 must "
    "hold along the motion",
    "limits": "a mapping input name -> {low, high, rate} (low <= input <= high, |d input/dt| <= rate) or coordinate "
    "name -> {velocity} (|d coordinate/dt| <= velocity): actuator limits checked on every result",
    "allocation": "{weights: {input: w}, bounds: {input: {low, high}}, preferred: {input: value}}: how the solves "
    "of an overactuated model (more inputs than coordinates) choose its inputs, the least weighted distance to "
    "preferred within the bounds",
    "name": "text: the model's name (default: the file name)",
    "description": "text",
}
"""What each top-level key may hold, for error messages."""
