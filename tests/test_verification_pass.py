"""The equation check's row-wise terms in one compiled pass (servocon.verification.defects) report what the
numpy formulas report: the same verdicts and, to rounding, the same numbers, on correct results and on wrong
ones, on the paper's three models."""

import dataclasses

import numpy as np
import pytest

import servocon
from servocon.results.postprocess import ModelTerms, motion_terms
from servocon.verification.checks import CONVERGENCE_NOISE, _equation_defects, verify
from servocon.verification.differences import derivative as differentiate
from servocon.verification.differences import noise_gain
from servocon.verification.grid import grid_reference
from servocon.verification.plant import _lagrange_inputs, step_schedule
from servocon.verification.scales import MANEUVER_SAMPLES, MASS_WEIGHTED_FLOOR, SCALE_FLOOR, maneuver_reference
from servocon.verification.simulation_check import grid_pieces

# The pass and numpy differ only in the order in which the products of a row are summed: a few ulps of the
# row's terms, i.e. ~1e-16 of the scale each defect is divided by.  Defects are dimensionless: an absolute
# 1e-13 of the scale (1000 ulps) and 1e-9 relative leave room for that and nothing else (the defects of
# these runs are 1e-11 .. 0.2; the bugs the check exists for change them by orders of magnitude).
ABSOLUTE, RELATIVE = 1e-13, 1e-9


def _numpy_defects(problem, result) -> dict[str, float]:
    """The dimensionless defects of ``q' = v`` and eq. (1) and the noise floor, by batched numpy products
    of the model's ``M, k, g, B`` at every row (the check's formulas written out, row arrays throughout)."""
    t, Q, V, U = result.t, result.q, result.v, result.u
    f = Q.shape[1]
    M, k, g, B = problem.compiled.along(Q, V, problem.parameter_vector)[3:]
    k, g = k[..., 0], g[..., 0]
    derivative = differentiate(t, np.hstack([Q, V]), grid_pieces(t, list(problem.trajectory.kinks)))
    dQ, dV = derivative[:, :f], derivative[:, f:]
    actuation = np.einsum("nij,nj->ni", B, U)
    defect = np.einsum("nij,nj->ni", M, dV) + k - g - actuation
    terms = np.einsum("nij,nj->ni", np.abs(M), np.abs(dV)) + np.abs(k) + np.abs(g) + np.abs(actuation)
    # Scales: the largest terms and speeds, floored in mass-normalised units and for coordinates at rest.
    root = np.sqrt(np.abs(np.diagonal(M, axis1=1, axis2=2)).max(axis=0))
    force, velocity = terms.max(axis=0), np.abs(V).max(axis=0)
    force = np.maximum(force, MASS_WEIGHTED_FLOOR * root * np.max(force / root))
    velocity = np.maximum(velocity, MASS_WEIGHTED_FLOOR * np.max(velocity * root) / root)
    duration = maneuver_reference(problem.trajectory, t, 1)[1]
    size = np.abs(Q).max(axis=0)
    force = np.maximum(force, SCALE_FLOOR * np.einsum("nij,j->ni", np.abs(M), size).max(axis=0) / duration**2)
    velocity = np.maximum(velocity, SCALE_FLOOR * size / duration)
    amplification = CONVERGENCE_NOISE * noise_gain() / np.min(np.diff(t))
    noise = max(
        np.max(amplification * size / velocity),
        np.max(amplification * np.einsum("nij,j->ni", np.abs(M), np.abs(V).max(axis=0)).max(axis=0) / force),
    )
    return {
        "kinematic_defect": float(np.max(np.abs(dQ - V) / velocity)),
        "dynamic_defect": float(np.max(np.abs(defect) / force)),
        "noise": float(noise),
    }


def _wrong(problem, result):
    """A copy of ``result`` whose inputs are wrong: +1 % of max |u| over 50 ms of the maneuver on an exact
    (flat) result, 50 % too large on a backward Euler one (its tolerance is 30x wider)."""
    u = result.u.copy()
    if result.provenance["formulation"] == "flat":
        window = (result.t > 2.0) & (result.t < 2.05)
        u[window] += 0.01 * np.max(np.abs(u))
    else:
        u *= 1.5
    return dataclasses.replace(result, u=u, verification=None)


