"""The options of :func:`servocon.tracking.track`, checked before any work: each bad value is an
:class:`~servocon.exceptions.OptionError` naming it and what to give instead (not a numpy error, nor a
wrong count of poles from a default that a bad value replaced)."""

from __future__ import annotations

import numpy as np

from servocon.checks import flag, real
from servocon.exceptions import OptionError
from servocon.tracking.design import CONTROLLERS


def check_track_options(controller, poles, bandwidth, integral, rate, feedforward, dt, t_end, progress) -> None:
    """Refuse any option of ``track`` that is of the wrong type or out of range (the plant is checked by
    :meth:`~servocon.tracking.Plant.check_for`)."""
    from servocon.results.result import Result

    if not isinstance(controller, str) or controller not in (*CONTROLLERS, "auto"):
        raise OptionError(f"Unknown controller {controller!r}. Choose one of: {', '.join(CONTROLLERS)} (or 'auto').")
    if poles is not None and bandwidth is not None:
        raise OptionError("Give the closed-loop error dynamics as poles=[...] or as bandwidth=OMEGA (1/s), not both.")
    if bandwidth is not None:
        real("bandwidth", bandwidth, positive=True)  # the multiple pole at -bandwidth [1/s]
    if poles is not None:
        check_poles(poles)
    flag("integral", integral)
    if rate is not None:
        try:
            real("rate", rate, positive=True)
        except OptionError:
            raise OptionError(
                f"rate = {rate!r}: give the controller's sample rate as a positive number of Hz."
            ) from None
    real("dt", dt, positive=True)
    if t_end is not None:
        real("t_end", t_end)
    flag("progress", progress, allow_none=True)
    if feedforward is not None and not isinstance(feedforward, Result):
        raise OptionError(f"feedforward must be a servocon Result, got {type(feedforward).__name__}.")


def check_poles(poles) -> None:
    """``poles``: a non-empty sequence of finite numbers (real, or complex in conjugate pairs)."""
    if isinstance(poles, str | bytes | dict) or not hasattr(poles, "__len__"):
        raise OptionError(f"poles = {poles!r}: give a list of numbers, e.g. poles=[-2.0, -3.0].")
    if np.ndim(poles) != 1:  # a 0-d array has no len(); a nested list would be read in row order
        raise OptionError(f"poles = {poles!r}: give a flat list of numbers, e.g. poles=[-2.0, -3.0].")
    if len(poles) == 0:
        raise OptionError(f"poles = {poles!r}: give a list of numbers, e.g. poles=[-2.0, -3.0].")
    for pole in np.ravel(np.asarray(poles, dtype=object)):
        if isinstance(pole, bool | np.bool_) or not isinstance(pole, int | float | complex | np.number):
            raise OptionError(f"poles = {poles!r}: every pole must be a number, got {pole!r}.")
        try:
            finite = np.isfinite(complex(pole))
        except OverflowError:  # an int beyond the double range
            finite = False
        if not finite:
            raise OptionError(f"poles = {poles!r}: every pole must be finite.")
