"""The plant a controller acts on: eq. (1) with its own parameter values, an initial offset, input
disturbances and measurement noise, integrated adaptively by servocon's plant simulator
(:mod:`servocon.verification.plant`).

A model with passive constraints ``c(q) = 0`` is simulated as the constrained system
(:mod:`servocon.verification.constrained`): the controller's inputs drive it through its actuators only, the
plant computes the reactions itself and is projected back onto ``c(q) = 0``, ``C v = 0`` after each sample (and
where an adaptive integration's drift reaches its tolerance); an initial offset is projected onto the
constraints.

* Between the samples of a sampled controller the input is held (sample and hold) and the plant runs on
  CVODES (CasADi's SUNDIALS interface: variable-order BDF, so stiff plants cost no more than soft ones) with
  the tolerances :attr:`Plant.rtol` and :attr:`Plant.atol`; an input disturbance is held with it, at its
  value in the middle of the sample interval.
* A continuous controller (a static law of the measured state) is evaluated inside the right-hand side of
  scipy's ``solve_ivp`` (``DOP853`` unless told otherwise), integrated piecewise between the jumps of the
  disturbances.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from servocon.checks import choice, integer, is_real, real
from servocon.exceptions import ConvergenceError, OptionError
from servocon.solvers.buffered import BufferedFunction
from servocon.tracking.disturbances import BandLimitedNoise, Step, _input_index, combined
from servocon.verification.constrained import is_constrained, project_start, reactions_along
from servocon.verification.plant import integrate, sample_integrator

__all__ = ["Plant", "Step", "BandLimitedNoise"]

INTEGRATION_METHODS = ("RK45", "RK23", "DOP853", "Radau", "BDF", "LSODA")  # scipy.integrate.solve_ivp's


@dataclass(frozen=True)
class Plant:
    """What differs between the real plant and the controller's model.

    Parameters
    ----------
    parameters:
        Parameter values of the plant that differ from the model's (``{"mL": 110}``).
    offset:
        Initial offset from the feedforward's start, per coordinate name or velocity name
        (``{"xT": 0.05, "theta_dot": 0.01}``), in SI units.
    disturbances:
        Input disturbances (:class:`Step`, :class:`BandLimitedNoise`) added to the inputs.
    noise:
        Standard deviation of the measurement noise, one value for every measured coordinate and velocity
        (SI units of each), or a mapping per coordinate / velocity name.  Drawn independently at each sample.
    seed:
        Seed of the random draws (noise and band-limited disturbances): a run is reproducible.
    rtol, atol:
        Tolerances of the adaptive integration of the plant.
    method:
        ``solve_ivp`` method of the continuous loop (the sampled loop runs on CVODES).
    """

    parameters: Mapping[str, float] = field(default_factory=dict)
    offset: Mapping[str, float] = field(default_factory=dict)
    disturbances: tuple = ()
    noise: float | Mapping[str, float] = 0.0
    seed: int = 0
    rtol: float = 1e-9
    atol: float = 1e-11
    method: str = "DOP853"

    def __post_init__(self):
        """Every field of the right type and in range, when the plant is made (an OptionError otherwise)."""
        _numbers("parameters", self.parameters)
        _numbers("offset", self.offset)
        _numbers("noise", self.noise, non_negative=True)
        if isinstance(self.disturbances, str | bytes) or not isinstance(self.disturbances, tuple | list):
            raise OptionError(
                f"The plant's disturbances must be a tuple of Step or BandLimitedNoise, got {self.disturbances!r}."
            )
        for item in self.disturbances:
            if not isinstance(item, Step | BandLimitedNoise):
                raise OptionError(
                    f"A disturbance must be servocon.tracking.Step or BandLimitedNoise, got {type(item).__name__}."
                )
        integer("The plant's seed", self.seed, 0, 2**63 - 1)
        for name in ("rtol", "atol"):
            value = real(f"The plant's {name}", getattr(self, name), positive=True)
            if value >= 1.0:
                raise OptionError(f"The plant's {name} = {value!r}: give a small positive tolerance, e.g. 1e-9.")
        choice("plant integration method", self.method, INTEGRATION_METHODS, allow_none=False)

    def check_for(self, problem) -> None:
        """Refuse names this plant gives that ``problem`` does not have (parameters, states, inputs), before
        any work."""
        unknown = sorted(set(self.parameters) - set(problem.parameters))
        if unknown:
            raise OptionError(
                f"Unknown plant parameter(s) {', '.join(unknown)} of '{problem.name}'; its parameters are "
                f"{', '.join(problem.parameters)}."
            )
        _state_vector(problem, self.offset, "offset")
        _state_vector(problem, self.noise, "noise")
        reactions = getattr(problem.model, "reactions", ())
        for item in self.disturbances:
            _input_index(problem, item.input)
            if item.input in reactions:
                raise OptionError(
                    f"A disturbance on '{item.input}': it is the reaction of a passive constraint, which the plant "
                    "computes itself from the constraint. Disturb an actuator ("
                    f"{', '.join(problem.model.input_names[: problem.model.n_actuators])}) instead."
                )

    @classmethod
    def coerce(cls, plant) -> Plant:
        """``plant`` as a Plant: None (the model itself) or a mapping of the fields."""
        if plant is None:
            return cls()
        if isinstance(plant, cls):
            return plant
        if isinstance(plant, Mapping):
            unknown = sorted(set(plant) - set(cls.__dataclass_fields__))
            if unknown:
                fields = ", ".join(cls.__dataclass_fields__)
                raise OptionError(f"Unknown plant option(s) {', '.join(unknown)}; a plant has {fields}.")
            return cls(**plant)
        raise OptionError(f"plant must be a servocon.tracking.Plant, a mapping or None, got {type(plant).__name__}.")

    def bind(self, problem, x0: np.ndarray, t0: float, t_end: float) -> BoundPlant:
        return BoundPlant(self, problem, x0, t0, t_end)


def _numbers(what: str, values, non_negative: bool = False) -> None:
    """``values``: a real finite number (where a single value is allowed) or a mapping of names to them."""
    if isinstance(values, Mapping):
        items = values.items()
    elif what == "noise" and is_real(values):
        items = [("every state", values)]
    else:
        kind = "a number or a mapping of state names to numbers" if what == "noise" else "a mapping of names to numbers"
        raise OptionError(f"The plant's {what} must be {kind}, got {values!r}.")
    for name, value in items:
        if not isinstance(name, str):
            raise OptionError(f"The plant's {what}: names must be strings, got {name!r}.")
        number = real(f"The plant's {what} {name!r}", value)
        if non_negative and number < 0:
            raise OptionError(f"The plant's {what} {name!r} = {value!r}: must be finite and non-negative.")


def _state_vector(problem, values, what: str) -> np.ndarray:
    names = [*problem.model.coordinate_names, *(f"{c}_dot" for c in problem.model.coordinate_names)]
    out = np.zeros(len(names))
    if isinstance(values, Mapping):
        for name, value in values.items():
            if name not in names:
                raise OptionError(f"Unknown state '{name}' in the plant's {what}; the states are {', '.join(names)}.")
            out[names.index(name)] = float(value)
    else:
        out[:] = float(values)
    if not np.all(np.isfinite(out)) or (what == "noise" and np.any(out < 0)):
        raise OptionError(f"The plant's {what} must be finite{' and non-negative' if what == 'noise' else ''}.")
    return out


class BoundPlant:
    """A :class:`Plant` on a problem: its parameter vector, start, disturbance signal and noise generator."""

    def __init__(self, plant: Plant, problem, x0: np.ndarray, t0: float, t_end: float):
        self.spec = plant
        self.problem = problem.with_parameters(**dict(plant.parameters)) if plant.parameters else problem
        self.x0 = np.asarray(x0, dtype=float) + _state_vector(problem, plant.offset, "offset")
        # A constrained plant starts on its constraints: an offset is projected onto them (in the metric M).
        self.m = problem.model.n_actuators if is_constrained(problem) else problem.n_inputs
        if is_constrained(problem):
            self.x0 = project_start(self.problem, self.x0, "the start of the closed loop (with the plant's offset)")
        self.sigma = _state_vector(problem, plant.noise, "noise")
        self._noisy = bool(np.any(self.sigma > 0))  # read at every sample
        self.rng = np.random.default_rng(plant.seed)
        self.disturbance, self.jumps = combined(tuple(plant.disturbances), problem, t0, t_end, self.rng)
        self.f = problem.n_coordinates
        self._steps: dict[float, tuple] = {}  # sample interval -> (buffered integrator, its x0 and p slots)

    @property
    def noisy(self) -> bool:
        return self._noisy

    def measure(self, x: np.ndarray) -> np.ndarray:
        """The measured state: ``x`` plus a fresh draw of the measurement noise."""
        return x + self.sigma * self.rng.standard_normal(x.size) if self.noisy else x

    def reactions(self, times: np.ndarray, X: np.ndarray, U: np.ndarray, interval: float) -> np.ndarray | None:
        """The reactions of a constrained plant at the states ``X`` under the inputs it got: the controller's
        ``U`` plus the disturbance (held at its mid-interval value where the loop is sampled at ``interval``;
        ``interval = 0``: continuous).  None for a plant without constraints."""
        if not is_constrained(self.problem):
            return None
        applied = U + self.disturbance(np.asarray(times, dtype=float) + 0.5 * interval)
        return reactions_along(self.problem, X, applied)

    def _sample_integrator(self, h: float) -> tuple:
        """The plant's integrator over ``h`` through a function buffer (the same CasADi function, called without
        converting its inputs and outputs: a third of a sample's cost), with the positions of ``x0`` and ``p``
        among its inputs and of ``xf`` among its outputs; built once per interval."""
        step = self._steps.get(h)
        if step is None:
            integrator = sample_integrator(self.problem, h, self.spec.rtol, self.spec.atol)
            names = integrator.name_in()
            at = (names.index("x0"), names.index("p"), len(names), integrator.name_out().index("xf"))
            step = self._steps[h] = (BufferedFunction(integrator), *at)
        return step

    def sample_step(self, x: np.ndarray, u: np.ndarray, t: float, h: float) -> np.ndarray:
        """The state after ``h`` seconds from ``x`` at ``t`` with ``u`` held."""
        integrator, at_x, at_p, n_in, at_xf = self._sample_integrator(h)
        held = (u + self.disturbance(t + 0.5 * h)[0])[: self.m]  # a constrained plant: the actuators only
        arguments = [0.0] * n_in
        arguments[at_x], arguments[at_p] = x, np.concatenate([held, self.problem.parameter_vector])
        try:
            x_next = integrator(*arguments)[at_xf][:, 0].copy()
        except RuntimeError as exc:
            raise ConvergenceError(f"The plant's integration failed at t = {t:.6g} s: {exc}") from None
        if not np.isfinite(x_next).all():
            raise ConvergenceError(f"The plant's state is not finite at t = {t + h:.6g} s: the closed loop diverged.")
        return x_next

    def run_continuous(self, law, times: np.ndarray) -> np.ndarray:
        """States at ``times`` with ``u = law(t, measured x)`` evaluated in the right-hand side."""

        def inputs(t, x):
            return law(t, x) + self.disturbance(t)[0]

        def not_finite(t, x):
            raise ConvergenceError(
                f"The plant's accelerations are not finite at t = {t:.6g} s: its mass matrix is singular "
                "there or the closed loop diverged."
            )

        edges = [times[0], *[t for t in self.jumps if times[0] < t < times[-1]], times[-1]]
        X, x = [], self.x0
        for a, b in zip(edges[:-1], edges[1:], strict=True):
            last = b == times[-1]
            inside = times[(times >= a) & ((times < b) | last)]
            grid = inside if last else np.append(inside, b)  # b itself: the start of the next piece
            solution = integrate(
                self.problem, inputs, (a, b), x, grid, self.spec.method, self.spec.rtol, self.spec.atol, not_finite
            )
            if not solution.success:
                raise ConvergenceError(
                    f"The plant's integration failed at t = {solution.t[-1]:.6g} s: {solution.message}"
                )
            X.append(solution.y.T[: inside.size])
            x = solution.y[:, -1]
        return np.vstack(X)
