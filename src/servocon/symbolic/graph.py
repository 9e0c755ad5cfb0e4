"""Questions about sympy expressions answered on their graph, each shared sub-expression visited once.

sympy's own ``free_symbols``, ``has``, ``count_ops``, ``srepr`` and ``simplify`` walk an expression as a tree, so a
sub-expression used n times costs them n times.  Models built by composition (a robot's kinematics: each link's
rotation made from its parent's) are small graphs and astronomically large trees: 5 000 CasADi operations for a
6-joint arm, 10^10 nodes written out.  These functions are what servocon asks of such expressions.
"""

from __future__ import annotations

from collections.abc import Iterable

import sympy as sp


def post_order(expressions: Iterable[sp.Basic]):
    """Every node of the expressions once, each after its arguments (iteratively: the graphs can be deeper than
    Python's stack)."""
    done: set[sp.Basic] = set()
    stack = list(expressions)
    while stack:
        node = stack[-1]
        if node in done:
            stack.pop()
            continue
        pending = [a for a in node.args if a not in done]
        if pending:
            stack.extend(pending)
            continue
        stack.pop()
        done.add(node)
        yield node


def atoms(expressions: Iterable[sp.Basic]) -> set[sp.Basic]:
    """Every atom (symbol, number, constant such as ``oo``) of the expressions."""
    return {node for node in post_order(expressions) if not node.args}


def free_symbols(expressions: Iterable[sp.Basic]) -> set[sp.Symbol]:
    """The symbols of the expressions (``free_symbols``, on the graph)."""
    return {a for a in atoms(expressions) if a.is_Symbol}


def tree_size(expressions: Iterable[sp.Basic], limit: int) -> int:
    """The number of nodes of the expressions written out as trees, counted up to a little over ``limit``:
    whether one of sympy's tree algorithms can run on them at all."""
    expressions = list(expressions)
    sizes: dict[sp.Basic, int] = {}
    for node in post_order(expressions):
        sizes[node] = min(limit + 1, 1 + sum(sizes[a] for a in node.args))
    return min(limit + 1, sum(sizes[e] for e in expressions))


def small_as_tree(expressions: Iterable[sp.Basic], limit: int) -> bool:
    """Whether the expressions written out as trees have at most ``limit`` nodes: whether one of sympy's tree
    algorithms (``simplify``, ``srepr``, printing, ``subs``) may run on them."""
    return tree_size(expressions, limit) <= limit


def evaluated(expression: sp.Basic) -> sp.Basic:
    """``expression`` (built with ``sympy.evaluate(False)``) rebuilt with sympy's automatic evaluation: sums
    flattened, zeros and ones dropped, numbers combined.  Each shared node is rebuilt once; the result is
    only as large as sympy's evaluated form, so call it on expressions that are small as trees."""
    rebuilt: dict[sp.Basic, sp.Basic] = {}
    for node in post_order([expression]):
        rebuilt[node] = node.func(*(rebuilt[a] for a in node.args)) if node.args else node
    return rebuilt[expression]


PRINTABLE_NODES = 2_000


def readable(expression: sp.Basic) -> str:
    """``str(expression)``, or for an expression too large to print as a tree, how large it is as a graph."""
    if small_as_tree([expression], PRINTABLE_NODES):
        return str(expression)
    return f"<an expression of {sum(1 for _ in post_order([expression]))} shared nodes, too large to print>"
