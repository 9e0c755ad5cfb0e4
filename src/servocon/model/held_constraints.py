"""The prescribed motion of a model with passive constraints: the user's ``y~(t)`` and ``c(q) = 0``.

A model with passive constraints ``c(q) = 0`` is solved as its :meth:`~servocon.MechanicalModel.augmented`
model, whose servo-constraints are ``[Phi(q); c(q)] = [y~(t); 0]``.  :class:`HeldConstraints` is that
prescribed motion: it wraps the trajectory the user gives for the ``m`` outputs and appends ``n_c`` components
that are zero at every time, with every derivative.  Everything else (kinks, rests, smoothness, compiled
forms and their data, the end of a run) is the wrapped trajectory's.
"""

from __future__ import annotations

from functools import cached_property

import numpy as np

from servocon.model.trajectory import Trajectory


class HeldConstraints(Trajectory):
    """``[y~(t); 0]``: the trajectory ``prescribed`` of the outputs and ``n_constraints`` zeros, for the
    servo-constraints ``[Phi(q); c(q)] = [y~; 0]`` of a constrained model.

    Parameters
    ----------
    prescribed:
        the user's trajectory of the ``m`` outputs.
    n_constraints:
        how many constraints ``c(q) = 0`` are held (``n_c >= 1``).
    """

    def __init__(self, prescribed: Trajectory, n_constraints: int):
        if isinstance(prescribed, HeldConstraints):  # never wrap twice
            prescribed = prescribed.prescribed
        self.prescribed = prescribed
        self.n_constraints = int(n_constraints)
        self.n_outputs = prescribed.n_outputs + self.n_constraints
        self.smoothness = prescribed.smoothness
        self.auto_smoothness = prescribed.auto_smoothness
        self.t_start, self.t_end = prescribed.t_start, prescribed.t_end

    # -- values ----------------------------------------------------------------
    def derivatives(self, t, order: int) -> np.ndarray:
        inner = self.prescribed.derivatives(t, order)
        zeros = np.zeros(inner.shape[:2] + (self.n_constraints,))
        return np.concatenate([inner, zeros], axis=2)

    def _with_zeros(self, stacked, order: int):
        """``[y~; y~'; ...]`` stacked (CasADi) with ``n_c`` zeros after each derivative."""
        import casadi as ca

        m = self.prescribed.n_outputs
        blocks = [stacked[j * m : (j + 1) * m] for j in range(order + 1)]
        return ca.vertcat(*(ca.vertcat(block, ca.DM.zeros(self.n_constraints)) for block in blocks))

    def symbolic(self, t, order: int):
        import casadi as ca

        values = self.prescribed.symbolic(t, order)
        if values is None:
            return None
        return [ca.vertcat(value, ca.DM.zeros(self.n_constraints)) for value in values]

    def symbolic_template(self, order: int):
        cache = self._templates
        if order not in cache:
            import casadi as ca

            inner = self.prescribed.symbolic_template(order)
            if inner is None:
                cache[order] = None
            else:
                # The wrapped template's own kind of symbols: a piecewise one is MX (its interval lookup has no SX).
                sym = ca.MX.sym if inner.is_a("MXFunction") else ca.SX.sym
                t, data = sym("t"), sym("trajectory", inner.size1_in(1))
                stacked = self._with_zeros(inner(t, data), order)
                cache[order] = ca.Function("y_ref", [t, data], [stacked])
        return cache[order]

    @cached_property
    def _templates(self) -> dict:
        """:meth:`symbolic_template` by order."""
        return {}

    def data(self) -> np.ndarray:
        return self.prescribed.data()

    @property
    def structure(self) -> tuple:
        return ("HeldConstraints", self.n_constraints, *self.prescribed.structure)

    # -- what the wrapped trajectory decides -----------------------------------
    def bind(self, output_names, parameters) -> HeldConstraints:
        """The wrapped trajectory bound to the names of the user's outputs (all but the constraints' last
        ``n_c``), wrapped again."""
        names = list(output_names)[: len(output_names) - self.n_constraints]
        bound = self.prescribed.bind(names, parameters)
        return self if bound is self.prescribed else HeldConstraints(bound, self.n_constraints)

    def with_smoothness(self, smoothness: int) -> HeldConstraints:
        return HeldConstraints(self.prescribed.with_smoothness(smoothness), self.n_constraints)

    def rests_at(self, t: float, order: int) -> bool:
        return self.prescribed.rests_at(t, order)

    @property
    def kinks(self) -> tuple[float, ...]:
        return self.prescribed.kinks

    def check_derivative_order(self, order: int, name: str = "the problem") -> None:
        return self.prescribed.check_derivative_order(order, name)

    @property
    def run_end(self) -> float:
        return self.prescribed.run_end

    @property
    def passed_checks(self) -> dict:
        return self.prescribed.passed_checks

    def __repr__(self) -> str:
        return f"{self.prescribed!r} with {self.n_constraints} constraint(s) c(q) = 0"


def hold_constraints(trajectory: Trajectory, n_constraints: int) -> Trajectory:
    """``trajectory`` with ``n_constraints`` zero components appended (itself when there are none, when it holds
    them already, or when it is no Trajectory: for its problem to refuse)."""
    if not n_constraints or not isinstance(trajectory, Trajectory):
        return trajectory
    if isinstance(trajectory, HeldConstraints) and trajectory.n_constraints == n_constraints:
        return trajectory
    return HeldConstraints(trajectory, n_constraints)
