"""n-link planar serial arm whose last joint is passive and elastic: the paper's two-link arm (Sect. 4.1)
generalised to ``n`` links.

The arm moves in the horizontal plane (no gravity).  Its ``n`` links are
identical homogeneous rods of mass ``m`` and length ``l`` (centre at ``l/2``,
``J_C = m l^2 / 12`` about it, derived from ``m`` and ``l``).  Joint ``i``
joins link ``i - 1`` (the ground for ``i = 1``) to link ``i``.  Joints
``1 ... n-1`` are driven by the torques ``T1 ... T(n-1)``; joint ``n`` is
passive, with a torsion spring ``c`` and a damper ``d`` on its relative angle
``beta = theta_n - theta_(n-1)``.  So ``f = n`` and ``m = n - 1``.

Conventions: ``theta_i`` is the ABSOLUTE angle of link ``i`` from the ``x``
axis (counter-clockwise); ``T_i`` acts on link ``i`` and reacts on link
``i - 1``, counted positive in the sense of the relative angle
``theta_i - theta_(i-1)``.  Stretched out along ``x`` is ``theta = 0``.

Equations of motion, in closed form.  The centre of link ``i`` moves with
``sum_(k<i) l omega_k e_perp(theta_k) + (l/2) omega_i e_perp(theta_i)``,
``omega_k = theta_k'``, so ``T = 1/2 sum_ij a_ij cos(theta_i - theta_j) omega_i omega_j`` with

    a_ii = J_C + m (l/2)^2 + m l^2 (n - i)       = m l^2 (1/3 + n - i),
    a_ij = l (m l/2 + m l (n - j)), i < j,       = m l^2 (1/2 + n - j),   a_ji = a_ij,

(link ``j`` contributes ``m l (l/2)`` to the coupling of ``i < j`` through its
centre, each of the ``n - j`` links beyond it ``m l^2`` through its mass).
Lagrange's equations then give ``M(q) q'' + k(q, q') = g(q, q') + B u`` with

    M_ij = a_ij cos(theta_i - theta_j),
    k_i  = sum_j a_ij sin(theta_i - theta_j) theta_j'^2,
    g    = (c beta + d beta') (e_(n-1) - e_n),
    B    = [e_i - e_(i-1)]_(i = 1 ... n-1)    (e_0 = 0: T_1 reacts on the ground),

(``k``: ``d/dt dT/dtheta_i'`` holds ``-sum_j a_ij sin(theta_i - theta_j)
(theta_i' - theta_j') theta_j'`` and ``-dT/dtheta_i`` holds ``+sum_j a_ij
sin(theta_i - theta_j) theta_i' theta_j'``; they leave ``+a_ij sin(theta_i -
theta_j) theta_j'^2``).  For ``n = 2`` these are the paper's eq. (22).  The
last row of ``B`` is zero: no torque acts on the passive last link directly.

Construction.  The matrices are built directly with
:meth:`MechanicalModel.from_matrices`, NOT from the Lagrangian:
``from_lagrangian`` runs ``sp.simplify`` on every entry of ``M``, ``k``, ``g``
and ``B``, whose cost grows like ``n^4`` for this chain (out of reach from
about ``n = 10``).  The closed form
above is exact for a planar chain of rods and keeps the model small: ``n^2``
entries of ``M``, ``n (n - 1)`` terms of ``k``, each one product, with the
``n (n - 1)/2`` cosines and sines built once (no expand or simplify of large
sums).  ``build_model(40)`` takes 0.3-0.8 s.  The closed form is checked
symbolically against ``from_lagrangian`` for ``n = 3`` in the tests, and
against the kinetic energy of the link-by-link kinematics for ``n = 40``.
For spatial arms, or chains with general link geometry, a recursive
Newton-Euler formulation (or a library such as Pinocchio) is the tool; this
closed form is specific to planar chains of revolute joints.

Outputs.  ``theta_1 ... theta_(n-2)`` (named ``y_theta1 ...``) and, as the last
output, the linearised azimuth of a point P on the last link seen from joint
``n - 1``, as in eq. (23):

    gamma = (1 - kappa) theta_(n-1) + kappa theta_n,     kappa = s_P / (l + s_P),

with the parameter ``kappa`` (default 0: ``gamma = theta_(n-1)``, the outputs are
the angles of the actuated links, which fix the actuated joint angles).  For
``n = 2`` with ``m = 2``, ``l = 1``, ``c = 1``, ``kappa = 1/3`` (and the same ``d``)
the problem is the paper's arm (``servocon.load("arm")``).

Why orthogonal.  The columns of ``B`` span the directions of ``theta_1 ...
theta_(n-1)`` (``B = [B'; 0]``, ``B'`` unit upper bidiagonal), and ``H`` has
the null vector ``w = (0, ..., 0, -kappa, 1 - kappa)``.  So ``Y = H M^-1 B`` is
invertible exactly when the saddle-point matrix ``[M, B; H, 0]`` is, i.e. when
``e_n^T M w = (1 - kappa) (a_nn - rho a_(n-1,n) cos(beta)) != 0`` with
``rho = kappa / (1 - kappa)``, ``a_nn = m l^2/3``, ``a_(n-1,n) = m l^2/2``:

    det Y != 0   <=>   1/3 - (rho/2) cos(beta) != 0,

for every ``n`` (for ``n = 2`` this is the paper's eq. 25,
``2 (1 - kappa) - 3 kappa cos(beta)``).  For ``kappa < 2/5`` (``rho < 2/3``)
it holds in every configuration: ``p = m = n - 1``, orthogonal realization; for
``kappa = 1/2`` (P at the end point) only for ``|beta| < 48 deg``, as in the paper.

Why minimum phase.  Holding the outputs fixes joint ``n - 1`` in space and ties
``theta_(n-1) = (gamma - kappa theta_n)/(1 - kappa)``; the last row of the
equations of motion (no input in it) is then the internal dynamics, the passive
link about a pivot held still, linearised at rest

    (a_nn - rho a_(n-1,n)) x'' + (1 + rho) (d x' + c x) = 0,    x = delta theta_n,

independent of ``n`` and of the other links.  Internal dynamics of dimension 2;
its effective inertia is the factor of ``det Y`` above, positive for
``kappa < 2/5``: stable for ``d > 0``, marginal for ``d = 0``, non-minimum
phase (a real zero in the right half plane) for ``kappa > 2/5``.  Defaults
``kappa = 0``, ``c = 5``, ``d = 0.5``, ``m = 1``, ``l = 0.5``:
``(1/12) x'' + 0.5 x' + 5 x = 0``, eigenvalues ``-3 +- 7.14j`` (``-3 +- sqrt(51) j``);
``kappa = 1/3``: ``-18 +- 6j``.  The inputs need ``y~''``: index 3, not flat.

Default maneuver: rest-to-rest (eq. 26, smoothness 4) in 3 s, every output from
0 to 90 deg: the stretched arm turns by 90 deg about joint 1 while the passive
link lags behind and then settles (time constant 1/3 s) within the 5 s shown.
A staggered maneuver (output ``i`` to ``90 deg i/(n - 1)``, curling the arm
into an arc) is just as valid, but on it the consistency test of
:func:`servocon.analysis.structure.analyze` (Gauss-Newton on the level-2 derivative
array, started with zero higher derivatives) needs more and more iterations as
``n`` grows (4 at ``n = 20``, 16 at ``n = 30``) and does not converge at
``n = 40``; the rigid 90 deg turn analyses for every ``n = 2 ... 40``.

Cost: ``analyze()`` dominates the build and the compile, and grows with ``n``
(benchmarks/scaling.py measures both).  For ``n = 3, 4`` the analysis also
computes ``rank(Y)`` symbolically (``SYMBOLIC_RANK_MAX_DOF = 4``); beyond
``n = 3`` sympy's ``rank(simplify=True)`` of the trigonometric matrix does not
finish in useful time.
"""

