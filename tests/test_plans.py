"""Prepared solves: a plan run with new data equals a fresh solve of a problem built with those data, compiles
nothing, and many runs through one plan give what single runs give."""

import dataclasses
import warnings

import numpy as np
import pytest

import servocon
from servocon import RestToRest
from servocon.exceptions import ModelError, OptionError
from servocon.routes import compiled_bdf
from servocon.routes.plans import compilations

# Both sides run the same code on the same numbers (a plan's run is exactly what a fresh solve does after its
# own preparation), so they agree to rounding; 1e-12 relative leaves room for a static-LU row order chosen
# on other data (the fresh problem's block may pivot differently).
SAME = 1e-12


def _relative(a, b) -> float:
    return max(float(np.max(np.abs(x - y)) / max(np.max(np.abs(y)), 1e-300)) for x, y in zip(a, b, strict=True))


def _states(result):
    return result.q, result.v, result.u


def fresh(name, trajectory=None, **parameters):
    """A problem built anew from the built-in model's parts: its own compiled functions, analysis and plans
    (``servocon.load`` derives problems from one kept per model, which share their plans)."""
    base = servocon.load(name)
    return servocon.ServoConstraintProblem(
        base.model,
        base.output_function,
        base.trajectory if trajectory is None else trajectory,
        parameters={**base.parameters, **parameters},
        output_names=base.output_names,
        name=base.name,
        default_t_end=None if trajectory is not None else base.default_t_end,
        default_formulation=base.default_formulation,
    )


ROUTES = [
    ("crane2d", {"mL": 110.0, "dl": 40.0}, {}),  # compiled blocks (the default), DAE 15
    ("crane2d", {"mL": 90.0}, {"formulation": "coordinates", "method": "bdf2"}),
    ("crane2d", {"mL": 110.0}, {"formulation": "projection", "compiled": False}),  # the Python loop
    ("crane2d", {"mL": 110.0}, {"formulation": "flat", "dt": 0.002}),  # the derivative array, pointwise
    ("arm", {"m2": 2.5, "d": 0.1}, {"formulation": "ode", "method": "cvodes", "dt": 0.01}),
    ("arm", {"m2": 2.5, "d": 0.1}, {"formulation": "projection", "method": "radau", "dt": 0.01}),
    ("two-mass", {"c": 12.0}, {"formulation": "projection", "method": "bdf3"}),
    ("chain", {"d": 0.8}, {"formulation": "reduced", "dt": 0.01}),  # internal dynamics, any index
]


@pytest.mark.parametrize(("name", "changed", "options"), ROUTES)
def test_plan_run_with_new_parameters_equals_a_fresh_solve(name, changed, options):
    plan = servocon.load(name).prepare(**options)
    prepared = plan.run(verify=False)
    run = plan.run(parameters=changed, verify=False)
    new = fresh(name, **changed).solve(**options, verify=False)
    assert _relative(_states(run), _states(new)) <= SAME
    assert _relative(_states(run), _states(prepared)) > 1e-6  # the new data did change the motion
    assert run.provenance["parameters"] == {**plan.problem.parameters, **changed}


@pytest.mark.parametrize(("name", "options"), [("crane2d", {}), ("two-mass", {"method": "bdf2"}), ("arm", {})])
def test_plan_run_with_another_maneuver_equals_a_fresh_solve(name, options):
    problem = servocon.load(name)
    trajectory = problem.trajectory
    start, end = np.asarray(trajectory.start, float), np.asarray(trajectory.end, float)
    other = RestToRest(start, start + 0.7 * (end - start), duration=0.8 * trajectory.duration)
    plan = problem.prepare(**options)
    run = plan.run(trajectory=other, verify=False)
    new = fresh(name, trajectory=other).solve(**options, verify=False)
    assert _relative(_states(run), _states(new)) <= SAME
    assert run.t[-1] == pytest.approx(new.t[-1])  # the default end follows the maneuver's duration
    assert np.allclose(run.y[-1], other.end, atol=1e-8)  # the outputs reach the new end point


def test_new_data_compile_nothing_and_derived_problems_share_the_plan():
    crane = servocon.load("crane2d")
    crane.solve(verify=False)
    before = compilations()
    plan = crane.prepare()
    assert crane.prepare() is plan  # kept per problem and options
    derived = crane.with_parameters(mL=120.0)
    derived.solve(verify=False)
    plan.run(parameters={"ds": 30.0}, verify=False)
    plan.run(trajectory=RestToRest([0.0, 4.0], [4.0, 2.0], duration=2.5), verify=False)
    assert compilations() == before
    assert derived.prepare().problem is derived  # the same plan, on the derived problem's data
    assert derived.prepare().run(verify=False).provenance["parameters"]["mL"] == 120.0
    result = plan.run(parameters={"mL": 105.0})
    assert result.provenance["block"] == "reused"
    assert result.provenance["smoothness"]["value"] == 4  # the paper's maneuver, eq. (26)


