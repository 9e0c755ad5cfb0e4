"""The numeric system the solvers see: ``F(x, x', w) = 0``.

``x`` holds every unknown of a formulation (differential and algebraic),
``w`` the exogenous data at the time point (the prescribed outputs and their
derivatives).  The solver layer knows nothing of mechanics: a formulation
hands it one :class:`ImplicitSystem`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np


class _Sizes:
    """The sizes of ``x`` and ``w`` read from ``residual(x, xdot, w, ...)``."""

    residual: ca.Function

    @property
    def n(self) -> int:
        return int(self.residual.size1_in(0))

    @property
    def n_exogenous(self) -> int:
        return int(self.residual.size1_in(2))


@dataclass(frozen=True)
class ImplicitSystem(_Sizes):
    """``F(x, x', w) = 0`` with ``w = exogenous(t)``.

    Attributes
    ----------
    residual:
        CasADi function ``(x, xdot, w) -> F`` (column vectors, ``len(F) = len(x)``).
    exogenous:
        ``t`` (array of shape ``(N,)``) -> ``w`` (shape ``(N, n_w)``), evaluated
        in numpy to full precision before any step that needs it.
    differential:
        boolean mask of the components whose derivative appears in ``F``;
        the others are algebraic (excluded from error tests, see Hairer &
        Wanner, *Solving ODEs II*, Sect. VII.3 and VII.8).
    index:
        differentiation index of the system (for documentation of the
        expected order reduction and for warnings).
    names:
        a name for each component of ``x``.
    equations:
        a label for each component of ``F``, for error messages.
    exogenous_symbolic:
        optional CasADi function ``t -> w`` equal to ``exogenous``, so that
        compiled loops evaluate ``w`` themselves.
    """

    residual: ca.Function
    exogenous: Callable[[np.ndarray], np.ndarray]
    differential: np.ndarray
    index: int
    names: tuple[str, ...]
    equations: tuple[str, ...]
    exogenous_symbolic: ca.Function | None = None


@dataclass(frozen=True)
class SystemTemplate(_Sizes):
    """``F(x, x', w, parameters) = 0`` of one structure, for every parameter set and maneuver.

    ``residual``: ``(x, xdot, w, parameters) -> F``; ``exogenous``: ``(t, trajectory data) -> w`` where the
    trajectory has a closed form (else None: ``w`` is evaluated in numpy).  :meth:`bind` fixes the data and
    gives the :class:`ImplicitSystem` the solvers see.
    """

    residual: ca.Function
    exogenous: ca.Function | None
    differential: np.ndarray
    index: int
    names: tuple[str, ...]
    equations: tuple[str, ...]

    @property
    def n_parameters(self) -> int:
        return int(self.residual.size1_in(3))

    def bind(self, parameters: np.ndarray, exogenous, exogenous_symbolic=None) -> ImplicitSystem:
        """The system with these parameter values; ``exogenous(t) -> w`` in numpy and, optionally, the same as a
        CasADi function of ``t``."""
        n, n_w = self.n, self.n_exogenous
        x, xdot, w = ca.SX.sym("x", n), ca.SX.sym("xdot", n), ca.SX.sym("w", n_w)
        F = self.residual(x, xdot, w, ca.DM(np.asarray(parameters, dtype=float)))
        return ImplicitSystem(
            residual=ca.Function("F", [x, xdot, w], [F], ["x", "xdot", "w"], ["F"]),
            exogenous=exogenous,
            differential=self.differential,
            index=self.index,
            names=self.names,
            equations=self.equations,
            exogenous_symbolic=exogenous_symbolic,
        )