from __future__ import annotations

import math

import sympy as sp

from servocon.exceptions import ModelError
from servocon.model.bounds import NONNEGATIVE, POSITIVE, Bound
from servocon.model.mechanical import MechanicalModel, make_symbols
from servocon.model.trajectory import RestToRest
from servocon.problem.definition import ServoConstraintProblem

DESCRIPTION = "n-link planar arm, last joint passive with spring-damper (closed-form chain dynamics)"
PARAMETERS = {"m": 1.0, "l": 0.5, "c": 5.0, "d": 0.5, "kappa": 0.0}
# Mass, length and the passive joint's spring positive, its damper >= 0; kappa = s_P / (l + s_P), s_P >= 0.
# SI units of the parameters (kappa is a ratio); the angles, torques and outputs are added per n.
PARAMETER_UNITS = {"m": "kg", "l": "m", "c": "N m/rad", "d": "N m s/rad", "kappa": "1"}
BOUNDS = {"m": POSITIVE, "l": POSITIVE, "c": POSITIVE, "d": NONNEGATIVE, "kappa": Bound(0.0, 1.0, high_inclusive=False)}
MIN_LINKS = 2
MAX_LINKS = 40
DURATION = 3.0
T_END = 5.0
# Every output (link angle, or gamma) moves from 0 to FINAL_ANGLE.
FINAL_ANGLE = math.pi / 2


