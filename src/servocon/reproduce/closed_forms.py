"""Closed-form solutions of the flat case studies, derived here from Newton's laws of each body.

They share nothing with servocon's models (which are derived from Lagrangians by
:meth:`~servocon.model.mechanical.MechanicalModel.from_lagrangian`) or with its solvers, so they check both:

- **mass chains** (Sect. 4.3, eq. 32, and Sect. 5): the last mass follows ``s(t)``; each mass's equation of
  motion gives the position of the mass before it, and the first mass's gives ``F``;
- **crane** (Sect. 4.2): the load's equation of motion gives the rope's direction and tension from the load's
  acceleration; the rope's geometry gives ``l`` and ``theta``, the trolley's and the winch's equations ``F``
  and ``Mw`` (with servocon's sign convention: ``Mw`` positive when it hoists);
- **damped two-mass system** (non-flat): its internal dynamics ``d x1' + c x1 = m2 s'' + d s' + c (s - l0)``
  integrated by scipy's DOP853 at tight tolerances.

The derivations are symbolic (sympy) in the derivatives of the prescribed motion; they are turned into numpy
functions once and evaluated on a result's time grid.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import cache

import numpy as np
import sympy as sp

# DOP853 tolerances of the damped reference: far below the O(dt) error of the schemes it is compared with.
REFERENCE_RTOL = 1e-12
REFERENCE_ATOL = 1e-12

_t = sp.Symbol("t", real=True)


@dataclass(frozen=True)
class ClosedForm:
    """``q(t)``, ``v(t)`` and ``u(t)`` of a closed-form solution, one row per time point."""

    label: str
    q: np.ndarray
    v: np.ndarray
    u: np.ndarray


def _jet_symbols(name: str, order: int) -> list[sp.Symbol]:
    return [sp.Symbol(f"{name}_{j}", real=True) for j in range(order + 1)]


def _to_jet(expressions, functions: dict[str, sp.Function], order: int):
    """The expressions with each ``f(t)`` and its derivatives replaced by symbols ``f_0 ... f_order``."""
    # Highest derivatives first: replacing f(t) first would break the derivatives that contain it.
    replacements = []
    for name, f in functions.items():
        for j, symbol in reversed(list(enumerate(_jet_symbols(name, order)))):
            replacements.append((f.diff(_t, j) if j else f, symbol))
    return [sp.sympify(e).subs(replacements) for e in expressions]


@cache
def chain_expressions(n: int) -> tuple[list[sp.Expr], list[sp.Expr], sp.Expr, int]:
    """``(x, v, F, order)``: the flat solution of the undamped ``n``-mass chain in ``s_0 ... s_order``.

    Mass ``i`` (``m_i``) is joined to mass ``i + 1`` by a spring ``c_i`` of rest length ``l0``; ``F`` acts on mass
    1 and the output is ``x_n = s``.  Mass ``i > 1``: ``m_i x_i'' = c_i (x_(i+1) - x_i - l0) - c_(i-1) (x_i -
    x_(i-1) - l0)`` (the first term absent for ``i = n``) gives ``x_(i-1)``; mass 1 gives ``F``.  The parameters
    are the symbols ``m1 ... mn``, ``c1 ... c(n-1)`` and ``l0``.
    """
    s = sp.Function("s", real=True)(_t)
    m = sp.symbols(f"m1:{n + 1}", real=True)
    c = sp.symbols(f"c1:{n}", real=True)
    l0 = sp.Symbol("l0", real=True)
    x = [None] * n
    x[n - 1] = s
    for i in range(n - 1, 0, -1):  # 0-based index of the mass whose equation is used
        right = c[i] * (x[i + 1] - x[i] - l0) if i < n - 1 else 0
        # m_i x_i'' = right - c_(i-1) (x_i - x_(i-1) - l0)  =>  x_(i-1)
        x[i - 1] = x[i] - l0 + (m[i] * x[i].diff(_t, 2) - right) / c[i - 1]
    F = m[0] * x[0].diff(_t, 2) - c[0] * (x[1] - x[0] - l0)
    order = 2 * n
    v = [xi.diff(_t) for xi in x]
    positions, velocities, (force,) = (_to_jet(e, {"s": s}, order) for e in (x, v, [F]))
    return positions, velocities, force, order


def eq_32_as_printed() -> tuple[sp.Expr, sp.Expr, sp.Expr]:
    """Eq. (32) as the paper prints it (spring called ``k`` there, ``c`` here): ``x1``, ``x1'`` and ``F``."""
    m1, m2, c, l0 = sp.symbols("m1 m2 c1 l0", real=True)
    s0, s1, s2, s3, s4 = _jet_symbols("s", 4)
    return m2 / c * s2 + s0 - l0, m2 / c * s3 + s1, m1 * m2 / c * s4 + (m1 + m2) * s2


