"""The analysis kept on disk (servocon.analysis.cached) and the fingerprints its key rests on
(servocon.symbolic.fingerprint); the static LU kept on disk (servocon.solvers.static_lu).

The reference is always the analysis computed afresh by servocon.analysis.structure.analyze, which never
touches the cache."""

from __future__ import annotations

import dataclasses
import json
import os
import warnings

import numpy as np
import pytest
import scipy.linalg
import sympy as sp

import servocon
import servocon.symbolic.cache
from servocon import RestToRest, ServoConstraintProblem, ServoconWarning, Trajectory
from servocon.analysis import cached, structure
from servocon.analysis.along import examine
from servocon.models import _base_problem
from servocon.solvers import static_lu
from servocon.symbolic.fingerprint import Unencodable, fingerprint


@pytest.fixture(scope="module")
def _module_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("analysis-cache")


@pytest.fixture
def cache(_module_cache, monkeypatch):
    """A cache directory without analyses and static LUs (the derivations of the models are kept between the
    tests of this module: they are not what is tested, and deriving again costs seconds), and no built-in
    problem kept in memory (so that a solve prepares its plan, and asks for its analysis, again)."""
    monkeypatch.setenv("SERVOCON_CACHE", str(_module_cache))
    for entry in [*_module_cache.glob("analysis-*"), *_module_cache.glob("static-lu-*")]:
        entry.unlink()
    _base_problem.cache_clear()
    yield _module_cache
    _base_problem.cache_clear()


@pytest.fixture
def computed(monkeypatch):
    """The problems that servocon.analysis.structure.analyze really analysed from now on (not read back)."""
    problems = []
    analyze = structure.analyze

    def counting(problem, *arguments, **options):
        problems.append(problem)
        return analyze(problem, *arguments, **options)

    monkeypatch.setattr(structure, "analyze", counting)
    return problems


def _fresh(name: str):
    """A new problem object of a built-in model: no analysis in its memory (``with_parameters`` copies)."""
    return servocon.load(name).with_parameters()


def _quiet_analysis(problem, **options):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ServoconWarning)
        return problem.analyze(**options)


def _same_fields(read: structure.Analysis, fresh: structure.Analysis) -> None:
    for field in dataclasses.fields(structure.Analysis):
        a, b = getattr(read, field.name), getattr(fresh, field.name)
        assert a == b, field.name
        assert type(a) is type(b), field.name  # a tuple stays a tuple, a complex a complex
        if isinstance(a, list | tuple):
            assert [type(x) for x in a] == [type(x) for x in b], field.name


def _entries(cache_dir, kind="analysis"):
    return sorted(cache_dir.glob(f"{kind}-*.json"))


# cart-pendulum: nonlinear (derivative-array route, an examination along the motion, unstable: one warning);
# two-mass: linear time-invariant (the exact route, no examination kept).
@pytest.mark.parametrize("name", ["cart-pendulum", "two-mass"])
def test_the_analysis_read_back_equals_a_fresh_one_in_every_field(cache, computed, name):
    first = _fresh(name)
    _quiet_analysis(first)
    assert len(_entries(cache)) == 1 and len(computed) == 1
    again = _fresh(name)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        read = again.analyze()
    assert len(computed) == 1  # read back, not analysed
    fresh = structure.analyze(_fresh(name))  # the reference: computed without the cache
    _same_fields(read, fresh)
    # The warnings of a computed analysis, emitted again by a read one.
    assert [str(w.message) for w in caught if issubclass(w.category, ServoconWarning)] == fresh.warnings
    if name == "cart-pendulum":
        assert fresh.warnings  # the case has a warning to repeat
        # The examination along the motion that the route choice asks for comes with it, samples and all.
        key = ("along motion", read.p, read.internal_dynamics_dim, read.flat)
        assert key in again.data_cache
        kept = again.data_cache.get(key, lambda: None)
        reference = examine(_fresh(name), read.p, read.internal_dynamics_dim, read.flat)
        assert kept == reference and np.array_equal(kept.samples, reference.samples)


