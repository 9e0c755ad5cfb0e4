"""Rank decisions stay right or uncertain under any finite scaling of a parameter.

The elastic 3-joint arm (j1, j2 driven, j3 passive on a spring, the tool's x and z as outputs) with gravity
scaled by 1e-300 ... 1e300.  Gravity enters only the applied forces g(q): M, B and H and hence the structure do
not change with it.  The reference is the theory of Sect. 3 of the method, not a run: Y = H M^-1 B is square and
regular (p = m = 2, orthogonal realization), so DAE (11) has index 3 and the internal dynamics dimension
2 (f - m) = 2 for every gravity.  The stability of that internal dynamics does change with gravity (gravity
against the spring) and is not asserted.  An analysis is right when it gives that structure; otherwise it must
refuse as uncertain, never claim another structure or that the outputs cannot be realized.
"""

from __future__ import annotations

import functools
import warnings

import numpy as np
import pytest
from hypothesis import event, example, given, settings
from hypothesis import strategies as st

from servocon.exceptions import ModelError, UncertainAnalysisError
from servocon.models.urdf import from_urdf
from test_urdf import ROBOTS

EARTH = 9.81
STRUCTURE = {"p": 2, "realization": "orthogonal", "index": 3, "internal_dynamics_dim": 2, "flat": False}


def _analysis(scale: float):
    problem = from_urdf(
        ROBOTS / "elastic_arm3.urdf", actuated=["j1", "j2"], springs={"j3": (10.0, 0.0)},
        outputs=["tool0.x", "tool0.z"], configuration={"j2": 0.5}, gravity=(0.0, 0.0, -EARTH * scale),
    )  # fmt: skip
    return _analysis_or_uncertain(problem)


