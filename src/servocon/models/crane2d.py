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

from servocon.bounds import NONNEGATIVE, POSITIVE
from servocon.model import MechanicalModel, make_symbols

# Trolley and load masses and the winch radius positive; the winch inertia, gravity and the dampers may vanish.
BOUNDS = {"mT": POSITIVE, "mL": POSITIVE, "JW": NONNEGATIVE, "rW": POSITIVE, "g": NONNEGATIVE}
BOUNDS.update(ds=NONNEGATIVE, dl=NONNEGATIVE)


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
        nominal_configuration=[0.0, 4.0, 0.0],
        name="crane2d",
    )


def outputs(model: MechanicalModel):
    xT, l, th = model.coordinates
    return [xT + l * sp.sin(th), l * sp.cos(th)]
