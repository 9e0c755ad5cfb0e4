"""Planar overhead crane executing a prescribed load motion (Sect. 4.2, Fig. 6).

Coordinates: trolley position ``xT``, rope length ``l`` and rope angle
``theta`` from the downward vertical.  The load (point mass ``mL``) is at
``x = xT + l sin(theta)``, ``z = l cos(theta)`` with ``z`` measured downward
from the trolley.  The winch (inertia ``JW``, radius ``rW``) turns by
``l / rW``, so its kinetic energy is ``JW l'^2 / (2 rW^2)``.

Sign convention of the inputs: ``F`` pushes the trolley towards ``+x``;
``Mw`` is the winch torque counted positive when it *hoists* the load
(shortens the rope), so its virtual work is ``-Mw dl / rW``.  With this
convention the decoupling matrix reproduces the signs printed in eq. (29),
and the static winch torque holding the load is ``Mw = mL g rW`` (> 0).
"""

import sympy as sp

from servocon.model.bounds import NONNEGATIVE, POSITIVE
from servocon.model.mechanical import MechanicalModel, make_symbols

# Trolley and load masses and the winch radius positive; the winch inertia, gravity and the dampers may vanish.
BOUNDS = {"mT": POSITIVE, "mL": POSITIVE, "JW": NONNEGATIVE, "rW": POSITIVE, "g": NONNEGATIVE}
BOUNDS.update(ds=NONNEGATIVE, dl=NONNEGATIVE)
# SI units of the coordinates, inputs, parameters and the outputs x, z (the load position).
UNITS = {"xT": "m", "l": "m", "theta": "rad", "F": "N", "Mw": "N m", "mT": "kg", "mL": "kg", "JW": "kg m^2"}
UNITS.update(rW="m", g="m/s^2", ds="N s/m", dl="N s/m", x="m", z="m")


def build_model() -> MechanicalModel:
    (xT, l, th), (vT, vl, w) = make_symbols(["xT", "l", "theta"])
    mT, mL, JW, rW, grav, ds, dl = sp.symbols("mT mL JW rW g ds dl", real=True)
    x_dot = vT + sp.sin(th) * vl + l * sp.cos(th) * w
    z_dot = sp.cos(th) * vl - l * sp.sin(th) * w
    T = mT * vT**2 / 2 + JW / rW**2 * vl**2 / 2 + mL * (x_dot**2 + z_dot**2) / 2
    V = -mL * grav * l * sp.cos(th)
    D = ds * vT**2 / 2 + dl * vl**2 / 2
    F, Mw = sp.symbols("F Mw", real=True)
    parameters = {"mT": 10.0, "mL": 100.0, "JW": 0.1, "rW": 0.1, "g": 9.81, "ds": 0.0, "dl": 0.0}
    return MechanicalModel.from_lagrangian(
        coordinates=[xT, l, th],
        velocities=[vT, vl, w],
        inputs=[F, Mw],
        kinetic_energy=T,
        potential_energy=V,
        dissipation=D,
        input_forces=[F, -Mw / rW, 0],
        parameters=parameters,
        parameter_bounds=BOUNDS,
        units=UNITS,
        nominal_configuration=[0.0, 4.0, 0.0],
        name="crane2d",
    ).with_conditions(*rope_conditions(l, th, w, mL, grav))


def rope_conditions(l, theta, theta_dot, mL, g):
    """The load must hang below the trolley, and the rope's length and its tension must stay positive.

    The tension follows from the load's equation of motion along the rope.  The load at
    ``r = (xT + l sin(theta), l cos(theta))`` (z downward) feels gravity ``mL g`` along +z and the tension ``T``
    towards the trolley, along ``-e`` with ``e = (sin(theta), cos(theta))``:
    ``mL r'' . e = mL g cos(theta) - T``, and ``r'' . e = xT'' sin(theta) + l'' - l theta'^2``, so
    ``T = mL (g cos(theta) - xT'' sin(theta) - l'' + l theta'^2)`` (``mL g`` at rest).  A load at or above
    the trolley (the output z <= 0, checked on the prescribed motion before solving) or a length <= 0 is outside
    the model's domain: an error.  A tension <= 0 is computed right for the model, whose rope is a rigid link,
    but a real rope would go slack there: a warning.
    """
    from servocon.model.conditions import Condition, acceleration_symbols

    xT_ddot, l_ddot, _ = acceleration_symbols(["xT", "l", "theta"])
    tension = mL * (g * sp.cos(theta) - xT_ddot * sp.sin(theta) - l_ddot + l * theta_dot**2)
    return [
        Condition(
            "load depth below the trolley",
            l * sp.cos(theta),
            "error",
            "m",
            "the load would be level with or above the trolley, where a rope cannot hold it",
        ),
        Condition(
            "rope length",
            l,
            "error",
            "m",
            "the load would pass through the trolley, where the rope angle is undefined",
        ),
        Condition(
            "cable tension",
            tension,
            "warning",
            "N",
            "the rope would have to push the load (it accelerates downward along the rope faster than gravity "
            "alone can make it); a real rope goes slack there and the load leaves the prescribed path",
        ),
    ]


def outputs(model: MechanicalModel):
    xT, l, th = model.coordinates
    return [xT + l * sp.sin(th), l * sp.cos(th)]
