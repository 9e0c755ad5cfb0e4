"""Text never runs: servocon's allow-list expression parser, at every entry point that takes expressions.

The references are sympy's own constructors (``a + b``, ``a / b``, ``sp.sin(a)`` ... on sympy objects) applied
to the same trees the tests render as text, and the sympy-input route of the same API.
"""

import builtins
import keyword
import math
import os
import re
from fractions import Fraction
from unittest import mock

import casadi as ca
import pytest
import sympy as sp
import sympy.parsing.sympy_parser
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from servocon import MechanicalModel, ModelError, RestToRest, ServoConstraintProblem
from servocon.model.mechanical import make_symbols
from servocon.symbolic.expressions import FUNCTIONS, declared_symbols, parse_expression, parse_matrix
from servocon.symbolic.parser import MAX_POWER_BITS
from servocon.symbolic.to_casadi import to_casadi

(x1, x2), (v1, v2) = make_symbols(["x1", "x2"])
m1, m2, c, d = sp.symbols("m1 m2 c d", real=True)
F = sp.Symbol("F", real=True)
PARAMETERS = {"m1": 1.0, "m2": 2.0, "c": 10.0, "d": 0.5}
NAMES = declared_symbols([x1, x2, v1, v2], [m1, m2, c, d])


def _lagrangian(**changes):
    arguments = {
        "kinetic_energy": (m1 * v1**2 + m2 * v2**2) / 2,
        "potential_energy": c * (x2 - x1) ** 2 / 2,
        "dissipation": d * (v2 - v1) ** 2 / 2,
        "input_forces": [F, 0],
    }
    arguments.update(changes)
    return MechanicalModel.from_lagrangian([x1, x2], [v1, v2], [F], parameters=PARAMETERS, **arguments)


def _matrices(**changes):
    arguments = {
        "mass_matrix": sp.diag(m1, m2),
        "dynamic_forces": [0, 0],
        "applied_forces": [c * (x2 - x1), -c * (x2 - x1)],
        "input_matrix": [[1], [0]],
    }
    arguments.update(changes)
    return MechanicalModel.from_matrices([x1, x2], [F], parameters=PARAMETERS, **arguments)


TWO_MASS = _matrices()

ENTRY_POINTS = {
    "kinetic_energy": lambda text: _lagrangian(kinetic_energy=text),
    "potential_energy": lambda text: _lagrangian(potential_energy=text),
    "dissipation": lambda text: _lagrangian(dissipation=text),
    "input_forces": lambda text: _lagrangian(input_forces=[text, 0]),
    "mass_matrix": lambda text: _matrices(mass_matrix=[[text, 0], [0, m2]]),
    "dynamic_forces": lambda text: _matrices(dynamic_forces=[0, text]),
    "applied_forces": lambda text: _matrices(applied_forces=[text, 0]),
    "input_matrix": lambda text: _matrices(input_matrix=[[text], [0]]),
    "outputs": lambda text: ServoConstraintProblem(TWO_MASS, [text], RestToRest([0.0], [1.0], duration=1.0)),
    "to_casadi": lambda text: to_casadi(text, {x1: ca.SX.sym("x1")}),
}

HOSTILE = {
    "os_system": "__import__('os').system('touch {sentinel}')",
    "attribute": "x1.__class__",
    "dunder_chain": "().__class__.__bases__[0].__subclasses__()",
    "lambda": "(lambda: __import__('os').system('touch {sentinel}'))()",
    "comprehension": "[__import__('os').system('touch {sentinel}') for _ in (1,)]",
    "f_string": "f\"{{__import__('os').system('touch {sentinel}')}}\"",
    "semicolon": "x1; __import__('os').system('touch {sentinel}')",
    "newline_statement": "x1\nimport os",
    "backticks": "`x1`",
    "cyrillic_lookalike": "\u04451 + x2",  # Cyrillic ha, looks like x
    "fullwidth_lookalike": "\uff581",  # fullwidth x
    "exec": "exec('import os; os.system(\"touch {sentinel}\")')",
    "eval": "eval('1')",
    "open": "open('{sentinel}', 'w')",
    "getattr": "getattr(x1, 'func')",
    "walrus": "(y := 1)",
    "sympy_constructor": "Symbol('x1')",
    "undeclared_name": "x1 + omega",
    "python_keyword": "x1 if x1 else x2",
    "xor_power": "x1 ^ 2",
    "power_tower": "9**9**9**9",
    "huge_power": "10**1000000",
    "nested_huge_power": "((2**64)**64)**64",
    "symbolic_exponent": "x1**x2",
    "deep_nesting": "(" * 10_000 + "x1" + ")" * 10_000,
    "deep_nesting_short": "(" * 200 + "x1" + ")" * 200,
    "unary_chain": "-" * 500 + "x1",
    "very_long": "x1 + " * 3000 + "x1",
    "huge_literal": "1" * 5000,
    "huge_decimal_exponent": "1e999999999",
    "division_by_zero": "1/0",
    "division_by_cancelled_zero": "x1/(x1 - x1)",
    "log_of_zero": "log(0)",
    "imaginary": "sqrt(-1)",
    "nan": "atan2(0, 0)",
}


