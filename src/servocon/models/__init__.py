"""The paper's case studies, and their generalisations, as built-in servo-constraint problems.

Each model is derived from its Lagrangian (never typed in as matrices), carries
the paper's data as parameter defaults and its maneuver as default trajectory;
the paper's three simulated case studies also default to its formulation
(DAE 15), so that ``solve()`` with defaults reproduces the paper's runs.
``load(NAME, parameters={...})`` (or ``load(NAME, **parameters)`` where no name is an option of ``load``)
returns the :class:`ServoConstraintProblem`;
structural parameters (such as the number of masses ``n`` of ``chain``)
select the model, the others override parameter values.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from functools import cache

from servocon.checks import integer
from servocon.exceptions import ModelError
from servocon.model.limits import with_limits
from servocon.model.trajectory import RestToRest
from servocon.problem.definition import ServoConstraintProblem

# Largest chain: its exact (rational) analysis takes about 1 s at n = 20 (r = 40, index 41) on the 2-core
# machine of the tests; the solve of such a chain needs the level-2n derivative array, whose size grows
# like n^2 and whose rounding grows with the index, so the study stops at the size that was measured.
CHAIN_MAX_MASSES = 20
# Largest flexible-joint arm: from_lagrangian's simplify grows steeply with n (n = 6 did not finish in
# useful time).
FLEXIBLE_JOINT_MAX_LINKS = 4
# Bound of the other structural parameters, which the models check themselves: enough to hold any of their
# values, small enough that a value such as 1e30 is refused before it is turned into an int.
STRUCTURE_MAX = 10**6
# The endings of model file names (servocon.models.files.reader.SUFFIXES, which imports yaml: not imported here).
MODEL_FILE_SUFFIXES = (".yaml", ".yml", ".toml")
URDF_SUFFIX = ".urdf"
# The keyword arguments of load that go to servocon.models.urdf.from_urdf for a .urdf path (docs/urdf.md).
# The keyword arguments of load that declare actuator limits (servocon.model.limits), for any kind of model.
LIMIT_OPTIONS = ("limits", "rate_limits", "velocity_limits")
URDF_OPTIONS = (
    "actuated",
    "passive",
    "springs",
    "dampers",
    "gravity",
    "outputs",
    "trajectory",
    "configuration",
    "locked",
)


@dataclass(frozen=True)
class BuiltinModel:
    name: str
    description: str
    build: Callable[..., ServoConstraintProblem]
    structure: dict[str, int] = field(default_factory=dict)  # structural parameters and defaults
    # The smallest and largest value of structural parameters, where the model does not check them itself.
    limits: dict[str, tuple[int, int]] = field(default_factory=dict)


def _case_study(model, outputs, trajectory, output_names, t_end: float) -> ServoConstraintProblem:
    """A case study of the paper (Sect. 4): solved by default as the paper does, DAE (15) with scheme (19)."""
    return ServoConstraintProblem(
        model, outputs, trajectory, output_names=output_names, default_t_end=t_end, default_formulation="projection"
    )


def _arm() -> ServoConstraintProblem:
    from servocon.models import arm

    model = arm.build_model()
    # gamma from 0 to 180 deg in tau = 6 s, eq. (26).
    trajectory = RestToRest([0.0], [math.pi], duration=6.0, smoothness=4)
    return _case_study(model, arm.outputs(model), trajectory, ["gamma"], t_end=12.0)


def _crane2d() -> ServoConstraintProblem:
    from servocon.models import crane2d

    model = crane2d.build_model()
    # Load from (0, 4) m to (5, 1.5) m in tau = 3 s, eq. (26).
    trajectory = RestToRest([0.0, 4.0], [5.0, 1.5], duration=3.0, smoothness=4)
    return _case_study(model, crane2d.outputs(model), trajectory, ["x", "z"], t_end=4.5)


def _two_mass() -> ServoConstraintProblem:
    from servocon.models import chains

    model = chains.two_mass(TWO_MASS)
    # x2 from 0.5 m to 3 m in tau = 6 s, eq. (26).
    trajectory = RestToRest([0.5], [3.0], duration=6.0, smoothness=4)
    return _case_study(model, chains.last_mass(model), trajectory, ["s"], t_end=10.0)


def _three_mass() -> ServoConstraintProblem:
    from servocon.models import chains

    model = chains.three_mass(THREE_MASS)
    # Flat of order r = 6: the input needs 6 continuous derivatives of the
    # output, so the rest-to-rest polynomial has smoothness 6 (degree 13).
    trajectory = RestToRest([1.0], [3.5], duration=6.0, smoothness=6)
    return ServoConstraintProblem(model, chains.last_mass(model), trajectory, output_names=["s"], default_t_end=10.0)


def _chain(n: int) -> ServoConstraintProblem:
    from servocon.models import chains

    model = chains.uniform_chain(n)
    l0 = model.parameter_values()["l0"]
    # The last mass moves by 2.5 m in 6 s; smoothness 2n = r of the undamped chain.
    start = (n - 1) * l0
    trajectory = RestToRest([start], [start + 2.5], duration=6.0, smoothness=2 * n)
    return ServoConstraintProblem(model, chains.last_mass(model), trajectory, output_names=["s"], default_t_end=10.0)


def _flexible_joint(n: int, endpoint: int) -> ServoConstraintProblem:
    from servocon.models import flexible_joint

    return flexible_joint.build(n, endpoint)


def _serial_arm(n: int) -> ServoConstraintProblem:
    from servocon.models import serial_arm

    return serial_arm.build(n)


def _cart_pendulum() -> ServoConstraintProblem:
    from servocon.models import cart_pendulum

    model = cart_pendulum.build_model()
    # The point moves 0.5 m rest-to-rest in 2 s.
    trajectory = RestToRest([0.0], [0.5], duration=2.0, smoothness=4)
    return ServoConstraintProblem(
        model, cart_pendulum.outputs(model), trajectory, output_names=["y"], default_t_end=4.0
    )


TWO_MASS = "two masses, spring-damper, force on m1, output s = x2 (tangential, flat r = 4 if d = 0, Sect. 4.3)"
THREE_MASS = "three-mass chain m1-c1-m2-c2-m3, force on m1, output s = x3 (tangential, flat r = 6, Sect. 5)"

_BUILTINS = {
    "arm": BuiltinModel(
        "arm",
        "two-link arm, passive elastic joint, output gamma: azimuth of a point on link 2 (orthogonal, Sect. 4.1)",
        _arm,
    ),
    "crane2d": BuiltinModel(
        "crane2d",
        "2D overhead crane, outputs x, z: load position (mixed orthogonal-tangential, flat r = 4, Sect. 4.2)",
        _crane2d,
    ),
    "two-mass": BuiltinModel("two-mass", TWO_MASS, _two_mass),
    "three-mass": BuiltinModel("three-mass", THREE_MASS, _three_mass),
    "chain": BuiltinModel(
        "chain",
        "n masses in series (--set n=N), springs c, dampers d, force on mass 1, output s = x_n "
        "(tangential, flat r = 2n if d = 0)",
        _chain,
        {"n": 4},
        {"n": (2, CHAIN_MAX_MASSES)},
    ),
    "flexible-joint": BuiltinModel(
        "flexible-joint",
        "n-link planar arm with elastic joints driven through motor inertias (--set n=N), outputs y_theta1 ... "
        "y_thetan: link angles (--set endpoint=1: x, y of the end point, n = 2) (tangential, flat r = 4)",
        _flexible_joint,
        {"n": 2, "endpoint": 0},
        {"n": (0, FLEXIBLE_JOINT_MAX_LINKS)},  # the model explains n = 0 and endpoint itself
    ),
    "serial-arm": BuiltinModel(
        "serial-arm",
        "n-link planar arm (--set n=N, 2..40), last joint passive with spring-damper, outputs y_theta1 ... "
        "y_theta(n-2) and gamma: the actuated joints (orthogonal, stable internal dynamics)",
        _serial_arm,
        {"n": 3},  # the model checks n = 2 ... 40 itself
    ),
    "cart-pendulum": BuiltinModel(
        "cart-pendulum",
        "cart driven by a force, hanging uniform rod, output y: the point at distance a along the rod (orthogonal; "
        "marginal zero dynamics short of the centre of percussion 2L/3, unstable beyond)",
        _cart_pendulum,
    ),
}


def available_models() -> dict[str, str]:
    """Names of the built-in models with a one-line description each."""
    return {name: entry.description for name, entry in _BUILTINS.items()}


@cache
def _base_problem(name: str, structure: tuple[tuple[str, int], ...]) -> ServoConstraintProblem:
    return _BUILTINS[name].build(**dict(structure))


def _structural_value(model: str, key: str, value) -> int:
    low, high = _BUILTINS[model].limits.get(key, (0, STRUCTURE_MAX))
    return integer(f"Model '{model}': '{key}' selects the model's structure and", value, low, high, ModelError)


def is_model_file(name) -> bool:
    """Whether ``name`` names a file (a model file ending in .yaml, .yml or .toml, or a URDF robot ending in
    .urdf) rather than a built-in."""
    if isinstance(name, os.PathLike):
        return True
    suffixes = (*MODEL_FILE_SUFFIXES, URDF_SUFFIX)
    return isinstance(name, str) and name not in _BUILTINS and name.lower().endswith(suffixes)


def is_urdf_file(name) -> bool:
    """Whether ``name`` names a URDF robot: a path (text or os.PathLike) ending in .urdf."""
    if isinstance(name, os.PathLike):
        name = os.fspath(name)
    return isinstance(name, str) and name not in _BUILTINS and name.lower().endswith(URDF_SUFFIX)


def _urdf_problem(path, values: dict, options: dict) -> ServoConstraintProblem:
    """The problem of the URDF robot at ``path``: ``options`` (named in URDF_OPTIONS) go to
    :func:`servocon.models.urdf.from_urdf`, ``values`` are values of its parameters (the spring and damper constants
    ``c_<joint>``, ``d_<joint>``)."""
    if options.get("outputs") is None:
        raise ModelError(
            f"a URDF model needs outputs: load('{path}', actuated=[...], outputs=['tool0.x', ...]) (on the command "
            "line --output), one per actuated joint: joint names, frame components link.x|y|z or expressions in "
            "them. servocon.from_urdf without outputs takes the actuated joints as outputs."
        )
    from servocon.models.urdf import from_urdf

    problem = from_urdf(path, **options)
    unknown = sorted(set(values) - set(problem.model.parameter_names))
    if unknown:
        names = ", ".join(problem.model.parameter_names) or "none"
        raise ModelError(
            f"URDF robot '{path}' has no parameter {', '.join(map(repr, unknown))}: its parameters are the spring "
            f"and damper constants c_<joint>, d_<joint> ({names}); its other numbers are constants of the file. "
            f"Options of load: {', '.join(URDF_OPTIONS)}."
        )
    return problem.with_parameters(**values) if values else problem


def _parameter_values(name, parameters, keywords: dict) -> dict:
    """The parameter values of one call of :func:`load`: the mapping ``parameters`` and the keywords that are not
    options of load (the short form ``load("crane2d", mL=110)``)."""
    if parameters is None:
        parameters = {}
    if not isinstance(parameters, Mapping) or not all(isinstance(key, str) for key in parameters):
        raise ModelError(
            f"load's parameters must be a mapping of parameter names to values, e.g. parameters={{'mL': 110}}; "
            f"got {parameters!r}."
        )
    twice = sorted(set(parameters) & set(keywords))
    if twice:
        raise ModelError(
            f"load('{name}') got {', '.join(map(repr, twice))} both in parameters={{...}} and as a keyword: "
            "give each parameter once."
        )
    return {**keywords, **parameters}


def load(name, /, parameters: Mapping[str, float] | None = None, **options) -> ServoConstraintProblem:
    """The servo-constraint problem of a built-in model or of a model file, with parameters overridden.

    Parameters
    ----------
    name : str or os.PathLike
        A built-in model (``servocon models`` lists them with a description), the path of a model file
        ending in .yaml, .yml or .toml (see docs/model-files.md), or of a URDF robot ending in .urdf (see
        docs/urdf.md; needs the servocon[robotics] extra).  The built-in models:

        ==============  ====================================================================================
        model           parameters (defaults, SI units)
        ==============  ====================================================================================
        arm             l1=1, m1=2, m2=2, s1=0.5, s2=0.5, JC1=1/6, JC2=1/6, c=1, d=0, kappa=1/3 (Sect. 4.1)
        crane2d         mT=10, mL=100, JW=0.1, rW=0.1, g=9.81, ds=0, dl=0 (Sect. 4.2)
        two-mass        m1=1, m2=2, c=10, d=0, l0=0.5 (Sect. 4.3)
        three-mass      m1=1, m2=2, m3=2, c1=10, c2=10, d1=0, d2=0, l0=0.5 (Sect. 5)
        chain           structure n=4 (2 ... 20 masses); m=1, c=10, d=0, l0=0.5
        flexible-joint  structure n=2 (1 ... 4 links), endpoint=0 (1: the end point as output, n = 2);
                        m=1, l=0.5, Jm=0.05, k=100, d=0, g=9.81
        serial-arm      structure n=3 (2 ... 40 links); m=1, l=0.5, c=5, d=0.5, kappa=0
        cart-pendulum   M=1, m=0.5, L=1, g=9.81, a=0.9 (beyond the centre of percussion 2L/3: unstable)
        ==============  ====================================================================================

    parameters : dict, optional
        New values of the model's parameters, ``{name: value}`` (SI units, e.g. ``{"d": 0.5}``); structural
        parameters (``n`` of chain, flexible-joint and serial-arm, ``endpoint`` of flexible-joint) select the
        model itself.  Any parameter name can be given here, also one that is an option of ``load``.  The
        problem's ``parameters`` attribute lists every parameter with its value, ``model.units`` their units.
    **options
        For a URDF robot the keyword arguments of :func:`servocon.models.urdf.from_urdf`: ``actuated`` or
        ``passive``, ``outputs`` (required), ``springs``, ``dampers``, ``gravity``, ``trajectory``,
        ``configuration``.  For any model ``limits={input: (lo, hi)}``, ``rate_limits={input: r}`` and
        ``velocity_limits={coordinate: r}``: actuator limits every solve checks (docs/limits.md).  Any other
        keyword is a parameter value, as in ``load("crane2d", mL=110)``; a parameter named like one of these
        options must be given in ``parameters``.

    Returns
    -------
    ServoConstraintProblem

    Raises
    ------
    ModelError
        For an unknown model or parameter, or a structural value out of range; for options of URDF robots
        given to another model (naming ``parameters={...}`` for a parameter of that name), a parameter given
        twice; for a URDF robot without outputs, and whatever :func:`servocon.models.urdf.from_urdf` refuses.

    Examples
    --------
    >>> load("arm", kappa=0.5).parameters["kappa"]
    0.5
    >>> load("chain", n=8).n_coordinates
    8
    >>> load("two-mass", parameters={"d": 0.5}).parameters["d"]
    0.5
    """
    limits = {key: options.pop(key) for key in LIMIT_OPTIONS if key in options}
    return with_limits(_load(name, parameters, options), **limits)


def _load(name, parameters, options: dict) -> ServoConstraintProblem:
    robot_options = {key: value for key, value in options.items() if key in URDF_OPTIONS}
    keywords = {key: value for key, value in options.items() if key not in URDF_OPTIONS}
    parameters = _parameter_values(name, parameters, keywords)
    if is_urdf_file(name):
        return _urdf_problem(name, parameters, robot_options)
    if robot_options:
        given = list(robot_options)
        raise ModelError(
            f"{', '.join(given)} {'applies' if len(given) == 1 else 'apply'} to URDF robots only "
            f"(a path ending in {URDF_SUFFIX}); '{name}' is not one. To set a model parameter of that name, "
            f"pass load('{name}', parameters={{'{given[0]}': ...}})."
        )
    if is_model_file(name):
        from servocon.models.files.problem import load_model_file

        return load_model_file(name, **parameters)
    if not isinstance(name, str) or name not in _BUILTINS:
        raise ModelError(
            f"Unknown model '{name}'. Built-in models: {', '.join(_BUILTINS)}; or give the path of a model file "
            f"ending in {', '.join(MODEL_FILE_SUFFIXES)}, or of a URDF robot ending in {URDF_SUFFIX}."
        )
    entry = _BUILTINS[name]
    structure = dict(entry.structure)
    for key in entry.structure:
        if key in parameters:
            structure[key] = _structural_value(name, key, parameters.pop(key))
    try:
        base = _base_problem(name, tuple(sorted(structure.items())))
    except ValueError as exc:
        if isinstance(exc, ModelError):
            raise
        raise ModelError(f"Model '{name}': {exc}.") from exc
    return base.with_parameters(**parameters) if parameters else base
