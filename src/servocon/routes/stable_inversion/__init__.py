"""Stable inversion: the bounded, non-causal inverse of servo-constraint problems with unstable internal dynamics.

The servo-constraint DAE (15) is solved as a boundary value problem on ``[t0 - T_pre, tf + T_post]``
(Devasia, Chen & Paden 1996; for multibody systems Seifried 2012, Bastos, Seifried & Bruls 2013): the
unstable part of the internal dynamics rests at the start, the stable part at the end.  :mod:`.dichotomy`
gives the boundary conditions and the horizons from the zero dynamics linearised at the rests,
:mod:`.collocation` discretises and solves all time points at once.
"""
