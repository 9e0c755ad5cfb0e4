"""Sympy results in the on-disk cache (:mod:`servocon.symbolic.cache`).

A sympy expression is stored as its ``srepr`` text, ``Add(Mul(Rational(1, 2), Symbol('m', real=True)), ...)``,
which is exact (a Float keeps all its digits, a Symbol its assumptions).  It is read back by walking the
parsed text, never by ``eval`` or ``sympify``: only the calls below, with literal arguments where they take
any, make an expression, so an entry written by someone else can at worst be wrong, never run code.  An entry
is stored only if it reads back equal to the value it stores.
"""

from __future__ import annotations

import ast
from collections.abc import Callable, Sequence

import sympy as sp

from servocon.symbolic.cache import MISSING, cached

# Operations and functions an entry may contain: those servocon compiles (servocon.symbolic.to_casadi), with sympy
# objects as arguments only (sympy's functions would sympify, that is parse, a text argument).
_OPERATIONS = {
    name: getattr(sp, name)
    for name in (
        *("Add", "Mul", "Pow", "sin", "cos", "tan", "asin", "acos", "atan", "atan2", "sinh", "cosh", "tanh"),
        *("exp", "log", "Abs", "sign", "Min", "Max"),
    )
}
_CONSTANTS = {"pi": sp.pi, "E": sp.E}
_DECODE_ERRORS = (ValueError, TypeError, KeyError, IndexError)


def _integer(node: ast.AST) -> int:
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
        return -_integer(node.operand)
    if isinstance(node, ast.Constant) and type(node.value) is int:
        return node.value
    raise ValueError("not an integer literal")


def _text(node: ast.AST) -> str:
    if isinstance(node, ast.Constant) and type(node.value) is str:
        return node.value
    raise ValueError("not a string literal")


def _flags(keywords: list[ast.keyword]) -> dict[str, bool]:
    flags = {}
    for keyword in keywords:
        if keyword.arg is None or not (isinstance(keyword.value, ast.Constant) and type(keyword.value.value) is bool):
            raise ValueError("a symbol's assumptions are True or False")
        flags[keyword.arg] = keyword.value.value
    return flags


def _expression(node: ast.AST) -> sp.Basic:
    if isinstance(node, ast.Name) and node.id in _CONSTANTS:
        return _CONSTANTS[node.id]
    if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)):
        raise ValueError("not an srepr call")
    name, args, keywords = node.func.id, node.args, node.keywords
    if name == "Symbol" and len(args) == 1:
        return sp.Symbol(_text(args[0]), **_flags(keywords))
    if name == "Integer" and len(args) == 1 and not keywords:
        return sp.Integer(_integer(args[0]))
    if name == "Rational" and len(args) == 2 and not keywords:
        return sp.Rational(_integer(args[0]), _integer(args[1]))
    if name == "Float" and len(args) == 1 and [k.arg for k in keywords] == ["precision"]:
        return sp.Float(_text(args[0]), precision=_integer(keywords[0].value))
    if name in _OPERATIONS and args and not keywords:
        return _OPERATIONS[name](*(_expression(a) for a in args))
    raise ValueError(f"'{name}' may not appear in a cached expression")


def expression_from_srepr(text: str) -> sp.Basic:
    """The sympy expression of ``sp.srepr`` text, made from the allowed calls only (ValueError otherwise)."""
    if not isinstance(text, str):
        raise TypeError("an expression is stored as text")
    try:
        return _expression(ast.parse(text, mode="eval").body)
    except (SyntaxError, RecursionError, MemoryError) as exc:
        raise ValueError(f"unreadable expression: {exc}") from exc


def _decode_matrices(data) -> tuple[sp.Matrix, ...]:
    if not isinstance(data, list):
        raise TypeError("matrices are stored as a list")
    matrices = []
    for item in data:
        rows, cols = (_checked_size(n) for n in item["shape"])
        entries = [expression_from_srepr(e) for e in item["entries"]]
        if len(entries) != rows * cols:
            raise ValueError("a matrix has as many entries as its shape says")
        matrices.append(sp.Matrix(rows, cols, entries))
    return tuple(matrices)


def _checked_size(n) -> int:
    if type(n) is not int or n < 0:
        raise ValueError("a matrix size is a non-negative integer")
    return n


def _encode_matrices(matrices: Sequence[sp.Matrix]):
    data = [{"shape": list(M.shape), "entries": [sp.srepr(e) for e in M]} for M in matrices]
    try:
        exact = all(a == b for a, b in zip(_decode_matrices(data), matrices, strict=True))
    except _DECODE_ERRORS:
        exact = False  # e.g. a function the reader does not accept: computed again each time
    return data if exact else MISSING


def cached_matrices(kind: str, inputs: Sequence, compute: Callable, *arguments) -> tuple[sp.Matrix, ...]:
    """``compute(*arguments)``, a tuple of sympy matrices, or its stored value; ``inputs`` are the sympy
    objects (or texts) that determine it, and are part of the entry's key as their ``srepr``."""
    parts = [x if isinstance(x, str) else sp.srepr(x) for x in inputs]
    return cached(kind, parts, compute, _encode_matrices, _decode_matrices, *arguments)


def cached_value(kind: str, inputs: Sequence, compute: Callable, valid: Callable, *arguments):
    """``compute(*arguments)``, a JSON value (numbers, lists), or its stored value where ``valid`` accepts it;
    ``inputs`` as for :func:`cached_matrices`."""

    def decode(data):
        if not valid(data):
            raise ValueError("not a value of this entry")
        return data

    parts = [x if isinstance(x, str) else sp.srepr(x) for x in inputs]
    return cached(kind, parts, compute, lambda value: value, decode, *arguments)
