"""The on-disk cache of the symbolic derivations (servocon.symbolic.cache, servocon.symbolic.stored)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import sympy as sp

import servocon
import servocon.symbolic.cache
from servocon import MechanicalModel, RestToRest, ServoConstraintProblem
from servocon.analysis.symbolic_rank import symbolic_rank as _symbolic_rank
from servocon.models import _base_problem
from servocon.symbolic.stored import expression_from_srepr

# Every model term and constraint term of a problem, as a function of (q, v, p): the values compared.
TERMS = ("M", "k", "g", "B", "Phi", "H", "h")


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """An empty cache directory of this test, and no built-in problem kept in memory."""
    monkeypatch.setenv("SERVOCON_CACHE", str(tmp_path))
    _base_problem.cache_clear()
    yield tmp_path
    _base_problem.cache_clear()


@pytest.fixture
def writes(monkeypatch):
    """The (kind, key) of every entry written from now on."""
    written = []
    write = servocon.symbolic.cache.write_entry

    def recording(kind, key, value):
        written.append((kind, key))
        write(kind, key, value)

    monkeypatch.setattr(servocon.symbolic.cache, "write_entry", recording)
    return written


def _load(name, **structure):
    _base_problem.cache_clear()  # derive the problem again, from the cache if it holds it
    return servocon.load(name, **structure)


def _terms(problem, q, v):
    M, k, g, B = problem.compiled.dynamics(q, v, problem.parameter_vector)
    Phi, H, h = problem.compiled.outputs(q, v, problem.parameter_vector)
    return [np.array(x) for x in (M, k, g, B, Phi, H, h)]


def _symbolic(problem):
    model = problem.model
    return [
        *(model.mass_matrix, model.dynamic_forces, model.applied_forces, model.input_matrix),
        *(problem.output_function, problem.output_jacobian_symbolic, problem.output_bias_symbolic),
    ]


@pytest.mark.parametrize(("name", "structure"), [("crane2d", {}), ("arm", {}), ("chain", {"n": 3})])
def test_a_cached_model_equals_the_freshly_derived_one(cache, writes, name, structure):
    fresh = _load(name, **structure)
    assert {kind for kind, _ in writes} >= {"lagrange", "outputs"}
    written = len(writes)
    cached = _load(name, **structure)
    assert cached is not fresh
    assert len(writes) == written  # every term was read back, none derived (a derived value is written)
    for a, b in zip(_symbolic(fresh), _symbolic(cached), strict=True):
        assert a == b  # the same sympy expressions, not merely equal values
    rng = np.random.default_rng(1)
    for _ in range(5):
        q, v = rng.uniform(-2, 2, (2, fresh.n_coordinates))
        q[1] = abs(q[1]) + 1 if name == "crane2d" else q[1]  # a rope length > 0
        for term, a, b in zip(TERMS, _terms(fresh, q, v), _terms(cached, q, v), strict=True):
            # Both evaluate the same expressions with the same CasADi graph: they agree to rounding, and
            # 1e-14 of the term's size leaves room for nothing more.
            assert np.allclose(a, b, rtol=1e-14, atol=1e-14 * max(1.0, np.abs(a).max())), term


def _entries(directory, kind):
    return sorted(directory.glob(f"{kind}-*.json"))


@pytest.mark.parametrize(
    "damage",
    [
        lambda text: text[: len(text) // 2],  # a partial write
        lambda text: "\x00\xff not json",
        lambda text: json.dumps({"key": "another key", "value": json.loads(text)["value"]}),
        lambda text: text.replace("Symbol(", "__import__('os').system('false') or Symbol(", 1),
        lambda text: text.replace('"shape": [3, 3]', '"shape": [4, 4]', 1),
    ],
)
def test_a_corrupt_entry_is_ignored_and_rebuilt(cache, damage):
    fresh = _load("crane2d")
    (entry,) = _entries(cache, "lagrange")
    good = entry.read_text(encoding="utf-8")
    damaged = damage(good)
    assert damaged != good
    entry.write_text(damaged, encoding="utf-8")
    rebuilt = _load("crane2d")
    assert _symbolic(rebuilt) == _symbolic(fresh)
    assert entry.read_text(encoding="utf-8") == good  # written again, whole
    assert not list(cache.glob("*.tmp"))  # no temporary file left behind


def test_an_entry_is_read_without_evaluating_it():
    for text in ["__import__('os').system('false')", "sin('x')", "Symbol('x', real=print())", "Float(1.0)"]:
        with pytest.raises(ValueError):
            expression_from_srepr(text)
    x = sp.Symbol("x", positive=True)
    expression = sp.Float(0.1) * sp.sin(x) ** 2 / 3 + sp.sqrt(2) * sp.atan2(x, -1) - sp.pi
    assert expression_from_srepr(sp.srepr(expression)) == expression


def test_another_model_does_not_hit_an_entry(cache, writes):
    _load("two-mass")
    first = set(writes)
    _load("chain", n=3)
    second = set(writes) - first
    assert {kind for kind, _ in second} >= {"lagrange", "outputs"}  # derived, not read from the two-mass's
    assert {key for _, key in first}.isdisjoint(key for _, key in second)


def _lever(a: float) -> ServoConstraintProblem:
    """Two masses on a spring; the force on mass 1 acts on mass 2 with the lever ``a`` (a default parameter
    value): ``Y = H M^-1 B = a / m2`` has rank 1, or 0 where ``a = 0``."""
    (x1, x2), (v1, v2) = servocon.model.mechanical.make_symbols(["x1", "x2"])
    m1, m2, c, lever, u = sp.symbols("m1 m2 c a u", real=True)
    model = MechanicalModel.from_lagrangian(
        coordinates=[x1, x2],
        velocities=[v1, v2],
        inputs=[u],
        kinetic_energy=(m1 * v1**2 + m2 * v2**2) / 2,
        potential_energy=c * (x2 - x1) ** 2 / 2,
        input_forces=[u, lever * u],
        parameters={"m1": 1.0, "m2": 2.0, "c": 10.0, "a": a},
        name="lever",
    )
    return ServoConstraintProblem(model, [x2], RestToRest([0.0], [1.0], duration=2.0))


def test_a_changed_parameter_value_does_not_hit_an_entry(cache, writes):
    assert _symbolic_rank(_lever(1.0)) == 1
    assert _symbolic_rank(_lever(0.0)) == 0  # not the rank stored for a = 1
    assert _symbolic_rank(_lever(1.0)) == 1
    ranks = [key for kind, key in writes if kind == "symbolic-rank"]
    assert len(ranks) == 2 and len(set(ranks)) == 2
    # The derivation itself does not depend on the parameter values: it is shared.
    assert len([kind for kind, _ in writes if kind == "lagrange"]) == 1


def test_an_unwritable_cache_only_costs_time(tmp_path, monkeypatch):
    blocked = tmp_path / "file"
    blocked.write_text("not a directory")
    monkeypatch.setenv("SERVOCON_CACHE", str(blocked / "cache"))
    _base_problem.cache_clear()
    try:
        assert servocon.load("two-mass").analyze().realization == "tangential"
    finally:
        _base_problem.cache_clear()


def test_the_package_digest_hashes_every_source_file_by_its_path_and_bytes():
    """The digest that keys entries depending on much of servocon's code: every ``*.py`` file under the
    package, in sorted order, its relative path and its bytes."""
    import hashlib
    from pathlib import Path

    root = Path(servocon.symbolic.cache.__file__).resolve().parent.parent
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        digest.update(path.relative_to(root).as_posix().encode("utf-8") + b"\x00")
        digest.update(path.read_bytes() + b"\x00")
    assert servocon.symbolic.cache.package_digest() == digest.hexdigest()


def test_an_entrys_key_changes_with_the_file_of_its_function(tmp_path, monkeypatch):
    """The key stands for the function's code by its source file: an edit of the file changes the key."""
    import importlib
    import sys

    source = tmp_path / "computing_module.py"
    source.write_text("def compute():\n    return 1\n", encoding="utf-8")
    monkeypatch.syspath_prepend(str(tmp_path))
    module = importlib.import_module("computing_module")
    try:
        before = servocon.symbolic.cache.entry_key("kind", ["part"], module.compute)
        assert servocon.symbolic.cache.entry_key("kind", ["part"], module.compute) == before
        source.write_text("def compute():\n    return 2\n", encoding="utf-8")
        assert servocon.symbolic.cache.entry_key("kind", ["part"], module.compute) != before
    finally:
        sys.modules.pop("computing_module", None)