def eq_32_agrees_with_derivation() -> bool:
    """The printed eq. (32) equals the derivation from Newton's laws (their differences simplify to zero)."""
    x, v, F, _ = chain_expressions(2)
    return all(sp.simplify(a - b) == 0 for a, b in zip(eq_32_as_printed(), (x[0], v[0], F), strict=True))


def _chain_parameters(parameters: dict[str, float], n: int) -> dict[str, float]:
    """servocon's parameter names of the chain in those of :func:`chain_expressions` (the two-mass system
    calls its spring ``c``)."""
    if n == 2 and "c" in parameters:
        parameters = dict(parameters, c1=parameters["c"])
    return {k: float(parameters[k]) for k in [*(f"m{i + 1}" for i in range(n)), *(f"c{i + 1}" for i in range(n - 1))]}


@cache
def _chain_function(n: int):
    x, v, F, order = chain_expressions(n)
    names = [*(f"m{i + 1}" for i in range(n)), *(f"c{i + 1}" for i in range(n - 1)), "l0"]
    arguments = [_jet_symbols("s", order), sp.symbols(names, real=True)]
    return sp.lambdify(arguments, [*x, *v, F], modules="numpy"), names, order


def chain_flat(problem, t: np.ndarray) -> ClosedForm:
    """The flat solution of an undamped chain problem (``two-mass``, ``three-mass``) on the times ``t``."""
    n = problem.n_coordinates
    function, names, order = _chain_function(n)
    values = dict(_chain_parameters(problem.parameters, n), l0=float(problem.parameters["l0"]))
    jet = problem.trajectory.derivatives(np.asarray(t, dtype=float), order)[:, :, 0]
    evaluated = function(list(jet), [values[k] for k in names])
    columns = [np.broadcast_to(np.asarray(c, dtype=float), t.shape) for c in evaluated]
    label = "eq. (32), derived from Newton's laws" if n == 2 else f"flat solution of the {n}-mass chain (r = {2 * n})"
    return ClosedForm(label, np.column_stack(columns[:n]), np.column_stack(columns[n : 2 * n]), columns[-1][:, None])


@cache
def _crane_function():
    x, z = sp.Function("x", real=True)(_t), sp.Function("z", real=True)(_t)
    mT, mL, JW, rW, g, ds, dl = sp.symbols("mT mL JW rW g ds dl", real=True)
    # The load: mL (x'', z'') = mL (0, g) - T (sin theta, cos theta), z downward from the trolley.
    ax, az = x.diff(_t, 2), z.diff(_t, 2)
    tension = mL * sp.sqrt(ax**2 + (g - az) ** 2)
    theta = sp.atan2(-ax, g - az)
    # The rope from the trolley to the load: (x, z) = (xT + l sin theta, l cos theta).
    l = z * sp.sqrt(ax**2 + (g - az) ** 2) / (g - az)
    xT = x + z * ax / (g - az)
    # The trolley: mT xT'' = F - ds xT' + T sin theta, and T sin theta = -mL x''.
    F = mT * xT.diff(_t, 2) + ds * xT.diff(_t) + mL * ax
    # The winch (inertia JW, radius rW, rope paid out by l'): (JW / rW^2) l'' = T - Mw / rW - dl l'.
    Mw = rW * (tension - JW / rW**2 * l.diff(_t, 2) - dl * l.diff(_t))
    q = [xT, l, theta]
    expressions = [*q, *(e.diff(_t) for e in q), F, Mw]
    jet = _to_jet(expressions, {"x": x, "z": z}, 4)
    arguments = [_jet_symbols("x", 4), _jet_symbols("z", 4), [mT, mL, JW, rW, g, ds, dl]]
    return sp.lambdify(arguments, jet, modules="numpy")