@pytest.fixture
def integer_sizes(monkeypatch):
    """The bit lengths of every sympy Integer and Rational created while the fixture is active."""
    sizes = [0]
    integer_new, rational_new = sp.Integer.__new__, sp.Rational.__new__

    def integer(cls, i):
        if isinstance(i, int):
            sizes.append(abs(i).bit_length())
        return integer_new(cls, i)

    def rational(cls, p, q=None, gcd=None):
        sizes.extend(abs(n).bit_length() for n in (p, q) if isinstance(n, int))
        return rational_new(cls, p, q, gcd)

    monkeypatch.setattr(sp.Integer, "__new__", integer)
    monkeypatch.setattr(sp.Rational, "__new__", rational)
    return sizes


@pytest.mark.parametrize("entry", list(ENTRY_POINTS))
@pytest.mark.parametrize("attack", list(HOSTILE))
def test_hostile_text_is_refused_at_every_entry_point(entry, attack, tmp_path, integer_sizes):
    sentinel = tmp_path / "x"
    text = HOSTILE[attack].format(sentinel=sentinel)
    with pytest.raises(ModelError):
        ENTRY_POINTS[entry](text)
    assert not sentinel.exists()
    # No giant number was computed on the way: the largest exact number sympy made stays within the power limit.
    assert max(integer_sizes) <= MAX_POWER_BITS


def test_integer_size_probe_sees_big_numbers(integer_sizes):
    """The probe of the test above is not blind: sympy's Integer**Integer passes through it."""
    sp.Integer(2) ** 5000
    assert max(integer_sizes) == 5001


def test_hostile_coordinate_names_stay_names(tmp_path):
    """Names of coordinates, velocities and inputs become Symbols as they are; they are never parsed or run."""
    sentinel = tmp_path / "x"
    hostile = f"__import__('os').system('touch {sentinel}')"
    u = sp.Symbol(hostile + "u", real=True)
    model = MechanicalModel.from_lagrangian(
        [hostile, "x2"], ["v1", "v2"], [u], "v1**2/2 + v2**2/2", "(x2 - 1)**2/2", input_forces=[u, 0]
    )
    assert model.coordinate_names == [hostile, "x2"] and model.input_names == [hostile + "u"]
    assert not sentinel.exists()


@pytest.mark.parametrize(
    ("text", "pattern"),
    [
        (
            "x1 + foo",
            r"(?s)unknown name 'foo' at column 6:\n    x1 \+ foo\n         \^\nAllowed: .*declared names \(c, d,",
        ),
        ("x1 + foo", r"functions sin, cos, tan, .*atan2"),
        ("x1.real", r"unexpected character '\.' \(U\+002E FULL STOP\): attribute access"),
        ("x1^2", r"write \*\* for powers"),
        ("\u04451", r"U\+0445 CYRILLIC SMALL LETTER HA"),
        ("9**9**9**9", r"exponent '387420489' is too large at column 5"),
        ("1/0", r"division by zero at column 2"),
        ("sin(x1, x2)", r"sin takes 1 argument, got 2"),
        ("atan2(x1)", r"atan2 takes 2 arguments, got 1"),
        ("lambda", r"Python keyword 'lambda'"),
        ("x1(2)", r"'x1' is not a function"),
        ("2x1", r"(?s)the number '2' runs into 'x'.*Write 2\*x"),
        ("(x1 + 1", r"expected '\)' \(to close the '\(' at column 1\), found end of text"),
        ("x1\n + bar", r"unknown name 'bar' at column 4 of line 2"),
    ],
)
def test_error_messages_name_token_position_and_what_is_allowed(text, pattern):
    with pytest.raises(ModelError, match=pattern):
        parse_expression(text, NAMES)


