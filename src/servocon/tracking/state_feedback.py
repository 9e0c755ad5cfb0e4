"""State feedback around a feedforward trajectory: ``u = u~(t) + K(t) (x~(t) - x)``, ``x = (q, v)`` measured.

It regulates the whole state, not the outputs, so it applies where the output controllers cannot: unstable
internal dynamics, with the stable inverse (``formulation="stable-inversion"``) as the feedforward.  ``K(t)``
places the requested ``2 f`` poles for the model linearised at the feedforward's state and input at ``t``
(frozen time: scipy's ``place_poles``), recomputed every :data:`GAIN_INTERVAL` seconds of the trajectory.  For a
model with passive constraints the model is the constrained plant driven by its actuators
(:mod:`servocon.verification.constrained`), linearised along the tangent space of ``c(q) = 0``, ``C v = 0``:
``2 f = 2 (n - n_c)`` poles; the reactions are the plant's own.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
from scipy.interpolate import CubicSpline
from scipy.linalg import null_space
from scipy.signal import place_poles

from servocon.exceptions import RealizationError
from servocon.solvers.buffered import BufferedFunction
from servocon.tracking.controllers import Controller
from servocon.verification.constrained import constrained_dynamics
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


def _linearisation(problem) -> BufferedFunction:
    """``(x, u, p) -> (A, B, T)`` of ``x' = f(x, u)``, built once per compiled model; ``T`` is the Jacobian of
    the constraints ``[c(q); C v]`` of a constrained plant (an empty matrix without constraints)."""
    compiled, dynamics = problem.compiled, constrained_dynamics(problem)

    def build():
        if dynamics is None:
            x, u, p, xdot = plant_ode(compiled)
            constraints = ca.SX(0, x.numel())
        else:  # the constrained plant, driven by its actuators (servocon.verification.constrained)
            x, u = ca.SX.sym("x", 2 * dynamics.n), ca.SX.sym("u", dynamics.m)
            p = ca.SX.sym("p", compiled.p.numel())
            xdot, constraints = dynamics.xdot(x, u, p), ca.jacobian(dynamics.defect(x, p), x)
        jac = ca.Function(
            "linearisation",
            [x, u, p],
            [ca.densify(ca.jacobian(xdot, x)), ca.densify(ca.jacobian(xdot, u)), ca.densify(constraints)],
        )
        return BufferedFunction(jac)

    return compiled.functions.get(("tracking linearisation", dynamics is not None), build)


class StateFeedback(Controller):
    """``u = u~(t) + K(t) (x~(t) - x)`` with ``K(t)`` placing the requested poles (see the module)."""

    name = "state-feedback"
    sampled_only = True

    def __init__(self, problem, feedforward, dynamics):
        super().__init__(problem, feedforward, dynamics)
        self.u_of_t = input_interpolant(feedforward)
        self.state_of_t = CubicSpline(feedforward.t, np.hstack([feedforward.q, feedforward.v]), axis=0)
        self.linearisation = _linearisation(problem)
        dynamics = constrained_dynamics(problem)
        self.actuators = problem.n_inputs if dynamics is None else dynamics.m
        self._gains: dict[int, np.ndarray] = {}

    def gain(self, t: float) -> np.ndarray:
        """``K`` at the last gain time before ``t``."""
        slot = int(np.floor((t - self.feedforward.t[0]) / GAIN_INTERVAL + 1e-9))
        if slot not in self._gains:
            at = self.feedforward.t[0] + slot * GAIN_INTERVAL
            A, B, J = (
                a.copy()
                for a in self.linearisation(
                    self.state_of_t(at), self.u_of_t(at)[: self.actuators], self.problem.parameter_vector
                )
            )
            # A constrained plant moves on c(q) = 0, C v = 0: the poles are placed for its motion along the
            # tangent space of those constraints (orthonormal basis T, invariant under A), K = K_T T^T.
            T = null_space(J) if J.shape[0] else np.eye(A.shape[0])
            try:
                placed = place_poles(T.T @ A @ T, T.T @ B, np.asarray(self.dynamics.poles))
            except ValueError as exc:
                raise RealizationError(
                    f"The model linearised along the feedforward at t = {at:.6g} s cannot be given the requested "
                    f"poles ({exc}); it is not controllable there, or a pole is repeated more often than the "
                    "number of inputs. Give distinct poles (a bandwidth gives a Butterworth pattern)."
                ) from None
            K = placed.gain_matrix @ T.T
            self._gains[slot] = np.vstack([K, np.zeros((self.m - K.shape[0], K.shape[1]))])  # reactions: the plant's
        return self._gains[slot]

    def input(self, t, x, h):
        centre = t + 0.5 * h  # the held input as the law mid-interval, as the feedforward controller holds
        return self.u_of_t(centre) + self.gain(t) @ (self.state_of_t(t) - x)
