"""servocon.symbolic.graph: questions about shared (graph-shaped) sympy expressions, answered without writing
them out as trees, against sympy's own tree algorithms where those can run."""

from __future__ import annotations

import sympy as sp

from servocon.symbolic.graph import atoms, evaluated, free_symbols, tree_size


def _doubling(depth: int) -> tuple[sp.Expr, sp.Symbol, sp.Symbol]:
    """``e_(k+1) = sin(e_k) * x + cos(e_k) * y``, unevaluated: each level uses the previous one twice, so the tree
    has about 2^depth nodes while the graph has a handful per level."""
    x, y = sp.symbols("x y", real=True)
    e = x
    with sp.evaluate(False):
        for _ in range(depth):
            e = sp.Add(sp.Mul(sp.sin(e), x), sp.Mul(sp.cos(e), y))
    return e, x, y


def test_tree_size_counts_the_nodes_sympy_walks():
    e, _, _ = _doubling(8)
    walked = sum(1 for _ in sp.preorder_traversal(e))  # sympy's tree walk: every use of a shared node again
    assert tree_size([e], 10**9) == walked
    # Capped: the count stops a little over the limit instead of walking 2^60 nodes.
    deep, _, _ = _doubling(60)
    assert tree_size([deep], 1000) == 1001


def test_free_symbols_and_atoms_agree_with_sympy_and_scale_with_the_graph():
    e, x, y = _doubling(8)
    assert free_symbols([e]) == e.free_symbols == {x, y}
    assert atoms([e]) == e.atoms()
    deep, _, _ = _doubling(200)  # 2^200 tree nodes: only a graph walk can answer
    assert free_symbols([deep]) == {x, y}


def test_evaluated_rebuilds_an_unevaluated_expression_in_sympy_s_usual_form():
    x, y = sp.symbols("x y", real=True)
    with sp.evaluate(False):
        e = sp.Add(sp.Mul(0, x), sp.Mul(1, sp.Add(x, x)), sp.Mul(2, y), 0)
    assert e.args and e != 2 * x + 2 * y  # structurally different while unevaluated
    assert evaluated(e) == 2 * x + 2 * y
    # The same rebuild keeps shared nodes shared: the doubling chain stays a small graph.
    chain, _, _ = _doubling(40)
    assert free_symbols([evaluated(chain)]) == {x, y}
