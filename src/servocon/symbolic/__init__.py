"""Symbolic work: text read into sympy by an allow-list parser, questions answered on expression graphs, sympy
translated into CasADi, and the on-disk caches of derivations and of machine code."""
