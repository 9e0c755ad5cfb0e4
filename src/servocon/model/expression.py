"""Outputs given as closed-form expressions of time (:class:`Expression`), differentiated by sympy."""

from __future__ import annotations

from collections.abc import Mapping
from functools import cached_property

import numpy as np
import sympy as sp

from servocon.exceptions import ModelError, TrajectoryError
from servocon.model.trajectory import Trajectory
from servocon.symbolic.expressions import parse_expression
from servocon.symbolic.graph import free_symbols

TIME = sp.Symbol("t", real=True)
# The template's data input of an expression without parameters: one unused number, not an empty vector.  Mapped
# over a block (the compiled loop, the inputs' post-processing), an empty input made CasADi's generated C call
# casadi_copy(0, 0, 0+ i*0): an integer where a pointer belongs (gcc's -Wint-conversion; harmless, as it copies
# nothing, but a compiler that treats the warning as an error refuses the block).
DATA_SIZE_WITHOUT_PARAMETERS = 1
"""The symbol ``t`` of the expressions (text names ``t``; sympy expressions may use any real symbol named t)."""


def _time_symbol(expr: sp.Expr) -> sp.Expr:
    """``expr`` with any symbol named ``t`` replaced by :data:`TIME` (sympy's ``Symbol("t")`` has no assumptions)."""
    others = {s: TIME for s in free_symbols([expr]) if s.name == "t" and s != TIME}
    return expr.xreplace(others) if others else expr


