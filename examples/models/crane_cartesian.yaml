# The planar overhead crane of crane2d.yaml written in Cartesian coordinates: the trolley position xT, the
# rope length l (the winch coordinate) and the load's position x, z (z measured downward from the trolley
# rail).  The rope is a passive constraint: the distance from the trolley to the load equals l.  Its reaction,
# named like the constraint, is the rope tension in N (it pulls the load towards the trolley).
#
# Four coordinates, one constraint: f = 3 degrees of freedom, as crane2d's three coordinates xT, l, theta.
name: crane_cartesian
description: 2D overhead crane in Cartesian coordinates with the rope as a constraint, outputs the load position

coordinates:
  xT: {unit: m, description: trolley position}
  l: {unit: m, nominal: 4, description: rope length}
  x: {unit: m, description: horizontal load position}
  z: {unit: m, nominal: 4, description: load depth below the trolley rail}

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

# In Cartesian coordinates the load's kinetic energy has no coupling terms: the rope couples it.
kinetic_energy: mT*xT_dot**2/2 + JW/rW**2*l_dot**2/2 + mL*(x_dot**2 + z_dot**2)/2
potential_energy: -mL*g*z
dissipation: ds*xT_dot**2/2 + dl*l_dot**2/2
generalized_forces:
  xT: F
  l: -Mw/rW

# c(q) = 0: the load is at the rope's length from the trolley.
constraints:
  rope:
    expression: sqrt((x - xT)**2 + z**2) - l
    unit: N
    description: rope tension (the reaction of the rope constraint)

outputs:
  x_load: {expression: x, unit: m, description: horizontal load position}
  z_load: {expression: z, unit: m, description: load depth below the trolley}

# The maneuver of crane2d.yaml: the load from (0, 4) m to (5, 1.5) m in 3 s.
trajectory:
  kind: rest-to-rest
  start: {x_load: 0, z_load: 4}
  end: {x_load: 5, z_load: 1.5}
  duration: 3
  smoothness: 4

solve:
  formulation: auto
  t_end: 4.5

conditions:
  - name: load depth below the trolley
    expression: z
    severity: error
    unit: m
    meaning: the load would be level with or above the trolley, where a rope cannot hold it
  - name: rope length
    expression: l
    severity: error
    unit: m
    meaning: the load would pass through the trolley
  # The load's vertical equation mL z'' = mL g - tension z / l gives the tension without the reaction itself.
  - name: cable tension
    expression: mL*(g - z_ddot)*l/z
    severity: warning
    unit: N
    meaning: >-
      the rope would have to push the load; a real rope goes slack there and the load leaves the prescribed path