def test_quantity_names_the_entry_and_its_allowed_names():
    """A velocity in M is refused as text, with the names M may use; as sympy, by the model's own check."""
    with pytest.raises(
        ModelError, match=r"(?s)M \(mass matrix\), entry \(1, 1\): unknown name 'x1_dot'.*\(c, d, m1, m2, x1, x2\)"
    ):
        _matrices(mass_matrix=[["m1 + x1_dot", 0], [0, "m2"]])
    with pytest.raises(ModelError, match="outputs, entry 1: unknown name 'F'"):
        ServoConstraintProblem(TWO_MASS, ["x2 + F"], RestToRest([0.0], [1.0], duration=1.0))


def test_numbers_are_exact():
    assert parse_expression("0.1", {}) == sp.Rational(1, 10)
    assert parse_expression("1e-3", {}) == sp.Rational(1, 1000)
    assert parse_expression("2.5E2", {}) == sp.Integer(250)
    assert parse_expression(".5", {}) == parse_expression("5.", {}) / 10 == sp.Rational(1, 2)
    assert parse_expression("0.5*m1*x1_dot**2", NAMES) == m1 * v1**2 / 2
    # Python numbers become what sympify makes of them, without sympify.
    assert parse_expression(3, {}) == sp.Integer(3) and parse_expression(0.1, {}) == sp.Float(0.1)
    assert parse_expression(Fraction(1, 3), {}) == sp.Rational(1, 3)


def test_precedence_and_associativity_are_pythons():
    assert parse_expression("-x1**2", NAMES) == -(x1**2)
    assert parse_expression("2**3**2", {}) == 512  # right-associative: 2**9, not 8**2 = 64
    assert parse_expression("2**-1", {}) == sp.Rational(1, 2)
    assert parse_expression("x1 - x2 - m1", NAMES) == x1 - x2 - m1
    assert parse_expression("x1 / x2 / m1", NAMES) == x1 / x2 / m1
    assert parse_expression("x1**1.5 + sqrt(x2)", NAMES) == x1 ** sp.Rational(3, 2) + sp.sqrt(x2)


def test_pi_is_a_constant_unless_declared():
    assert parse_expression("pi/2", {}) == sp.pi / 2
    pi_symbol = sp.Symbol("pi", real=True)
    assert parse_expression("pi/2", {"pi": pi_symbol}) == pi_symbol / 2


def test_sympy_input_is_returned_unchanged_and_checked():
    expression = sp.sin(x1) * m1
    assert parse_expression(expression, NAMES) is expression
    for bad in (sp.zoo * x1, sp.nan, sp.oo, sp.I * x1):
        with pytest.raises(ModelError, match="not a finite real expression"):
            parse_expression(bad, NAMES)
    for bad in (True, float("nan"), object(), sp.Eq(x1, 1), None, 1j):
        with pytest.raises(ModelError):
            parse_expression(bad, NAMES)


def test_text_models_equal_sympy_models():
    """The same two-mass model from text and from sympy: identical matrices, outputs and parameters."""
    text = _lagrangian(
        kinetic_energy="(m1*x1_dot**2 + m2*x2_dot**2)/2",
        potential_energy="c*(x2 - x1)**2/2",
        dissipation="d*(x2_dot - x1_dot)**2/2",
        input_forces=["F", "0"],
    )
    reference = _lagrangian()
    for name in ("mass_matrix", "dynamic_forces", "applied_forces", "input_matrix"):
        assert getattr(text, name) == getattr(reference, name)
    matrices = _matrices(
        mass_matrix=[["m1", 0], [0, "m2"]],
        applied_forces=["c*(x2 - x1)", "-c*(x2 - x1)"],
        input_matrix=[["1"], ["0"]],
    )
    assert matrices.mass_matrix == TWO_MASS.mass_matrix and matrices.applied_forces == TWO_MASS.applied_forces
    problem = ServoConstraintProblem(TWO_MASS, ["x2 + 0*c"], RestToRest([0.0], [1.0], duration=1.0))
    assert problem.output_function == sp.Matrix([x2])