@pytest.mark.parametrize(
    "name, options",
    [("crane2d", {"formulation": "flat"}), ("two-mass", {"formulation": "flat"}), ("arm", {"t_end": 4.0})],
)
def test_the_compiled_pass_reports_the_numpy_defects_and_verdicts(name, options):
    problem = servocon.load(name)
    result = problem.solve(**options)
    wrong = _wrong(problem, result)
    for candidate, check, expected in ((result, result.verification, True), (wrong, verify(problem, wrong), False)):
        assert check.ok is expected, check.reasons
        numpy = _numpy_defects(problem, candidate)
        for key, value in numpy.items():
            assert check.details[key] == pytest.approx(value, rel=RELATIVE, abs=ABSOLUTE), key
        defect = max(numpy["kinematic_defect"], numpy["dynamic_defect"])
        assert check.equation_defect == pytest.approx(defect, rel=RELATIVE, abs=ABSOLUTE)
        if not expected:  # failed by the equations of motion, by orders of magnitude above rounding
            assert check.equation_defect > check.tolerance["equation"] > 1e3 * ABSOLUTE


def test_the_pass_in_machine_code_rounds_as_in_the_virtual_machine():
    """Machine code (compiled without contracting products and sums) and CasADi's virtual machine give the
    same numbers: the defects do not depend on where the solve's loop ran."""
    problem = servocon.load("two-mass")
    result = problem.solve(formulation="flat", t_end=3.0, verify=False)
    t, Q, V, U = result.t, result.q, result.v, result.u
    pieces = grid_pieces(t, list(problem.trajectory.kinks))
    virtual = _equation_defects(problem, t, Q, V, U, pieces, jit=False)
    machine = _equation_defects(problem, t, Q, V, U, pieces, jit=True)
    assert machine == virtual


def test_the_maneuver_sizes_from_the_grid_reference_are_those_of_the_trajectory():
    """The envelope of y~ and three derivatives over the maneuver's samples and the grid, built from y~ on the
    grid as the solve evaluated it, holds the smallest and largest values numpy finds over all those points, to
    the rounding of y~ (1e-12 of its largest: another evaluation rounds differently)."""
    problem = servocon.load("crane2d")
    trajectory = problem.trajectory
    t = np.linspace(0.0, 4.5, 4501)
    on_grid = trajectory.derivatives(t, 3) * (1 + 1e-15)  # as another evaluation would round them
    reused, duration, held = maneuver_reference(trajectory, t, 3, on_grid)
    evaluated, *_ = maneuver_reference(trajectory, t, 3)
    samples = np.linspace(trajectory.t_start, trajectory.t_end, MANEUVER_SAMPLES)
    everything = trajectory.derivatives(np.concatenate([samples, t]), 3)
    expected = np.stack([everything.min(axis=1), everything.max(axis=1)], axis=1)
    assert duration == trajectory.t_end - trajectory.t_start and held == 0  # crane2d has no passive constraints
    assert np.array_equal(evaluated, expected)  # the same numbers: minima and maxima do not round
    largest = np.abs(expected).max(axis=(1, 2))[:, None, None]
    assert np.all(np.abs(reused - expected) <= 1e-12 * largest)


def _numbers(check) -> tuple:
    """Everything a Verification reports but its run time."""
    return (check.ok, check.equation_defect, check.tracking_error, check.simulation_error, check.tolerance,
            check.reasons, check.details, check.advice)  # fmt: skip


def test_self_consistency_the_grid_a_problem_keeps_gives_the_numbers_of_a_fresh_check():
    """The grid's pieces, the sizes of y~ and the check's own error are kept per problem and grid: a second check
    of a result (the kept grid) and a check by a fresh problem (nothing kept) give the first check's numbers,
    for a right and a wrong result alike; a grid whose y~ differs in any value is computed afresh."""
    problem = servocon.load("crane2d")
    result = problem.solve(t_end=3.5, verify=False)
    wrong = _wrong(problem, result)
    for candidate in (result, wrong):
        first = verify(problem, candidate)
        assert _numbers(verify(problem, candidate)) == _numbers(first)
        assert _numbers(verify(servocon.load("crane2d"), candidate)) == _numbers(first)
    assert not verify(problem, wrong).ok  # the kept grid does not excuse a wrong result
    t, analysis = result.t, problem.analysis()
    reference = problem.trajectory.derivatives(t, 3)
    kept = grid_reference(problem, t, reference, analysis)
    assert grid_reference(problem, t, reference.copy(), analysis) is kept  # equal values: the kept grid
    changed = reference.copy()
    changed[2, 1000, 0] *= 1 + 1e-9  # one value of y~'' on the same grid
    other = grid_reference(problem, t, changed, analysis)
    assert other is not kept and other.reference[2, 1000, 0] == changed[2, 1000, 0]


