#!/usr/bin/env python
"""A load carried by two trolleys on two ropes (a tandem lift), in Cartesian coordinates.

    python examples/loops/two_trolleys.py

Two trolleys (masses ``mT1``, ``mT2``) run on one horizontal rail at ``z = 0``, pushed by the forces ``F1``,
``F2``; each carries a winch (inertia ``JW``, radius ``rW``, torque ``M1`` or ``M2`` counted positive when it
hoists) whose rope holds the same load, a point mass ``mL`` at ``(x, z)``, ``z`` downward from the rail as in
``crane2d``.  Coordinates: the trolley positions ``x1``, ``x2``, the rope lengths ``l1``, ``l2`` (the winch
coordinates) and the load's position ``x``, ``z``: ``n = 6``.  Each rope is a constraint (``n_c = 2``)::

    rope1:  sqrt((x - x1)^2 + z^2) - l1 = 0,        rope2:  sqrt((x - x2)^2 + z^2) - l2 = 0,

so ``f = n - n_c = 4``, and since each constraint has a unit gradient along its rope, its reaction (named
like the constraint) is that rope's tension in N.  Four inputs (``F1``, ``F2``, ``M1``, ``M2``, ``m = 4``),
so four outputs: the load's position ``x``, ``z`` and the two trolleys' positions.  The maneuver moves the
load from (0, 4) m to (4, 2.5) m and the trolleys from -1.5 m and 1.5 m to 2.5 m and 5.5 m in 4 s,
rest-to-rest (eq. 26): the trolleys keep their 3 m spacing while the load is lifted by 1.5 m.

Expected analysis.  Unlike the one-rope crane (``crane2d``, flat of order 4 with the load's swing hidden in its
outputs), two taut ropes from two points hold the load in a rigid triangle: nothing swings.  The outputs fix
the whole configuration (``x1``, ``x2`` and the load's position give ``l_i = |load - trolley i|``), so the
model is **fully actuated** (``m = f = 4``): no internal dynamics, and the inputs follow pointwise from the
outputs and their first two derivatives (flat with the outputs as flat outputs, order 2).  In the minimal
coordinates ``(x1, x2, x, z)`` the input matrix has the columns ``e_x1``, ``e_x2`` and
``-(1/rW) dl_i/d(x1, x2, x, z)``, with ``dl_i/d(x, z)`` the unit vector along rope ``i``: it has full rank 4
while the two ropes are not parallel, and so has ``Y = H M^-1 B`` (``H = I``): ``p = 4``, orthogonal
realization, index 3.

At rest the load hangs in the ropes' static equilibrium: with the unit vectors ``e_i = (x_i - x, -z) / l_i`` from
the load to trolley ``i``, ``T1 e1 + T2 e2 = (0, -mL g)``: the tensions ``T_i`` are a 2 x 2 linear solve; the
winches hold ``M_i = rW T_i`` and the trolleys ``F_i = T_i (x_i - x) / l_i`` (each pulls away from the load).
With the load midway below the trolleys at the start, ``T1 = T2 = mL g l / (2 z)`` = 523.9 N (l = 4.272 m).
``tests/test_loops_examples.py`` checks the analysis, a verified solve, and the tensions and inputs at both rests.
"""

from __future__ import annotations

import sympy as sp

import servocon

PARAMETERS = {"mT1": 10.0, "mT2": 10.0, "mL": 100.0, "JW": 0.1, "rW": 0.1, "g": 9.81}
UNITS = {"x1": "m", "x2": "m", "l1": "m", "l2": "m", "x": "m", "z": "m", "F1": "N", "F2": "N", "M1": "N m"}
UNITS |= {"M2": "N m", "rope1": "N", "rope2": "N", "mT1": "kg", "mT2": "kg", "mL": "kg", "JW": "kg m^2"}
UNITS |= {"rW": "m", "g": "m/s^2", "x_load": "m", "z_load": "m", "x_trolley1": "m", "x_trolley2": "m"}
# The outputs (load x, load z, trolley 1, trolley 2) [m] at the start and the end, and the move's duration [s].
START, END, DURATION = (0.0, 4.0, -1.5, 1.5), (4.0, 2.5, 2.5, 5.5), 4.0


def build_model() -> servocon.MechanicalModel:
    """Trolleys, winches and the load as free bodies; the two ropes as constraints."""
    q, v = servocon.make_symbols(["x1", "x2", "l1", "l2", "x", "z"])
    x1, x2, l1, l2, x, z = q
    mT1, mT2, mL, JW, rW, g = sp.symbols("mT1 mT2 mL JW rW g", real=True)
    F1, F2, M1, M2 = sp.symbols("F1 F2 M1 M2", real=True)
    w1, w2, wl1, wl2, wx, wz = v
    kinetic = mT1 * w1**2 / 2 + mT2 * w2**2 / 2 + JW / rW**2 * (wl1**2 + wl2**2) / 2 + mL * (wx**2 + wz**2) / 2
    start = dict(zip(("x", "z", "x1", "x2"), START, strict=True))
    rope_length = [((start["x"] - start[f"x{i}"]) ** 2 + start["z"] ** 2) ** 0.5 for i in (1, 2)]
    return servocon.MechanicalModel.from_lagrangian(
        coordinates=q,
        velocities=v,
        inputs=[F1, F2, M1, M2],
        kinetic_energy=kinetic,
        potential_energy=-mL * g * z,  # z downward
        input_forces=[F1, F2, -M1 / rW, -M2 / rW, 0, 0],  # a hoisting torque's virtual work is -M dl / rW
        parameters=PARAMETERS,
        units=UNITS,
        nominal_configuration=[start["x1"], start["x2"], *rope_length, start["x"], start["z"]],
        constraints={"rope1": sp.sqrt((x - x1) ** 2 + z**2) - l1, "rope2": sp.sqrt((x - x2) ** 2 + z**2) - l2},
        name="two-trolleys",
        description="a load carried by two trolleys on two ropes",
    )


def problem(t_end: float = 5.0) -> servocon.ServoConstraintProblem:
    """The tandem lift: the load and the trolleys moved rest-to-rest as stated above."""
    model = build_model()
    x1, x2, _, _, x, z = model.coordinates
    motion = servocon.RestToRest(list(START), list(END), duration=DURATION, smoothness=4)
    names = ["x_load", "z_load", "x_trolley1", "x_trolley2"]
    return servocon.ServoConstraintProblem(model, [x, z, x1, x2], motion, output_names=names, default_t_end=t_end)


# What servocon's analysis must report (derived in the module docstring).
EXPECTED = {
    "n": 6,
    "n_c": 2,
    "f": 4,
    "m": 4,
    "p": 4,
    "actuation": "fully actuated",
    "realization": "orthogonal",
    "index": 3,
    "flat": True,
    "flatness_order": 2,
    "internal_dynamics_dim": 0,
    "internal_dynamics": "none",
}


if __name__ == "__main__":
    lift = problem()
    print(lift.analyze())
    print(lift.solve())