def test_matrix_shapes_follow_sympy():
    assert parse_matrix(["x1", "x2"], NAMES).shape == (2, 1)
    assert parse_matrix([["x1", "x2"]], NAMES).shape == (1, 2)
    assert parse_matrix((e for e in ["x1", 2]), NAMES) == sp.Matrix([x1, 2])
    assert parse_matrix("x1", NAMES) == sp.Matrix([[x1]])
    with pytest.raises(ModelError, match="different lengths"):
        parse_matrix([["x1", "x2"], ["x1"]], NAMES)
    with pytest.raises(ModelError, match="mixes rows"):
        parse_matrix([["x1"], "x2"], NAMES)


def test_two_symbols_with_one_name_are_refused():
    with pytest.raises(ModelError, match="Two different symbols are named 'x1'"):
        declared_symbols([x1], [sp.Symbol("x1")])


# -- hypothesis suite A: random text never runs and never raises anything but ModelError ----------------------------

FRAGMENTS = [
    *["x1", "x2", "x1_dot", "m1", "c", "pi", *FUNCTIONS, "0", "1", "2.5", "1e3", "9", "64", "e", "E", "_", " "],
    *["(", ")", ",", "+", "-", "*", "/", "**", "^", ".", "'", '"', "`", ";", ":", "[", "]", "{", "}", "=", "@", "!"],
    *["<", ">", "%", "&", "|", "~", "#", "\\", "\n", "\t", "$", "?", "\u0445", "\uff58", "\u00b2", "\u2212", "\x00"],
    *["__import__", "__class__", "__bases__", "__subclasses__", "__globals__", "__builtins__", "os", "system"],
    *["exec", "eval", "open", "compile", "getattr", "globals", "locals", "vars", "input", "breakpoint", "f'"],
    *["Symbol", "Integer", "S", "sympify", "oo", "zoo", "nan", "I", "lambda x: x", "for", "in"],
    *keyword.kwlist,
]
# Tokens of the grammar in random order: reaches the parser's own refusals (arity, exponents, nesting, 1/0).
GRAMMAR_TOKENS = [
    *["x1", "x2", "m1", "c", "pi", "0", "1", "2.5", "1e-3", "9", "64", "65", "1e300"],
    *["+", "-", "*", "/", "**", "(", ")", ","],
    *[f"{name}(" for name in FUNCTIONS],
]
RANDOM_TEXT = st.one_of(
    st.text(max_size=40),
    st.lists(st.sampled_from(FRAGMENTS), max_size=25).map("".join),
    st.lists(st.sampled_from(GRAMMAR_TOKENS), max_size=25).map(" ".join),
)


class _Executed(BaseException):
    """Raised by the patched eval/exec/compile/parse_expr/os.system: not an Exception, so nothing swallows it."""


def _executed(*args, **kwargs):
    raise _Executed(args)


_IMPORT = builtins.__import__
_DANGEROUS_MODULES = {"os", "subprocess", "shutil", "socket", "pty", "ctypes", "importlib", "builtins"}


def _import_refusing_dangerous_modules(name, *args, **kwargs):
    """sympy imports its own modules lazily inside functions; only what text could use to act is refused."""
    if name.split(".")[0] in _DANGEROUS_MODULES:
        raise _Executed(name)
    return _IMPORT(name, *args, **kwargs)


@pytest.fixture(scope="module")
def sentinel(tmp_path_factory):
    return tmp_path_factory.mktemp("never") / "created"


# -- hypothesis suite B: random trees, rendered as text, parse to what sympy's constructors build -----------------

DECLARED = sorted(NAMES)
ONE_ARGUMENT = ["sin", "cos", "tan", "atan", "sinh", "cosh", "tanh", "exp", "abs"]
SYMPY_FUNCTION = {name: function for name, (function, _) in FUNCTIONS.items()}


