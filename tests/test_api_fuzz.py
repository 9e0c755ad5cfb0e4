"""Random malformed input to the public API raises servocon errors only: never TypeError, AttributeError,
numpy's LinAlgError or CasADi's RuntimeError.

One two-mass problem serves every example; the solve and export examples carry a step that validation
refuses (checked last, after every other option), so no example integrates anything.
"""

import math
import tempfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import servocon
from servocon.checks import is_real
from servocon.exceptions import ServoconError
from servocon.routes.c_export import export_c
from servocon.solvers.newton import NewtonOptions

PROBLEM = servocon.load("two-mass")
SOLVE_OPTIONS = ["formulation", "method", "dt", "t_end", "partition", "initial_state", "adaptive", "rtol", "atol"]
SOLVE_OPTIONS += ["newton", "progress", "compiled"]
FUZZ = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])

numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(10**30), 10**30),
    st.sampled_from([np.float32(0.5), np.int64(3), np.float64(-1.0), 10**400, -0.0]),
)
garbage = st.one_of(
    numbers,
    st.none(),
    st.booleans(),
    st.text(max_size=6),
    st.complex_numbers(),
    st.lists(st.floats(), max_size=3),
    st.tuples(st.integers(), st.text(max_size=2)),
    st.dictionaries(st.text(max_size=2), st.integers(), max_size=2),
    st.sampled_from([object(), np.array([1.0]), np.array(2.0), np.zeros((2, 2)), "euler", "projection", "x1", "jit"]),
    st.builds(NewtonOptions, rtol=numbers, backward_error=numbers, max_iterations=numbers),
    st.lists(st.sampled_from(["x1", "x2", "x3", 1]), max_size=3),
    st.tuples(st.lists(numbers, max_size=3), st.lists(numbers, max_size=3)),
)
# Steps that validation refuses whatever the other options are (not positive, not finite, not a number, or
# below the smallest step relative to the 6 s maneuver).
refused_steps = st.one_of(
    st.floats(max_value=0.0),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e-300, 1e-12, "0.01", None, True, 1j, [1e-3]]),
)
unknown_names = st.sampled_from(["foo", "step", "tol", "dt_max", "formulations"])


def _raises_servocon_error(call, *args, **kwargs) -> None:
    """``call`` either works or raises a ServoconError; anything else fails the test."""
    try:
        call(*args, **kwargs)
    except ServoconError:
        pass


@FUZZ
@given(options=st.dictionaries(st.sampled_from(SOLVE_OPTIONS), garbage), dt=refused_steps)
def test_solve_refuses_malformed_options_with_servocon_errors(options, dt):
    with pytest.raises(ServoconError):
        PROBLEM.solve(**{**options, "dt": dt})


@FUZZ
@given(options=st.dictionaries(st.sampled_from(SOLVE_OPTIONS), garbage), name=unknown_names, value=garbage)
def test_unknown_solve_keywords_are_option_errors(options, name, value):
    with pytest.raises(servocon.OptionError, match="Valid arguments: problem, formulation"):
        PROBLEM.solve(**{**options, name: value})


@settings(max_examples=100, deadline=None)
@given(
    options=st.dictionaries(st.sampled_from(["formulation", "t_end", "partition"]), garbage),
    dt=refused_steps,
    unknown=st.dictionaries(unknown_names, garbage, max_size=1),
)
def test_export_c_refuses_malformed_options_before_writing(options, dt, unknown):
    with tempfile.TemporaryDirectory() as directory:
        with pytest.raises(ServoconError):
            export_c(PROBLEM, directory + "/out", **{**options, "dt": dt, **unknown})


parameter_names = st.sampled_from(["m1", "m2", "c", "d", "l0", "mass", "n"])


@FUZZ
@given(values=st.dictionaries(parameter_names, st.one_of(garbage, st.floats(-10, 10)), min_size=1))
def test_parameter_values_are_numbers_within_bounds_or_servocon_errors(values):
    _raises_servocon_error(PROBLEM.with_parameters, **values)
    _raises_servocon_error(servocon.load, "two-mass", **values)


def _whole(value) -> bool:
    try:
        return is_real(value) and math.isfinite(float(value)) and float(value).is_integer()
    except OverflowError:  # ints beyond the float range
        return False


def _not_a_valid_chain_size(value) -> bool:
    return not (_whole(value) and 2 <= value <= 10)


@settings(max_examples=100, deadline=None)
@given(n=garbage.filter(_not_a_valid_chain_size), name=st.one_of(st.sampled_from(["chain", "crane"]), garbage))
def test_structure_and_model_names_are_checked(n, name):
    with pytest.raises(ServoconError):
        servocon.load("chain", n=n)  # no valid size: nothing is built
    if not (isinstance(name, str) and name == "chain"):
        with pytest.raises(ServoconError):
            servocon.load(name)


vectors = st.one_of(garbage, st.lists(numbers, min_size=2, max_size=2), st.lists(st.floats(-1e3, 1e3), min_size=2))


def _real_vector(value, size: int) -> bool:
    """``value`` is ``size`` real, finite numbers in a flat sequence (decided here, not by servocon)."""
    if isinstance(value, str | bytes | dict) or (isinstance(value, np.ndarray) and value.ndim != 1):
        return False
    try:
        items = list(value)
    except TypeError:
        return False
    try:
        return len(items) == size and all(is_real(x) and math.isfinite(float(x)) for x in items)
    except OverflowError:  # ints beyond the float range
        return False


def _works_or_refuses(valid: bool, call, *args) -> None:
    """A valid input must be answered; an invalid one must be refused with a ServoconError (never a silent
    answer from a malformed vector, never a foreign error)."""
    if valid:
        call(*args)
    else:
        with pytest.raises(ServoconError):
            call(*args)


@FUZZ
@given(q=vectors, v=vectors)
def test_numeric_methods_take_real_vectors_or_raise_servocon_errors(q, v):
    f = PROBLEM.n_coordinates
    for method in (PROBLEM.decoupling_matrix, PROBLEM.mass_matrix, PROBLEM.input_matrix, PROBLEM.output_jacobian):
        _works_or_refuses(_real_vector(q, f), method, q)
    for method in (PROBLEM.dynamic_forces, PROBLEM.applied_forces, PROBLEM.output_bias):
        _works_or_refuses(_real_vector(q, f) and _real_vector(v, f), method, q, v)
    # A scalar output value and a missing guess are valid there, and a valid pair may not converge: works or
    # refuses.
    _raises_servocon_error(PROBLEM.configuration_for_output, v, q)


@settings(max_examples=60, deadline=None)
@given(options=st.dictionaries(st.sampled_from(["max_level", "foo", "level"]), garbage, min_size=1))
def test_analyze_refuses_malformed_options(options):
    level = options.get("max_level")
    if set(options) == {"max_level"} and (level is None or not _not_a_valid_level(level)):
        options["foo"] = 1  # a valid level alone would run a whole analysis
    with pytest.raises(servocon.OptionError):
        PROBLEM.analyze(**options)


def _not_a_valid_level(value) -> bool:
    return not (_whole(value) and 0 <= value <= 2 * PROBLEM.n_coordinates + 2)
