"""The controllers, one class each behind one interface: ``start(t0, x)`` once, then ``input(t, x, h)``: the
input to apply from ``t`` (for ``h`` seconds, held, in a sampled loop; ``h = 0`` in a continuous one) given the
measured state ``x = (q, v)``.

* :class:`Feedforward`: ``u = u~(t)``, the servo-constraint solution, as the baseline.
* :class:`ComputedInput`: law (12) with the stabilised output acceleration (8), on the measured state
  (orthogonal realization only, Fig. 2).
* :class:`FlatFeedback`: flatness-based feedforward and the ``r``-th order output-error feedback (33), the
  output jet from the state through the model (:mod:`servocon.tracking.jet`).
* :class:`DAEControl`: the Fig. 3 structure: from the measured state, one step of the servo-constraint DAE
  (15) predicts the next state and the input that realizes the stabilised output at the next sample, for any
  realization (error dynamics of order 2 for orthogonal realization, of the flatness order or index - 1
  otherwise).
"""

from __future__ import annotations

import math
from functools import cached_property

import casadi as ca
import numpy as np

from servocon.exceptions import ConvergenceError
from servocon.formulations import BUILDERS, choose_partition
from servocon.solvers.buffered import BufferedFunction
from servocon.tracking.jet import OutputJet


class Controller:
    """The interface: a name, whether it runs sampled only, the order of its error dynamics."""

    name = "controller"
    sampled_only = False

    def __init__(self, problem, feedforward, dynamics=None):
        self.problem, self.feedforward, self.dynamics = problem, feedforward, dynamics
        self.f, self.m = problem.n_coordinates, problem.n_inputs
        self.integral_state = np.zeros(self.m)  # xi = integral of e = y~ - y (integral action only)

    def integral_term(self, error: np.ndarray, h: float) -> np.ndarray:
        """``a_I xi`` of the law with integral action (zero without), ``xi`` the integral of ``error`` up to
        this sample (rectangle rule, the error held like the input); then ``xi`` takes this interval."""
        if self.dynamics is None or not self.dynamics.integral:
            return np.zeros(self.m)
        term = self.dynamics.integral_gain * self.integral_state
        self.integral_state = self.integral_state + h * error
        return term

    def start(self, times: np.ndarray) -> None:
        """Called once with the sample times of a sampled loop: what depends on time only is computed here,
        in one vectorized call."""
        order = max(self.dynamics.order if self.dynamics else 0, 2)
        self._times = np.asarray(times, dtype=float)
        self._references = self.problem.trajectory.derivatives(self._times, order)  # (order + 1, N, m)

    @cached_property
    def _outputs(self) -> BufferedFunction:
        return BufferedFunction(self.problem.compiled.outputs)

    @cached_property
    def _reference_functions(self) -> dict:
        """The trajectory's compiled closed form by order (None where it has none)."""
        return {}

    def output(self, x: np.ndarray) -> np.ndarray:
        """``y = Phi(q)`` of the measured state."""
        return self._outputs(x[: self.f], x[self.f :], self.problem.parameter_vector)[0][:, 0].copy()

    def reference(self, t: float, order: int) -> np.ndarray:
        """``y~^(0..order)`` at ``t``, shape ``(order + 1, m)``: from the sample grid where ``t`` is on it."""
        times = getattr(self, "_times", None)
        if times is not None and times.size:
            k = min(int(np.searchsorted(times, t)), times.size - 1)
            if abs(times[k] - t) <= 1e-12 * max(1.0, abs(t)) and order < self._references.shape[0]:
                return self._references[: order + 1, k, :]
        return self._reference_at(t, order)

    def _reference_at(self, t: float, order: int) -> np.ndarray:
        """One point off the grid (a continuous loop): the trajectory's compiled closed form where it has one."""
        cache = self._reference_functions
        if order not in cache:
            function = self.problem.trajectory.symbolic_function(order)
            cache[order] = None if function is None else BufferedFunction(function)
        if cache[order] is None:
            return self.problem.trajectory.derivatives(np.array([t]), order)[:, 0, :]
        return cache[order](t)[0][:, 0].reshape(order + 1, self.m).copy()

    def input(self, t: float, x: np.ndarray, h: float) -> np.ndarray:
        raise NotImplementedError


