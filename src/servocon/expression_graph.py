"""Questions about sympy expressions answered on their graph, each shared sub-expression visited once.

sympy's own ``free_symbols``, ``has``, ``count_ops``, ``srepr`` and ``simplify`` walk an expression as a tree, so a
sub-expression used n times costs them n times.  Models built by composition (a robot's kinematics: each link's
rotation made from its parent's) are small graphs and astronomically large trees: 5 000 CasADi operations for a
6-joint arm, 10^10 nodes written out.  These functions are what servocon asks of such expressions.
"""

from __future__ import annotations

from collections.abc import Iterable

import sympy as sp


def atoms(expressions: Iterable[sp.Basic]) -> set[sp.Basic]:
    """Every atom (symbol, number, constant such as ``oo``) of the expressions."""
    seen: set[sp.Basic] = set()
    found: set[sp.Basic] = set()
    stack = list(expressions)
    while stack:
        node = stack.pop()
        if node in seen:
            continue
        seen.add(node)
        if node.args:
            stack.extend(node.args)
        else:
            found.add(node)
    return found


def free_symbols(expressions: Iterable[sp.Basic]) -> set[sp.Symbol]:
    """The symbols of the expressions (``free_symbols``, on the graph)."""
    return {a for a in atoms(expressions) if a.is_Symbol}


def tree_size(expressions: Iterable[sp.Basic], limit: int) -> int:
    """The number of nodes of the expressions written out as trees, counted up to a little over ``limit``:
    whether one of sympy's tree algorithms can run on them at all."""
    sizes: dict[sp.Basic, int] = {}
    total = 0
    for expression in expressions:
        stack = [expression]
        while stack:  # post-order without recursion: the graphs can be deeper than Python's stack
            node = stack[-1]
            if node in sizes:
                stack.pop()
                continue
            pending = [a for a in node.args if a not in sizes]
            if pending:
                stack.extend(pending)
                continue
            stack.pop()
            sizes[node] = min(limit + 1, 1 + sum(sizes[a] for a in node.args))
        total += sizes[expression]
        if total > limit:
            return limit + 1
    return total


def evaluated(expression: sp.Basic) -> sp.Basic:
    """``expression`` (built with ``sympy.evaluate(False)``) rebuilt with sympy's automatic evaluation: sums
    flattened, zeros and ones dropped, numbers combined.  Each shared node is rebuilt once; the result is
    only as large as sympy's evaluated form, so call it on expressions that are small as trees."""
    done: dict[sp.Basic, sp.Basic] = {}
    stack = [expression]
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
        done[node] = node.func(*(done[a] for a in node.args)) if node.args else node
    return done[expression]
