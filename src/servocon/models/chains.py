"""Chains of point masses joined by linear springs and dampers (Sect. 4.3, 5).

Masses ``m1 ... mn`` on a line at positions ``x1 ... xn``; spring ``ci`` and
damper ``di`` between mass ``i`` and ``i + 1`` with rest length ``l0``; the
force ``F`` acts on mass 1 and the output is the position of the last mass.
Without damping the problem is flat of order ``r = 2n`` (tangential
realization); with damping internal dynamics remains.
"""

import sympy as sp

from servocon.model import MechanicalModel, make_symbols


def build_chain(n: int, masses, springs, dampers, l0: float, name: str, description: str) -> MechanicalModel:
    x, v = make_symbols([f"x{i + 1}" for i in range(n)])
    names = lambda prefix, count: [sp.Symbol(f"{prefix}{i + 1}", real=True) for i in range(count)]  # noqa: E731
    if n == 2:  # the paper's names for the two-mass system: c, d (eq. 30)
        m_s, c_s, d_s = names("m", 2), [sp.Symbol("c", real=True)], [sp.Symbol("d", real=True)]
    else:
        m_s, c_s, d_s = names("m", n), names("c", n - 1), names("d", n - 1)
    rest = sp.Symbol("l0", real=True)
    T = sum(mi * vi**2 for mi, vi in zip(m_s, v, strict=True)) / 2
    V = sum(ci * (x[i + 1] - x[i] - rest) ** 2 for i, ci in enumerate(c_s)) / 2
    D = sum(di * (v[i + 1] - v[i]) ** 2 for i, di in enumerate(d_s)) / 2
    F = sp.Symbol("F", real=True)
    parameters = {s.name: val for s, val in zip(m_s, masses, strict=True)}
    parameters.update({s.name: val for s, val in zip(c_s, springs, strict=True)})
    parameters.update({s.name: val for s, val in zip(d_s, dampers, strict=True)})
    parameters["l0"] = l0
    return MechanicalModel.from_lagrangian(
        coordinates=x,
        velocities=v,
        inputs=[F],
        kinetic_energy=T,
        potential_energy=V,
        dissipation=D,
        input_forces=[F] + [0] * (n - 1),
        parameters=parameters,
        nominal_configuration=[i * l0 for i in range(n)],
        name=name,
        description=description,
    )


def last_mass(model: MechanicalModel):
    return [model.coordinates[-1]]
