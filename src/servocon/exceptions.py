"""The exceptions servocon raises.

Every servocon error derives from :class:`ServoconError` and from the builtin
that best describes it, so ``except ValueError`` keeps working for callers
that do not know servocon.  Each message names the problem and what to change.
"""


class ServoconError(Exception):
    """Base class of all servocon errors."""


class ModelError(ServoconError, ValueError):
    """The mechanical model, its outputs or its parameters are not usable."""


class TrajectoryError(ServoconError, ValueError):
    """The prescribed output trajectory is malformed or not smooth enough."""


class RealizationError(ServoconError, ValueError):
    """The servo-constraints cannot be realized the way that was asked for."""


class ConvergenceError(ServoconError, RuntimeError):
    """A Newton iteration (or another iterative solve) did not converge."""


class OptionError(ServoconError, ValueError):
    """An option of a servocon call is not valid (unknown name, bad value)."""


class ServoconWarning(UserWarning):
    """A warning about the physics or numerics of a problem (non-minimum phase, high index)."""
