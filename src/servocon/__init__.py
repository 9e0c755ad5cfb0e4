"""servocon: inverse dynamics of underactuated mechanical systems.

A model ``M(q) q'' + k(q, q') = g(q, q') + B(q) u`` with ``m < f`` inputs,
``m`` outputs ``y = Phi(q)`` and their prescribed histories (the
servo-constraints) form a :class:`ServoConstraintProblem`.  servocon tells how
the constraints are realized, the index and flatness of the problem, the
stability of its internal dynamics, and computes the states and feedforward
inputs that realize the motion.

>>> import servocon
>>> problem = servocon.load("two-mass")
>>> problem.analyze().realization
'tangential'
"""

from servocon.exceptions import (
    ConvergenceError,
    ModelError,
    OptionError,
    RealizationError,
    ServoconError,
    ServoconWarning,
    TrajectoryError,
)
from servocon.model.conditions import Condition
from servocon.model.mechanical import MechanicalModel
from servocon.model.trajectory import RestToRest, Trajectory
from servocon.models import available_models, load
from servocon.problem.definition import ServoConstraintProblem
from servocon.version import __version__

__all__ = [
    "Condition",
    "ConvergenceError",
    "MechanicalModel",
    "ModelError",
    "OptionError",
    "RealizationError",
    "RestToRest",
    "ServoConstraintProblem",
    "ServoconError",
    "ServoconWarning",
    "Trajectory",
    "TrajectoryError",
    "available_models",
    "load",
    "sweep",
    "track",
    "Plant",
    "from_urdf",
    "__version__",
]

# The closed loop imports scipy.signal and the controllers: loaded when first used, so ``import servocon``
# stays light.
_TRACKING = {"track", "Plant", "Step", "BandLimitedNoise", "TrackingResult"}
# Sweeps import pandas and the executors: loaded when first used, like the closed loop.
_SWEEPS = {"sweep"}
# URDF robots import yourdfpy (an optional extra): loaded when first used.
_URDF = {"from_urdf"}


def __getattr__(name):
    if name in _TRACKING:
        import servocon.tracking

        return getattr(servocon.tracking, name)
    if name in _SWEEPS:
        import servocon.sweeps

        return getattr(servocon.sweeps, name)
    if name in _URDF:
        import servocon.models.urdf

        return getattr(servocon.models.urdf, name)
    raise AttributeError(f"module 'servocon' has no attribute '{name}'")
