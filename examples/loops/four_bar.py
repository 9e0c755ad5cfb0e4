#!/usr/bin/env python
"""A four-bar linkage whose coupler has an elastic joint, driven at its rocker, with a tool-point output.

    python examples/loops/four_bar.py

The linkage moves in a vertical plane (gravity ``g`` along -y).  Ground pivots ``A = (0, 0)`` and
``E = (e, 0)``; the crank ``AB`` (length ``a``) turns freely about ``A``; the coupler ``B -> D`` is two rods
``BC`` and ``CD`` (lengths ``b1``, ``b2``) joined at ``C`` by the passive elastic joint: a torsion spring
(stiffness ``k``, rest angle ``phi0``) and a damper ``d`` between the two halves, a flexible coupler; the
rocker ``ED`` (length ``r``) is turned about ``E`` by the motor torque ``tau`` and carries a tool of mass ``mP``
at ``P = E + s (cos theta4, sin theta4)``.  Every link is a uniform rod of mass ``m1`` ... ``m4``.

Redundant coordinates: the absolute link angles ``q = (theta1, theta2, theta3, theta4)`` from the +x axis,
``n = 4``.  The loop closes at the pin ``D``, two constraints (``n_c = 2``)::

    pin_x:  a cos theta1 + b1 cos theta2 + b2 cos theta3 - e - r cos theta4 = 0
    pin_y:  a sin theta1 + b1 sin theta2 + b2 sin theta3     - r sin theta4 = 0

so the linkage has ``f = n - n_c = 2`` degrees of freedom (a five-bar: the coupler bends at ``C``).  Their
reactions ``lambda = (pin_x, pin_y)`` are the force [N] that the rocker's pin ``D`` exerts on the coupler
(``M q'' + k + C^T lambda = g + B tau`` with ``C = dc/dq``: ``-C^T lambda`` is the generalised force of that
pin force on the links on both sides of it).  One input, the motor torque ``tau`` (``m = 1``); one output,
the tool point's horizontal position ``x_tool = e + s cos theta4``, moved rest-to-rest from 0.313 m
(``theta4`` = 100 deg) to 0.229 m (110 deg) in 1 s.

Expected analysis, derived in the minimal coordinates ``(theta1, theta4)`` (the angles of the two links at the
ground; ``theta2``, ``theta3`` follow from the closure as the knee-up intersection of the circles about ``B`` and
``D``), where the input matrix is ``B = (0, 1)`` and the output Jacobian ``H = (0, -s sin theta4)``:

* ``p = 1``, orthogonal realization, index 3: ``Y = H M^-1 B = -s sin theta4 (M^-1)_44`` and ``(M^-1)_44 > 0``
  for every positive definite ``M``, so ``Y != 0`` wherever ``sin theta4 != 0`` (here ``theta4`` stays within
  100..110 deg).  In the redundant coordinates this is ``rank(H P M^-1 B) = 1`` with ``P`` the projector onto
  the accelerations that keep the loop closed.
* not flat; internal dynamics of dimension ``2 (f - m) = 2``: the output fixes ``theta4`` only; the crank
  ``theta1`` moves on.  With ``theta4`` held, the loop ``A-B-C-D`` is a four-bar (its ground ``AD``) whose one
  degree of freedom ``theta1`` swings under gravity, the spring and the damper at ``C``.  The zero dynamics is
  the first row of the minimal equations with ``theta4'' = 0``, ``M11 theta1'' + k1 = -dV/dtheta1 -
  d g1^2 theta1'``, with ``g1 = d(theta3 - theta2)/dtheta1`` at fixed ``theta4``; linearised at a rest it is
  ``M11 s^2 + d g1^2 s + K11 = 0``, ``K11 = d^2 V / dtheta1^2`` (gravity and spring).  ``M11 > 0``, and
  ``d g1^2 > 0``, so it is asymptotically stable exactly where ``K11 > 0``.
* With the values below (``phi0`` the joint angle at the nominal configuration theta1 = 90 deg, theta4 =
  100 deg), the start rest (crank at 90.79 deg, sagged by gravity) has ``M11 = 0.01484 kg m^2``, ``d g1^2 =
  0.2449 N m s``, ``K11 = 22.73 N m`` and the eigenvalues ``-8.25 +- 38.25j`` 1/s; at the end rest (crank at
  109.56 deg), ``-7.26 +- 36.56j``: **stable** internal dynamics, a damped swing of the crank at about 6 Hz.
  (``K11`` falls to 0 near ``theta4`` = 85 deg, where the spring-loaded loop buckles: keep the motion above.)

``tests/test_loops_examples.py`` derives the minimal-coordinate equations by hand (sympy from the geometry,
not this model) and checks the analysis and the motor torque against them.
"""

