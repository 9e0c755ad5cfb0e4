"""The paper's two-link arm (Sect. 4.1, ``servocon.load("arm")``) with both links as free planar bodies.

Each link is a rigid body in the plane with the position of its mass centre and its absolute angle:
``q = (x1, y1, phi1, x2, y2, phi2)``.  Four joint constraints tie them together: the fixed joint O at the
origin holds the point of link 1 at the distance ``s1`` behind its centre, and the passive joint A holds the
end of link 1 on the point of link 2 at ``s2`` behind its centre::

    O:  x1 - s1 cos(phi1) = 0,                          y1 - s1 sin(phi1) = 0,
    A:  x1 + (l1 - s1) cos(phi1) - x2 + s2 cos(phi2) = 0,  y1 + (l1 - s1) sin(phi1) - y2 + s2 sin(phi2) = 0.

The model has n = 6 coordinates, n_c = 4 constraints and f = 2 degrees of freedom, the torque ``T`` on link 1,
the torsion spring ``c`` and damper ``d`` on ``phi2 - phi1``, and the output
``gamma = (1 - kappa) phi1 + kappa phi2`` of the minimal-coordinate arm (``theta1 = phi1``,
``theta2 = phi2``).  The reactions are the joint forces in N (``Ox``, ``Oy`` at O, ``Ax``, ``Ay`` at A; each
the negative of the force its constraint exerts along the gradient, as ``M q'' + C^T lambda = g + B u``).

Run it: ``python examples/loops/free_body_arm.py``.
"""

import math

import sympy as sp

import servocon
from servocon import MechanicalModel, RestToRest, ServoConstraintProblem
from servocon.models import arm

UNITS = {"x1": "m", "y1": "m", "phi1": "rad", "x2": "m", "y2": "m", "phi2": "rad", "T": "N m", "gamma": "rad"}
UNITS |= {name: "N" for name in ("Ox", "Oy", "Ax", "Ay")} | {f"c_{name}": "m" for name in ("Ox", "Oy", "Ax", "Ay")}


def build_model(kappa: float = 1.0 / 3) -> MechanicalModel:
    minimal = arm.build_model()
    parameters = {str(symbol): value for symbol, value in minimal.parameters.items()} | {"kappa": kappa}
    (x1, y1, p1, x2, y2, p2), v = servocon.make_symbols(["x1", "y1", "phi1", "x2", "y2", "phi2"])
    l1, m1, m2, s1, s2, J1, J2, c, d = sp.symbols("l1 m1 m2 s1 s2 JC1 JC2 c d", real=True)
    torque = sp.Symbol("T", real=True)
    T = m1 * (v[0] ** 2 + v[1] ** 2) / 2 + J1 * v[2] ** 2 / 2 + m2 * (v[3] ** 2 + v[4] ** 2) / 2 + J2 * v[5] ** 2 / 2
    constraints = {
        "Ox": x1 - s1 * sp.cos(p1),
        "Oy": y1 - s1 * sp.sin(p1),
        "Ax": x1 + (l1 - s1) * sp.cos(p1) - x2 + s2 * sp.cos(p2),
        "Ay": y1 + (l1 - s1) * sp.sin(p1) - y2 + s2 * sp.sin(p2),
    }
    return MechanicalModel.from_lagrangian(
        coordinates=[x1, y1, p1, x2, y2, p2],
        velocities=v,
        inputs=[torque],
        kinetic_energy=T,
        potential_energy=c * (p2 - p1) ** 2 / 2,
        dissipation=d * (v[5] - v[2]) ** 2 / 2,
        input_forces=[0, 0, torque, 0, 0, 0],
        parameters=parameters,
        parameter_bounds=arm.BOUNDS,
        units=UNITS,
        nominal_configuration=[0.5, 0.0, 0.0, 1.5, 0.0, 0.0],
        name="free-body-arm",
        constraints=constraints,
    )


def build_problem(kappa: float = 1.0 / 3) -> ServoConstraintProblem:
    """gamma from 0 to 180 degrees in 6 s (eq. 26), as ``servocon.load("arm")``."""
    model = build_model(kappa)
    p1, p2 = model.coordinates[2], model.coordinates[5]
    k = sp.Symbol("kappa", real=True)
    trajectory = RestToRest([0.0], [math.pi], duration=6.0, smoothness=4)
    gamma = (1 - k) * p1 + k * p2
    return ServoConstraintProblem(model, [gamma], trajectory, output_names=["gamma"], default_t_end=12.0)


if __name__ == "__main__":
    problem = build_problem()
    print(problem.analyze())
    print(problem.solve(formulation="projection", method="bdf4"))