def test_self_consistency_the_rk4_check_takes_grid_point_inputs_as_the_search_finds_them():
    """The inputs at a strided RK4 step's nodes and midpoints, taken from the grid points its schedule names, are
    the inputs the nearest-point search and interpolation find at those times (the same numbers); where the odd
    points of the grid are moved by ~1e-10 (a grid uniform to 1e-9), the midpoint 49 of the step 48 .. 50 (50
    ends a piece) is no grid point, the schedule names none, and the search and the interpolation run."""
    rng = np.random.default_rng(27)
    for jitter in (0.0, 1e-10):
        t = np.linspace(0.0, 1.0, 101) + jitter * rng.standard_normal(101) * (np.arange(101) % 2)
        U = rng.standard_normal((101, 2))
        pieces = [slice(0, 51), slice(50, 101)]
        nodes, h, theta, times, points = step_schedule(t, pieces, 4, 1)
        assert np.array_equal(nodes, np.union1d(np.arange(0, 101, 4), [50, 100])) and theta.size == 3
        if jitter == 0.0:
            assert np.array_equal(U[points], _lagrange_inputs(t, U, pieces, times, [0.5]))
        else:
            assert points is None


def test_a_nan_in_the_model_terms_fails_the_check():
    """One NaN in the model's M along a finite motion (as a model function undefined at a returned configuration
    gives) makes the equation defect NaN, which is not within any bound: the check fails and says where."""
    problem = servocon.load("crane2d")
    result = problem.solve(t_end=3.5, verify=False)
    *_, terms = motion_terms(problem, result.q, result.v, result.solved_inputs, result.t)
    M = terms[0].copy()
    M[1000, 0, 0] = np.nan
    broken = ModelTerms(M, *terms[1:4], terms.decoupling, terms.conditions, terms.reference, terms.residuals)
    check = verify(problem, result, terms=broken)
    assert np.isnan(check.equation_defect) and not check.ok
    assert "equations of motion" in check.reasons[0]
    assert verify(problem, result, terms=terms).ok  # the same terms without the NaN pass


def _cartesian_crane():
    """The crane in Cartesian coordinates with its rope as a passive constraint (reactions after the inputs)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "examples" / "loops" / "cartesian_crane.py"
    spec = importlib.util.spec_from_file_location("cartesian_crane", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.build_problem()


@pytest.mark.parametrize(
    "name, options",
    [
        ("crane2d", {}),
        ("two-mass", {"t_end": 6.0}),
        ("arm", {"t_end": 4.0, "compiled": False}),
        ("three-mass", {"method": "bdf2", "t_end": 5.0}),
        ("cartesian crane", {"formulation": "flat"}),
    ],
)
def test_the_check_riding_on_the_solves_own_pass_reports_the_numbers_of_its_own_pass(name, options, monkeypatch):
    """A checked time-stepping solve evaluates the check's row terms in its own pass over the motion
    (servocon.verification.riding): the same expression of the same values as the check's own pass, so the
    same Verification, bit for bit, on a right result; a result whose inputs are other arrays than the pass
    read (a wrong copy) is checked by the check's own pass, and fails."""
    from servocon.routes import base
    from servocon.verification.riding import applies

    seen = {}
    checked = base.verified

    def spy(problem, result, verify, terms):
        seen.update(problem=problem, result=result, terms=terms)
        return checked(problem, result, verify, terms)

    monkeypatch.setattr(base, "verified", spy)
    problem = _cartesian_crane() if name == "cartesian crane" else servocon.load(name)
    result = problem.solve(**options)
    followed, terms = seen["problem"], seen["terms"]
    assert terms.check is not None and applies(terms.check, followed, result, terms)
    own = ModelTerms(*terms, terms.decoupling, terms.conditions, terms.reference, terms.residuals, terms.jit,
                     terms.motion, terms.inputs, None)  # fmt: skip
    assert result.verification.ok
    assert _numbers(result.verification) == _numbers(verify(followed, result, terms=own))
    wrong = _wrong(followed, result)
    assert not applies(terms.check, followed, wrong, terms)
    assert _numbers(verify(followed, wrong, terms=terms)) == _numbers(verify(followed, wrong, terms=own))
    assert not verify(followed, wrong, terms=terms).ok


def test_a_non_finite_input_is_refused_whether_read_from_the_terms_or_from_the_result():
    """finite_or_raise reads the joined motion and contiguous inputs of the terms only where they were evaluated
    at the Result's own arrays; a NaN in an input is refused either way, and terms of other arrays are not read."""
    from servocon.exceptions import ConvergenceError
    from servocon.routes.base import finite_or_raise

    problem = servocon.load("crane2d")
    result = problem.solve(t_end=1.0, verify=False)
    Q, V, U = result.q.copy(), result.v.copy(), result.u.copy()
    U[500, 1] = np.nan
    bad = dataclasses.replace(result, q=Q, v=V, u=U)
    own = motion_terms(problem, Q, V, U, result.t)[4]
    other = motion_terms(problem, result.q, result.v, result.u, result.t)[4]
    assert own.evaluated_at(bad) and other.evaluated_at(result) and not other.evaluated_at(bad)
    for terms in (own, other, None):
        with pytest.raises(ConvergenceError, match="non-finite"):
            finite_or_raise(bad, terms)
    finite_or_raise(result, other)
