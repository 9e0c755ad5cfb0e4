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


@dataclass(frozen=True)
class ImplicitSystem:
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

    @property
    def n(self) -> int:
        return int(self.residual.size1_in(0))

    @property
    def n_exogenous(self) -> int:
        return int(self.residual.size1_in(2))