def test_a_row_order_that_fails_for_new_data_rebuilds_the_block_and_says_why(monkeypatch):
    # A problem of its own (servocon.load's problems share plans, whose loops other tests add to) and the
    # virtual machine only (a background compile finishing between the runs would swap the loop this test edits).
    plan = fresh("crane2d").prepare(compiled=True)
    plan.run(verify=False)
    ((key, loop),) = plan._loops.items()
    # Data for which the block's static-LU row order would grow the entries without bound.
    monkeypatch.setattr(compiled_bdf, "growth_factor", lambda A, pivots: np.inf)
    plan._loops[key] = dataclasses.replace(loop, pivots=tuple(reversed(loop.pivots)))
    result = plan.run(parameters={"mL": 111.0}, verify=False)
    assert result.provenance["block"].startswith("rebuilt: the static-LU row order")
    new = fresh("crane2d", mL=111.0).solve(verify=False)
    assert _relative(_states(result), _states(new)) <= SAME


def test_run_many_summaries_match_single_runs():
    plan = servocon.load("crane2d").prepare(t_end=3.0)
    rng = np.random.default_rng(7)
    sets = [{"mL": float(rng.uniform(80, 120)), "ds": float(rng.uniform(0, 100))} for _ in range(40)]
    ends = [RestToRest([0.0, 4.0], [float(rng.uniform(3, 5)), 1.5], duration=3.0) for _ in range(40)]
    summaries = plan.run_many(sets, ends, verify=False)
    assert all(s.ok for s in summaries)
    for i in (0, 17, 39):
        single = plan.run(sets[i], ends[i], verify=False)
        peaks = np.max(np.abs(single.u), axis=0)
        # The batch's steps are the single run's, from a start found by the same Newton (batched): they agree
        # to Newton's stopping tolerance (increments of 1e-12 relative, linear convergence: ~1e-10).
        assert [summaries[i].peak_inputs[n] for n in single.input_names] == pytest.approx(peaks, rel=1e-8)
        assert summaries[i].final_error == pytest.approx(np.max(np.abs(single.position_residual[-1])), abs=1e-9)
        assert summaries[i].parameters == sets[i]


def test_run_many_keeps_every_point_and_reports_failures():
    plan = servocon.load("crane2d").prepare(t_end=3.0)
    sets = [{"mL": 100.0}, {"mL": -5.0}, {"nope": 1.0}, {"mL": 120.0}]
    lowered = RestToRest([0.0, 4.0], [5.0, 0.0], duration=3.0)  # rope length 0: refused by the crane's conditions
    summaries = plan.run_many(sets, [None, None, None, lowered], verify=False)
    assert summaries[0].ok and summaries[0].peak_inputs["F"] > 0
    assert "ModelError" in summaries[1].error and "mL" in summaries[1].error
    assert "no parameter 'nope'" in summaries[2].error
    assert "PhysicalValidityError" in summaries[3].error
    with pytest.raises(OptionError, match="give as many"):
        plan.run_many(sets, [lowered])
    verified = plan.run_many([{"mL": 95.0}], verify=True)
    assert verified[0].verified is True
    # The load lowered from z = 1.5 m to 4 m in 0.5 s, faster than gravity: the rope would have to push.  The
    # batch sees the cable tension fall below 0 and runs the point alone, which warns as a single run does.
    falling = RestToRest([0.0, 1.5], [0.0, 4.0], duration=0.5)
    with pytest.warns(servocon.exceptions.PhysicalValidityWarning, match="cable tension > 0"):
        summaries = plan.run_many([{"mL": 100.0}] * 2, [falling, None], verify=False)
    assert summaries[0].ok and summaries[1].ok


def test_plan_run_refuses_bad_data():
    plan = servocon.load("crane2d").prepare()
    with pytest.raises(ModelError, match="no parameter"):
        plan.run(parameters={"massless": 1.0})
    with pytest.raises(OptionError, match="dict"):
        plan.run(parameters=[("mL", 1.0)])
    with pytest.raises(servocon.exceptions.TrajectoryError):
        plan.run(trajectory=RestToRest([0.0], [1.0], duration=1.0))  # one output, the crane has two


def test_prepare_and_analyze_leave_the_problem_unchanged():
    crane = servocon.load("crane2d")
    trajectory, parameters = crane.trajectory, dict(crane.parameters)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        crane.analyze()
    plan = crane.prepare()
    plan.run(parameters={"mL": 130.0}, verify=False)
    assert crane.trajectory is trajectory and crane.trajectory.smoothness == 4
    assert crane.parameters == parameters


def test_parameters_that_change_the_structure_get_their_own_plan():
    """The undamped chain is flat (index 9); with dampers it has internal dynamics (index 6).  A plan prepared
    undamped prepares anew for d != 0, says so, and gives the fresh problem's solution."""
    plan = servocon.load("chain").prepare(dt=0.01)
    damped = plan.run(parameters={"d": 0.8}, verify=False)
    assert "d != 0" in damped.provenance["plan"]
    assert damped.provenance["formulation"] == fresh("chain", d=0.8).solve(dt=0.01).provenance["formulation"]
    new = fresh("chain", d=0.8).solve(dt=0.01, verify=False)
    assert _relative(_states(damped), _states(new)) <= SAME
    summaries = plan.run_many([{"d": 0.0}, {"d": 0.8}], verify=False)
    assert all(s.ok for s in summaries)
    assert summaries[1].peak_inputs["F"] == pytest.approx(np.max(np.abs(new.u)), rel=1e-12)
