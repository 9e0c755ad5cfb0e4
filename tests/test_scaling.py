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

import warnings

import pytest

from servocon.exceptions import UncertainAnalysisError
from servocon.models.urdf import from_urdf
from test_urdf import ROBOTS

EARTH = 9.81
STRUCTURE = {"p": 2, "realization": "orthogonal", "index": 3, "internal_dynamics_dim": 2, "flat": False}


def _analysis(scale: float):
    problem = from_urdf(
        ROBOTS / "elastic_arm3.urdf", actuated=["j1", "j2"], springs={"j3": (10.0, 0.0)},
        outputs=["tool0.x", "tool0.z"], configuration={"j2": 0.5}, gravity=(0.0, 0.0, -EARTH * scale),
    )  # fmt: skip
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