def test_a_constrained_problems_examination_comes_back_under_the_key_its_routes_ask_for(cache, computed):
    """With passive constraints the solvers step a system of rank p + n_c: the examination along the motion is
    kept (and read back) under that structure, the one the route choice asks the data cache for."""
    import importlib.util
    from pathlib import Path

    from servocon.analysis.along import examination_key, structure_of

    path = Path(__file__).resolve().parents[1] / "examples" / "loops" / "cartesian_crane.py"
    spec = importlib.util.spec_from_file_location("cartesian_crane", path)
    crane = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(crane)
    _quiet_analysis(crane.build_problem())
    assert len(computed) == 1 and len(_entries(cache)) == 1
    again = crane.build_problem()
    read = _quiet_analysis(again)
    assert len(computed) == 1  # read back
    assert read.solved_rank == read.p + 1  # the rope's reaction
    key = examination_key(*structure_of(read))
    assert key in again.data_cache
    reference = examine(crane.build_problem(), *structure_of(read))
    kept = again.data_cache.get(key, lambda: None)
    assert kept == reference and np.array_equal(kept.samples, reference.samples)


def test_a_solve_on_a_read_analysis_gives_the_same_result(cache, computed):
    options = {"compiled": False, "t_end": 2.0}  # the Python loop (nothing compiled), part of the maneuver
    reference = servocon.load("two-mass").solve(**options)  # analysed here (and stored)
    assert len(computed) == 1
    _base_problem.cache_clear()  # a new problem, as in a new process: its plan and analysis are made again
    problem = servocon.load("two-mass")
    result = problem.solve(**options)
    assert problem._analysis is not None and len(computed) == 1  # the second solve asked, and read it back
    for name in ("q", "v", "u"):
        assert np.array_equal(getattr(result, name), getattr(reference, name))  # bitwise: the same route and data


def _two_mass_variants():
    """Problems that differ from the two-mass case in one input of its analysis each."""
    base = servocon.load("two-mass")
    model, trajectory = base.model, base.trajectory
    x1, x2 = model.coordinates
    c = next(s for s in model.parameters if s.name == "c")

    def problem(model=model, outputs=base.output_function, name=base.name):
        return ServoConstraintProblem(model, outputs, trajectory, output_names=["s"], name=name)

    return {
        "a parameter value": base.with_parameters(c=11.0),
        "a parameter value in its last bit": base.with_parameters(c=np.nextafter(10.0, 11.0)),
        "the maneuver's end": base.with_trajectory(RestToRest([0.5], [2.0], duration=6.0, smoothness=4)),
        "the maneuver's duration": base.with_trajectory(RestToRest([0.5], [3.0], duration=5.0, smoothness=4)),
        "the maneuver's smoothness": base.with_trajectory(trajectory.with_smoothness(5)),
        "the outputs": problem(outputs=[x1 + x2 / 2]),
        "an equation of the model": problem(
            model=dataclasses.replace(model, applied_forces=model.applied_forces - sp.Matrix([0, x2 / 100]))
        ),
        "a parameter's default": problem(model=dataclasses.replace(model, parameters={**model.parameters, c: 12.0})),
        "the nominal configuration": problem(model=dataclasses.replace(model, nominal_configuration=(0.0, 0.6))),
        "the name": problem(name="other"),
    }


def test_every_input_of_the_analysis_is_in_its_key(monkeypatch):
    base = servocon.load("two-mass")
    defaults = {"max_level": None, "exact": True}
    keys = {"the two-mass case": cached._key(base, defaults)}
    for what, problem in _two_mass_variants().items():
        keys[what] = cached._key(problem, defaults)
    keys["an option"] = cached._key(base, {"max_level": 4, "exact": True})
    keys["the exact option"] = cached._key(base, {"max_level": None, "exact": False})
    for what, target, value in [
        ("servocon's sources", cached, {"package_digest": lambda: "edited"}),
        ("servocon's version", servocon.symbolic.cache, {"__version__": "0.0.0"}),
        ("the processor", cached, {"processor": lambda: "another processor"}),
    ]:
        with monkeypatch.context() as patch:
            for attribute, replacement in value.items():
                patch.setattr(target, attribute, replacement)
            keys[what] = cached._key(base, defaults)
    assert None not in keys.values()
    assert len(set(keys.values())) == len(keys), keys  # every change names another entry
    assert cached._key(servocon.load("two-mass").with_parameters(), defaults) == keys["the two-mass case"]


