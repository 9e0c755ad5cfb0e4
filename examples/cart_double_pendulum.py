"""A double pendulum on a cart, built with sympy.physics.mechanics, analyzed and solved by servocon.

A cart (mass ``mc``) moves along ``x`` pushed by the force ``F``; from it hangs a double pendulum of point
masses ``m1``, ``m2`` on massless rods ``l1``, ``l2`` (absolute angles ``phi1``, ``phi2`` from the downward
vertical), with viscous dampers ``d1`` at the pivot on the cart and ``d2`` at the elbow.  One input, one output:
the cart position, which moves 1 m rest-to-rest in 2 s.  ``Y = H M^-1 B = (M^-1)_xx > 0``, so the constraint is
realized orthogonally (index 3) and the pendulum's swing is the internal dynamics, stable with the dampers.

The model is written with ``LagrangesMethod`` (or ``KanesMethod``: ``python examples/cart_double_pendulum.py
kane``) in dynamicsymbols and handed to :meth:`servocon.MechanicalModel.from_mechanics`.
"""

import sys

import sympy as sp
from sympy.physics import mechanics as me

import servocon

PARAMETERS = {"mc": 2.0, "m1": 1.0, "m2": 0.5, "l1": 0.6, "l2": 0.4, "g": 9.81, "d1": 0.05, "d2": 0.05}
UNITS = {"x": "m", "phi1": "rad", "phi2": "rad", "F": "N", "mc": "kg", "m1": "kg", "m2": "kg", "l1": "m"}
UNITS.update(l2="m", g="m/s^2", d1="N m s/rad", d2="N m s/rad", y_x="m")


def _geometry():
    """The frames, points and particles of the cart and the two bobs (with their velocities)."""
    x, phi1, phi2 = me.dynamicsymbols("x phi1 phi2")
    mc, m1, m2, l1, l2, g = sp.symbols("mc m1 m2 l1 l2 g", positive=True)
    ground = me.ReferenceFrame("N")
    origin = me.Point("O")
    origin.set_vel(ground, 0)
    cart = origin.locatenew("C", x * ground.x)
    cart.set_vel(ground, x.diff() * ground.x)
    rod1 = ground.orientnew("A", "Axis", [phi1, ground.z])
    rod2 = ground.orientnew("B", "Axis", [phi2, ground.z])
    bob1 = cart.locatenew("P1", -l1 * rod1.y)  # -y is down: phi = 0 hangs
    bob1.v2pt_theory(cart, ground, rod1)
    bob2 = bob1.locatenew("P2", -l2 * rod2.y)
    bob2.v2pt_theory(bob1, ground, rod2)
    particles = [me.Particle("cart", cart, mc), me.Particle("bob1", bob1, m1), me.Particle("bob2", bob2, m2)]
    heights = {"cart": 0, "bob1": -l1 * sp.cos(phi1), "bob2": -l1 * sp.cos(phi1) - l2 * sp.cos(phi2)}
    for particle in particles:
        particle.potential_energy = particle.mass * g * heights[particle.name]
    return (x, phi1, phi2), ground, (rod1, rod2), (cart, bob1, bob2), particles


def _loads(ground, rods, cart, force):
    """The force on the cart and the damper torques: ``-d1 phi1'`` on rod 1 (reacting on the cart, which does
    not turn), ``-d2 (phi2' - phi1')`` on rod 2 and its reaction on rod 1."""
    d1, d2 = sp.symbols("d1 d2", nonnegative=True)
    rod1, rod2 = rods
    w1, w2 = rod1.ang_vel_in(ground).dot(ground.z), rod2.ang_vel_in(ground).dot(ground.z)
    elbow = -d2 * (w2 - w1)
    return [(cart, force * ground.x), (rod1, (-d1 * w1 - elbow) * ground.z), (rod2, elbow * ground.z)]


def lagranges_method():
    """The equations of motion by Lagrange's method (formed); and the input."""
    coordinates, ground, rods, points, particles = _geometry()
    force = me.dynamicsymbols("F")
    lagrangian = me.Lagrangian(ground, *particles)
    method = me.LagrangesMethod(
        lagrangian, list(coordinates), forcelist=_loads(ground, rods, points[0], force), frame=ground
    )
    method.form_lagranges_equations()
    return method, force


def kanes_method():
    """The same equations by Kane's method, with the speeds ``u = q'`` (formed); and the input."""
    coordinates, ground, rods, points, particles = _geometry()
    force = me.dynamicsymbols("F")
    speeds = me.dynamicsymbols("u_x u_phi1 u_phi2")
    kinematics = [q.diff() - u for q, u in zip(coordinates, speeds, strict=True)]
    method = me.KanesMethod(ground, q_ind=list(coordinates), u_ind=speeds, kd_eqs=kinematics)
    gravity = [(p.point, -p.mass * sp.Symbol("g", positive=True) * ground.y) for p in particles]
    method.kanes_equations(particles, _loads(ground, rods, points[0], force) + gravity)
    return method, force


def build_problem(kind: str = "lagrange") -> servocon.ServoConstraintProblem:
    """The servo-constraint problem: the cart moves 1 m rest-to-rest in 2 s."""
    method, force = lagranges_method() if kind == "lagrange" else kanes_method()
    model = servocon.MechanicalModel.from_mechanics(
        method, inputs=[force], parameters=PARAMETERS, name=f"cart-double-pendulum ({kind})", units=UNITS
    )
    x = me.dynamicsymbols("x")
    trajectory = servocon.RestToRest([0.0], [1.0], duration=2.0, smoothness=4)
    return servocon.ServoConstraintProblem(model, servocon.plain_symbols([x]), trajectory, output_names=["y_x"])


def main(kind: str = "lagrange") -> None:
    problem = build_problem(kind)
    print(problem.analyze())
    print(problem.solve(method="bdf3", dt=1e-3))


if __name__ == "__main__":
    main(*sys.argv[1:])
