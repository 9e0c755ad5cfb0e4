# The planar overhead crane of Blajer, Seifried and Kolodziejczyk (2015), Sect. 4.2, Fig. 6: the same model,
# data and maneuver as servocon's built-in `crane2d` (servocon/models/crane2d.py).
#
# Coordinates: trolley position xT, rope length l, rope angle theta from the downward vertical.  The load
# (point mass mL) is at x = xT + l sin(theta), z = l cos(theta), z measured downward from the trolley.  The
# winch (inertia JW, radius rW) turns by l / rW.  F pushes the trolley towards +x; Mw hoists the load
# (shortens the rope), so its virtual work is -Mw dl / rW.
name: crane2d
description: 2D overhead crane from a model file, outputs the load position x, z (Sect. 4.2)

coordinates:
  xT: {unit: m, description: trolley position}
  l: {unit: m, nominal: 4, description: rope length}
  theta: {unit: rad, description: rope angle from the downward vertical}

parameters:
  mT: {value: 10, unit: kg, bounds: positive, description: trolley mass}
  mL: {value: 100, unit: kg, bounds: positive, description: load mass}
  JW: {value: 0.1, unit: kg m^2, bounds: nonnegative, description: winch inertia}
  rW: {value: 0.1, unit: m, bounds: positive, description: winch radius}
  g: {value: 9.81, unit: m/s^2, bounds: nonnegative}
  ds: {value: 0, unit: N s/m, bounds: nonnegative, description: trolley damper}
  dl: {value: 0, unit: N s/m, bounds: nonnegative, description: rope damper}

inputs:
  F: {unit: N, description: force on the trolley}
  Mw: {unit: N m, description: "winch torque, positive when it hoists"}

# The load's velocity is (xT_dot + sin(theta) l_dot + l cos(theta) theta_dot, cos(theta) l_dot - l sin(theta) theta_dot).
kinetic_energy: >-
  mT*xT_dot**2/2 + JW/rW**2*l_dot**2/2
  + mL*((xT_dot + sin(theta)*l_dot + l*cos(theta)*theta_dot)**2
        + (cos(theta)*l_dot - l*sin(theta)*theta_dot)**2)/2
potential_energy: -mL*g*l*cos(theta)
dissipation: ds*xT_dot**2/2 + dl*l_dot**2/2
generalized_forces:
  xT: F
  l: -Mw/rW

outputs:
  x: {expression: xT + l*sin(theta), unit: m, description: horizontal load position}
  z: {expression: l*cos(theta), unit: m, description: load depth below the trolley}

# Load from (0, 4) m to (5, 1.5) m in 3 s with the 9th-order polynomial of eq. (26).
trajectory:
  kind: rest-to-rest
  start: {x: 0, z: 4}
  end: {x: 5, z: 1.5}
  duration: 3
  smoothness: 4

# The paper solves DAE (15) with scheme (19); the run ends 1.5 s after the maneuver.
solve:
  formulation: projection
  t_end: 4.5

# As the built-in model: the load hangs below the trolley, the rope's length and its tension stay positive.
conditions:
  - name: load depth below the trolley
    expression: l*cos(theta)
    severity: error
    unit: m
    meaning: the load would be level with or above the trolley, where a rope cannot hold it
  - name: rope length
    expression: l
    severity: error
    unit: m
    meaning: the load would pass through the trolley, where the rope angle is undefined
  - name: cable tension
    expression: mL*(g*cos(theta) - xT_ddot*sin(theta) - l_ddot + l*theta_dot**2)
    severity: warning
    unit: N
    meaning: >-
      the rope would have to push the load (it accelerates downward along the rope faster than gravity
      alone can make it); a real rope goes slack there and the load leaves the prescribed path
