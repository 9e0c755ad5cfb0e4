"""Two-link planar arm with a passive spring-damper joint (Sect. 4.1, Fig. 4).

Link 1 turns about the fixed joint O (absolute angle ``theta1``) driven by
the torque ``T``; link 2 turns about the passive joint A (absolute angle
``theta2``) where a torsion spring ``c`` and damper ``d`` act on
``theta2 - theta1``.  The arm moves in the horizontal plane (no gravity).
The output is the linearised azimuth of a point P on link 2 (eq. 23),
``gamma = (1 - kappa) theta1 + kappa theta2`` with ``kappa = s_P / (l1 + s_P)``.
"""

import sympy as sp

from servocon.model.bounds import NONNEGATIVE, POSITIVE, Bound
from servocon.model.mechanical import MechanicalModel, make_symbols

# Link 1's length, the masses and the spring positive (c = 0 uncouples the passive link); the centre
# offsets, central inertias and the damper may vanish.  kappa = s_P / (l1 + s_P) with s_P >= 0 (P on
# link 2, beyond the joint A) lies in [0, 1).
BOUNDS = {"l1": POSITIVE, "m1": POSITIVE, "m2": POSITIVE, "c": POSITIVE, "d": NONNEGATIVE}
BOUNDS.update({name: NONNEGATIVE for name in ("s1", "s2", "JC1", "JC2")})
BOUNDS["kappa"] = Bound(0.0, 1.0, high_inclusive=False)
# SI units of the coordinates, the input, the parameters and the output gamma (kappa is a ratio).
UNITS = {"theta1": "rad", "theta2": "rad", "T": "N m", "l1": "m", "m1": "kg", "m2": "kg", "s1": "m", "s2": "m"}
UNITS.update(JC1="kg m^2", JC2="kg m^2", c="N m/rad", d="N m s/rad", kappa="1", gamma="rad")


def build_model() -> MechanicalModel:
    (th1, th2), (w1, w2) = make_symbols(["theta1", "theta2"])
    l1, m1, m2, s1, s2, J1, J2, c, d = sp.symbols("l1 m1 m2 s1 s2 JC1 JC2 c d", real=True)
    # Velocity of the mass centre C2 = l1 e(theta1) + s2 e(theta2), e(a) = (cos a, sin a).
    vC2x = -l1 * sp.sin(th1) * w1 - s2 * sp.sin(th2) * w2
    vC2y = l1 * sp.cos(th1) * w1 + s2 * sp.cos(th2) * w2
    T = (J1 + m1 * s1**2) * w1**2 / 2 + m2 * (vC2x**2 + vC2y**2) / 2 + J2 * w2**2 / 2
    V = c * (th2 - th1) ** 2 / 2
    D = d * (w2 - w1) ** 2 / 2
    torque = sp.Symbol("T", real=True)
    # Identical homogeneous links of the paper: l = 1 m, m = 2 kg, s = l/2, J_C = m l^2 / 12;
    # kappa = s_P / (l1 + s_P) = 1/3 puts P at the mass centre of link 2 (Fig. 5).
    parameters = {
        "l1": 1.0,
        "m1": 2.0,
        "m2": 2.0,
        "s1": 0.5,
        "s2": 0.5,
        "JC1": 2.0 / 12,
        "JC2": 2.0 / 12,
        "c": 1.0,
        "d": 0.0,
        "kappa": 1.0 / 3,
    }
    return MechanicalModel.from_lagrangian(
        coordinates=[th1, th2],
        velocities=[w1, w2],
        inputs=[torque],
        kinetic_energy=T,
        potential_energy=V,
        dissipation=D,
        input_forces=[torque, 0],
        parameters=parameters,
        parameter_bounds=BOUNDS,
        units=UNITS,
        name="arm",
    )


def outputs(model: MechanicalModel):
    th1, th2 = model.coordinates
    kappa = sp.Symbol("kappa", real=True)
    return [(1 - kappa) * th1 + kappa * th2]