def _analysis_or_uncertain(problem):
    """The problem's analysis, or the UncertainAnalysisError it refuses with."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            return problem.analyze()
        except UncertainAnalysisError as error:
            return error


def _right_or_uncertain(scale: float) -> str:
    analysis = _analysis(scale)
    if isinstance(analysis, UncertainAnalysisError):
        assert "double precision" in str(analysis) and "static forces" in str(analysis)  # names the cause
        return "uncertain"
    found = {name: getattr(analysis, name) for name in STRUCTURE}
    if analysis.certain:
        assert found == STRUCTURE, (scale, found)  # a certain verdict is right
    return "right" if found == STRUCTURE else "uncertain"


def test_at_earth_gravity_the_analysis_is_right_and_certain():
    assert _right_or_uncertain(1.0) == "right" and _analysis(1.0).certain


@pytest.mark.parametrize("scale", [1e-300, 1e10, 1e300])
def test_gravity_scaled_far_gives_the_right_structure_or_an_uncertain_refusal(scale):
    # 1e-300: gravity below the spring's rounding, the structure as at 1; 1e10 and 1e300: the derivative array's
    # terms overflow what double precision resolves, refused as uncertain (it was "cannot be realized").
    assert _right_or_uncertain(scale) in ("right", "uncertain")


@pytest.mark.slow
@pytest.mark.parametrize("scale", [1e-200, 1e-100, 1e-10, 1e3, 1e100, 1e200, -1e300])
def test_every_decade_of_gravity_gives_the_right_structure_or_an_uncertain_refusal(scale):
    assert _right_or_uncertain(scale) in ("right", "uncertain")


# -- every parameter of the built-in models, by 10^k for k in [-300, 300] ----------------------------------------

# The structure of these models holds for every positive value of their parameters (Y = H M^-1 B vanishes only on
# a set of measure zero, which a power of ten does not hit): the unscaled analysis is the reference.  The
# stability of the internal dynamics may change with one parameter (the arm's s2 against its inertia), so it is
# asserted only where the scaling is a change of units (below).
MODELS = ("two-mass", "crane2d", "arm", "cart-pendulum")
RANK_VERDICTS = ("p", "realization", "index", "internal_dynamics_dim", "flat")


@functools.cache
def _problem(name: str):
    import servocon

    return servocon.load(name)


@functools.cache
def _reference(name: str) -> dict:
    analysis = _problem(name).analyze()
    assert analysis.certain
    return {field: getattr(analysis, field) for field in (*RANK_VERDICTS, "internal_dynamics")}


def _scaled_analysis(name: str, factors: dict):
    """The analysis with each named parameter multiplied by its factor; ``None`` where servocon refuses the values
    themselves (beyond its range, or inertias too far apart for its rank tests), the error where it refuses as
    uncertain."""
    base = _problem(name)
    try:
        problem = base.with_parameters(**{k: base.parameters[k] * factor for k, factor in factors.items()})
    except ModelError as error:
        # The values refused as such (beyond the range, overflowing M), never as a structure of the model.
        assert any(words in str(error) for words in ("out of range", "must be", "not finite")), error
        return None
    return _analysis_or_uncertain(problem)


@settings(max_examples=12, deadline=None)
@given(st.sampled_from(MODELS), st.data(), st.integers(-300, 300))
def test_any_parameter_scaled_by_a_power_of_ten_gives_the_same_structure_or_uncertain(name, data, k):
    parameter = data.draw(st.sampled_from(sorted(n for n, v in _problem(name).parameters.items() if v != 0)))
    analysis = _scaled_analysis(name, {parameter: 10.0**k})
    event(f"{name}: {type(analysis).__name__}")
    if analysis is None or isinstance(analysis, UncertainAnalysisError):
        return
    found = {field: getattr(analysis, field) for field in RANK_VERDICTS}
    if analysis.certain:  # a verdict marked certain is the unscaled one
        assert found == {field: _reference(name)[field] for field in RANK_VERDICTS}, (parameter, k, found)


@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(st.sampled_from(MODELS), st.data(), st.integers(-300, 300))
def test_many_parameters_scaled_by_powers_of_ten_give_the_same_structure_or_uncertain(name, data, k):
    test_any_parameter_scaled_by_a_power_of_ten_gives_the_same_structure_or_uncertain.hypothesis.inner_test(
        name, data, k
    )


# A change of the mass unit by 10^k multiplies every mass, inertia, stiffness and damping by 10^k and leaves
# lengths, gravity and time alone: the equations of motion are multiplied through by 10^k, so the structure, the
# stability verdict and the zero-dynamics eigenvalues (in 1/s) are exactly those of the unscaled model.
MASS_UNIT = {
    "arm": ("m1", "m2", "JC1", "JC2", "c", "d"),
    "cart-pendulum": ("M", "m"),
    "two-mass": ("m1", "m2", "c", "d"),
}


@settings(max_examples=10, deadline=None)
@given(st.sampled_from(sorted(MASS_UNIT)), st.integers(-300, 300))
# Masses 1e11 times the arm's: an unbalanced pencil put 2.3e-4 on its imaginary-axis pair ('unstable', marked
# certain) until each of its rows was scaled to its largest entry.
@example("arm", 11)
@example("arm", -5)
def test_a_change_of_the_mass_unit_leaves_every_verdict_and_the_eigenvalues(name, k):
    factors = {parameter: 10.0**k for parameter in MASS_UNIT[name] if _problem(name).parameters[parameter] != 0}
    analysis = _scaled_analysis(name, factors)
    event(f"{name}: {type(analysis).__name__}")
    if analysis is None or isinstance(analysis, UncertainAnalysisError):
        return
    found = {field: getattr(analysis, field) for field in (*RANK_VERDICTS, "internal_dynamics")}
    if analysis.certain:
        assert found == _reference(name) or found["internal_dynamics"] == "undetermined", (k, found)
        unscaled = np.asarray(_problem(name).analyze().zero_dynamics_eigenvalues, dtype=complex)
        scaled = np.asarray(analysis.zero_dynamics_eigenvalues, dtype=complex)
        if found["internal_dynamics"] != "undetermined":
            # rel 1e-6: the same eigenvalue problem multiplied through by 10^k, solved in double precision.  Each
            # eigenvalue against the nearest of the other set, both ways (a sort would pair a conjugate pair's
            # members by the rounding of their real parts).
            tolerance = 1e-6 * np.abs(unscaled) + 1e-9 * max(1.0, np.max(np.abs(unscaled), initial=0))
            assert scaled.size == unscaled.size, (k, scaled, unscaled)
            if unscaled.size:
                distance = np.abs(scaled[:, None] - unscaled[None, :])
                assert np.all(distance.min(axis=0) <= tolerance), (k, scaled, unscaled)
                assert np.all(distance.min(axis=1) <= tolerance.max()), (k, scaled, unscaled)
