"""Error control of the time steps: fixed steps, or steps that keep the local error of the differential
components below ``atol + rtol |x|`` (adaptive Radau IIA, CVODES), as ``rtol`` and ``atol`` of
:func:`scipy.integrate.solve_ivp`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from servocon.checks import flag, real
from servocon.exceptions import OptionError

# Error tolerances below ~100 ulps cannot be met in double precision (CVODES and the step control would
# only shrink the step until they fail).
MIN_TOLERANCE = 100 * np.finfo(float).eps


@dataclass(frozen=True)
class ErrorControl:
    """How a method chooses its steps.

    Parameters
    ----------
    adaptive : bool
        Error-controlled steps (methods with an error estimate); otherwise ``dt`` is the step.
    rtol, atol : float
        Relative and absolute tolerances of the local error of the differential components (adaptive steps;
        CVODES always controls its error).
    """

    adaptive: bool = False
    rtol: float = 1e-6
    atol: float = 1e-8

    def check_adaptive(self) -> bool:
        """``adaptive`` as a bool; an :class:`~servocon.exceptions.OptionError` if it is not True or False."""
        return flag("adaptive", self.adaptive)

    def check_tolerances(self) -> None:
        """Refuse tolerances that are not positive numbers, or an ``rtol`` double precision cannot meet.

        Raises
        ------
        OptionError
            Naming the tolerance and the range it must be in.
        """
        real("atol", self.atol, positive=True)
        if not MIN_TOLERANCE <= real("rtol", self.rtol, positive=True) < 1:
            raise OptionError(
                f"rtol = {self.rtol:g} must be from {MIN_TOLERANCE:.1e} (100 ulps: below, double precision cannot "
                f"meet it) to less than 1 (a relative error of 100 %), e.g. 1e-6."
            )
