"""Translation of sympy expressions into CasADi SX graphs.

The translation walks the sympy tree; it never generates or executes source
code (``lambdify`` would ``exec`` generated text).  Shared sub-trees are
translated once (sympy expressions are hash-consed), so the CasADi graph keeps
the sharing of the sympy expression.
"""

from __future__ import annotations

from collections.abc import Mapping

import casadi as ca
import sympy as sp

from servocon.exceptions import ModelError
from servocon.symbolic.expressions import parse_expression

_FUNCTIONS = {
    sp.sin: ca.sin,
    sp.cos: ca.cos,
    sp.tan: ca.tan,
    sp.asin: ca.asin,
    sp.acos: ca.acos,
    sp.atan: ca.atan,
    sp.sinh: ca.sinh,
    sp.cosh: ca.cosh,
    sp.tanh: ca.tanh,
    sp.exp: ca.exp,
    sp.log: ca.log,
    sp.Abs: ca.fabs,
    sp.sign: ca.sign,
}


def to_casadi(expr: sp.Basic | sp.MatrixBase, symbols: Mapping[sp.Symbol, ca.SX]) -> ca.SX:
    """Return the CasADi SX of a sympy expression or matrix.

    ``symbols`` maps every free sympy symbol to a scalar SX.  Raises
    :class:`ModelError` naming any symbol or function it cannot translate.
    """
    memo: dict[sp.Basic, ca.SX] = {}

    def walk(node: sp.Basic) -> ca.SX:
        if node in memo:
            return memo[node]
        if node.is_Symbol:
            if node not in symbols:
                raise ModelError(f"Symbol '{node}' is neither a coordinate, a velocity, an input nor a parameter.")
            result = symbols[node]
        elif node.is_Number or node.is_NumberSymbol:
            result = ca.SX(float(node))
        elif node.is_Add:
            terms = [walk(a) for a in node.args]
            result = terms[0]
            for t in terms[1:]:
                result = result + t
        elif node.is_Mul:
            factors = [walk(a) for a in node.args]
            result = factors[0]
            for fct in factors[1:]:
                result = result * fct
        elif node.is_Pow:
            base, exponent = node.args
            b = walk(base)
            if exponent == sp.Rational(1, 2):
                result = ca.sqrt(b)
            elif exponent == -1:
                result = 1 / b
            elif exponent.is_Integer and exponent > 0:
                result = b ** int(exponent)
            else:
                result = b ** walk(exponent)
        elif node.func in _FUNCTIONS:
            result = _FUNCTIONS[node.func](*[walk(a) for a in node.args])
        elif node.func is sp.atan2:
            result = ca.atan2(walk(node.args[0]), walk(node.args[1]))
        elif node.func in (sp.Min, sp.Max):
            args = [walk(a) for a in node.args]
            op = ca.fmin if node.func is sp.Min else ca.fmax
            result = args[0]
            for a in args[1:]:
                result = op(result, a)
        else:
            raise ModelError(
                f"servocon cannot compile the function '{node.func.__name__}' in '{node}'. "
                f"Rewrite it with elementary functions (sin, cos, exp, log, sqrt, powers, atan2)."
            )
        memo[node] = result
        return result

    if isinstance(expr, sp.MatrixBase):
        rows, cols = expr.shape
        out = ca.SX.zeros(rows, cols)
        for i in range(rows):
            for j in range(cols):
                out[i, j] = walk(expr[i, j])  # entries of a sympy matrix are sympy objects already
        return out
    names = {s.name: s for s in symbols if isinstance(s, sp.Symbol)}
    return walk(parse_expression(expr, names))  # text is parsed, never sympified