class Feedforward(Controller):
    """``u = u~(t)``: the inverse-dynamics inputs alone (held at their value mid-interval when sampled)."""

    name = "feedforward"

    def __init__(self, problem, feedforward, dynamics=None, u_of_t=None):
        super().__init__(problem, feedforward, dynamics)
        self.u_of_t = u_of_t

    def input(self, t, x, h):
        return np.asarray(self.u_of_t(t + 0.5 * h), dtype=float)


def _computed_input_law(compiled) -> ca.Function:
    """``(q, v, [y~; y~'; y~''], [a_0, a_1], p) -> u`` of law (12) with (8), in SX, built once per model."""

    def build():
        m = compiled.dynamics.size2_out(3)
        q, v, p = compiled.q, compiled.v, compiled.p
        d, a = ca.SX.sym("reference", 3 * m), ca.SX.sym("gains", 2)
        M, k, g, B = compiled.dynamics(q, v, p)
        Phi, H, h = compiled.outputs(q, v, p)
        stabilised = d[2 * m :] + a[1] * (d[m : 2 * m] - ca.mtimes(H, v)) + a[0] * (d[:m] - Phi)
        Y = ca.mtimes(H, ca.solve(M, B))
        u = ca.solve(Y, stabilised - h - ca.mtimes(H, ca.solve(M, g - k)))
        return ca.Function("computed_input", [q, v, d, a, p], [u])

    return compiled.functions.get(("tracking computed input",), build)


class ComputedInput(Controller):
    """Law (12) with (8): ``u = Y^-1 (y''_stab - h - H M^-1 (g - k))``, ``Y = H M^-1 B``, on the measured
    state, ``y''_stab = y~'' + a_1 (y~' - H v) + a_0 (y~ - Phi(q))``."""

    name = "computed-input"

    def __init__(self, problem, feedforward, dynamics=None):
        super().__init__(problem, feedforward, dynamics)
        self.law = BufferedFunction(_computed_input_law(problem.compiled))

    def input(self, t, x, h):
        d = self.reference(t, 2).copy()
        if self.dynamics.integral:
            d[2] += self.integral_term(d[0] - self.output(x), h)
        u = self.law(x[: self.f], x[self.f :], d.reshape(-1), self.dynamics.gains, self.problem.parameter_vector)
        u = u[0][:, 0]
        if not np.all(np.isfinite(u)):
            raise ConvergenceError(
                f"Law (12) has no finite input at t = {t:.6g} s: Y = H M^-1 B is singular at the measured state."
            )
        return u.copy()


class JetController(Controller):
    """What the higher-order controllers share: the output jet at the measured state."""

    sampled_only = True

    def __init__(self, problem, feedforward, dynamics, jet: OutputJet):
        super().__init__(problem, feedforward, dynamics)
        self.jet = jet
        self.level = dynamics.order
        self._last_t = None

    def estimate(self, t: float, x: np.ndarray, h: float) -> None:
        if self._last_t is not None:
            self.jet.predict(t - self._last_t)
        self._last_t = t
        reference = self.reference(t, self.level).copy()
        if self.dynamics.integral:
            reference[-1] += self.integral_term(reference[0] - self.output(x), h)
        self.jet.correct(t, x[: self.f], x[self.f :], reference.reshape(-1))


class FlatFeedback(JetController):
    """Law (33): the input of the flat parametrisation for ``y^(r) = y_stab^(r)`` at the measured jet, held
    at its value extrapolated to mid-interval from the last two samples (second order, like the midpoint; the
    jet's own ``u'`` has components the law leaves free)."""

    name = "flat-feedback"

    def __init__(self, problem, feedforward, dynamics, jet):
        super().__init__(problem, feedforward, dynamics, jet)
        self._last = None

    def input(self, t, x, h):
        self.estimate(t, x, h)
        f, m = self.f, self.m
        u = self.jet.block(0)[2 * f : 2 * f + m].copy()
        held = u if self._last is None or h == 0 else u + 0.5 * h * (u - self._last[1]) / (t - self._last[0])
        self._last = (t, u)
        return held


