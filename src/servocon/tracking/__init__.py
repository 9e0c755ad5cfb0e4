"""Closing the loop: the servo-constraint solution as feedforward, feedback on the measured states, and a
perturbed plant to try it on (:func:`track`)."""

from servocon.tracking.disturbances import BandLimitedNoise, Step
from servocon.tracking.loop import track
from servocon.tracking.plant import Plant
from servocon.tracking.result import TrackingResult

__all__ = ["BandLimitedNoise", "Plant", "Step", "TrackingResult", "track"]
