"""The exceptions and warnings servocon raises.

Every servocon error derives from :class:`ServoconError` and from the builtin
that best describes it, so ``except ValueError`` keeps working for callers
that do not know servocon.  Each message names the problem and what to change.
"""


class ServoconError(Exception):
    """Base class of all servocon errors."""


class ModelError(ServoconError, ValueError):
    """The mechanical model, its outputs or its parameters are not usable (including text that is not an
    allowed expression, and parameter values outside the model's bounds)."""


class ModelFileError(ModelError):
    """A model file cannot be read: not UTF-8, not valid YAML/TOML, a refused construct (aliases, tags), a key
    the format does not know, or a value or expression that is not allowed; the message names the file, the
    line and the key."""


class TrajectoryError(ServoconError, ValueError):
    """The prescribed output trajectory is malformed or not smooth enough."""


class RealizationError(ServoconError, ValueError):
    """The servo-constraints cannot be realized the way that was asked for."""


class ControlSingularityError(RealizationError):
    """``Y = H M^-1 B`` (or the ``H_a`` of a partition) is singular where the inputs are needed: at rest or
    along the motion, the inputs lose their action on the outputs."""


class ConvergenceError(ServoconError, RuntimeError):
    """A Newton iteration (or another iterative solve) did not converge."""


class OptionError(ServoconError, ValueError, TypeError):
    """An option of a servocon call is not valid: unknown name, wrong type, or a value out of range."""


class ResourceLimitError(ServoconError, MemoryError):
    """A request would need more memory, steps or time than servocon allows or the machine has; refused
    before any work is done."""


class PhysicalValidityError(ServoconError, ValueError):
    """The computed motion violates a condition the model declares (a rope length or a cable tension
    that must stay positive, ...)."""


class UncertainAnalysisError(ServoconError, RuntimeError):
    """The numerical rank decisions of the analysis are too close to call, so its verdict cannot be
    trusted; servocon refuses to act on it unless told to."""


class OutputPathError(ServoconError, OSError):
    """A path given for an output cannot be written: its directory is missing or not writable, or a
    directory stands where the file should go; refused before any work is done."""


class ResultFileError(ServoconError, ValueError):
    """A saved result table (or its ``.csv.json`` sidecar) cannot be read: missing, not a regular file, too
    large, or not the CSV, JSON, MAT, netCDF or Parquet content its extension promises."""


class ServoconWarning(UserWarning):
    """A warning about the physics or numerics of a problem (non-minimum phase, high index)."""


class VerificationWarning(ServoconWarning):
    """The independent check of a Result failed: the returned motion and inputs do not satisfy the
    equations of motion or the servo-constraints to the accuracy the method promises."""


class PhysicalValidityWarning(ServoconWarning):
    """The computed motion violates a condition the model declares, where that is a warning rather than
    an error."""
