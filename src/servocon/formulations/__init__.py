"""Formulations of the servo-constraint problem as numeric systems ``F(x, x', w) = 0``.

``ode`` (13), ``projection`` (15), ``coordinates`` (18) and ``index3`` (11).
"""

from servocon.formulations import coordinates, index3, ode, projection
from servocon.formulations.base import Formulation, choose_partition

BUILDERS = {
    "ode": ode.build,
    "projection": projection.build,
    "coordinates": coordinates.build,
    "index3": index3.build,
}

__all__ = ["BUILDERS", "Formulation", "choose_partition"]