@st.composite
def numbers(draw):
    """(text, exact value): integers, decimals and exponent notation."""
    mantissa = draw(st.integers(0, 999))
    style = draw(st.sampled_from(["integer", "decimal", "exponent"]))
    if style == "integer":
        return str(mantissa), Fraction(mantissa)
    if style == "decimal":
        places = draw(st.integers(1, 3))
        digits = str(mantissa).rjust(places + 1, "0")
        return f"{digits[:-places]}.{digits[-places:]}", Fraction(mantissa, 10**places)
    exponent = draw(st.integers(-4, 4))
    return f"{mantissa}e{exponent}", Fraction(mantissa) * Fraction(10) ** exponent


LEAVES = st.one_of(
    numbers().map(lambda n: ("number", *n)),
    st.sampled_from(DECLARED).map(lambda name: ("name", name)),
)


def _extend(children):
    return st.one_of(
        st.tuples(st.sampled_from(["+", "-", "*", "/"]), children, children),
        st.tuples(st.just("**"), children, st.integers(-3, 3)),
        st.tuples(st.just("neg"), children),
        st.tuples(st.sampled_from(ONE_ARGUMENT), children),
        st.tuples(st.sampled_from(["sqrt", "log"]), children),  # applied to child**2 + 1 > 0
        st.tuples(st.just("atan2"), children, children),
    )


TREES = st.recursive(LEAVES, _extend, max_leaves=10)


def render(tree, minimal: bool) -> str:
    """Text of a tree: every operation in parentheses, or only the parentheses Python's precedence needs."""
    text, _ = _render(tree, minimal)
    return text


_LEVEL = {"+": 1, "-": 1, "*": 2, "/": 2, "neg": 3, "**": 4}


def _render(tree, minimal):
    kind = tree[0]
    if kind == "number":
        return tree[1], 5
    if kind == "name":
        return tree[1], 5
    if kind in ONE_ARGUMENT:
        return f"{kind}({render(tree[1], minimal)})", 5
    if kind in ("sqrt", "log"):
        return f"{kind}(({render(tree[1], minimal)})**2 + 1)", 5
    if kind == "atan2":
        return f"atan2({render(tree[1], minimal)}, {render(tree[2], minimal)})", 5
    level = _LEVEL[kind]

    def operand(child, strictly_above):
        text, child_level = _render(child, minimal)
        needs = child_level <= level if strictly_above else child_level < level
        return f"({text})" if needs or not minimal else text

    if kind == "neg":
        text = f"-{operand(tree[1], False)}"
    elif kind == "**":
        text = f"{operand(tree[1], True)}**{tree[2]}"  # the base binds tighter than **; (a**b)**c needs parentheses
    else:
        text = f"{operand(tree[1], False)} {kind} {operand(tree[2], True)}"
    return (text if minimal else f"({text})"), level


def reference(tree):
    """(sympy value built with sympy's own operators and functions, whether a division by zero occurs)."""
    kind = tree[0]
    if kind == "number":
        return sp.Rational(tree[2].numerator, tree[2].denominator), False
    if kind == "name":
        return NAMES[tree[1]], False
    if kind == "**":
        base, bad = reference(tree[1])
        return base ** sp.Integer(tree[2]), bad or (base == 0 and tree[2] < 0)
    if kind == "neg":
        value, bad = reference(tree[1])
        return -value, bad
    if kind in ("sqrt", "log"):
        value, bad = reference(tree[1])
        return SYMPY_FUNCTION[kind](value ** sp.Integer(2) + 1), bad
    values, flags = zip(*(reference(child) for child in tree[1:]), strict=True)
    bad = any(flags)
    if kind in ONE_ARGUMENT:
        # A function value with an infinity in it (tan(atan2(c, 0)) = zoo*c) is refused by the parser even where
        # a later operation hides it from the whole ((zoo*c)**0 = 1): the text has no finite real value there.
        value = SYMPY_FUNCTION[kind](values[0])
        return value, bad or value.has(sp.zoo, sp.oo, -sp.oo, sp.nan)
    a, b = values
    if kind == "atan2":
        if bad:  # a child divides by zero: the parser refuses the text, and sympy's atan2(0, zoo) raises TypeError
            return sp.S.NaN, True
        return sp.atan2(a, b), a == 0 and b == 0
    if kind == "/":
        return a / b, bad or b == 0
    return {"+": a + b, "-": a - b, "*": a * b}[kind], bad


