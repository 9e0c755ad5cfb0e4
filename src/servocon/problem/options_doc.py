"""The documentation and signatures of ``problem.solve`` and ``problem.prepare``: those of
:func:`servocon.routes.choose.solve` and :func:`servocon.routes.choose.prepare` with the problem as ``self``, so that
``help(problem.solve)`` lists every option instead of ``**options``."""

from __future__ import annotations

import inspect

from servocon.routes import choose as solve_module

__all__ = ["method_doc", "method_signature"]


def _parameters_section(doc: str) -> str:
    """The ``Parameters`` section of a numpydoc text (empty if it has none)."""
    start = doc.find("Parameters\n----------")
    return doc[start:] if start >= 0 else ""


def method_doc(name: str, summary: str) -> str:
    """``summary``, the description of :mod:`servocon.routes.choose`'s function ``name`` and the options of
    ``solve``."""
    function = getattr(solve_module, name)
    doc = inspect.getdoc(function) or ""
    options = _parameters_section(inspect.getdoc(solve_module.solve) or "")
    body = doc if "Parameters\n----------" in doc else f"{doc}\n\n{options}"
    return f"{summary}\n\n{body}\n\nSee :func:`servocon.routes.choose.{name}`."


def method_signature(name: str) -> inspect.Signature:
    """The signature of :mod:`servocon.routes.choose`'s function ``name`` with ``self`` in place of the problem."""
    signature = inspect.signature(getattr(solve_module, name))
    parameters = list(signature.parameters.values())
    this = inspect.Parameter("self", inspect.Parameter.POSITIONAL_OR_KEYWORD)
    return signature.replace(parameters=[this, *parameters[1:]])
