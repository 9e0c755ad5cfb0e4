"""Chains of point masses joined by linear springs and dampers (Sect. 4.3, 5).

Masses on a line at positions ``x1 ... xn``; a spring and a damper between
mass ``i`` and ``i + 1`` with rest length ``l0``; the force ``F`` acts on
mass 1 and the output is the position of the last mass.  Without damping the
problem is flat of order ``r = 2n`` (tangential realization); with damping
internal dynamics remains.
"""

import sympy as sp

from servocon.checks import integer
from servocon.exceptions import ModelError
from servocon.model.bounds import NONNEGATIVE, POSITIVE
from servocon.model.mechanical import MechanicalModel, make_symbols

CHAIN = (
    "n masses in series, springs c and dampers d, force on mass 1, output s = x_n (tangential, flat r = 2n if d = 0)"
)


def chain_bounds(mass_symbols, spring_symbols, damper_symbols) -> dict:
    """Masses and springs positive (a zero spring uncouples the chain), dampers and the rest length >= 0."""
    bounds = {"l0": NONNEGATIVE}
    bounds.update({s.name: POSITIVE for s in [*mass_symbols, *spring_symbols]})
    bounds.update({s.name: NONNEGATIVE for s in damper_symbols})
    return bounds


def chain_units(coordinates, mass_symbols, spring_symbols, damper_symbols) -> dict[str, str]:
    """SI units of the positions, the force, the parameters and the output ``s`` (the last mass's position)."""
    units = {c.name: "m" for c in coordinates}
    units.update({s.name: "kg" for s in mass_symbols})
    units.update({s.name: "N/m" for s in spring_symbols})
    units.update({s.name: "N s/m" for s in damper_symbols})
    units.update(F="N", l0="m", s="m")
    return units


def build_chain(n: int, mass_symbols, spring_symbols, damper_symbols, defaults: dict, name: str, description: str):
    """The chain with the given parameter symbol for each mass, spring and damper."""
    x, v = make_symbols([f"x{i + 1}" for i in range(n)])
    rest = sp.Symbol("l0", real=True)
    T = sum(mi * vi**2 for mi, vi in zip(mass_symbols, v, strict=True)) / 2
    V = sum(ci * (x[i + 1] - x[i] - rest) ** 2 for i, ci in enumerate(spring_symbols)) / 2
    D = sum(di * (v[i + 1] - v[i]) ** 2 for i, di in enumerate(damper_symbols)) / 2
    F = sp.Symbol("F", real=True)
    return MechanicalModel.from_lagrangian(
        coordinates=x,
        velocities=v,
        inputs=[F],
        kinetic_energy=T,
        potential_energy=V,
        dissipation=D,
        input_forces=[F] + [0] * (n - 1),
        parameters=defaults,
        parameter_bounds=chain_bounds(mass_symbols, spring_symbols, damper_symbols),
        units=chain_units(x, mass_symbols, spring_symbols, damper_symbols),
        nominal_configuration=[i * defaults["l0"] for i in range(n)],
        name=name,
        description=description,
    )


def two_mass(description: str) -> MechanicalModel:
    """Eq. (30), with the paper's names m1, m2, c, d and data."""
    m1, m2, c, d = sp.symbols("m1 m2 c d", real=True)
    defaults = {"m1": 1.0, "m2": 2.0, "c": 10.0, "d": 0.0, "l0": 0.5}
    return build_chain(2, [m1, m2], [c], [d], defaults, "two-mass", description)


def three_mass(description: str) -> MechanicalModel:
    """Fig. 11: m1-c1-m2-c2-m3 with dampers d1, d2 (0 by default)."""
    masses = sp.symbols("m1 m2 m3", real=True)
    springs = sp.symbols("c1 c2", real=True)
    dampers = sp.symbols("d1 d2", real=True)
    defaults = {"m1": 1.0, "m2": 2.0, "m3": 2.0, "c1": 10.0, "c2": 10.0, "d1": 0.0, "d2": 0.0, "l0": 0.5}
    return build_chain(3, masses, springs, dampers, defaults, "three-mass", description)


def uniform_chain(n: int) -> MechanicalModel:
    """``n`` equal masses ``m``, springs ``c`` and dampers ``d``."""
    n = integer("The number of masses n of a chain", n, 2, 10**6, ModelError)  # load() bounds it further
    m, c, d = sp.symbols("m c d", real=True)
    defaults = {"m": 1.0, "c": 10.0, "d": 0.0, "l0": 0.5}
    return build_chain(n, [m] * n, [c] * (n - 1), [d] * (n - 1), defaults, "chain", CHAIN)


def last_mass(model: MechanicalModel):
    return [model.coordinates[-1]]
