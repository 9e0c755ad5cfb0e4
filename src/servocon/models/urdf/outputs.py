"""Outputs of a URDF model: joint names, frame position components and expressions in them.

``frame("tool0").x`` (or ``tool0.x`` for a link named ``tool0``) is the x component of the origin of the
link frame ``tool0`` in the world.  The text is rewritten to a placeholder name per component by a regular
expression and then read by the allow-list parser (:mod:`servocon.symbolic.expressions`); nothing is evaluated.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence

import sympy as sp

from servocon.exceptions import ModelError
from servocon.models.urdf.dynamics import Body
from servocon.problem.definition import SYMBOLIC_OUTPUT_NODES
from servocon.symbolic.expressions import parse_expression
from servocon.symbolic.graph import evaluated, small_as_tree

_FRAME_CALL = re.compile(r"""frame\(\s*(["'])([A-Za-z_][A-Za-z0-9_]*)\1\s*\)\.([xyz])\b""", re.ASCII)
_AXES = {"x": 0, "y": 1, "z": 2}
# One frame component alone, long or short form: its unit is m.
FRAME_COMPONENT = r"""frame\(\s*(["'])[A-Za-z_][A-Za-z0-9_]*\1\s*\)\.[xyz]|[A-Za-z_][A-Za-z0-9_]*\.[xyz]"""


def _placeholder(link: str, component: str) -> str:
    return f"frame__{link}__{component}"


def _rewritten(text: str, links: Sequence[str]) -> str:
    text = _FRAME_CALL.sub(lambda m: _placeholder(m.group(2), m.group(3)), text)
    # Longest names first, so that a link 'tool' does not take the text of 'tool0.x'.
    for link in sorted(links, key=len, reverse=True):
        text = re.sub(
            rf"(?<![A-Za-z0-9_.]){re.escape(link)}\.([xyz])\b",
            lambda m, link=link: _placeholder(link, m.group(1)),
            text,
        )
    return text


def output_expressions(
    outputs: Sequence, coordinates: Mapping[str, sp.Symbol], frames: Mapping[str, Body]
) -> list[sp.Expr]:
    """The sympy expressions ``Phi(q)`` of ``outputs`` (text or sympy expressions in the coordinates)."""
    components = {
        _placeholder(link, axis): frame.position[index]
        for link, frame in frames.items()
        for axis, index in _AXES.items()
    }
    placeholders = {name: sp.Symbol(name, real=True) for name in components}
    names = {**placeholders, **coordinates}
    expressions = []
    for i, output in enumerate(outputs):
        if not isinstance(output, str):
            expressions.append(parse_expression(output, coordinates, what=f"output {i + 1}"))
            continue
        text = _rewritten(output, list(frames))
        unknown = re.search(r"(?<![A-Za-z0-9_.])([A-Za-z_][A-Za-z0-9_]*)\.[xyz]\b", text)
        if unknown:
            raise ModelError(
                f"Output {output!r} names the frame '{unknown.group(1)}', which is no link of the URDF. "
                f"Links: {', '.join(frames)}."
            )
        for match in re.finditer(r"frame__([A-Za-z0-9_]+?)__[xyz]", text):
            if match.group(0) not in components:
                raise ModelError(
                    f"Output {output!r} names the frame '{match.group(1)}', which is no link of the URDF. "
                    f"Links: {', '.join(frames)}."
                )
        expression = parse_expression(text, names, what=f"output {i + 1} ({output!r})")
        with sp.evaluate(False):  # the components are graphs: put them in without re-evaluating them
            expression = expression.xreplace(
                {placeholders[s.name]: components[s.name] for s in expression.free_symbols if s.name in components}
            )
        # Small enough for sympy to differentiate: in its evaluated form; larger ones stay graphs (CasADi's).
        expressions.append(evaluated(expression) if small_as_tree([expression], SYMBOLIC_OUTPUT_NODES) else expression)
    return expressions