def _check_structure(n) -> int:
    if int(n) != n or not MIN_LINKS <= n <= MAX_LINKS:
        raise ModelError(
            f"Model 'serial-arm': the arm needs n = {MIN_LINKS} ... {MAX_LINKS} links (n - 1 actuated joints and "
            f"the passive last one), got n = {n}."
        )
    return int(n)


def inertia_constants(n: int, m, length) -> list[list]:
    """The constants ``a_ij`` of ``M_ij = a_ij cos(theta_i - theta_j)`` (0-based indices, see the module docstring)."""
    a = [[None] * n for _ in range(n)]
    for i in range(n):
        beyond_i = n - 1 - i  # links beyond link i (0-based)
        a[i][i] = m * length**2 * (sp.Rational(1, 3) + beyond_i)
        for j in range(i + 1, n):
            a[i][j] = a[j][i] = m * length**2 * (sp.Rational(1, 2) + (n - 1 - j))
    return a


def units(n: int) -> dict[str, str]:
    """SI units of the ``n``-link arm: angles and the angle outputs in rad, torques in N m, the parameters."""
    table = dict(PARAMETER_UNITS)
    table.update({f"theta{i + 1}": "rad" for i in range(n)})
    table.update({f"T{i + 1}": "N m" for i in range(n - 1)})
    table.update({name: "rad" for name in output_names(n)})
    return table


def build_model(n: int) -> MechanicalModel:
    """The ``n``-link arm with a passive elastic last joint, from the closed-form matrices."""
    n = _check_structure(n)
    q, v = make_symbols([f"theta{i + 1}" for i in range(n)])
    m, length, c, d = sp.symbols("m l c d", real=True)
    a = inertia_constants(n, m, length)
    # cos and sin of every theta_i - theta_j (i < j) built once and unevaluated: sympy's automatic evaluation
    # of trigonometric functions (sign extraction, special values) is most of the cost at n = 40.
    cosine, sine = {}, {}
    for i in range(n):
        for j in range(i + 1, n):
            difference = q[i] - q[j]
            cosine[i, j] = sp.cos(difference, evaluate=False)
            sine[i, j] = sp.sin(difference, evaluate=False)
    M = sp.zeros(n, n)
    k = sp.zeros(n, 1)
    for i in range(n):
        M[i, i] = a[i][i]
        for j in range(i + 1, n):
            M[i, j] = M[j, i] = a[i][j] * cosine[i, j]  # one object: M is symmetric without simplify
    for i in range(n):
        # sin(theta_i - theta_j) = -sin(theta_j - theta_i) for j < i.
        terms = [-a[i][j] * sine[j, i] * v[j] ** 2 for j in range(i)]
        terms += [a[i][j] * sine[i, j] * v[j] ** 2 for j in range(i + 1, n)]
        k[i] = sp.Add(*terms)
    spring = c * (q[-1] - q[-2]) + d * (v[-1] - v[-2])
    g = sp.zeros(n, 1)
    g[n - 2], g[n - 1] = spring, -spring
    B = sp.zeros(n, n - 1)
    for i in range(n - 1):
        B[i, i] = 1
        if i > 0:
            B[i - 1, i] = -1
    return MechanicalModel.from_matrices(
        coordinates=q,
        velocities=v,
        inputs=[f"T{i + 1}" for i in range(n - 1)],
        mass_matrix=M,
        dynamic_forces=k,
        applied_forces=g,
        input_matrix=B,
        parameters=PARAMETERS,
        parameter_bounds=BOUNDS,
        units=units(n),
        name="serial-arm",
        description=DESCRIPTION,
    )


def outputs(model: MechanicalModel) -> list:
    """``theta_1 ... theta_(n-2)`` and ``gamma = (1 - kappa) theta_(n-1) + kappa theta_n`` (eq. 23)."""
    q = model.coordinates
    kappa = sp.Symbol("kappa", real=True)
    return [*q[:-2], (1 - kappa) * q[-2] + kappa * q[-1]]


def output_names(n: int) -> list[str]:
    return [f"y_theta{i + 1}" for i in range(n - 2)] + ["gamma"]


def build(n: int = 3) -> ServoConstraintProblem:
    """The servo-constraint problem of the ``n``-link arm (``n = 2 ... 40``, see the module docstring)."""
    model = build_model(n)  # checks n
    n = model.n_coordinates
    trajectory = RestToRest([0.0] * (n - 1), [FINAL_ANGLE] * (n - 1), duration=DURATION, smoothness=4)
    return ServoConstraintProblem(model, outputs(model), trajectory, output_names=output_names(n), default_t_end=T_END)
