"""The solver base class: it owns the time loop, the counters and the
accept/reject logic; each method implements only its step (as scipy's
``integrate/_ivp/base.py`` does)."""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

from servocon.exceptions import ConvergenceError, OptionError
from servocon.solvers.error_control import ErrorControl
from servocon.solvers.newton import NewtonOptions
from servocon.solvers.system import ImplicitSystem

# Adaptive step control (Hairer, Norsett & Wanner, *Solving ODEs I*, II.4):
# safety factor and bounds of the step-size ratio per step.
SAFETY = 0.9
MIN_FACTOR = 0.2
MAX_FACTOR = 4.0
# Fixed-grid steps whose exogenous data are evaluated in one call.
EXOGENOUS_BLOCK = 2048
# Step-size reduction after a Newton failure in adaptive mode.
NEWTON_FAILURE_FACTOR = 0.25


class StepFailure(Exception):
    """Raised by a method's step when Newton does not converge."""

    def __init__(self, iterations: int, residual: float, worst: int):
        super().__init__(f"Newton failed after {iterations} iterations, residual {residual:.3e}")
        self.iterations = iterations
        self.residual = residual
        self.worst = worst


@dataclass(frozen=True)
class SolverStats:
    """Counters of a solve."""

    steps: int = 0
    rejected_steps: int = 0
    newton_iterations: int = 0
    newton_failures: int = 0
    jacobian_evaluations: int = 0
    wall_time: float = 0.0


@dataclass
class SolverOutput:
    t: np.ndarray
    x: np.ndarray
    stats: SolverStats
    compiled: str = "Python"  # where the time loop ran
    details: dict = field(default_factory=dict)  # for the provenance (e.g. what a compiled route did with its block)


