"""Numerical solvers.  This layer sees numeric systems only, never mechanics."""
