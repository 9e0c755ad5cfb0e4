"""The tokenizer and precedence-climbing parser behind :mod:`servocon.symbolic.expressions` (grammar and limits there).

Each accepted token becomes one sympy constructor call; nothing here evaluates, compiles or looks up
attributes by the text it reads.
"""

from __future__ import annotations

import keyword
import math
import re
import sys
import unicodedata
from collections.abc import Mapping

import sympy as sp

from servocon.exceptions import ModelError
from servocon.symbolic.graph import post_order

# A page of formulas: far above the longest entry of any model, small enough that reading it is instant.
MAX_TEXT_LENGTH = 10_000
# Nesting of parentheses, signs and powers; keeps the parser's recursion far below Python's stack limit.
MAX_DEPTH = 100
# Characters of one number literal: more digits than a double or any measured constant carries.
MAX_NUMBER_LENGTH = 40
# |e| in literals such as 1.5e-3: the range of IEEE doubles, where every model value goes in the end.
MAX_LITERAL_EXPONENT = 308
# |numerator| and denominator of a power's exponent: beyond every power law of mechanics.
MAX_INTEGER_EXPONENT = 64
# Bits of a constant a**n computed exactly; 9**9**9 would need ~1.2e9 bits and is refused before sympy starts.
MAX_POWER_BITS = 4096
# The largest finite double as an integer: exact constants beyond it cannot become numbers in a model.
_FLOAT_MAX = int(sys.float_info.max)
# How many allowed names an error message lists before it abbreviates.
_NAMES_LISTED = 40

FUNCTIONS: dict[str, tuple[object, int]] = {
    "sin": (sp.sin, 1),
    "cos": (sp.cos, 1),
    "tan": (sp.tan, 1),
    "asin": (sp.asin, 1),
    "acos": (sp.acos, 1),
    "atan": (sp.atan, 1),
    "sinh": (sp.sinh, 1),
    "cosh": (sp.cosh, 1),
    "tanh": (sp.tanh, 1),
    "exp": (sp.exp, 1),
    "log": (sp.log, 1),
    "sqrt": (sp.sqrt, 1),
    "abs": (sp.Abs, 1),
    "atan2": (sp.atan2, 2),
}
"""The functions text may call: name -> (sympy function, number of arguments)."""

# The same functions in double precision, for the range check of constant arguments.
DOUBLE_FUNCTIONS = {
    "sin": math.sin, "cos": math.cos, "tan": math.tan, "asin": math.asin, "acos": math.acos, "atan": math.atan,
    "sinh": math.sinh, "cosh": math.cosh, "tanh": math.tanh, "exp": math.exp, "log": math.log, "sqrt": math.sqrt,
    "abs": abs, "atan2": math.atan2,
}  # fmt: skip

CONSTANTS = {"pi": sp.pi}
"""Named constants, used where no symbol of that name is declared."""

_NUMBER = re.compile(r"(?P<int>[0-9]*)(?:\.(?P<frac>[0-9]*))?(?:[eE](?P<exp>[+-]?[0-9]+))?", re.ASCII)
_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*", re.ASCII)
_OPERATORS = ("**", "+", "-", "*", "/", "(", ")", ",")
_WHITESPACE = " \t\r\n"
_HINTS = {
    "^": "write ** for powers (^ is not a power)",
    ".": "attribute access and methods are not expressions",
    "[": "indexing and lists are not expressions",
    "=": "assignments and comparisons are not expressions",
    ";": "only one expression, no statements",
    "'": "strings are not expressions",
    '"': "strings are not expressions",
}


def parse_text(text: str, symbols: Mapping[str, sp.Symbol], what: str) -> sp.Expr:
    """The sympy expression of ``text`` (see :mod:`servocon.symbolic.expressions`), or ModelError."""
    return _Parser(text, symbols, what).parse()


def _shorten(text: str, limit: int = 80) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _largest_bits(expr: sp.Expr) -> int:
    """Bits of the largest numerator or denominator among the exact numbers in ``expr``."""
    return max((max(r.p.bit_length(), r.q.bit_length()) for r in expr.atoms(sp.Rational)), default=0)


