"""Control allocation of an overactuated model (``m > f``): which of the many inputs ``u`` with
``B(q) u = M a + k - g`` (the generalized forces the prescribed motion needs) a solve returns.

* ``allocation="minimum-norm"`` (the default): the ``u`` of least weighted norm ``sum w_i u_i^2``, i.e.
  ``u = W^-1/2 (B W^-1/2)^+ tau``, the pseudo-inverse solution of Sect. 2 (with ``W = I`` it is ``B^+ tau``,
  the same ``u`` as ``Y^+`` gives, since ``H M^-1`` is invertible when the outputs fix the configuration);
* :class:`Allocation` ``(weights=, bounds=, preferred=)``: the ``u`` nearest ``preferred`` in the weighted
  norm with ``lo <= u_i <= hi``; at each point a bounded least-squares problem solved by
  :func:`scipy.optimize.lsq_linear`, the equations ``B u = tau`` held exactly (see :func:`bounded`).
  Where no ``u`` within the bounds gives ``tau`` the solve is refused, naming the time and the inputs at
  their bounds.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from servocon.checks import is_real
from servocon.exceptions import OptionError

ALLOCATIONS = ("minimum-norm",)
# Weight of the equations B u = tau against the objective in the bounded least-squares problem (both rows
# scaled to unit size): the equations then dominate by 1e12 in the squared norm; the active set lsq_linear
# finds is then polished exactly (see bounded).
EQUATION_WEIGHT = 1e6
# Largest residual of the scaled equations B u = tau (relative to |tau| + |B| |u|) of a feasible allocation:
# rounding of the polished solve is ~1e-15; an allocation the bounds forbid misses by the force it lacks.
FEASIBLE_RTOL = 1e-9
# An input within this (relative to its range) of a bound counts as at the bound (lsq_linear's bvls is exact
# there; its trf method stops within ~1e-10).
ACTIVE_RTOL = 1e-9


@dataclass(frozen=True)
class Allocation:
    """How an overactuated solve chooses its inputs: the ``u`` nearest ``preferred`` (default 0) in the norm
    weighted by ``weights`` (default 1; larger is costlier) with ``bounds[input] = (lo, hi)`` (default none).

    Each of ``weights``, ``bounds`` and ``preferred`` maps input names to values; :meth:`checked` turns them
    into tuples in the model's input order."""

    weights: Mapping[str, float] | tuple | None = None
    bounds: Mapping[str, tuple[float, float]] | tuple | None = None
    preferred: Mapping[str, float] | tuple | None = None

    def checked(self, names: list[str]) -> Allocation:
        """This allocation with every field a tuple over ``names`` (the inputs), after checking it: known
        input names, positive finite weights, finite preferred values, ``lo <= hi`` (either may be infinite)."""
        weights = _per_input("weights", self.weights, names, 1.0, lambda v: is_real(v) and 0 < v < math.inf)
        preferred = _per_input("preferred", self.preferred, names, 0.0, lambda v: is_real(v) and math.isfinite(v))
        bounds = _per_input("bounds", self.bounds, names, (-math.inf, math.inf), _is_interval)
        for name, (lo, hi) in zip(names, bounds, strict=True):
            if not float(lo) <= float(hi):
                raise OptionError(
                    f"Allocation bounds of '{name}' are ({lo}, {hi}): lo > hi. Give (lo, hi) with lo <= hi."
                )
        bounds = tuple((float(lo), float(hi)) for lo, hi in bounds)
        return Allocation(tuple(map(float, weights)), bounds, tuple(map(float, preferred)))

    @functools.cached_property
    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(lo, hi, weights, preferred)`` as arrays (checked allocations only), made once."""
        lo, hi = np.array(self.bounds, dtype=float).T
        return lo, hi, np.array(self.weights, dtype=float), np.array(self.preferred, dtype=float)

    @property
    def bounded(self) -> bool:
        """Whether any input has a finite bound (checked allocations only)."""
        return any(math.isfinite(b) for pair in self.bounds for b in pair)


def _is_interval(value) -> bool:
    try:
        lo, hi = value
    except (TypeError, ValueError):
        return False
    return all(is_real(x) and not math.isnan(float(x)) for x in (lo, hi))


def _per_input(what: str, given, names: list[str], default, valid) -> tuple:
    """``given`` (a dict by input name, a tuple in the inputs' order, or None) as a tuple over ``names``."""
    if given is None:
        return (default,) * len(names)
    if isinstance(given, tuple) and len(given) == len(names) and not isinstance(given, str):
        values = dict(zip(names, given, strict=True))
    elif isinstance(given, Mapping):
        values = dict(given)
    else:
        raise OptionError(f"Allocation {what} must map input names ({', '.join(names)}) to values, got {given!r}.")
    unknown = sorted(str(k) for k in values if k not in names)
    if unknown:
        raise OptionError(
            f"Allocation {what} name unknown inputs {', '.join(unknown)}; the inputs are {', '.join(names)}."
        )
    for name, value in values.items():
        if not valid(value):
            kind = {"weights": "a positive finite number", "preferred": "a finite number"}.get(what, "(lo, hi)")
            raise OptionError(f"Allocation {what} of '{name}' must be {kind}, got {value!r}.")
    return tuple(values.get(name, default) for name in names)


def check_allocation(problem, allocation, weights) -> Allocation | None:
    """The checked :class:`Allocation` of a solve of ``problem`` (None where the inputs are unique, ``m <= f``).

    ``allocation``: None or ``"minimum-norm"`` (with ``weights``, a dict by input name) or an
    :class:`Allocation`."""
    m, f, names = problem.n_inputs, problem.n_coordinates, problem.model.input_names
    if allocation is None and weights is None and getattr(problem.model, "allocation", None):
        allocation = Allocation(**problem.model.allocation)  # the model's own (MechanicalModel.with_allocation)
    if m <= f:
        if allocation is not None or weights is not None:
            raise OptionError(
                f"allocation= and weights= choose among the inputs of an overactuated model (m > f), but "
                f"'{problem.name}' has m = {m} inputs for f = {f} coordinates: its inputs are unique. Drop them."
            )
        return None
    if isinstance(allocation, Allocation):
        if weights is not None:
            raise OptionError("Give the weights inside the Allocation (Allocation(weights=...)), not as weights=.")
        return allocation.checked(names)
    if allocation is not None and not (isinstance(allocation, str) and allocation in ALLOCATIONS):
        raise OptionError(
            f"allocation must be 'minimum-norm' or a servocon.Allocation(weights=, bounds=, preferred=), "
            f"got {allocation!r}."
        )
    return Allocation(weights=weights).checked(names)


def minimum_norm(B: np.ndarray, tau: np.ndarray, allocation: Allocation) -> np.ndarray:
    """``u = p + S (B S)^+ (tau - B p)`` at every row (``S = W^-1/2``, ``p`` preferred): of all ``u`` with
    ``B u = tau`` the nearest ``p`` in the ``W`` norm."""
    _, _, w, p = allocation.arrays
    S = 1.0 / np.sqrt(w)
    rhs = tau - B @ p
    return p + S * (np.linalg.pinv(B * S) @ rhs[..., None])[..., 0]


def bounded(B, tau, allocation: Allocation, start, guess=None) -> tuple[np.ndarray, bool, np.ndarray | None]:
    """``(u, feasible, active)`` at one point: the ``u`` nearest ``preferred`` (weighted) with ``B u = tau`` and the
    bounds, and which inputs sit at a bound (-1 lower, +1 upper, 0 free).

    ``start`` is the unbounded :func:`minimum_norm` solution: where it keeps the bounds it is the answer.  Next,
    ``guess`` (the active set of the previous point along the motion) is tried: the solution with those inputs
    at their bounds is accepted where it satisfies the optimality (KKT) conditions of the problem, which for
    this convex problem prove it optimal (:func:`_with_active_set`).  Else :func:`scipy.optimize.lsq_linear`
    minimises ``|E (B u - tau)|^2 + |W^1/2 (u - p)|^2`` with the equation rows ``E`` weighted by
    :data:`EQUATION_WEIGHT` within the bounds, and its active set is solved again exactly the same way.
    ``feasible`` is False where the equations cannot be met within the bounds."""
    lo, hi, w, p = allocation.arrays
    if np.all(start >= lo) and np.all(start <= hi):
        return start, True, np.zeros(len(start), dtype=int)
    if guess is not None and guess.any():
        u = _with_active_set(B, tau, allocation, guess, optimal=True)
        if u is not None:
            return u, True, guess
    rows = np.linalg.norm(B, axis=1)
    E = EQUATION_WEIGHT / np.where(rows > 0, rows, 1.0)
    A = np.vstack([E[:, None] * B, np.diag(np.sqrt(w))])
    b = np.concatenate([E * tau, np.sqrt(w) * p])
    import scipy.optimize  # here: slow to import, and only a bounded allocation that is not exact needs it

    u = scipy.optimize.lsq_linear(A, b, bounds=(lo, hi), method="bvls", tol=1e-15).x
    span = np.where(np.isfinite(hi - lo), hi - lo, 1.0 + np.abs(u))
    active = np.where(u <= lo + ACTIVE_RTOL * span, -1, np.where(u >= hi - ACTIVE_RTOL * span, 1, 0))
    polished = _with_active_set(B, tau, allocation, active, optimal=False)
    u = u if polished is None else polished
    scale = np.linalg.norm(tau) + np.linalg.norm(B) * np.linalg.norm(u)
    feasible = bool(np.linalg.norm(B @ u - tau) <= FEASIBLE_RTOL * max(scale, np.finfo(float).tiny))
    return u, feasible, active if feasible else None


def _with_active_set(B, tau, allocation: Allocation, active: np.ndarray, optimal: bool) -> np.ndarray | None:
    """The ``u`` with the inputs of ``active`` at their bounds and the others the nearest ``preferred`` with
    ``B u = tau``; None where it breaks a bound or misses the equations, or (``optimal``) where a bound's
    multiplier has the wrong sign (then another active set is optimal)."""
    lo, hi, w, p = allocation.arrays
    free = active == 0
    u = np.where(active < 0, lo, np.where(active > 0, hi, 0.0))
    if not free.any():
        return None
    S = 1.0 / np.sqrt(w[free])
    rhs = tau - B[:, ~free] @ u[~free] - B[:, free] @ p[free]
    u[free] = p[free] + S * (np.linalg.pinv(B[:, free] * S) @ rhs)
    tolerance = ACTIVE_RTOL * (1.0 + np.abs(u))
    if np.any(u < lo - tolerance) or np.any(u > hi + tolerance):
        return None
    scale = np.linalg.norm(tau) + np.linalg.norm(B) * np.linalg.norm(u)
    if np.linalg.norm(B @ u - tau) > FEASIBLE_RTOL * max(scale, np.finfo(float).tiny):
        return None
    if optimal:
        # Stationarity W (u - p) = B^T lambda + mu, mu = 0 on the free inputs, mu >= 0 at a lower bound and
        # mu <= 0 at an upper one: lambda from the free inputs, then the signs of mu.
        gradient = w * (u - p)
        multipliers = np.linalg.lstsq(B[:, free].T, gradient[free], rcond=None)[0]
        mu = gradient - B.T @ multipliers
        slack = ACTIVE_RTOL * (1.0 + np.max(np.abs(gradient)))
        if np.any(np.abs(mu[free]) > slack) or np.any(mu[active < 0] < -slack) or np.any(mu[active > 0] > slack):
            return None
    return np.clip(u, lo, hi)


def at_bounds(u: np.ndarray, allocation: Allocation, names: list[str]) -> list[str]:
    """The inputs of ``u`` at one of their bounds, as ``name = value (lower/upper bound)``."""
    said = []
    for name, value, (lo, hi) in zip(names, u, allocation.bounds, strict=True):
        span = hi - lo if math.isfinite(hi - lo) else 1.0 + abs(value)
        if value <= lo + ACTIVE_RTOL * span:
            said.append(f"{name} = {value:.6g} (its lower bound)")
        elif value >= hi - ACTIVE_RTOL * span:
            said.append(f"{name} = {value:.6g} (its upper bound)")
    return said