def _dae_step(formulation, tolerance: float) -> ca.Function:
    """Backward Euler on DAE (15): ``x_next`` from ``F(x_next, (x_next - x) / h, w, p) = 0`` by Newton."""
    residual = formulation.template.residual
    n = residual.size1_in(0)
    x1 = ca.SX.sym("x_next", n)
    data = ca.SX.sym("data", n + residual.size1_in(2) + 1 + residual.size1_in(3))
    x0 = data[:n]
    w = data[n : n + residual.size1_in(2)]
    h = data[n + residual.size1_in(2)]
    p = data[n + residual.size1_in(2) + 1 :]
    G = ca.Function("dae_residual", [x1, data], [residual(x1, (x1 - x0) / h, w, p)])
    return ca.rootfinder("dae_step", "newton", G, {"abstol": tolerance, "max_iter": 30, "error_on_fail": True})


class DAEControl(JetController):
    """Fig. 3: from the measured state, one backward-Euler step of DAE (15) to the next sample, for the
    stabilised output ``y_c = y~ - e``, ``e`` the prescribed error dynamics started from the measured error;
    the step's input (the "next time step predicted" value) is applied over the interval.  Backward Euler
    needs the previous step's state in its own terms (``v`` as the backward difference of ``q``); it is
    built from the output jet, so each step restarts consistently from the measurement."""

    name = "dae"

    def __init__(self, problem, feedforward, dynamics, jet, analysis):
        super().__init__(problem, feedforward, dynamics, jet)
        q0 = feedforward.q[0]
        actuated = choose_partition(problem, q0, None)
        self.formulation = BUILDERS["projection"](problem, analysis.index, actuated)
        scale = max(float(np.max(np.abs(feedforward.solved_inputs))), 1.0)
        # Through a function buffer: the same Newton solve without converting its inputs and output (a quarter of
        # the cost of a DM call); a failure raises RuntimeError as the call does.
        self.step = BufferedFunction(_dae_step(self.formulation, 1e-12 * scale))
        self.x_guess = None
        self._propagators: dict[float, np.ndarray] = {}

    def _command(self, t: float, h: float) -> np.ndarray:
        """``[y_c, y_c', y_c'']`` at ``t + h``: the reference minus the prescribed error dynamics, started
        from the estimated error jet at ``t``."""
        r, dynamics = self.level, self.dynamics
        state = self.reference(t, r)[:r] - self.jet.outputs()[:r]  # e^(0..r-1), rows
        if dynamics.integral:  # xi after this interval's integral_term; at t: one interval back
            state = np.vstack([self.integral_state - h * state[0], state])
        if h not in self._propagators:
            self._propagators[h] = dynamics.propagator(h)
        state = self._propagators[h] @ state  # [xi,] e^(0..r-1) at t + h
        e = state[int(dynamics.integral) :]
        if r == 2:
            top = -(dynamics.gains[:, None] * e).sum(axis=0)
            if dynamics.integral:
                top -= dynamics.integral_gain * state[0]
            e = np.vstack([e, top])
        return (self.reference(t + h, 2) - e[:3]).reshape(-1)

    def input(self, t, x, h):
        self.estimate(t, x, h)
        f, m = self.f, self.m
        jet = [self.jet.block(i) for i in range(self.level + 2)]
        q_before = sum(block[:f] * (-h) ** i / math.factorial(i) for i, block in enumerate(jet))
        x_now = np.concatenate([x[:f], (x[:f] - q_before) / h, jet[0][2 * f : 2 * f + m], jet[1][f : 2 * f]])
        if self.x_guess is None:
            self.x_guess = x_now
        data = np.concatenate([x_now, self._command(t, h), [h], self.problem.parameter_vector])
        try:
            x_next = self.step(self.x_guess, data)[0][:, 0].copy()
        except RuntimeError as exc:
            raise ConvergenceError(
                f"The DAE (15) step of the controller did not converge at t = {t:.6g} s: {exc}. The measured "
                "state is far from the model's reach; use slower poles or a higher sample rate."
            ) from None
        self.x_guess = x_next
        return x_next[2 * f : 2 * f + m]
