# A pendulum on a cart: the cart (mass mc) is pushed along x by the force F; from it hangs a point mass mp on
# a massless rod of length L (angle phi from the downward vertical), with a viscous damper d at the pivot.
# The output is the cart position, moved 0.8 m rest-to-rest in 2 s.
#
# Y = H M^-1 B = mp L^2 / det(M) > 0: the constraint is realized orthogonally (index 3).  With the cart held,
# the pendulum swings freely: the internal dynamics mp L^2 phi'' + d phi' + mp g L sin(phi) = 0, stable for
# d > 0 (zero-dynamics eigenvalues: the roots of s^2 + d/(mp L^2) s + g/L).
name: cart-pendulum
description: pendulum on a cart, force on the cart, output the cart position (orthogonal, stable swing)

coordinates:
  x: {unit: m, description: cart position}
  phi: {unit: rad, description: pendulum angle from the downward vertical}

parameters:
  mc: {value: 1.5, unit: kg, bounds: positive, description: cart mass}
  mp: {value: 0.5, unit: kg, bounds: positive, description: pendulum mass}
  L: {value: 0.8, unit: m, bounds: positive, description: rod length}
  d: {value: 0.1, unit: N m s/rad, bounds: nonnegative, description: pivot damper}
  g: {value: 9.81, unit: m/s^2, bounds: nonnegative}
  stroke: {value: 0.8, unit: m, description: how far the cart moves}

inputs:
  F: {unit: N, description: force on the cart}

# The bob is at (x + L sin(phi), -L cos(phi)).
kinetic_energy: mc*x_dot**2/2 + mp*((x_dot + L*cos(phi)*phi_dot)**2 + (L*sin(phi)*phi_dot)**2)/2
potential_energy: -mp*g*L*cos(phi)
dissipation: d*phi_dot**2/2
generalized_forces:
  x: F

outputs:
  y_cart: {expression: x, unit: m}

trajectory:
  start: [0]
  end: [stroke]
  duration: 2
  smoothness: 4
