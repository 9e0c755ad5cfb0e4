"""The paper's planar crane (Sect. 4.2) in Cartesian coordinates, with the rope as a passive constraint.

Coordinates: trolley position ``xT``, rope length ``l`` (the winch coordinate) and the load's position
``x``, ``z`` (``z`` downward from the trolley's rail).  Trolley, winch and load move freely; the rope ties the
load to the trolley at the distance ``l``::

    c(q) = sqrt((x - xT)^2 + z^2) - l = 0.

Since ``c`` has unit gradient along the rope, its reaction ``lambda`` is the rope tension in N.  The model
has n = 4 coordinates, n_c = 1 constraint and f = 3 degrees of freedom, the same as ``crane2d`` (which
writes the load's position with the rope angle), and the same inputs ``F`` (trolley force) and ``Mw``
(winch torque, positive hoisting), the same outputs (the load's position) and maneuver.

Run it: ``python examples/loops/cartesian_crane.py``.
"""

import sympy as sp

import servocon
from servocon import MechanicalModel, RestToRest, ServoConstraintProblem

PARAMETERS = {"mT": 10.0, "mL": 100.0, "JW": 0.1, "rW": 0.1, "g": 9.81}
UNITS = {"xT": "m", "l": "m", "x": "m", "z": "m", "F": "N", "Mw": "N m", "rope": "N", "c_rope": "m"}


def build_model() -> MechanicalModel:
    (xT, l, x, z), (vT, vl, vx, vz) = servocon.make_symbols(["xT", "l", "x", "z"])
    mT, mL, JW, rW, g = sp.symbols("mT mL JW rW g", real=True)
    F, Mw = sp.symbols("F Mw", real=True)
    return MechanicalModel.from_lagrangian(
        coordinates=[xT, l, x, z],
        velocities=[vT, vl, vx, vz],
        inputs=[F, Mw],
        kinetic_energy=mT * vT**2 / 2 + JW / rW**2 * vl**2 / 2 + mL * (vx**2 + vz**2) / 2,
        potential_energy=-mL * g * z,
        input_forces=[F, -Mw / rW, 0, 0],  # the winch torque's virtual work is -Mw dl / rW
        parameters=PARAMETERS,
        units=UNITS,
        nominal_configuration=[0.0, 4.0, 0.0, 4.0],
        name="cartesian-crane",
        constraints={"rope": sp.sqrt((x - xT) ** 2 + z**2) - l},
    )


def build_problem() -> ServoConstraintProblem:
    """The load from (0, 4) m to (5, 1.5) m in 3 s, as crane2d's maneuver (eq. 26)."""
    model = build_model()
    _, _, x, z = model.coordinates
    trajectory = RestToRest([0.0, 4.0], [5.0, 1.5], duration=3.0, smoothness=4)
    return ServoConstraintProblem(model, [x, z], trajectory, output_names=["xL", "zL"], default_t_end=4.5)


if __name__ == "__main__":
    problem = build_problem()
    print(problem.analyze())
    result = problem.solve(formulation="flat")
    print(result)