class Solver(ABC):
    """Integrates ``F(x, x', w(t)) = 0`` from consistent ``x0`` at ``t0`` to ``t_end``.

    Fixed step (default): ``dt`` is the step; a Newton failure is a
    :class:`ConvergenceError` naming the time and the residual.  Adaptive
    (``adaptive=True``, methods with an error estimate): ``dt`` is the
    initial step, the local error of the differential components is kept
    below ``atol + rtol |x|``.
    """

    order: int = 1
    name: str = "solver"
    supports_adaptive: bool = False

    def __init__(
        self,
        system: ImplicitSystem,
        t0: float,
        x0: np.ndarray,
        t_end: float,
        dt: float,
        newton: NewtonOptions | None = None,
        adaptive: bool = ErrorControl.adaptive,
        rtol: float = ErrorControl.rtol,
        atol: float = ErrorControl.atol,
        max_steps: int = 10_000_000,
    ):
        if not (np.isfinite(dt) and dt > 0):
            raise OptionError(f"The step dt must be a positive number, got {dt!r}.")
        if t_end <= t0:
            raise OptionError(f"t_end = {t_end} must be after the start time {t0}.")
        if adaptive and not self.supports_adaptive:
            raise OptionError(f"Method '{self.name}' has no error estimate; use method='radau' for adaptive steps.")
        self.system = system
        self.newton = newton or NewtonOptions()
        self.t0, self.t_end, self.dt = float(t0), float(t_end), float(dt)
        self.adaptive = adaptive
        self.rtol, self.atol = rtol, atol
        self.max_steps = max_steps
        self.times = [self.t0]
        self.states = [np.asarray(x0, dtype=float)]
        self.steps = self.rejected = self.newton_iterations = self.newton_failures = self.jacobians = 0
        self._differential = np.asarray(system.differential, dtype=bool)
        self._block_start, self._block_times, self._block_values = 0, None, None

    def exogenous_at(self, times):
        """``w`` at one time (shape ``(n_w,)``) or several (``(len, n_w)``).

        On fixed grids the values for the next block of steps are computed
        in one vectorised trajectory evaluation instead of one per step.
        """
        scalar = np.ndim(times) == 0
        times = np.atleast_1d(np.asarray(times, dtype=float))
        if not self.adaptive:
            i = self.steps - self._block_start
            block = self._block_times
            if block is None or not (0 <= i < len(block)) or block.shape[1] != times.size:
                self._fill_block(times)
                i, block = 0, self._block_times
            # Equal up to rounding of the grid arithmetic (the trajectory does not
            # change in the last bits of t).
            if np.all(np.abs(block[i] - times) <= 1e-12 * (self.dt + abs(self.t))):
                values = self._block_values[i]
                return values[0] if scalar else values
        values = self.system.exogenous(times)
        return values[0] if scalar else values

    def _fill_block(self, times: np.ndarray) -> None:
        # The same relative offsets within the step on the next block of grid steps.
        offsets = (times - self.t) / self.dt
        n = self.steps + np.arange(EXOGENOUS_BLOCK)
        starts = self.t0 + n * self.dt
        grid = np.minimum(starts[:, None] + offsets[None, :] * self.dt, self.t_end)
        self._block_start = self.steps
        self._block_times = grid
        self._block_values = self.system.exogenous(grid.ravel()).reshape(EXOGENOUS_BLOCK, times.size, -1)

    @property
    def t(self) -> float:
        return self.times[-1]

    @property
    def x(self) -> np.ndarray:
        return self.states[-1]

    @abstractmethod
    def _step(self, dt: float) -> tuple[np.ndarray, float | None]:
        """One step of size ``dt`` from the current state.

        Returns the new state and, where the method has one, a scaled
        local error estimate (``<= 1`` is acceptable).  Raises
        :class:`StepFailure` when Newton does not converge.
        """

    def _count_newton(self, iterations: int) -> None:
        self.newton_iterations += iterations
        self.jacobians += iterations

    def step(self) -> None:
        """Advance by one accepted step."""
        if self.adaptive:
            dt = min(self.dt, self.t_end - self.t)
        else:
            # Grid points t0 + n dt computed by index, never accumulated.
            t_next = self.t0 + (self.steps + 1) * self.dt
            if self.t_end - t_next < 1e-9 * self.dt:
                t_next = self.t_end
            dt = t_next - self.t
        while True:
            try:
                x_new, error = self._step(dt)
            except StepFailure as failure:
                self.newton_failures += 1
                if not self.adaptive or dt < 1e-12 * max(1.0, abs(self.t)):
                    equations = self.system.equations
                    name = equations[failure.worst] if failure.worst < len(equations) else "?"
                    raise ConvergenceError(
                        f"Newton did not converge at t = {self.t + dt:.6g} s (step {self.steps + 1}, dt = {dt:.3g} s): "
                        f"residual {failure.residual:.3e} after {failure.iterations} iterations, largest in the "
                        f"equation '{name}'. Try a smaller dt, a lower-index formulation, or check that the "
                        f"trajectory is smooth enough for the problem's flatness order."
                    ) from None
                self.rejected += 1
                dt *= NEWTON_FAILURE_FACTOR
                continue
            if not np.all(np.isfinite(x_new)):
                raise ConvergenceError(f"The solution became non-finite at t = {self.t + dt:.6g} s.")
            if self.adaptive:
                factor = SAFETY * (max(error, 1e-10) ** (-1.0 / (self.order + 1)))
                factor = min(MAX_FACTOR, max(MIN_FACTOR, factor))
                if error > 1.0:
                    self.rejected += 1
                    dt *= factor
                    continue
                self.dt = dt * factor
            self.times.append(self.t + dt if self.adaptive else t_next)
            self.states.append(x_new)
            self.steps += 1
            return

    def run(self, progress=None) -> SolverOutput:
        """Integrate to ``t_end``; ``progress(t)`` is called after each step if given."""
        start = time.perf_counter()
        while self.t < self.t_end - 1e-12 * max(1.0, abs(self.t_end)):
            if self.steps >= self.max_steps:
                raise ConvergenceError(
                    f"More than {self.max_steps} steps before t_end = {self.t_end} s (at t = {self.t:.6g} s); "
                    f"loosen rtol/atol or increase max_steps."
                )
            self.step()
            if progress is not None:
                progress(self.t)
        stats = SolverStats(
            steps=self.steps,
            rejected_steps=self.rejected,
            newton_iterations=self.newton_iterations,
            newton_failures=self.newton_failures,
            jacobian_evaluations=self.jacobians,
            wall_time=time.perf_counter() - start,
        )
        return SolverOutput(t=np.array(self.times), x=np.array(self.states), stats=stats)
