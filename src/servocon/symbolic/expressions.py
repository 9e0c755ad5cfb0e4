"""Expressions given as text, read by an allow-list parser that builds sympy objects directly.

``sympy.sympify`` and ``parse_expr`` hand their text to Python's ``eval``: a
model file or a string argument could run any command.  servocon therefore
reads text with its own tokenizer and recursive-descent parser.  It never calls
``sympify``, ``parse_expr``, ``eval``, ``exec``, ``compile`` or ``getattr`` on
user text; every accepted token becomes one sympy constructor call
(``sp.Integer``, ``sp.Rational``, a declared ``Symbol``, ``sp.Add``, ``sp.Mul``,
``sp.Pow`` or one of the fixed functions); the parser itself is in
:mod:`servocon.symbolic.parser`.  ``a + b``, ``a - b``, ``a*b``, ``a/b``, ``a**b`` and
``-a`` build exactly what sympy's operators build; a chain ``a*b*c`` is one ``sp.Mul(a, b, c)``
(sympy may group a numeric factor differently from ``(a*b)*c``; the value is the same).

Grammar (``a**b**c`` is ``a**(b**c)`` and ``-x**2`` is ``-(x**2)``, as in Python)::

    expression := term (("+" | "-") term)*
    term       := unary (("*" | "/") unary)*
    unary      := ("+" | "-") unary | power
    power      := atom ("**" unary)?
    atom       := number | name | function "(" expression ("," expression)* ")" | "(" expression ")"
    number     := digits ["." [digits]] [exponent] | "." digits [exponent]
    exponent   := ("e" | "E") ["+" | "-"] digits

* Numbers are exact: ``0.1`` is ``Rational(1, 10)`` and ``1e-3`` is ``Rational(1, 1000)``, so
  ``0.5*m*v**2`` equals ``m*v**2/2`` and simplifies like it.  Python ints and floats given
  instead of text become ``sp.Integer`` and ``sp.Float``, as ``sympify`` would make them.
* Names are ASCII identifiers; the allowed ones are exactly those in ``symbols``.  ``pi`` is
  the constant pi unless a symbol of that name is declared.
* Functions (:data:`FUNCTIONS`): sin cos tan asin acos atan sinh cosh tanh exp log sqrt abs
  take one argument, atan2(y, x) takes two.
* ``**`` needs a constant rational exponent with numerator and denominator of at most
  :data:`MAX_INTEGER_EXPONENT` in size (``x**2``, ``x**-1``, ``x**(1/2)``, ``x**1.5``); write
  ``exp(b*log(a))`` for a variable exponent.  ``^`` is refused (in Python it is xor).
* Refused with a :class:`ModelError` naming the token, its position and what is allowed:
  anything else (attribute access, calls of other names, strings, brackets, lambdas,
  keywords, ``;``, non-ASCII characters), text longer than :data:`MAX_TEXT_LENGTH`,
  nesting deeper than :data:`MAX_DEPTH`, number literals longer than
  :data:`MAX_NUMBER_LENGTH` or with a decimal exponent beyond :data:`MAX_LITERAL_EXPONENT`,
  constant powers whose value would exceed :data:`MAX_POWER_BITS` bits (checked before
  sympy computes them: sympy evaluates ``Integer**Integer`` at once), and values that are
  not finite real numbers: ``1/0``, ``log(0)``, ``sqrt(-1)``, ``atan2(0, 0)``.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Mapping

import numpy as np
import sympy as sp

from servocon.exceptions import ModelError
from servocon.symbolic.graph import atoms
from servocon.symbolic.parser import (
    CONSTANTS,
    FUNCTIONS,
    MAX_DEPTH,
    MAX_INTEGER_EXPONENT,
    MAX_LITERAL_EXPONENT,
    MAX_NUMBER_LENGTH,
    MAX_POWER_BITS,
    MAX_TEXT_LENGTH,
    parse_text,
)

__all__ = [
    "CONSTANTS",
    "FUNCTIONS",
    "MAX_DEPTH",
    "MAX_INTEGER_EXPONENT",
    "MAX_LITERAL_EXPONENT",
    "MAX_NUMBER_LENGTH",
    "MAX_POWER_BITS",
    "MAX_TEXT_LENGTH",
    "declared_symbols",
    "parse_expression",
    "parse_matrix",
]

# What sympy values a model may not contain: they become inf, NaN or complex numbers in the numerics.
_NON_FINITE = {sp.S.ComplexInfinity, sp.S.NaN, sp.S.Infinity, sp.S.NegativeInfinity, sp.S.ImaginaryUnit}


def declared_symbols(*groups: Iterable[sp.Symbol]) -> dict[str, sp.Symbol]:
    """The name -> Symbol table of the given symbol groups (coordinates, velocities, inputs, ...).

    Two different symbols with one name would make text ambiguous: ModelError.
    """
    table: dict[str, sp.Symbol] = {}
    for group in groups:
        for symbol in group:
            if table.setdefault(symbol.name, symbol) != symbol:
                raise ModelError(
                    f"Two different symbols are named '{symbol.name}' ({table[symbol.name]!r} and {symbol!r} "
                    f"with other assumptions); give every coordinate, velocity, input and parameter its own name."
                )
    return table


def parse_expression(value, symbols: Mapping[str, sp.Symbol], *, what: str = "expression") -> sp.Expr:
    """Return the sympy expression of ``value``: text (see the module docstring), a number, or a sympy Expr.

    ``symbols`` maps every name the text may use to its Symbol.  sympy expressions are returned
    unchanged; Python ints become ``sp.Integer`` and floats ``sp.Float``.  Anything else, and every
    text outside the grammar, raises :class:`ModelError` saying where and what is allowed.
    """
    if isinstance(value, str):
        return parse_text(value, symbols, what)
    if isinstance(value, sp.Basic):
        if not isinstance(value, sp.Expr):
            raise ModelError(f"{what} must be a scalar expression, got the sympy {type(value).__name__} {value}.")
        if atoms([value]) & _NON_FINITE:
            raise ModelError(f"{what} = {value} is not a finite real expression (it contains zoo, nan, oo or I).")
        return value
    if isinstance(value, bool | np.bool_):
        raise ModelError(f"{what} must be an expression or a number, got the boolean {value!r}.")
    if isinstance(value, numbers.Integral):
        return sp.Integer(int(value))
    if isinstance(value, numbers.Rational):
        return sp.Rational(int(value.numerator), int(value.denominator))
    if isinstance(value, numbers.Real):
        number = float(value)
        if not math.isfinite(number):
            raise ModelError(f"{what} = {value!r} is not a finite number.")
        return sp.Float(number)
    raise ModelError(
        f"{what} must be text, a number or a sympy expression, got {type(value).__name__} {_shorten(repr(value))}."
    )


def parse_matrix(value, symbols: Mapping[str, sp.Symbol], *, what: str = "matrix") -> sp.Matrix:
    """Return the sympy Matrix of ``value``, each entry read by :func:`parse_expression`.

    ``value`` is a sympy or numpy matrix, a list of entries (a column, as for ``sp.Matrix``),
    a list of equally long rows, or one entry (a 1x1 matrix).  Entries may be text.
    """
    if isinstance(value, sp.MatrixBase):
        if atoms(value) & _NON_FINITE or not all(isinstance(e, sp.Expr) for e in value):  # one pass; entries if bad
            for i in range(value.rows):
                for j in range(value.cols):
                    parse_expression(value[i, j], symbols, what=f"{what}, entry ({i + 1}, {j + 1})")
        return sp.Matrix(value)
    if isinstance(value, np.ndarray):
        value = value.tolist()
    elif isinstance(value, Iterable) and not isinstance(value, str | sp.Basic | Mapping):
        value = list(value)  # a generator or another iterable of entries
    if not isinstance(value, list | tuple):
        return sp.Matrix([[parse_expression(value, symbols, what=what)]])
    rows = [row.tolist() if isinstance(row, np.ndarray) else row for row in value]
    nested = [isinstance(row, list | tuple) for row in rows]
    if not any(nested):
        return sp.Matrix([parse_expression(e, symbols, what=f"{what}, entry {i + 1}") for i, e in enumerate(rows)])
    if not all(nested):
        raise ModelError(f"{what} mixes rows (lists) and single entries; give a list of entries or a list of rows.")
    lengths = sorted({len(row) for row in rows})
    if len(lengths) > 1:
        raise ModelError(f"The rows of {what} have different lengths {lengths}; every row needs the same length.")
    return sp.Matrix(
        [
            [parse_expression(e, symbols, what=f"{what}, entry ({i + 1}, {j + 1})") for j, e in enumerate(row)]
            for i, row in enumerate(rows)
        ]
    )


def _shorten(text: str, limit: int = 80) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."
