"""n-link planar arm with elastic joints: Spong's reduced model (the paper's Sect. 3.4, refs. [16, 29]).

The arm moves in a vertical plane, gravity ``g`` along ``-y``.  Each joint is
driven by a motor through a gear whose output shaft is joined to the next link
by a torsion spring ``k`` (and a viscous damper ``d``, 0 by default).  The
links are uniform rods of mass ``m`` and length ``l`` (centre at ``l/2``,
inertia ``m l^2 / 12`` about it); every rotor has the inertia ``Jm``
reflected to the link side of its gear.

Spong's simplifying assumption (M. W. Spong, "Modeling and control of elastic
joint robots", ASME J. Dyn. Syst. Meas. Control 109 (1987) 310-319; A. De Luca,
"Trajectory control of flexible manipulators", 1998, the paper's ref. [29]):
the kinetic energy of a rotor is that of its own spin only; the coupling of
the rotor to the motion of the link that carries it is neglected.  Then

    T = T_links(theta, theta') + Jm/2 sum phi_i'^2,
    V = V_gravity(theta) + k/2 sum (phi_i - theta_i)^2,
    D = d/2 sum (phi_i' - theta_i')^2,
    Q = [0 ... 0, tau_1 ... tau_n],

so the mass matrix is block diagonal, ``M = diag(D_links(theta), Jm I)``, and

    D_links(theta) theta'' + c(theta, theta') + G(theta) = k (phi - theta) + d (phi' - theta'),
    Jm phi'' + k (phi - theta) + d (phi' - theta') = tau.

Conventions (all angles counter-clockwise positive):

* ``theta1`` is the angle of link 1 from the horizontal ``x`` axis;
  ``theta_i`` (``i > 1``) is the *relative* joint angle of link ``i`` to link
  ``i - 1``, so the absolute angle of link ``i`` is ``theta1 + ... + theta_i``.
  Hanging straight down is ``theta = (-pi/2, 0, ..., 0)``, stretched out
  horizontally ``theta = 0``.
* ``phi_i`` is the angle of the gear output of motor ``i`` on the link side,
  measured like ``theta_i`` (from the ``x`` axis for ``i = 1``, from link
  ``i - 1`` otherwise), so the spring of joint ``i`` is deflected by
  ``phi_i - theta_i``; the motor of joint ``i`` sits on link ``i - 1``.
* ``tau_i`` is the torque of motor ``i`` on its rotor, counted like ``phi_i``;
  its reaction acts on the link that carries the stator, which with this
  choice of coordinates does no virtual work (Q has no link component).
  At rest ``tau_i = k (phi_i - theta_i)`` is the torque that holds links
  ``i ... n`` against gravity about joint ``i`` (positive when they point to ``+x``).

Outputs: ``endpoint=0`` (default) the joint angles ``theta1 ... thetan``
(named ``y_theta1 ...``); ``endpoint=1`` the end point ``(x, y)`` of the last
link, for ``n = 2`` only.

Why tangential and flat with ``r = 4``: the inputs act on the motor
coordinates only, ``B = [0; I]``, and the outputs depend on the link
coordinates only, ``H = [H_theta, 0]``, so with the block-diagonal mass matrix
``Y = H M^-1 B = 0``: every servo-constraint is realized tangentially
(``p = 0``, and ``m = n = (f + p)/2`` with ``f = 2n`` is the limiting case of
Sect. 3.3).  Given ``theta(t)`` (from ``y~`` directly, or by inverse kinematics
away from the stretched and folded configurations for the end point), the
link equations give the motor angles algebraically,
``phi = theta + (D_links theta'' + c + G - d (phi' - theta'))/k``, which for
``d = 0`` involves ``y~`` up to the 2nd derivative; ``phi''`` and hence
``tau = Jm phi'' + k (phi - theta)`` involve ``y~`` up to the 4th.  All of
``q, q', u`` are fixed by ``y~ ... y~^(4)``: flat of order ``r = 4``, index 5,
no internal dynamics.  With ``d > 0`` the link equations are a first-order ODE
for the spring deflections ``phi - theta``: ``n`` internal states remain
(zero-dynamics eigenvalues ``-k/d``, stable), the problem is not flat, and
``tau`` needs only ``y~'''`` (index 4).
"""

from __future__ import annotations

import math

import sympy as sp