@pytest.mark.parametrize("what", ["a parameter value", "the maneuver's end", "the outputs"])
def test_a_changed_input_is_analysed_again_and_equals_a_fresh_analysis(cache, computed, what):
    _quiet_analysis(_fresh("two-mass"))
    changed = _two_mass_variants()[what]
    read = _quiet_analysis(changed)
    assert computed[-1] is changed  # analysed, not read from the two-mass case's entry
    _same_fields(read, structure.analyze(_two_mass_variants()[what]))
    assert len(_entries(cache)) == 2


def test_the_cached_analysis_of_a_changed_maneuver_is_not_stale(cache):
    stored = _quiet_analysis(_fresh("two-mass"))
    moved = _quiet_analysis(_two_mass_variants()["the maneuver's end"])
    # The rest at which the zero dynamics is linearised is the maneuver's end (x2 = 2 m, not 3 m).
    assert stored.rest_configuration[1] == pytest.approx(3.0, abs=1e-12)  # absolute: an exact rest position
    assert moved.rest_configuration[1] == pytest.approx(2.0, abs=1e-12)


def _damaged_entries():
    def retyped(text):
        data = json.loads(text)
        data["value"]["analysis"]["p"] = "1"
        return json.dumps(data)

    def missing_field(text):
        data = json.loads(text)
        del data["value"]["analysis"]["index"]
        return json.dumps(data)

    def extra_field(text):
        data = json.loads(text)
        data["value"]["analysis"]["surprise"] = 1
        return json.dumps(data)

    def bad_complex(text):
        data = json.loads(text)
        data["value"]["analysis"]["zero_dynamics_eigenvalues"] = [[1.0]]
        return json.dumps(data)

    return {
        "truncated": lambda text: text[: len(text) // 2],
        "empty": lambda text: "",
        "not JSON": lambda text: "\x00\xff garbage",
        "another key": lambda text: text.replace(json.loads(text)["key"], "0" * 32),
        "a field of another type": retyped,
        "a field missing": missing_field,
        "a field too many": extra_field,
        "an eigenvalue of one number": bad_complex,
    }


@pytest.mark.parametrize("damage", _damaged_entries().values(), ids=_damaged_entries().keys())
def test_a_damaged_entry_is_analysed_again_and_rewritten(cache, computed, damage):
    reference = _quiet_analysis(_fresh("two-mass"))
    (entry,) = _entries(cache)
    good = entry.read_text(encoding="utf-8")
    entry.write_text(damage(good), encoding="utf-8")
    again = _fresh("two-mass")
    read = _quiet_analysis(again)  # no exception: the entry is ignored
    assert computed[-1] is again
    _same_fields(read, reference)
    assert entry.read_text(encoding="utf-8") == good  # written again, whole
    assert not list(cache.glob(".*.tmp"))


def test_an_entry_appears_whole_or_not_at_all(cache, monkeypatch):
    replaced = []
    replace = os.replace

    def checking(source, target):
        # At the moment the entry appears: it was written complete to a temporary file of the same directory.
        source, target = os.fspath(source), os.fspath(target)
        if os.path.basename(target).startswith("analysis-"):
            assert os.path.dirname(source) == os.path.dirname(target) and not os.path.exists(target)
            with open(source, encoding="utf-8") as handle:
                assert json.load(handle)["value"]["analysis"]["model"] == "two-mass"
            replaced.append(os.path.basename(target))
        replace(source, target)

    monkeypatch.setattr(servocon.symbolic.cache.os, "replace", checking)
    _quiet_analysis(_fresh("two-mass"))
    assert replaced == [entry.name for entry in _entries(cache)]  # the one entry, and it appeared by a rename


def test_a_write_that_fails_midway_leaves_no_entry(cache, monkeypatch):
    def full_disk(value, handle):
        handle.write(json.dumps(value)[:20])
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(servocon.symbolic.cache.json, "dump", full_disk)
    analysis = _quiet_analysis(_fresh("two-mass"))
    assert analysis.realization == "tangential"  # the analysis itself is returned
    assert _entries(cache) == [] and list(cache.glob(".*.tmp")) == []  # neither a partial entry nor a temporary file


class _OwnManeuver(Trajectory):
    """A maneuver of a user's own class: its behaviour is code the cache key cannot see."""

    n_outputs, smoothness, t_start, t_end = 1, 4, 0.0, 6.0

    def derivatives(self, t, order):
        return RestToRest([0.5], [3.0], duration=6.0, smoothness=4).derivatives(t, order)


def test_a_maneuver_of_the_users_own_class_is_analysed_without_the_cache(cache, computed):
    own = servocon.load("two-mass").with_trajectory(_OwnManeuver())
    assert cached._key(own, {"max_level": None, "exact": True}) is None
    _quiet_analysis(own)
    _quiet_analysis(servocon.load("two-mass").with_trajectory(_OwnManeuver()))
    assert len(computed) == 2 and _entries(cache) == []


def test_fingerprints_see_every_bit_and_no_order():
    x, y = sp.symbols("x y", real=True)
    assert fingerprint({"a": 1.0, "b": [x + y]}) == fingerprint({"b": [y + x], "a": 1.0})  # sympy's own order
    assert fingerprint(0.1) != fingerprint(np.nextafter(0.1, 1.0))
    assert fingerprint(1) != fingerprint(1.0) != fingerprint("1")
    assert fingerprint(sp.Symbol("x", real=True)) != fingerprint(sp.Symbol("x", positive=True))
    assert fingerprint(np.zeros((2, 3))) != fingerprint(np.zeros((3, 2)))
    for value in (lambda t: t, object(), _OwnManeuver()):
        with pytest.raises(Unencodable):
            fingerprint(value)


def test_a_fingerprint_costs_the_graph_not_the_tree():
    x = sp.Symbol("x")
    e = x
    for _ in range(60):  # a tree of 2^60 leaves, a graph of 120 nodes (each level shares the one below)
        e = sp.sin(e) * sp.cos(e)
    assert fingerprint(e) == fingerprint(e) and fingerprint(e) != fingerprint(sp.sin(e))


def test_the_static_lu_read_back_is_the_one_built(cache):
    rng = np.random.default_rng(3)
    n = 6
    pattern = (rng.random((n, n)) < 0.5) | np.eye(n, dtype=bool)
    sparsity = servocon_sparsity(pattern)
    A = np.where(pattern, rng.standard_normal((n, n)), 0.0)
    pivots = static_lu.static_pivots(A)
    built = static_lu._stored(sparsity, pivots)  # built, stored
    assert len(_entries(cache, "static-lu")) == 1
    read = static_lu._stored(sparsity, pivots)  # read back
    original = static_lu.StaticLU(sparsity, pivots)
    for f in ("factor", "solve", "inverse"):
        assert getattr(read, f).serialize() == getattr(built, f).serialize() == getattr(original, f).serialize()
    b = rng.standard_normal(n)
    F = read.factor(A)
    assert np.array_equal(np.array(F), np.array(original.factor(A)))  # bitwise: the same instructions
    # Against LAPACK's pivoted LU: a well-conditioned random system, so 1e-10 relative is far above rounding.
    x = np.array(read.solve(F, b)).ravel()
    assert np.allclose(x, scipy.linalg.solve(A, b), rtol=1e-10, atol=1e-10 * np.abs(x).max())
    (entry,) = _entries(cache, "static-lu")
    entry.write_text(entry.read_text()[:100])  # truncated: built again
    again = static_lu._stored(sparsity, pivots)
    assert again.inverse.serialize() == original.inverse.serialize()


def servocon_sparsity(pattern: np.ndarray):
    import casadi as ca

    rows, cols = np.nonzero(pattern)
    return ca.Sparsity.triplet(pattern.shape[0], pattern.shape[1], rows.tolist(), cols.tolist())