def _double(expr: sp.Expr) -> float | None:
    """``expr``'s value as a double (inf where it overflows), 0.0 where it has none (complex, undefined), None
    where evaluating it divides by a part that is zero at double precision: ``1/log(1 + 1e-24)``, whose
    ``1 + 1e-24`` rounds to 1 (mpmath raises ZeroDivisionError; the model's code would compute inf)."""
    try:
        return float(expr)
    except OverflowError:
        return math.inf
    except ZeroDivisionError:
        return None
    except (TypeError, ValueError):
        return 0.0


def _brief(expr: sp.Expr) -> str:
    """A short text of ``expr`` for an error message (Python refuses to print ints of > 4300 digits)."""
    bits = _largest_bits(expr)
    return f"a constant with a {bits}-bit number" if bits > 1000 else repr(_shorten(str(expr)))


class _Token:
    __slots__ = ("kind", "text", "position", "value")

    def __init__(self, kind: str, text: str, position: int, value: sp.Expr | None = None):
        # kind: number, name, op or end; value: the sympy number of a number token
        self.kind, self.text, self.position, self.value = kind, text, position, value


class _Parser:
    """One text, read once: tokens, then precedence climbing that builds the sympy tree."""

    def __init__(self, text: str, symbols: Mapping[str, sp.Symbol], what: str):
        self.text, self.symbols, self.what = text, symbols, what
        self.tokens: list[_Token] = []
        self.index = 0
        self.depth = 0

    # -- errors ------------------------------------------------------------------
    def fail(self, position: int, problem: str, allowed: str | None = None):
        before = self.text.rfind("\n", 0, position) + 1
        line = self.text.count("\n", 0, position) + 1
        where = f"column {position - before + 1}" + (f" of line {line}" if "\n" in self.text else "")
        start = max(position - 30, 0)
        excerpt = "".join(c if c.isprintable() else " " for c in self.text[start : position + 30])
        raise ModelError(
            f"{self.what}: {problem} at {where}:\n    {excerpt}\n    {' ' * (position - start)}^\n"
            f"{allowed or self.allowed()}"
        )

    def allowed(self) -> str:
        names = sorted(name for name in self.symbols if _NAME.fullmatch(name))  # the others cannot be written
        listed = ", ".join(names[:_NAMES_LISTED]) + (
            f" and {len(names) - _NAMES_LISTED} more" if len(names) > _NAMES_LISTED else ""
        )
        return (
            f"Allowed: numbers, the declared names ({listed or 'none'}), the constant pi, + - * / ** and "
            f"parentheses, and the functions {', '.join(FUNCTIONS)}."
        )

    # -- tokens -------------------------------------------------------------------
    def tokenize(self) -> None:
        text, position = self.text, 0
        while position < len(text):
            char = text[position]
            if char in _WHITESPACE:
                position += 1
            elif char.isascii() and (char.isdigit() or (char == "." and text[position + 1 : position + 2].isdigit())):
                position = self.read_number(position)
            elif _NAME.match(text, position):
                name = _NAME.match(text, position).group()
                self.tokens.append(_Token("name", name, position))
                position += len(name)
            elif text.startswith(_OPERATORS, position):
                op = "**" if text.startswith("**", position) else char
                self.tokens.append(_Token("op", op, position))
                position += len(op)
            else:
                code = f"U+{ord(char):04X} {unicodedata.name(char, 'unnamed character')}"
                self.fail(position, f"unexpected character {char!r} ({code})" + _hint(_HINTS.get(char)))
        self.tokens.append(_Token("end", "", len(text)))

    def read_number(self, position: int) -> int:
        match = _NUMBER.match(self.text, position)
        literal = match.group()
        end = match.end()
        if end < len(self.text) and (self.text[end].isalnum() or self.text[end] in "_."):
            self.fail(end, f"the number {literal!r} runs into {self.text[end]!r}", "Write 2*x, not 2x; 1e3, not 1e.")
        if len(literal) > MAX_NUMBER_LENGTH:
            self.fail(position, f"a number literal of {len(literal)} characters (at most {MAX_NUMBER_LENGTH})")
        exponent = int(match.group("exp") or 0)
        if abs(exponent) > MAX_LITERAL_EXPONENT:
            self.fail(position, f"the decimal exponent {exponent} of {literal!r} (|e| <= {MAX_LITERAL_EXPONENT})")
        digits = (match.group("int") or "") + (match.group("frac") or "")
        exponent -= len(match.group("frac") or "")
        mantissa = int(digits)
        number = sp.Integer(mantissa * 10**exponent) if exponent >= 0 else sp.Rational(mantissa, 10**-exponent)
        self.tokens.append(_Token("number", literal, position, number))
        return end

    # -- grammar --------------------------------------------------------------------
    @property
    def token(self) -> _Token:
        return self.tokens[self.index]

    def take(self) -> _Token:
        token = self.tokens[self.index]
        self.index += 1
        return token

    def is_op(self, *ops: str) -> bool:
        return self.token.kind == "op" and self.token.text in ops

    def parse(self) -> sp.Expr:
        if len(self.text) > MAX_TEXT_LENGTH:
            raise ModelError(
                f"{self.what} is {len(self.text)} characters long; at most {MAX_TEXT_LENGTH} are read. "
                f"Split the expression, or declare parts of it as parameters."
            )
        self.tokenize()
        if self.token.kind == "end":
            self.fail(0, "empty text")
        try:
            result = self.expression()
        except RecursionError:  # sympy's own recursion on a deep tree; the parser's depth is bounded
            self.fail(0, "an expression nested too deeply for sympy")
        if self.token.kind != "end":
            self.fail(self.token.position, f"unexpected {self.describe(self.token)} after a complete expression")
        for number in result.atoms(sp.Rational):
            if abs(number.p) > _FLOAT_MAX * number.q:
                self.fail(0, f"{_brief(number)} exceeds the range of double precision (about 1.8e308)")
        for node in post_order([result]):  # constant sums, products and powers of in-range parts: 10*exp(709)
            if not node.args or node.free_symbols:
                continue
            value = _double(node)
            if value is None:
                self.fail(0, f"the constant {_brief(node)} divides by a part that is zero in double precision "
                          "(a sum such as 1 + 1e-24 rounds to 1); write the constant's value instead")  # fmt: skip
            if math.isinf(value):
                self.fail(0, f"the constant {_brief(node)} exceeds the range of double precision (about 1.8e308)")
        return result

    def expression(self) -> sp.Expr:
        terms = [self.term()]
        while self.is_op("+", "-"):
            sign = self.take().text
            term = self.term()
            terms.append(term if sign == "+" else -term)  # a - b is Add(a, -b), as sympy's operators make it
        return terms[0] if len(terms) == 1 else sp.Add(*terms)

    def term(self) -> sp.Expr:
        factors = [self.unary()]
        while self.is_op("*", "/"):
            op = self.take()
            factor = self.unary()
            if op.text == "/":
                if factor.is_zero:
                    self.fail(op.position, "division by zero")
                factor = self.checked(sp.Pow(factor, sp.S.NegativeOne), op)  # a / b is Mul(a, Pow(b, -1))
            factors.append(factor)
        return factors[0] if len(factors) == 1 else sp.Mul(*factors)

    def unary(self) -> sp.Expr:
        self.depth += 1
        if self.depth > MAX_DEPTH:
            self.fail(self.token.position, f"nesting deeper than {MAX_DEPTH} levels")
        if self.is_op("+", "-"):
            sign = self.take().text
            operand = self.unary()
            result = operand if sign == "+" else -operand
        else:
            result = self.power()
        self.depth -= 1
        return result

    def power(self) -> sp.Expr:
        base = self.atom()
        if not self.is_op("**"):
            return base
        op = self.take()
        exponent = self.unary()
        if not exponent.is_Rational:
            self.fail(
                op.position,
                f"the exponent {_brief(exponent)} is not a constant rational number",
                "Powers need constant exponents such as 2, -1, 1/2 or 1.5; write exp(b*log(a)) for a**b.",
            )
        if abs(exponent.p) > MAX_INTEGER_EXPONENT or exponent.q > MAX_INTEGER_EXPONENT:
            self.fail(
                op.position,
                f"the exponent {_brief(exponent)} is too large",
                f"Exponents p/q need |p| <= {MAX_INTEGER_EXPONENT} and q <= {MAX_INTEGER_EXPONENT}.",
            )
        # sympy computes the powers of the numbers in the base at once (also (2*x)**n = 2**n*x**n): bound them first.
        if _largest_bits(base) * abs(exponent.p) > MAX_POWER_BITS:
            self.fail(
                op.position,
                f"the power of {_brief(base)} to {exponent} would need more than {MAX_POWER_BITS} bits",
                "Exact constants are limited in size; write large numbers in decimal exponent form.",
            )
        if base.is_zero and exponent.is_negative:
            self.fail(op.position, "division by zero (0 to a negative power)")
        return self.checked(sp.Pow(base, exponent), op)

    def atom(self) -> sp.Expr:
        token = self.take()
        if token.kind == "number":
            return token.value
        if token.kind == "name":
            return self.name(token)
        if token.kind == "op" and token.text == "(":
            inner = self.expression()
            self.expect(")", token)
            return inner
        self.fail(token.position, f"unexpected {self.describe(token)}; expected a number, a name or '('")

    def name(self, token: _Token) -> sp.Expr:
        called = self.is_op("(")
        if token.text in self.symbols and not called:
            return self.symbols[token.text]
        if token.text in FUNCTIONS and called:
            return self.call(token)
        if token.text in CONSTANTS and not called:
            return CONSTANTS[token.text]
        if called:
            self.fail(token.position, f"'{token.text}' is not a function one may call")
        if token.text in FUNCTIONS:
            self.fail(token.position, f"the function '{token.text}' needs its argument in parentheses")
        kind = "Python keyword" if keyword.iskeyword(token.text) else "unknown name"
        self.fail(token.position, f"{kind} '{token.text}'")

    def call(self, token: _Token) -> sp.Expr:
        function, arity = FUNCTIONS[token.text]
        opening = self.take()
        arguments = [self.expression()]
        while self.is_op(","):
            self.take()
            arguments.append(self.expression())
        self.expect(")", opening)
        if len(arguments) != arity:
            self.fail(
                token.position, f"{token.text} takes {arity} argument{'s' if arity > 1 else ''}, got {len(arguments)}"
            )
        self.check_constant_range(token, arguments)
        return self.checked(function(*arguments), token)

    def check_constant_range(self, token: _Token, arguments: list) -> None:
        """Refuse a function of constants whose value overflows a double (cosh(1000), cosh(cosh(200000))):
        decided in double precision from the arguments, each already within range, innermost first, so a tower
        is refused at its first overflow and never handed to mpmath."""
        if any(argument.free_symbols for argument in arguments):
            return
        try:
            values = [float(argument) for argument in arguments]
            DOUBLE_FUNCTIONS[token.text](*values)
        except OverflowError:
            self.fail(token.position, f"the value of {token.text}({', '.join(map(str, arguments))}) exceeds the "
                      "range of double precision (about 1.8e308)")  # fmt: skip
        except (ValueError, TypeError, ZeroDivisionError):
            return  # outside the real domain or complex: the finite-real check below says so

    def expect(self, op: str, opening: _Token) -> None:
        if not self.is_op(op):
            self.fail(
                self.token.position,
                f"expected '{op}' (to close the '(' at column {opening.position + 1}), "
                f"found {self.describe(self.token)}",
            )
        self.take()

    def checked(self, value: sp.Expr, token: _Token) -> sp.Expr:
        """Refuse a power or function value that is not a finite real number (1/0, log(0), sqrt(-1), ...)."""
        if (
            value is sp.S.NaN
            or value.is_finite is False
            or value.is_extended_real is False
            or value.has(*_INFINITIES)  # zoo*c: not known to be infinite (c may be 0), but no finite value
        ):
            self.fail(token.position, f"the value {_brief(value)} is not a finite real number")
        return value

    @staticmethod
    def describe(token: _Token) -> str:
        return "end of text" if token.kind == "end" else f"{token.kind} '{token.text}'"


_INFINITIES = (sp.S.ComplexInfinity, sp.S.NaN, sp.S.Infinity, sp.S.NegativeInfinity)


def _hint(text: str | None) -> str:
    return f": {text}" if text else ""