from servocon.exceptions import ModelError
from servocon.model.bounds import NONNEGATIVE, POSITIVE
from servocon.model.mechanical import MechanicalModel, make_symbols
from servocon.model.trajectory import RestToRest
from servocon.problem.definition import ServoConstraintProblem

DESCRIPTION = "n-link planar arm, elastic joints driven through motor inertias (Spong's reduced model)"
PARAMETERS = {"m": 1.0, "l": 0.5, "Jm": 0.05, "k": 100.0, "d": 0.0, "g": 9.81}
# Link mass and length, rotor inertia and joint stiffness positive (k = 0 cuts the motors off the links).
BOUNDS = {"m": POSITIVE, "l": POSITIVE, "Jm": POSITIVE, "k": POSITIVE, "d": NONNEGATIVE, "g": NONNEGATIVE}
# SI units of the parameters; the angles, torques and outputs are added per n (see units).
PARAMETER_UNITS = {"m": "kg", "l": "m", "Jm": "kg m^2", "k": "N m/rad", "d": "N m s/rad", "g": "m/s^2"}
# Maneuver duration tau and the time shown afterwards.
DURATION = 3.0
T_END = 4.5
# Joint-angle maneuver: from hanging straight down to link 1 horizontal with every further link raised by
# 30 deg against the one before.  Every joint moves: with an output that stays at 0 throughout (e.g. ending
# stretched out horizontally), the Gauss-Newton consistency test of servocon.analysis.structure stagnates just above
# its tolerance for stiff joints (k >= 500 N m/rad for n = 3, k >= 1000 for n = 2) and reports a false
# RealizationError.
HANGING = -math.pi / 2
RAISED = math.pi / 6
# End-point maneuver (n = 2, metres, for the default l = 0.5 m): along a straight line from
# (0, -sqrt(3) l), below the shoulder with the elbow bent by 60 deg, to (sqrt(3) l, 0) at shoulder
# height, elbow bent by 60 deg again; on the way the elbow bends up to 104 deg, far from the
# stretched (0 deg) and folded (180 deg) kinematic singularities.
ENDPOINT_START = (0.0, -math.sqrt(3.0) * PARAMETERS["l"])
ENDPOINT_END = (math.sqrt(3.0) * PARAMETERS["l"], 0.0)
# theta at ENDPOINT_START on the elbow branch theta2 > 0: link 1 at -120 deg, link 2 at -60 deg.
ENDPOINT_NOMINAL_THETA = (-2.0 * math.pi / 3.0, math.pi / 3.0)


def units(n: int) -> dict[str, str]:
    """SI units of the ``n``-link arm: angles (and the joint-angle outputs) in rad, torques in N m, the end
    point x, y in m, and the parameters."""
    table = dict(PARAMETER_UNITS)
    for i in range(1, n + 1):
        table.update({f"theta{i}": "rad", f"phi{i}": "rad", f"tau{i}": "N m", f"y_theta{i}": "rad"})
    table.update(x="m", y="m")
    return table


def _check_structure(n: int, endpoint: int) -> None:
    if int(n) != n or n < 1:
        raise ModelError(f"Model 'flexible-joint': the arm needs n >= 1 links, got n = {n}.")
    if endpoint not in (0, 1):
        raise ModelError(
            f"Model 'flexible-joint': endpoint must be 0 (outputs: the joint angles) or 1 (output: the end point "
            f"x, y), got endpoint = {endpoint}."
        )
    if endpoint == 1 and n != 2:
        raise ModelError(
            f"Model 'flexible-joint': the end-point output (endpoint=1) has 2 components and needs exactly n = 2 "
            f"links (m = n outputs for n inputs), got n = {n}. Use n=2, or endpoint=0 (the joint angles)."
        )


def _link_geometry(theta, length):
    """Centres and end point of the links (joint angles ``theta``)."""
    joint = sp.Matrix([0, 0])
    centres = []
    for a in (sum(theta[: i + 1]) for i in range(len(theta))):
        direction = sp.Matrix([sp.cos(a), sp.sin(a)])
        centres.append(joint + length / 2 * direction)
        joint = joint + length * direction
    return centres, joint


