"""A cart driven by a force, carrying a hanging pendulum (a uniform rod); the output is a point along the rod.

The cart (mass ``M``, position ``x``) is pushed by the force ``F``; the rod (mass ``m``, length ``L``, uniform,
angle ``phi`` from the downward vertical) hangs from a pivot on the cart.  The output is the horizontal position
of the point at distance ``a`` from the pivot along the rod, ``y = x + a sin(phi)``.

Holding ``y`` at rest ties ``x'' = -a phi''`` (linearised at the hanging rest), and the rod's equation
``m L / 2 x'' + m L^2 / 3 phi'' + m g L / 2 phi = 0`` becomes the zero dynamics

    (L / 3 - a / 2) L phi'' + g L / 2 phi = 0,

independent of the cart's mass.  Short of the centre of percussion ``a_P = J_O / (m s) = 2 L / 3`` it is an
undamped swing (eigenvalues ``+-i omega``: marginal), beyond it a real pair (unstable, non-minimum phase): the
point then moves against the cart at first, and only the stable inverse (``formulation="stable-inversion"``)
tracks it with bounded force.  At ``a = a_P``, ``Y = H M^-1 B`` vanishes at rest (a control singularity).
Default: ``a = 0.9 L``, beyond ``a_P``: eigenvalues ``+-sqrt(g / (a - 2 L / 3))`` = +-6.48 1/s.
"""

import sympy as sp

from servocon.model.bounds import NONNEGATIVE, POSITIVE
from servocon.model.mechanical import MechanicalModel, make_symbols

BOUNDS = {"M": POSITIVE, "m": POSITIVE, "L": POSITIVE, "g": NONNEGATIVE, "a": NONNEGATIVE}
UNITS = {"x": "m", "phi": "rad", "F": "N", "M": "kg", "m": "kg", "L": "m", "g": "m/s^2", "a": "m", "y": "m"}
DEFAULTS = {"M": 1.0, "m": 0.5, "L": 1.0, "g": 9.81, "a": 0.9}


def build_model() -> MechanicalModel:
    (x, phi), (vx, vphi) = make_symbols(["x", "phi"])
    M, m, L, g = sp.symbols("M m L g", real=True)
    force = sp.Symbol("F", real=True)
    # The rod's centre at (x + L/2 sin(phi), -L/2 cos(phi)) (z upwards), central inertia m L^2 / 12.
    vxc, vzc = vx + L / 2 * sp.cos(phi) * vphi, L / 2 * sp.sin(phi) * vphi
    kinetic = M * vx**2 / 2 + m * (vxc**2 + vzc**2) / 2 + m * L**2 / 12 * vphi**2 / 2
    return MechanicalModel.from_lagrangian(
        coordinates=[x, phi],
        velocities=[vx, vphi],
        inputs=[force],
        kinetic_energy=kinetic,
        potential_energy=-m * g * L / 2 * sp.cos(phi),
        input_forces=[force, 0],
        parameters=dict(DEFAULTS),
        parameter_bounds=BOUNDS,
        units=UNITS,
        name="cart-pendulum",
    )


def outputs(model: MechanicalModel):
    x, phi = model.coordinates
    return [x + sp.Symbol("a", real=True) * sp.sin(phi)]
