"""State feedback around a feedforward trajectory: ``u = u~(t) + K(t) (x~(t) - x)``, ``x = (q, v)`` measured.

It regulates the whole state, not the outputs, so it applies where the output controllers cannot: unstable
internal dynamics, with the stable inverse (``formulation="stable-inversion"``) as the feedforward.  ``K(t)``
places the requested ``2 f`` poles for the model linearised at the feedforward's state and input at ``t``
(frozen time: scipy's ``place_poles``), recomputed every :data:`GAIN_INTERVAL` seconds of the trajectory.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
from scipy.interpolate import CubicSpline
from scipy.signal import place_poles

from servocon.exceptions import RealizationError
from servocon.solvers.buffered import BufferedFunction
from servocon.tracking.controllers import Controller
from servocon.verification.plant import input_interpolant, plant_ode

# The linearisation changes with the configuration on the time scale of the maneuver: a gain every 10 ms of
# trajectory is ~600 pole placements for the arm's 21 s extended interval, each a small eigenproblem.
GAIN_INTERVAL = 0.01


def butterworth_poles(order: int, bandwidth: float) -> list[complex]:
    """``order`` distinct poles on the circle of radius ``bandwidth`` in the Butterworth pattern (a multiple
    pole cannot be placed by a single input beyond multiplicity rank B)."""
    poles: list[complex] = []
    for k in range(order // 2):  # in exact conjugate pairs, as place_poles requires
        p = bandwidth * np.exp(1j * (np.pi / 2 + (2 * k + 1) * np.pi / (2 * order)))
        poles += [complex(p), complex(p).conjugate()]
    if order % 2:
        poles.append(complex(-bandwidth))
    return poles


def _linearisation(compiled) -> BufferedFunction:
    """``(x, u, p) -> (A, B)`` of ``x' = f(x, u)``, built once per compiled model."""

    def build():
        x, u, p, xdot = plant_ode(compiled)
        jac = ca.Function(
            "linearisation", [x, u, p], [ca.densify(ca.jacobian(xdot, x)), ca.densify(ca.jacobian(xdot, u))]
        )
        return BufferedFunction(jac)

    return compiled.functions.get(("tracking linearisation",), build)


class StateFeedback(Controller):
    """``u = u~(t) + K(t) (x~(t) - x)`` with ``K(t)`` placing the requested poles (see the module)."""

    name = "state-feedback"
    sampled_only = True

    def __init__(self, problem, feedforward, dynamics):
        super().__init__(problem, feedforward, dynamics)
        self.u_of_t = input_interpolant(feedforward)
        self.state_of_t = CubicSpline(feedforward.t, np.hstack([feedforward.q, feedforward.v]), axis=0)
        self.linearisation = _linearisation(problem.compiled)
        self._gains: dict[int, np.ndarray] = {}

    def gain(self, t: float) -> np.ndarray:
        """``K`` at the last gain time before ``t``."""
        slot = int(np.floor((t - self.feedforward.t[0]) / GAIN_INTERVAL + 1e-9))
        if slot not in self._gains:
            at = self.feedforward.t[0] + slot * GAIN_INTERVAL
            A, B = (
                a.copy()
                for a in self.linearisation(self.state_of_t(at), self.u_of_t(at), self.problem.parameter_vector)
            )
            try:
                placed = place_poles(A, B, np.asarray(self.dynamics.poles))
            except ValueError as exc:
                raise RealizationError(
                    f"The model linearised along the feedforward at t = {at:.6g} s cannot be given the requested "
                    f"poles ({exc}); it is not controllable there, or a pole is repeated more often than the "
                    "number of inputs. Give distinct poles (a bandwidth gives a Butterworth pattern)."
                ) from None
            self._gains[slot] = placed.gain_matrix
        return self._gains[slot]

    def input(self, t, x, h):
        centre = t + 0.5 * h  # the held input as the law mid-interval, as the feedforward controller holds
        return self.u_of_t(centre) + self.gain(t) @ (self.state_of_t(t) - x)