def _depth(tree) -> int:
    return 1 + max((_depth(child) for child in tree[1:] if isinstance(child, tuple)), default=0)


def _not_finite_real(expected) -> bool:
    """A subexpression of the reference has no finite real value.  A constant one is judged by its value, not by
    the parts sympy writes it with: atan2(1, tan(sin(1))) is -I*log((tan(sin(1)) + I)/sqrt(...)), real although
    I is not.  sympy's assumptions and evalf evaluate constants with mpmath, which overflows on towers such as
    cosh(cosh(200000)): the reference cannot decide those, and the example is dropped rather than judged."""

    def judged(a) -> bool:
        if not a.free_symbols:
            value = a.evalf(30, chop=True)
            return value.has(sp.zoo, sp.oo, -sp.oo, sp.nan) or value.is_real is not True
        return a.is_finite is False or a.is_real is False or any(judged(b) for b in a.args)

    try:
        return judged(expected)
    except OverflowError:
        assume(False)


def _overflowing_constant(tree) -> bool:
    """A constant part of the tree whose value is beyond the double range (innermost first, so that a tower is
    never evaluated past its first overflow).  The parser refuses such text; the refusal is tested by
    test_constants_beyond_the_double_range_are_refused_at_parse_time, and the example is dropped here."""
    if tree[0] in ("number", "name"):
        return False
    if any(_overflowing_constant(child) for child in tree[1:] if isinstance(child, tuple)):
        return True
    values = [reference(tree)[0]]
    if tree[0] in ("sqrt", "log"):  # rendered f(x**2 + 1): the square is a constant part of the text too
        values.append(reference(tree[1])[0] ** sp.Integer(2) + 1)
    # The parser checks the constants of sympy's form of each operation, which can hold a larger one than the
    # text: atan2(3, sinh(237)**-3) is atan(3*sinh(237)**3), 2.3e308.
    return any(_beyond_double(part) for value in values for part in sp.preorder_traversal(value))


def _beyond_double(value) -> bool:
    if value.free_symbols:
        return False
    try:
        return math.isinf(float(value))
    except (OverflowError, ZeroDivisionError):  # ZeroDivisionError: 1/log(1 + 1e-24), zero at double precision
        return True
    except (TypeError, ValueError):  # complex or undefined: judged by the finite-real check
        return False


def _check_tree(tree, minimal):
    assume(_depth(tree) <= 12)  # 12 rendered levels stay below the parser's nesting limit of 100
    assume(not _overflowing_constant(tree))
    expected, division_by_zero = reference(tree)
    text = render(tree, minimal)
    # A constant subexpression without a finite real value (tan(atan2(1, 0)) = tan(pi/2) = zoo) is refused
    # like a division by zero.
    if division_by_zero or _not_finite_real(expected):
        with pytest.raises(ModelError, match="division by zero|not a finite real number"):
            parse_expression(text, NAMES)
        return None, expected
    return parse_expression(text, NAMES), expected


