"""Machine code compiled in pieces (servocon.symbolic.split_compile) rounds exactly as CasADi's virtual machine.

The reference is CasADi's own virtual machine evaluating the same function: the pieces must give its numbers
to the last bit, for every scalar operation CasADi writes into generated C and for values that cross many
pieces.  And code the cutter does not understand is compiled whole, as CasADi wrote it.
"""

from __future__ import annotations

import re

import casadi as ca
import numpy as np
import pytest

from servocon.symbolic import jit, split_compile

pytestmark = pytest.mark.skipif(not jit.compiler_available(), reason="needs a C compiler")


def _every_operation(x: ca.SX) -> list[ca.SX]:
    """One of each scalar operation CasADi's code generator writes (operators, math library, its helpers)."""
    a, b, c = x[0], x[1], x[2]
    return [
        a**2, ca.fmin(a, b), ca.fmax(a, b), ca.sign(a), ca.if_else(a > 0, b, c), ca.fabs(a), ca.fabs(a) ** b,
        a**3, ca.fabs(b) ** 0.5, ca.atan2(a, b), ca.floor(a), ca.tanh(a), ca.exp(a), ca.log(ca.fabs(b) + 1),
        ca.sqrt(ca.fabs(c)), 1 / a, -b, ca.logic_and(a > 0, b < 0), a == b, ca.fmod(a, b), ca.hypot(a, b),
        ca.erf(a), ca.log1p(ca.fabs(a)), ca.expm1(a), ca.cosh(a), ca.asin(ca.tanh(a)), ca.copysign(a, b),
        ca.logic_or(a > 0, b < 0), ca.logic_not(a > 1), a != b, ca.sin(a) * ca.cos(b) - ca.sin(b) * ca.cos(a),
    ]  # fmt: skip


def _tangled(x: ca.SX, steps: int, seed: int) -> ca.SX:
    """A long chain of products, sums and quotients of earlier values chosen at random: many values are read
    far from where they were made, so they cross the pieces' boundaries."""
    rng = np.random.default_rng(seed)
    values = [x[i] for i in range(x.numel())]
    for _ in range(steps):
        i, j = rng.integers(len(values), size=2)
        kind = rng.integers(4)
        u, w = values[i], values[j]
        values.append([u * w, u + w, u - w, u / (1 + w * w)][kind])
        values[i] = ca.sin(values[i])  # the old value dies here: the variable is reused
    return ca.vertcat(*values[-40:])


def _generated(function: ca.Function, directory) -> str:
    """The C that CasADi generates for ``function``."""
    generator = ca.CodeGenerator(f"{function.name()}.c")
    generator.add(function)
    generator.generate(str(directory) + "/")
    return (directory / f"{function.name()}.c").read_text()


def _bitwise(function: ca.Function, compiled: ca.Function, rng) -> None:
    for _ in range(20):
        x = rng.standard_normal(function.size1_in(0)) * rng.choice([1e-3, 1.0, 1e3])
        exact, machine = np.array(function(x)), np.array(compiled(x))
        assert np.array_equal(exact, machine, equal_nan=True)  # exact: the same operations, rounded alike


def test_pieces_round_as_the_virtual_machine(tmp_path, monkeypatch):
    monkeypatch.setattr(jit, "SPLIT_LINES", 40)  # small pieces: every function here is cut many times
    monkeypatch.setattr(jit, "SPLIT_LONGER", 0)
    x = ca.SX.sym("x", 3)
    expressions = ca.vertcat(*_every_operation(x), _tangled(x, 1500, seed=1))
    function = ca.Function("tangled", [x], [expressions])
    source = _generated(function, tmp_path)
    assert split_compile.split(source, 40, 6, longer=10**6) is None  # only longer functions are cut
    cut = split_compile.split(source, 40, 6)
    assert cut is not None and len(cut[1]) == 6  # it was cut, into as many units as asked
    # About 1,400 statements in pieces of 40: some 35 pieces, each called in turn.
    assert len(re.findall(r"servocon_casadi_f0_part\d+\(arg, res, x\);", cut[0])) >= 30
    compiled = jit.compile_to(function, tmp_path / "tangled.so")
    _bitwise(function, compiled, np.random.default_rng(0))


@pytest.mark.parametrize("level", ["O0", "O3"])
def test_levels_of_the_pieces_change_no_bit(tmp_path, monkeypatch, level):
    """At -O0 and at -O3 (vectorized) the pieces give the same bits."""
    monkeypatch.setattr(jit, "SPLIT_LINES", 200)
    monkeypatch.setattr(jit, "SPLIT_LONGER", 0)
    monkeypatch.setattr(jit, "SPLIT_LEVEL", level)
    x = ca.SX.sym("x", 6)
    function = ca.Function("tangled", [x], [_tangled(x, 3000, seed=2)])
    assert (
        len(re.findall(r"_part\d+\(arg, res, x\);", split_compile.split(_generated(function, tmp_path), 200, 2)[0]))
        >= 5
    )
    compiled = jit.compile_to(function, tmp_path / f"tangled-{level}.so")
    _bitwise(function, compiled, np.random.default_rng(1))


def test_code_it_does_not_understand_stays_whole(tmp_path):
    x = ca.MX.sym("x", 3)
    inner = ca.Function("inner", [x], [ca.mtimes(ca.DM.ones(3, 3), x)])
    function = ca.Function("outer", [x], [inner(x) + ca.norm_inf(x)])  # loops and calls, no straight line
    assert split_compile.split(_generated(function, tmp_path), 1, 2) is None
    short = ca.SX.sym("y", 2)
    small = ca.Function("small", [short], [short[0] * short[1]])
    assert split_compile.split(_generated(small, tmp_path), 500, 2) is None  # too short to cut