def crane_flat(problem, t: np.ndarray) -> ClosedForm:
    """The flat solution of the crane (damped or not) on the times ``t``."""
    p = problem.parameters
    jet = problem.trajectory.derivatives(np.asarray(t, dtype=float), 4)
    values = [float(p[k]) for k in ("mT", "mL", "JW", "rW", "g", "ds", "dl")]
    columns = [
        np.broadcast_to(np.asarray(c, dtype=float), t.shape)
        for c in _crane_function()(list(jet[:, :, 0]), list(jet[:, :, 1]), values)
    ]
    return ClosedForm(
        "load, trolley and winch from Newton's laws", np.column_stack(columns[:3]), np.column_stack(columns[3:6]),
        np.column_stack(columns[6:]),
    )  # fmt: skip


def two_mass_damped(problem, t: np.ndarray) -> ClosedForm:
    """The damped two-mass system from its internal dynamics, integrated by DOP853 from rest.

    Mass 2 (``x2 = s``): ``m2 s'' = -c (s - x1 - l0) - d (s' - x1')``, a first-order equation for ``x1``; mass 1
    then gives ``F = m1 x1'' - c (s - x1 - l0) - d (s' - x1')``.
    """
    from scipy.integrate import solve_ivp

    p = problem.parameters
    m1, m2, c, d, l0 = (float(p[k]) for k in ("m1", "m2", "c", "d", "l0"))
    trajectory = problem.trajectory

    def x1_dot(time, x1):
        s0, s1, s2 = trajectory.derivatives(np.atleast_1d(time), 2)[:, 0, 0]
        return (m2 * s2 + d * s1 + c * (s0 - l0) - c * x1) / d

    t = np.asarray(t, dtype=float)
    s = trajectory.derivatives(t, 3)[:, :, 0]
    # At rest at the start: the spring relaxed.  Integrated in two pieces, the end of the maneuver being a
    # kink of the right-hand side's derivatives, which would cost a high-order method its order there.
    x1 = np.empty_like(t)
    state = s[0, 0] - l0
    pieces = (t <= trajectory.t_end, t > trajectory.t_end)
    spans = ((t[0], min(trajectory.t_end, t[-1])), (trajectory.t_end, t[-1]))
    for inside, span in zip(pieces, spans, strict=True):
        if not inside.any():
            continue
        ode = solve_ivp(x1_dot, span, [state], method="DOP853", t_eval=t[inside], rtol=REFERENCE_RTOL,
                        atol=REFERENCE_ATOL, dense_output=True)  # fmt: skip
        x1[inside] = ode.y[0]
        state = float(ode.sol(span[1])[0])
    v1 = (m2 * s[2] + d * s[1] + c * (s[0] - l0) - c * x1) / d
    a1 = (m2 * s[3] + d * s[2] + c * s[1] - c * v1) / d
    F = m1 * a1 - c * (s[0] - x1 - l0) - d * (s[1] - v1)
    return ClosedForm(
        "internal dynamics by scipy DOP853 (rtol 1e-12)", np.column_stack([x1, s[0]]), np.column_stack([v1, s[1]]),
        F[:, None],
    )  # fmt: skip


def reference_for(run) -> ClosedForm | None:
    """The closed form of a case run (:class:`~servocon.reproduce.cases.CaseRun`), or None (the arm)."""
    problem, t = run.problem, run.result.t
    if run.case.model == "crane2d":
        return crane_flat(problem, t)
    if run.case.model in ("two-mass", "three-mass"):
        dampers = [value for name, value in problem.parameters.items() if re.fullmatch(r"d\d*", name)]
        if not any(dampers):
            return chain_flat(problem, t)
        if run.case.model == "two-mass":
            return two_mass_damped(problem, t)
    return None