from __future__ import annotations

import math

import numpy as np
import sympy as sp

import servocon

# Lengths [m]: crank, coupler halves, ground AE, rocker, tool arm (E to the tool point).
GEOMETRY = {"a": 0.2, "b1": 0.25, "b2": 0.25, "e": 0.4, "r": 0.35, "s": 0.5}
# Masses [kg] of the rods and the tool; spring [N m/rad] and damper [N m s/rad] of the elastic joint at C; gravity.
PARAMETERS = {**GEOMETRY, "m1": 0.5, "m2": 0.4, "m3": 0.4, "m4": 0.6, "mP": 0.2, "k": 20.0, "d": 0.2, "g": 9.81}
# The nominal configuration's ground angles [rad]: the crank up, the rocker leaning 10 deg to the left.
NOMINAL_GROUND_ANGLES = (math.pi / 2, math.radians(100.0))
# The tool arm's angle at the start and the end of the move [rad], and the move's duration [s].
ARM_START, ARM_END, DURATION = math.radians(100.0), math.radians(110.0), 1.0
UNITS = {"theta1": "rad", "theta2": "rad", "theta3": "rad", "theta4": "rad", "tau": "N m", "x_tool": "m"}
UNITS |= {"pin_x": "N", "pin_y": "N", "k": "N m/rad", "d": "N m s/rad", "g": "m/s^2", "phi0": "rad"}
UNITS |= {name: "m" for name in GEOMETRY} | {name: "kg" for name in ("m1", "m2", "m3", "m4", "mP")}


def coupler_angles(theta1: float, theta4: float, values=PARAMETERS) -> tuple[float, float]:
    """``(theta2, theta3)`` that close the loop for the ground angles ``theta1``, ``theta4`` (knee up: ``C`` to
    the left of the line from ``B`` to ``D``)."""
    a, b1, b2, e, r = (values[name] for name in ("a", "b1", "b2", "e", "r"))
    B = a * np.array([math.cos(theta1), math.sin(theta1)])
    D = np.array([e, 0.0]) + r * np.array([math.cos(theta4), math.sin(theta4)])
    span = D - B
    length = math.hypot(*span)
    theta2 = math.atan2(span[1], span[0]) + math.acos((b1**2 + length**2 - b2**2) / (2 * b1 * length))
    C = B + b1 * np.array([math.cos(theta2), math.sin(theta2)])
    return theta2, math.atan2(D[1] - C[1], D[0] - C[0])


def nominal_configuration() -> list[float]:
    """The four link angles at the nominal ground angles."""
    theta1, theta4 = NOMINAL_GROUND_ANGLES
    return [theta1, *coupler_angles(theta1, theta4), theta4]