class Expression(Trajectory):
    """Outputs ``y~_i(t)`` given as expressions of time, with exact derivatives by sympy.

    The derivatives are taken symbolically once per order and translated to CasADi: numpy evaluation and the
    compiled template of the machine-code loop and of C export are the same expression graph.  The expression
    holds from ``t0`` to ``t_end`` (the default end of a solve); it need not start at rest: a start that is not
    at rest takes its consistent state from the derivative array (unique on flat problems), and a problem with
    internal dynamics then needs an ``initial_state``.

    Binding to a problem: an output given by name is placed by the problem's output names, and the parameters
    named in ``parameters`` take the problem's values; :class:`~servocon.ServoConstraintProblem` binds the
    expression when it is given to it (``problem.with_trajectory(expression)``) and again for new parameter
    values (``with_parameters``, ``plan.run(parameters=...)``), which change only :meth:`data`: nothing is
    recompiled.

    Parameters
    ----------
    outputs : mapping or sequence
        ``{output: expression}`` with the output's index or name as key, or the expressions in output order.
        Each is text, read by servocon's allow-list parser (:mod:`servocon.symbolic.expressions`; no ``eval``)
        with ``t`` and the names in ``parameters`` as the only free names, or a sympy expression of the symbol
        ``t`` (and of those parameters), or a number.
    t_end : float
        End of the motion [s], after ``t0``.
    t0 : float, optional
        Start of the motion [s].
    parameters : sequence of str or mapping, optional
        Names of the problem's parameters the expressions use (their values come from the problem), or a
        mapping ``{name: value}`` of fixed values.

    Raises
    ------
    TrajectoryError
        Text outside the grammar or with names other than ``t`` and ``parameters``, times not finite or
        ``t_end <= t0``, outputs given twice or, on binding, unknown or missing outputs and parameters the
        problem does not have.
    """

    smoothness = None  # infinitely smooth

    def __init__(self, outputs, t_end: float, t0: float = 0.0, parameters=()):
        t0, t_end = _time("t0", t0), _time("t_end", t_end)
        if not t_end > t0:
            raise TrajectoryError(f"t_end = {t_end:g} s must be after t0 = {t0:g} s.")
        self.t_start, self.t_end = t0, t_end
        if isinstance(parameters, Mapping):
            values = {str(k): _time(f"parameter {k}", v) for k, v in parameters.items()}
            names = list(values)
        elif isinstance(parameters, str):
            raise TrajectoryError(f"parameters must be a list of names or a mapping, got the text {parameters!r}.")
        else:
            names, values = [str(n) for n in parameters], {}
        self.parameter_names = names
        self.parameter_symbols = [sp.Symbol(n, real=True) for n in names]
        self._given = parameters  # as given: a copy made by bind takes the same
        self._fixed = values  # numbers given with the expression: no problem changes them
        self._bound: dict = {}  # values taken from the problem it was bound to
        table = {"t": TIME} | {s.name: s for s in self.parameter_symbols}
        if isinstance(outputs, Mapping):
            keys = list(outputs)
            texts = list(outputs.values())
        elif isinstance(outputs, str | sp.Basic) or not hasattr(outputs, "__iter__"):
            keys, texts = [0], [outputs]
        else:
            texts = list(outputs)
            keys = list(range(len(texts)))
        if not texts:
            raise TrajectoryError("Expression needs at least one output expression.")
        if len({str(k) for k in keys}) != len(keys):
            raise TrajectoryError(f"An output is given twice: {keys}.")
        self.keys = keys
        self.expressions = [self._parse(text, table, key) for key, text in zip(keys, texts, strict=True)]
        self.n_outputs = len(self.expressions)

    def _parse(self, text, table, key) -> sp.Expr:
        try:
            expr = _time_symbol(parse_expression(text, table, what=f"the expression of output {key!r}"))
        except ModelError as exc:
            raise TrajectoryError(str(exc)) from exc
        allowed = {TIME, *self.parameter_symbols}
        unknown = sorted(s.name for s in free_symbols([expr]) - allowed)
        if unknown:
            raise TrajectoryError(
                f"The expression of output {key!r} uses {', '.join(unknown)}: only t and the parameters "
                f"named in parameters= ({', '.join(self.parameter_names) or 'none'}) may appear."
            )
        return expr

    # -- binding to a problem -------------------------------------------------------------------------
    def bind(self, output_names, parameters) -> Expression:
        names = [str(n) for n in output_names]
        order = []
        for key in self.keys:
            if isinstance(key, int | np.integer) and not isinstance(key, bool):
                if not 0 <= key < len(names):
                    raise TrajectoryError(f"Output index {key} is not one of the {len(names)} outputs {names}.")
                order.append(int(key))
            elif str(key) in names:
                order.append(names.index(str(key)))
            else:
                raise TrajectoryError(f"The expression names an output {key!r}; the problem's outputs are {names}.")
        if len(set(order)) != len(order):
            raise TrajectoryError(f"An output is given twice (by index and by name): {self.keys}.")
        missing = [names[i] for i in range(len(names)) if i not in order]
        if missing:
            raise TrajectoryError(f"The expression gives no motion for the outputs {missing}; give every output.")
        unknown = [n for n in self.parameter_names if n not in self._fixed and n not in parameters]
        if unknown:
            raise TrajectoryError(
                f"The expression uses parameters {unknown} that the problem does not have "
                f"(its parameters: {sorted(parameters)})."
            )
        values = {n: float(self._fixed.get(n, parameters.get(n))) for n in self.parameter_names}
        if order == list(range(len(order))) and values == self.bound_values:
            return self
        by_position = dict(zip(order, self.expressions, strict=True))
        bound = Expression([by_position[i] for i in range(len(names))], self.t_end, self.t_start, self._given)
        bound._bound = values
        return bound

    @property
    def bound_values(self) -> dict:
        """The parameter values the expression evaluates with (None until bound, unless given as numbers)."""
        return {n: self._fixed.get(n, self._bound.get(n)) for n in self.parameter_names}

    def data(self) -> np.ndarray:
        """The values of :attr:`parameter_names`, in that order: what a compiled block takes; one unused 0 for
        an expression of ``t`` alone (see :data:`DATA_SIZE_WITHOUT_PARAMETERS`)."""
        values = self.bound_values
        missing = [n for n, v in values.items() if v is None]
        if missing:
            raise TrajectoryError(
                f"The expression's parameters {missing} have no values: give it to a problem "
                f"(problem.with_trajectory(expression)) or give parameters={{name: value}}."
            )
        return np.array([values[n] for n in self.parameter_names] or [0.0], dtype=float)

    @property
    def structure(self) -> tuple:
        return ("Expression", self.n_outputs, tuple(sp.srepr(e) for e in self.expressions), tuple(self.parameter_names))

    @property
    def run_end(self) -> float:
        return self.t_end

    # -- derivatives --------------------------------------------------------------------------------------
    def derivative_expressions(self, order: int) -> list[list[sp.Expr]]:
        """``[[y~_1^(j), ..., y~_m^(j)] for j in 0..order]`` as sympy expressions, derived once."""
        found = self._derivative_list
        while len(found) <= order:
            found.append([sp.diff(e, TIME) for e in found[-1]])
        return found[: order + 1]

    @cached_property
    def _derivative_list(self) -> list:
        return [list(self.expressions)]

    def symbolic_template(self, order: int):
        import casadi as ca

        from servocon.symbolic.to_casadi import to_casadi

        cache = self._symbolic_templates
        if order not in cache:
            t, data = ca.SX.sym("t"), ca.SX.sym("trajectory", len(self.parameter_names) or DATA_SIZE_WITHOUT_PARAMETERS)
            table = {TIME: t} | {s: data[i] for i, s in enumerate(self.parameter_symbols)}
            rows = [to_casadi(sp.Matrix(level), table) for level in self.derivative_expressions(order)]
            cache[order] = ca.Function("y_ref", [t, data], [ca.vertcat(*rows)])
        return cache[order]

    @cached_property
    def _symbolic_templates(self) -> dict:
        return {}

    def symbolic(self, t, order: int):
        import casadi as ca

        stacked = self.symbolic_template(order)(t, ca.DM(self.data()))
        m = self.n_outputs
        return [stacked[j * m : (j + 1) * m] for j in range(order + 1)]

    def derivatives(self, t, order: int) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        if int(order) != order or order < 0:
            raise TrajectoryError(f"order must be a non-negative integer, got {order!r}.")
        function = self.symbolic_template(order)
        stacked = np.array(function.map(t.size)(t[None, :], self.data()[:, None]), dtype=float)
        return stacked.T.reshape(t.size, order + 1, self.n_outputs).transpose(1, 0, 2)

    def __repr__(self) -> str:
        text = ", ".join(f"{k!r}: '{e}'" for k, e in zip(self.keys, self.expressions, strict=True))
        return f"Expression({{{text}}}, t_end={self.t_end}, t0={self.t_start})"


def _time(what: str, value) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError) as exc:
        raise TrajectoryError(f"{what} must be a number, got {value!r}.") from exc
    if not np.isfinite(number):
        raise TrajectoryError(f"{what} must be finite, got {value!r}.")
    return number
