# A linear axis driven through an elastic toothed belt: the motor (inertia Jm, torque tau) turns the pulley
# of radius r; the belt (stiffness c, damping db) pulls the carriage (mass m) along x.  The output is the
# carriage position.
#
# The torque acts on the motor, the output is the carriage: Y = H M^-1 B = 0, the constraint is realized
# tangentially.  Without belt damping the axis is flat of order r = 4 (index 5): from y = x,
#   r phi = y + m y''/c,   tau = (Jm/r) (y'' + (m/c) y'''') + r m y''.
name: belt-drive
description: linear axis with an elastic belt, torque on the motor, output the carriage position (flat r = 4)

coordinates:
  phi: {unit: rad, description: motor angle}
  x: {unit: m, description: carriage position}

parameters:
  Jm: {value: 2.0e-4, unit: kg m^2, bounds: positive, description: motor and pulley inertia}
  r: {value: 0.02, unit: m, bounds: positive, description: pulley radius}
  m: {value: 3, unit: kg, bounds: positive, description: carriage mass}
  c: {value: 2.0e+5, unit: N/m, bounds: positive, description: belt stiffness}
  db: {value: 0, unit: N s/m, bounds: nonnegative, description: belt damping}
  stroke: {value: 0.5, unit: m, bounds: {low: -2, high: 2}, description: travel of the carriage}

inputs:
  tau: {unit: N m, description: motor torque}

kinetic_energy: Jm*phi_dot**2/2 + m*x_dot**2/2
potential_energy: c*(x - r*phi)**2/2
dissipation: db*(x_dot - r*phi_dot)**2/2
generalized_forces:
  phi: tau

outputs:
  y_x: {expression: x, unit: m, description: carriage position}

trajectory:
  kind: rest-to-rest
  start: {y_x: 0}
  end: {y_x: stroke}
  duration: 0.5
  smoothness: 4

solve:
  t_end: 0.75