def build_model() -> servocon.MechanicalModel:
    """The linkage in the redundant link angles, with the loop closure as its two constraints."""
    q, v = servocon.make_symbols(["theta1", "theta2", "theta3", "theta4"])
    names = "a b1 b2 e r s m1 m2 m3 m4 mP k d g phi0"
    a, b1, b2, e, r, s, m1, m2, m3, m4, mP, k, d, grav, phi0 = sp.symbols(names, real=True)
    tau = sp.Symbol("tau", real=True)

    def unit(angle):
        return sp.Matrix([sp.cos(angle), sp.sin(angle)])

    th1, th2, th3, th4 = q
    ground_e = sp.Matrix([e, 0])
    pin_b = a * unit(th1)
    # Each body point is a fixed pivot plus steps along links: {link: length}.  Its speed^2 is
    # sum_ij L_i L_j theta_i' theta_j' cos(theta_i - theta_j), written so (sympy simplifies it quickly).
    bodies = [  # (mass, steps to the centre or point, the link it turns with and its inertia, or None)
        (m1, {0: a / 2}, (0, m1 * a**2 / 12)),
        (m2, {0: a, 1: b1 / 2}, (1, m2 * b1**2 / 12)),
        (m3, {0: a, 1: b1, 2: b2 / 2}, (2, m3 * b2**2 / 12)),
        (m4, {3: r / 2}, (3, m4 * r**2 / 12)),
        (mP, {3: s}, None),  # the tool, a point mass
    ]
    kinetic = sp.Integer(0)
    potential = k / 2 * (th3 - th2 - phi0) ** 2
    for mass, steps, turning in bodies:
        pairs = [(i, Li, j, Lj) for i, Li in steps.items() for j, Lj in steps.items()]
        speed2 = sum(Li * Lj * v[i] * v[j] * sp.cos(q[i] - q[j]) for i, Li, j, Lj in pairs)
        kinetic += mass * speed2 / 2
        if turning is not None:
            kinetic += turning[1] * v[turning[0]] ** 2 / 2
        potential += mass * grav * sum(L * sp.sin(q[i]) for i, L in steps.items())  # height above A and E
    dissipation = d / 2 * (v[2] - v[1]) ** 2
    closure = pin_b + b1 * unit(th2) + b2 * unit(th3) - ground_e - r * unit(th4)
    nominal = nominal_configuration()
    values = {**PARAMETERS, "phi0": nominal[2] - nominal[1]}  # the spring is relaxed at the nominal configuration
    return servocon.MechanicalModel.from_lagrangian(
        coordinates=q,
        velocities=v,
        inputs=[tau],
        kinetic_energy=kinetic,
        potential_energy=potential,
        dissipation=dissipation,
        input_forces=[0, 0, 0, tau],
        parameters=values,
        nominal_configuration=nominal,
        units=UNITS,
        constraints={"pin_x": closure[0], "pin_y": closure[1]},
        name="four_bar",
        description="four-bar linkage with an elastic joint in its coupler, driven at the rocker",
    )


def tool_x(theta4):
    """The tool point's horizontal position [m] at the rocker angle ``theta4``."""
    return PARAMETERS["e"] + PARAMETERS["s"] * math.cos(theta4)


def problem(t_end: float = 2.0) -> servocon.ServoConstraintProblem:
    """The tool moved rest-to-rest from ``theta4`` = 100 deg to 110 deg in 1 s, solved to ``t_end``."""
    model = build_model()
    theta4, e, s = model.coordinates[3], *sp.symbols("e s", real=True)
    motion = servocon.RestToRest([tool_x(ARM_START)], [tool_x(ARM_END)], duration=DURATION, smoothness=4)
    return servocon.ServoConstraintProblem(
        model, [e + s * sp.cos(theta4)], motion, output_names=["x_tool"], default_t_end=t_end
    )


def swinging(t_end: float = 20.0, period: float = 4.0) -> servocon.ServoConstraintProblem:
    """The tool swung between the two positions for ``t_end`` seconds: ``x_tool = x0 + (x1 - x0)
    sin^4(pi t / period)``, which starts at rest (its first three derivatives vanish at t = 0)."""
    start, end = tool_x(ARM_START), tool_x(ARM_END)
    motion = servocon.Expression([f"{start!r} + {end - start!r} * sin(pi * t / {period!r})**4"], t_end=t_end)
    return problem(t_end).with_trajectory(motion, default_t_end=t_end)


# What servocon's analysis must report (derived in the module docstring).
EXPECTED = {
    "n": 4,
    "n_c": 2,
    "f": 2,
    "m": 1,
    "p": 1,
    "realization": "orthogonal",
    "index": 3,
    "flat": False,
    "internal_dynamics_dim": 2,
    "internal_dynamics": "stable",
    "start_eigenvalues": (-8.25 + 38.25j, -8.25 - 38.25j),
}


if __name__ == "__main__":
    linkage = problem()
    print(linkage.analyze())
    result = linkage.solve(formulation="projection", method="bdf4")
    print(result)
