"""The realization's rank ``p = rank(H M^-1 B)`` computed symbolically, for small models: the rank of the
numerator ``H adj(M) B`` with the parameters at their values, simplified by sympy (:func:`symbolic_rank`).  A
second opinion beside the numeric ranks of :mod:`servocon.analysis.structure`."""

from __future__ import annotations

import sympy as sp

from servocon.symbolic.graph import small_as_tree
from servocon.symbolic.stored import cached_value

# Largest f, and largest size (sympy count_ops of H adj(M) B), for which
# rank(Y) is also computed symbolically: sympy's rank grows steeply with the size (the crane has 122
# operations, a 3-link arm 170; a 4-link arm does not finish in useful time).
SYMBOLIC_RANK_MAX_DOF = 4
SYMBOLIC_RANK_MAX_OPS = 150
# Before H adj(M) B is formed: M written out as a tree (a robot's kinematics shares sub-expressions that
# sympy's algorithms walk once per use; the crane's and the arms' H and M have fewer than 200 nodes).
SYMBOLIC_RANK_MAX_NODES = 2000


def symbolic_rank(problem) -> int | None:
    """``rank(H adj(M) B)`` (= ``rank Y``) computed by sympy for small models, or None where it would take too long;
    kept on disk (deterministic in H, M, B and the default parameter values)."""
    model = problem.model
    if model.n_coordinates > SYMBOLIC_RANK_MAX_DOF:
        return None
    if not (problem.outputs_are_small and small_as_tree(model.mass_matrix, SYMBOLIC_RANK_MAX_NODES)):
        return None  # too large to form H adj(M) B, or even to write it as the cache key (srepr)
    H, M, B = problem.output_jacobian_symbolic, model.mass_matrix, model.input_matrix
    # Deterministic in H, M, B and the default parameter values, and slow (sympy's simplify): kept on disk.
    values = repr([(sp.srepr(s), float(v).hex()) for s, v in model.parameters.items()])

    def valid(rank) -> bool:
        return rank is None or (type(rank) is int and 0 <= rank <= model.n_inputs)

    inputs = [H, M, B, values, str(SYMBOLIC_RANK_MAX_OPS)]
    return cached_value("symbolic-rank", inputs, _numerator_rank, valid, H, M, B, model.parameters)


def _numerator_rank(H, M, B, parameters) -> int | None:
    """The rank of ``H adj(M) B`` with the parameters at their values, simplified by sympy; None where that
    would take too long."""
    numerator = H * M.adjugate() * B
    if sp.count_ops(numerator) > SYMBOLIC_RANK_MAX_OPS:
        return None  # sympy's simplification-based rank does not finish on larger trig matrices
    values = {s: sp.nsimplify(v) for s, v in parameters.items()}
    numerator = numerator.subs(values).applyfunc(sp.simplify)
    return int(numerator.rank(simplify=True))
