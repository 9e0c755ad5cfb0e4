"""The options of stable inversion: the pre- and post-actuation times and the tolerance that chooses them."""

from __future__ import annotations

from dataclasses import dataclass

from servocon.checks import real
from servocon.exceptions import OptionError


@dataclass(frozen=True)
class StableInversionOptions:
    """The options that only ``formulation="stable-inversion"`` takes.

    Parameters
    ----------
    pre, post : float, optional
        The pre- and post-actuation times [s] before and after the maneuver; None: chosen from the
        zero-dynamics eigenvalues and ``tolerance`` (:func:`~servocon.routes.stable_inversion.dichotomy.horizon`).
    tolerance : float, optional
        How far the free internal modes may be from rest at the ends of the extended interval, relative to
        their size during the maneuver; None: :data:`~servocon.routes.stable_inversion.dichotomy.DEFAULT_TOLERANCE`.
    """

    pre: float | None = None
    post: float | None = None
    tolerance: float | None = None

    def checked(self, formulation: str) -> StableInversionOptions:
        """These options as floats (or None), for a solve of ``formulation``.

        Raises
        ------
        OptionError
            An option given for another formulation than stable inversion (or ``"auto"``, which may choose
            it), a negative time, or a tolerance outside (0, 1).
        """
        given = [name for name in ("pre", "post", "tolerance") if getattr(self, name) is not None]
        if given and formulation not in ("stable-inversion", "auto"):
            raise OptionError(
                f"{', '.join(given)} {'is an option' if len(given) == 1 else 'are options'} of "
                f"formulation='stable-inversion' only; got formulation={formulation!r}."
            )
        pre = None if self.pre is None else real("pre", self.pre)
        post = None if self.post is None else real("post", self.post)
        for name, value in (("pre", pre), ("post", post)):
            if value is not None and value < 0:
                raise OptionError(f"{name} must be a time >= 0 [s], got {value!r}.")
        tolerance = self.tolerance
        if tolerance is not None and not 0 < real("tolerance", tolerance, positive=True) < 1:
            raise OptionError(f"tolerance must be between 0 and 1 (e.g. 1e-8), got {tolerance!r}.")
        return StableInversionOptions(pre, post, None if tolerance is None else float(tolerance))