def _link_kinetic_energy(theta, rates, m, length):
    """Kinetic energy of the uniform links, written with cos(alpha_j - alpha_k) (no sin^2 + cos^2 left to simplify).

    The centre of link ``i`` moves with ``sum_{j <= i} c_j omega_j e_perp(alpha_j)``, ``c_j = l`` for ``j < i``
    and ``l/2`` for ``j = i``, ``omega_j = theta1' + ... + theta_j'`` the absolute angular rates.
    """
    n = len(theta)
    omega = [sum(rates[: i + 1]) for i in range(n)]
    T = 0
    for i in range(n):
        c = [length] * i + [length / 2]
        speed2 = 0
        for j in range(i + 1):
            for k in range(i + 1):
                # alpha_j - alpha_k = theta_(k+1) + ... + theta_j for j > k.
                relative = sum(theta[min(j, k) + 1 : max(j, k) + 1])
                speed2 += c[j] * c[k] * omega[j] * omega[k] * sp.cos(relative)
        T += m * speed2 / 2 + (m * length**2 / 12) * omega[i] ** 2 / 2
    return T


def build_model(n: int, nominal_theta=None) -> MechanicalModel:
    """Spong's reduced model of the ``n``-link arm (see the module docstring)."""
    names = [f"theta{i + 1}" for i in range(n)] + [f"phi{i + 1}" for i in range(n)]
    q, v = make_symbols(names)
    theta, phi = q[:n], q[n:]
    w, phi_dot = v[:n], v[n:]
    m, length, Jm, k, d, grav = sp.symbols("m l Jm k d g", real=True)
    centres, _ = _link_geometry(theta, length)
    T = _link_kinetic_energy(theta, w, m, length) + Jm * sum(p**2 for p in phi_dot) / 2
    V = k * sum((p - t) ** 2 for p, t in zip(phi, theta, strict=True)) / 2
    D = d * sum((p - t) ** 2 for p, t in zip(phi_dot, w, strict=True)) / 2
    V += m * grav * sum(centre[1] for centre in centres)
    tau = sp.symbols([f"tau{i + 1}" for i in range(n)], real=True)
    theta0 = [HANGING] + [0.0] * (n - 1) if nominal_theta is None else list(nominal_theta)
    return MechanicalModel.from_lagrangian(
        coordinates=q,
        velocities=v,
        inputs=tau,
        kinetic_energy=T,
        potential_energy=V,
        dissipation=D,
        input_forces=[0] * n + list(tau),
        parameters=PARAMETERS,
        parameter_bounds=BOUNDS,
        units=units(n),
        # Motors aligned with their links (springs relaxed).
        nominal_configuration=theta0 + theta0,
        name="flexible-joint",
        description=DESCRIPTION,
    )


def joint_angles(model: MechanicalModel):
    n = model.n_inputs
    return list(model.coordinates[:n])


def end_point(model: MechanicalModel):
    n = model.n_inputs
    length = sp.Symbol("l", real=True)
    _, tip = _link_geometry(list(model.coordinates[:n]), length)
    return [tip[0], tip[1]]


def build(n: int = 2, endpoint: int = 0) -> ServoConstraintProblem:
    """The servo-constraint problem of the ``n``-link elastic-joint arm.

    ``endpoint=0``: the joint angles move rest-to-rest from hanging straight
    down, ``(-pi/2, 0, ..., 0)``, to link 1 horizontal with every further link
    raised by 30 deg, ``(0, pi/6, ..., pi/6)``, in 3 s.  ``endpoint=1``
    (``n = 2``): the end point moves along a straight line from below the
    shoulder to shoulder height (see ``ENDPOINT_START``, ``ENDPOINT_END``;
    metres, for the default ``l``).  Both with the polynomial (26),
    smoothness 4 = r.
    """
    _check_structure(n, endpoint)
    n = int(n)
    if endpoint == 0:
        model = build_model(n)
        trajectory = RestToRest(
            [HANGING] + [0.0] * (n - 1), [0.0] + [RAISED] * (n - 1), duration=DURATION, smoothness=4
        )
        names = [f"y_theta{i + 1}" for i in range(n)]
        return ServoConstraintProblem(model, joint_angles(model), trajectory, output_names=names, default_t_end=T_END)
    # Hanging straight down is a kinematic singularity of the end point (H of rank 1): start bent.
    model = build_model(n, nominal_theta=ENDPOINT_NOMINAL_THETA)
    trajectory = RestToRest(ENDPOINT_START, ENDPOINT_END, duration=DURATION, smoothness=4)
    return ServoConstraintProblem(model, end_point(model), trajectory, output_names=["x", "y"], default_t_end=T_END)
