"""Expressions and numbers of a model file, read by the allow-list parser with the line of their key."""

from __future__ import annotations

import math

import sympy as sp

from servocon.exceptions import ModelError, ModelFileError
from servocon.models.files.reader import FileContent
from servocon.symbolic.expressions import parse_expression

__all__ = ["number", "parsed"]


def parsed(content: FileContent, location: tuple, value, names) -> sp.Expr:
    """The sympy expression of ``value`` in ``names``, or ModelFileError at ``location``."""
    try:
        return parse_expression(value, names, what="the expression")
    except ModelFileError:
        raise
    except ModelError as exc:
        raise content.error(location, str(exc)) from None


def number(content: FileContent, location: tuple, value, names=None, values=None) -> float:
    """A constant, or an expression in the parameters ``names`` evaluated at ``values``, as a float."""
    expression = parsed(content, location, value, names or {})
    if values:
        expression = expression.subs({s: values[s.name] for s in expression.free_symbols})
    result = float(expression) if expression.is_number and expression.is_real else math.nan
    if not math.isfinite(result):
        raise content.error(location, f"{value!r} must be a finite number (or a constant expression such as pi/2).")
    return result