@settings(max_examples=500, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(tree=TREES)
def test_parenthesized_trees_parse_to_the_sympy_reference_exactly(tree):
    """Every operation in parentheses: each parse step is one sympy operation, so the trees are identical."""
    parsed, expected = _check_tree(tree, minimal=False)
    if parsed is not None:
        assert parsed == expected, (render(tree, False), parsed, expected)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(tree=TREES)
def test_minimally_parenthesized_trees_follow_pythons_precedence(tree):
    """Only the parentheses precedence needs: the parser must group as Python does.  Chains a*b*c become one Mul,
    which sympy may group differently from (a*b)*c, so equality is checked after expansion (exact, no tolerance)."""
    parsed, expected = _check_tree(tree, minimal=True)
    if parsed is not None:
        assert parsed == expected or sp.expand(parsed - expected) == 0, (render(tree, True), parsed, expected)


@pytest.mark.parametrize("text", ["1/log(1e-24 + 1)", "x1 * log((1e4**-3)**2 + 1)**-1"])
def test_a_constant_divided_by_a_part_zero_in_double_precision_is_refused(text):
    """1 + 1e-24 is exact in sympy but 1.0 in double precision: the model's code would divide by log(1) = 0.
    (sympy's own float() of such a constant raised mpmath's bare ZeroDivisionError.)"""
    with pytest.raises(ModelError, match="divides by a part that is zero in double precision"):
        parse_expression(text, NAMES)
    assert parse_expression("1/log(1e-3 + 1)", NAMES) == 1 / sp.log(sp.Rational(1001, 1000))  # a finite one stays


def test_division_by_literal_zero_is_refused_everywhere():
    with pytest.raises(ModelError, match="division by zero"):
        parse_expression("x1 / 0", NAMES)
    with pytest.raises(ModelError, match="division by zero"):
        parse_expression("x1 * 0**-2", NAMES)
    with pytest.raises(ModelError, match="division by zero"):
        _lagrangian(potential_energy="c*x1**2/(2*0)")


# -- hypothesis suite A (continued): valid expressions with one random fragment inserted -------------------------

MUTATED_TREES = st.builds(
    lambda tree, minimal, fragment, where: (
        lambda text: text[: where % (len(text) + 1)] + fragment + text[where % (len(text) + 1) :]
    )(render(tree, minimal)),
    TREES,
    st.booleans(),
    st.sampled_from(FRAGMENTS + GRAMMAR_TOKENS + [""]),
    st.integers(0, 200),
)


@settings(max_examples=500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(pieces=st.lists(st.one_of(RANDOM_TEXT, MUTATED_TREES), min_size=1, max_size=3), payload=st.booleans())
def test_random_text_returns_an_expression_or_model_error(sentinel, pieces, payload):
    """Suite A: random text, hostile fragments and mutated valid expressions; nothing is evaluated, compiled or
    imported by text, and the only error is ModelError."""
    text = "".join(pieces)
    if payload:
        text = text + f"__import__('os').system('touch {sentinel}')"
    with (
        mock.patch.object(builtins, "eval", _executed),
        mock.patch.object(builtins, "exec", _executed),
        mock.patch.object(builtins, "compile", _executed),
        mock.patch.object(os, "system", _executed),
        mock.patch.object(builtins, "__import__", _import_refusing_dangerous_modules),
        mock.patch.object(sympy.parsing.sympy_parser, "parse_expr", _executed),
    ):
        try:
            result = parse_expression(text, NAMES)
        except ModelError:
            result = None
    assert result is None or isinstance(result, sp.Expr)
    assert not sentinel.exists()


def test_an_infinity_times_a_symbol_is_refused_though_sympy_cannot_call_it_infinite():
    # atan2(c, 0) = pi sign(c) / 2 and tan of it is zoo*c, whose is_finite is None (c might be 0).
    c = sp.Symbol("c", real=True)
    with pytest.raises(ModelError, match="'zoo\\*c' is not a finite real number"):
        parse_expression("tan(atan2(c, 0))", {"c": c})


@pytest.mark.parametrize(
    "text, overflowing",
    [
        ("cosh(cosh(200000))", "cosh(200000)"),  # a tower: refused at its first overflow, never given to mpmath
        ("exp(exp(1000))", "exp(1000)"),
        ("x * cosh(1000)", "cosh(1000)"),
        ("10 * exp(709)", "10*exp(709)"),  # each factor within range, the product e^709 * 10 = 8.2e308 not
    ],
)
def test_constants_beyond_the_double_range_are_refused_at_parse_time(text, overflowing):
    # The reference is math's own overflow: cosh(710.5) is the first cosh beyond 1.8e308.
    with pytest.raises(OverflowError):
        math.cosh(1000.0)
    with pytest.raises(ModelError, match=re.escape(overflowing) + ".*exceeds the range of double precision"):
        parse_expression(text, {"x": sp.Symbol("x", real=True)})
    # Just within range stays a number: 2 e^709 = 1.64e308 < 1.80e308.
    assert float(parse_expression("2 * exp(709)", {})) == pytest.approx(2 * math.exp(709))
