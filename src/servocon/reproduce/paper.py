"""The numbers and statements of Blajer, Seifried & Kołodziejczyk (2015) that servocon reproduces.

Typed in from the paper (Sects. 3.4, 4 and 5); each constant names its equation or section.  The report puts
servocon's value beside each of them.  The tolerances say how closely a printed number can be compared: half a
unit in its last printed digit, or the paper's own "c.a." where it rounds.
"""

from __future__ import annotations

import math

#: Eq. (29): 10^3 Y of the crane at l = 3 m for theta = -10, 0, 10 deg (rows: outputs x, z; columns: F, Mw).
EQ_29 = {
    -10: ((-0.26681, 15.36501), (1.51316, -87.13928)),
    0: ((0.0, 0.0), (0.0, -90.90909)),
    10: ((-0.26681, -15.36501), (-1.51316, -87.13928)),
}
#: Eq. (29) is printed with five decimals: half a unit in the last digit.
EQ_29_TOLERANCE = 5e-6
#: Rope length of eq. (29) [m].
EQ_29_ROPE_LENGTH = 3.0

#: Sect. 4.1 below eq. (25): with kappa = 0.5, Y < 0 for |theta2 - theta1| below "c.a. 48 deg".
ARM_LIMIT_KAPPA = 0.5
ARM_LIMIT_DEG = 48.0
#: "c.a. 48": the paper rounds to whole degrees, so half a degree.
ARM_LIMIT_TOLERANCE_DEG = 0.5

#: Sect. 4.2: at t = tau = 3 s the crane is at rest at q_f = [5 m, 1.5 m, 0 rad], v_f = 0.
CRANE_TAU = 3.0
CRANE_FINAL_Q = (5.0, 1.5, 0.0)
CRANE_FINAL_V = (0.0, 0.0, 0.0)
#: u_f = [0 N, m_L g] as printed; for a winch torque the static value is m_L g r_W (docs/paper-notes.md), 98.1 N m.
CRANE_FINAL_U = (0.0, 100.0 * 9.81 * 0.1)
CRANE_FINAL_U_PRINTED = "[0 N, m_L g], a force: the winch torque holding the load is m_L g r_W"

#: Sect. 4.3: undamped two-mass system at t = tau = 6 s: q_f = [2.5 m, 3 m], v_f = 0, F_f = 0.
TWO_MASS_TAU = 6.0
TWO_MASS_FINAL_Q = (2.5, 3.0)
TWO_MASS_FINAL_V = (0.0, 0.0)
TWO_MASS_FINAL_U = (0.0,)

#: Flatness orders stated: r = 4 for the crane and the undamped two-mass system (Sect. 5), r = 6 for the
#: three-mass chain (Sect. 5).
FLATNESS_ORDER = {"crane2d": 4, "two-mass": 4, "three-mass": 6}

#: The classification the paper states for each case run (Sects. 3.4, 4 and Table 2; keys as in
#: servocon.reproduce.cases): realization, flat or not, and the index of DAE (11), which the paper gives as
#: i = 3 for orthogonal realization and says "exceeds this value" otherwise (Sect. 3.1).  The damping changes
#: neither the arm's nor the crane's class (Sects. 4.1, 4.2); it makes the two-mass system non-flat (Sect. 4.3).
CLASSIFICATION = {
    "arm": ("orthogonal", False, "3"),
    "arm-damped": ("orthogonal", False, "3"),
    "crane": ("mixed", True, "> 3"),
    "crane-damped": ("mixed", True, "> 3"),
    "two-mass": ("tangential", True, "> 3"),
    "two-mass-damped": ("tangential", False, "> 3"),
    "three-mass": ("tangential", True, "> 3"),
}

#: The rest-to-rest maneuver, eq. (26): gamma from 0 to 180 deg in tau = 6 s; crane load from (0, 4) m to
#: (5, 1.5) m in 3 s; x2 from 0.5 m to 3 m in 6 s.  The integration step of every run: 1 ms.
ARM_FINAL_GAMMA = math.pi
PAPER_DT = 1e-3
