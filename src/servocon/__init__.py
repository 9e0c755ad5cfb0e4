"""servocon: inverse dynamics of underactuated mechanical systems.

A model ``M(q) q'' + k(q, q') = g(q, q') + B(q) u`` with ``m < f`` inputs,
``m`` outputs ``y = Phi(q)`` and their prescribed histories (the
servo-constraints) form a :class:`ServoConstraintProblem`.  servocon tells how
the constraints are realized, the index and flatness of the problem, the
stability of its internal dynamics, and computes the states and feedforward
inputs that realize the motion.

Everything a user needs is a name of this package (``__all__``); the deeper
modules are servocon's own layout and may move.

>>> import servocon
>>> problem = servocon.load("two-mass")
>>> problem.analyze().realization
'tangential'
"""

from servocon.analysis import Analysis, analyze
from servocon.exceptions import (
    ControlSingularityError,
    ConvergenceError,
    ModelError,
    ModelFileError,
    OptionError,
    OutputPathError,
    PhysicalValidityError,
    PhysicalValidityWarning,
    RealizationError,
    ResourceLimitError,
    ResultFileError,
    ServoconError,
    ServoconWarning,
    TrajectoryError,
    UncertainAnalysisError,
    VerificationWarning,
)
from servocon.model.bounds import FINITE, NONNEGATIVE, POSITIVE, Bound
from servocon.model.conditions import Condition
from servocon.model.mechanical import MechanicalModel, make_symbols
from servocon.model.trajectory import RestToRest, Trajectory
from servocon.models import available_models, load
from servocon.problem.definition import ServoConstraintProblem
from servocon.results.result import Result, SolverStats
from servocon.routes.allocation import Allocation
from servocon.routes.base import Plan
from servocon.routes.summary import RunSummary
from servocon.solvers.newton import NewtonOptions
from servocon.version import __version__

# Names whose modules ``import servocon`` does not import: the closed loop (scipy.signal), sweeps (pandas,
# executors), URDF robots (yourdfpy, an optional extra), the forward simulation (scipy.integrate), the
# verification, sympy.physics.mechanics models and the saved tables.  Each is imported when first used.
# name -> the module that defines it.
_LAZY = {
    "track": "servocon.tracking",
    "Plant": "servocon.tracking",
    "Step": "servocon.tracking",
    "BandLimitedNoise": "servocon.tracking",
    "TrackingResult": "servocon.tracking",
    "compare": "servocon.tracking.compare",
    "sweep": "servocon.sweeps",
    "plot_map": "servocon.sweeps",
    "fastest": "servocon.sweeps.fastest",
    "Fastest": "servocon.sweeps.fastest",
    "from_urdf": "servocon.models.urdf",
    "simulate": "servocon.verification.simulate",
    "verify": "servocon.verification.checks",
    "Verification": "servocon.verification.checks",
    "plain_symbols": "servocon.model.mechanics",
    "plot_stable_inversion": "servocon.routes.stable_inversion.plot",
    "read_table": "servocon.files.tables",
    "SavedTable": "servocon.files.tables",
    "Waypoints": "servocon.model.waypoints",
    "Expression": "servocon.model.expression",
    "Samples": "servocon.model.samples",
    "HeldConstraints": "servocon.model.held_constraints",
}

__all__ = [
    # problems and their parts
    "ServoConstraintProblem",
    "MechanicalModel",
    "make_symbols",
    "plain_symbols",
    "Trajectory",
    "RestToRest",
    "Waypoints",
    "Expression",
    "Samples",
    "HeldConstraints",
    "Condition",
    "Bound",
    "POSITIVE",
    "NONNEGATIVE",
    "FINITE",
    "load",
    "available_models",
    "from_urdf",
    # analysis, solving, results
    "Analysis",
    "analyze",
    "Plan",
    "RunSummary",
    "NewtonOptions",
    "Allocation",
    "Result",
    "SolverStats",
    "simulate",
    "verify",
    "Verification",
    "plot_stable_inversion",
    "read_table",
    "SavedTable",
    # closed loop and design studies
    "track",
    "compare",
    "Plant",
    "Step",
    "BandLimitedNoise",
    "TrackingResult",
    "sweep",
    "plot_map",
    "fastest",
    "Fastest",
    # errors and warnings
    "ServoconError",
    "ModelError",
    "ModelFileError",
    "TrajectoryError",
    "RealizationError",
    "ControlSingularityError",
    "ConvergenceError",
    "OptionError",
    "ResourceLimitError",
    "PhysicalValidityError",
    "UncertainAnalysisError",
    "OutputPathError",
    "ResultFileError",
    "ServoconWarning",
    "VerificationWarning",
    "PhysicalValidityWarning",
    "__version__",
]


def __getattr__(name: str):
    if name not in _LAZY:
        raise AttributeError(f"module 'servocon' has no attribute '{name}'")
    import importlib

    return getattr(importlib.import_module(_LAZY[name]), name)


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
