"""The mechanical model ``M(q) q'' + k(q, q') = g(q, q') + B(q) u`` (eq. 1) and what it carries: prescribed
trajectories, physical conditions, parameter bounds, units, and models from ``sympy.physics.mechanics``.

``servocon.model.MechanicalModel`` and ``servocon.model.make_symbols`` are the documented paths; the
definitions live in :mod:`servocon.model.mechanical`.
"""

from servocon.model.mechanical import MechanicalModel, make_symbols

__all__ = ["MechanicalModel", "make_symbols"]
