"""Models with passive constraints c(q) = 0: the same system in two coordinate sets gives the same answers.

References, none tuned to servocon's constrained path:
- the paper's crane in minimal coordinates (``crane2d``: trolley, rope length, rope angle), its flat solution and
  its condition "cable tension" (the load's equation of motion along the rope, written in crane2d.py);
- the paper's arm in minimal coordinates (``arm``: two absolute link angles), solved by the same method;
- closed forms: the zero dynamics of a cart carrying a rod, ``+-sqrt(g / (a - 2 L / 3))`` (the rod's equation with
  the point ``x + a sin(phi)`` held, derived in servocon/models/cart_pendulum.py), and the static rope force
  ``mL g``;
- hand-built refusals whose configuration and rank are known.
The constrained models are examples/loops/cartesian_crane.py (the rope a constraint) and
examples/loops/free_body_arm.py (both links free planar bodies, four joint constraints).
"""

from __future__ import annotations

import importlib.util
import math
import re
import warnings
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

import servocon
from servocon.exceptions import ModelError
from servocon.results.postprocess import motion_terms
from servocon.routes.options import METHODS

warnings.filterwarnings("ignore", category=servocon.ServoconWarning)

LOOPS = Path(__file__).resolve().parents[1] / "examples" / "loops"


def _example(name: str):
    spec = importlib.util.spec_from_file_location(name, LOOPS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def crane():
    return _example("cartesian_crane").build_problem()


@pytest.fixture(scope="module")
def arm_example():
    return _example("free_body_arm")


@pytest.fixture(scope="module")
def crane_flat(crane):
    """The Cartesian crane and crane2d, both by the flat route on the paper's maneuver."""
    return crane.solve(formulation="flat"), servocon.load("crane2d").solve(formulation="flat")


def _structure(analysis) -> dict:
    return {
        "f": analysis.f,
        "m": analysis.m,
        "p": analysis.p,
        "realization": analysis.realization,
        "index": analysis.index,
        "flat": analysis.flat,
        "flatness_order": analysis.flatness_order,
        "internal_dynamics_dim": analysis.internal_dynamics_dim,
        "internal_dynamics": analysis.internal_dynamics,
    }


# -- the crane in Cartesian coordinates --------------------------------------------------------------------------
def test_the_cartesian_crane_has_the_analysis_of_crane2d(crane):
    analysis = crane.analyze()
    assert (analysis.n, analysis.n_constraints) == (4, 1)
    assert _structure(analysis) == _structure(servocon.load("crane2d").analyze())
    assert (analysis.p, analysis.flatness_order, analysis.internal_dynamics) == (1, 4, "none")
    # The solved system is the augmented one: [Phi; c] against [F, Mw, rope], rank p + n_c.
    assert (analysis.solved_rank, analysis.solved_inputs) == (2, 3)
    assert "passive constraints n_c      1" in str(analysis)


def test_the_cartesian_crane_inputs_and_rope_force_equal_crane2d_flat_solution(crane_flat):
    cartesian, minimal = crane_flat
    assert cartesian.input_names == ["F", "Mw"] and cartesian.reaction_names == ["rope"]
    np.testing.assert_array_equal(cartesian.t, minimal.t)
    # 1e-9 relative: both are pointwise Newton solutions of exact equations, converged to ~1e-12 of the inputs'
    # size (measured: 1.4e-12); a wrong sign or a missing term of the constraint would show at order 1.
    scale = np.max(np.abs(minimal.u), axis=0)
    assert np.max(np.abs(cartesian.u - minimal.u) / scale) < 1e-9
    # crane2d's cable tension: its condition, evaluated at its own solution with its accelerations.
    model = servocon.load("crane2d")
    *_, A, terms = motion_terms(model, minimal.q, minimal.v, minimal.u, minimal.t)
    names = [condition.name for condition in model.model.conditions]
    tension = np.asarray(terms.conditions).reshape(len(minimal.t), -1)[:, names.index("cable tension")]
    rope = cartesian.reactions[:, 0]
    assert np.max(np.abs(rope - tension)) < 1e-9 * np.max(np.abs(tension))
    # At rest before and after the maneuver the rope holds the load: mL g (closed form).
    assert rope[0] == pytest.approx(100.0 * 9.81, rel=1e-12)
    assert rope[-1] == pytest.approx(100.0 * 9.81, rel=1e-12)
    # Both constraint sets hold: |c(q)| (the output c_rope) and the outputs' tracking, to rounding.
    assert np.max(np.abs(cartesian.y[:, 2])) < 1e-12 * 4.0
    assert cartesian.verification.ok


def test_a_constrained_result_carries_its_reactions_into_every_file_and_the_plot(crane_flat, tmp_path):
    result = crane_flat[0]
    assert result.columns[9:] == ["F", "Mw", "rope", "xL", "zL", "c_rope"]
    assert result.units["rope"] == "N"
    assert result.reactions.shape == (result.t.size, 1)
    assert "final reactions: rope=981" in repr(result)
    for suffix in (".csv", ".mat", ".nc", ".parquet"):
        path = tmp_path / f"crane{suffix}"
        result.save(path)
        table = servocon.read_table(path).as_plotted()
        assert table.reaction_names == ["rope"] and table.input_names == ["F", "Mw"], suffix
        np.testing.assert_array_equal(table.reactions, result.reactions)  # written and read as doubles
    pytest.importorskip("matplotlib")
    figure = result.plot(managed=False)
    assert "rope [N]" in [axis.get_ylabel() for axis in figure.axes]


def test_problems_derived_from_a_constrained_problem_are_not_augmented_twice(crane):
    assert crane.output_names == ["xL", "zL", "c_rope"] and crane.n_outputs == 3
    assert crane.model.input_names == ["F", "Mw", "rope"]
    lighter = crane.with_parameters(mL=50.0)
    other = crane.with_trajectory(servocon.RestToRest([0.0, 4.0], [2.0, 3.0], duration=2.0, smoothness=4))
    view = crane._with_data(parameters={"mL": 50.0}, trajectory=other.trajectory.prescribed)
    for problem in (lighter, other, view, crane._with_smoothness(6)):
        assert problem.output_names == crane.output_names
        assert problem.trajectory.n_outputs == 3 and problem.trajectory.prescribed.n_outputs == 2
        assert problem.model.input_names == ["F", "Mw", "rope"]
    # At rest the rope holds mL g with the lighter load: the derived problem solves its own data.
    result = lighter.solve(formulation="flat", dt=0.01)
    assert result.reactions[-1, 0] == pytest.approx(50.0 * 9.81, rel=1e-12)


def test_a_constraint_output_name_never_takes_a_name_of_the_model():
    (x, c_rope), v = servocon.make_symbols(["x", "c_rope"])
    F = sp.Symbol("F", real=True)
    model = servocon.MechanicalModel.from_lagrangian(
        [x, c_rope], v, [F], (v[0] ** 2 + v[1] ** 2) / 2, 0, 0, [F, 0], constraints={"rope": c_rope - x}
    )
    problem = servocon.ServoConstraintProblem(model, [x], servocon.RestToRest([0.0], [1.0], duration=1.0))
    assert problem.output_names == ["y1", "c_c_rope"]


# -- the arm with both links as free bodies ----------------------------------------------------------------------
@pytest.mark.parametrize("kappa", [1.0 / 3, 0.5])
def test_the_free_body_arm_has_the_analysis_of_the_minimal_arm(arm_example, kappa):
    analysis = arm_example.build_problem(kappa).analyze()
    minimal = servocon.load("arm", kappa=kappa).analyze()
    assert (analysis.n, analysis.n_constraints) == (6, 4)
    assert _structure(analysis) == _structure(minimal)
    # 1e-8: both are finite eigenvalues of generalized eigenproblems of exact Jacobians at the same rest (the
    # pencils differ in size, 17 against 5); their rounding is ~1e-14 of the pencils' norms.
    ours = np.sort_complex(np.array(analysis.zero_dynamics_eigenvalues))
    reference = np.sort_complex(np.array(minimal.zero_dynamics_eigenvalues))
    assert ours.shape == reference.shape == (2,)
    np.testing.assert_allclose(ours, reference, rtol=0, atol=1e-8 * np.max(np.abs(reference)))


def test_the_free_body_arm_torque_equals_the_minimal_arm_with_bdf4(arm_example):
    options = dict(formulation="projection", method="bdf4", dt=1e-3)
    result = arm_example.build_problem(1.0 / 3).solve(**options)
    minimal = servocon.load("arm").solve(**options)
    np.testing.assert_array_equal(result.t, minimal.t)
    # 1e-7 relative: both are BDF4 solutions of the same motion in other coordinates; each has a global error
    # ~(omega dt)^4 of the torque (omega ~ 3 1/s: ~1e-10, measured 1.5e-10 between them), so 1e-7 leaves three
    # orders for the difference of their truncation errors and fails a wrong constraint force at order 1.
    scale = np.max(np.abs(minimal.u))
    assert np.max(np.abs(result.u[:, 0] - minimal.u[:, 0])) < 1e-7 * scale
    # The joint angles are the minimal coordinates themselves.
    assert np.max(np.abs(result.q[:, [2, 5]] - minimal.q)) < 1e-7
    assert result.verification.ok and minimal.verification.ok


def test_a_fully_actuated_constrained_arm_is_solved_pointwise_as_in_minimal_coordinates(arm_example):
    """Both joints driven (T1 on link 1, T2 between the links): m = f = 2, the pointwise route of eqs. (4)-(7)."""
    T1, T2 = sp.symbols("T1 T2", real=True)
    free_body = arm_example.build_model()
    minimal = servocon.load("arm").model
    trajectory = servocon.RestToRest([0.0, 0.0], [1.0, 2.0], duration=2.0, smoothness=4)
    results = []
    for model, B, angles in (
        (free_body, sp.Matrix([[0, 0], [0, 0], [1, -1], [0, 0], [0, 0], [0, 1]]), [2, 5]),
        (minimal, sp.Matrix([[1, -1], [0, 1]]), [0, 1]),
    ):
        driven = servocon.MechanicalModel.from_matrices(
            model.coordinates,
            [T1, T2],
            model.mass_matrix,
            model.dynamic_forces,
            model.applied_forces,
            B,
            parameters={str(k): v for k, v in model.parameters.items()},
            velocities=model.velocities,
            nominal_configuration=model.nominal_configuration or None,
            name=f"{model.name}-driven",
            constraints=dict(zip(model.constraint_names, model.constraints, strict=True)) or None,
        )
        outputs = [driven.coordinates[i] for i in angles]
        problem = servocon.ServoConstraintProblem(driven, outputs, trajectory, output_names=["a1", "a2"])
        assert problem.analyze().actuation == "fully actuated"
        results.append(problem.solve())
    # 1e-12 relative: both solve eqs. (4)-(7) pointwise in exact arithmetic but for rounding (measured 4e-16).
    assert np.max(np.abs(results[0].u - results[1].u)) < 1e-12 * np.max(np.abs(results[1].u))


def test_the_zero_dynamics_includes_the_geometric_stiffness_of_the_reactions():
    """A cart carrying a rod, the rod a free body pinned to the cart by two constraints.  Gravity acts on the rod's
    centre only: the restoring torque of the swing comes from the pin's static reaction m g turning with the rod,
    the term -d(C^T lambda0)/dq of the linearisation.  Without it the zero dynamics would have no gravity in it."""
    (x, xc, zc, phi), v = servocon.make_symbols(["x", "xc", "zc", "phi"])
    M, m, L, g, a = sp.symbols("M m L g a", real=True)
    F = sp.Symbol("F", real=True)
    kinetic = M * v[0] ** 2 / 2 + m * (v[1] ** 2 + v[2] ** 2) / 2 + m * L**2 / 12 * v[3] ** 2 / 2
    model = servocon.MechanicalModel.from_lagrangian(
        [x, xc, zc, phi],
        v,
        [F],
        kinetic,
        m * g * zc,  # z upwards
        0,
        [F, 0, 0, 0],
        parameters={"M": 1.0, "m": 0.5, "L": 1.0, "g": 9.81, "a": 0.9},
        nominal_configuration=[0.0, 0.0, -0.5, 0.0],
        name="cart-rod",
        constraints={"pin_x": xc - x - L / 2 * sp.sin(phi), "pin_z": zc + L / 2 * sp.cos(phi)},
    )
    trajectory = servocon.RestToRest([0.0], [0.5], duration=2.0, smoothness=4)
    for value in (0.9, 0.5):  # beyond the centre of percussion 2 L / 3 (unstable) and short of it (marginal)
        problem = servocon.ServoConstraintProblem(
            model, [x + a * sp.sin(phi)], trajectory, parameters={"a": value}, output_names=["y"]
        )
        analysis = problem.analyze()
        expected = np.sqrt(complex(9.81 / (value - 2.0 / 3)))  # the closed form of the module docstring
        ours = np.sort_complex(np.array(analysis.zero_dynamics_eigenvalues))
        # 1e-8 relative: eigenvalues of an exact linearisation, rounding ~1e-14.
        np.testing.assert_allclose(ours, np.sort_complex(np.array([-expected, expected])), rtol=1e-8)
        assert analysis.internal_dynamics == ("unstable" if value > 2.0 / 3 else "marginal")


# -- refusals ----------------------------------------------------------------------------------------------------
def _point_model(constraints, nominal=(-1.0, 1.0, -1.0)):
    """A unit point mass in the plane (x, z) pushed along x, with a mass s tied to it by a unit spring."""
    (x, z, s), v = servocon.make_symbols(["x", "z", "s"])
    F = sp.Symbol("F", real=True)
    return servocon.MechanicalModel.from_lagrangian(
        [x, z, s],
        v,
        [F],
        (v[0] ** 2 + v[1] ** 2 + v[2] ** 2) / 2,
        (s - x) ** 2 / 2,
        0,
        [F, 0, 0],
        nominal_configuration=list(nominal),
        name="point",
        constraints=constraints,
    )


@pytest.mark.parametrize(
    ("constraints", "message"),
    [
        ({"slide": "z - x_dot"}, r"'slide' depends on velocities \(x_dot\).*holonomic"),
        ({"fixed": "1 - 1"}, r"'fixed' = 0 does not depend on the coordinates"),
        ({"two words": "z - x"}, r"constraint name 'two words' must be an identifier"),
        ({"x": "z - x"}, r"constraint name 'x' is taken.*e\.g\. 'lambda_x'"),
        (["z - x", "s - x", "z - s"], r"3 constraints for 3 coordinates leave no degree of freedom"),
        ("z - x", r"constraints must be a list of expressions c\(q\) \(each = 0\) or a mapping"),
    ],
)
def test_malformed_constraint_sets_are_refused_before_the_model_is_built(constraints, message):
    with pytest.raises(ModelError, match=message):
        _point_model(constraints)


def test_inconsistent_constraints_are_refused_with_the_configuration_and_rank():
    x, z = sp.symbols("x z", real=True)
    # x^2 + z^2 + 1 = 0 has no real solution: |c| >= 1 wherever Gauss-Newton stops.
    with pytest.raises(ModelError) as refusal:
        _point_model({"circle": x**2 + z**2 + 1})
    pattern = r"nearest at q = x=(\S+), z=(\S+), s=\S+ with \|c\| = (\S+) \(rank of C = dc/dq there: \d of n_c = 1\)"
    found = re.search(pattern, str(refusal.value))
    assert found, refusal.value
    q_x, q_z, size = (float(found.group(i)) for i in (1, 2, 3))
    # |c| belongs to the configuration named (printed to 3 significant digits: 5e-3 relative).
    assert size >= 1.0 and size == pytest.approx(q_x**2 + q_z**2 + 1, rel=5e-3)
    # Two that contradict each other: z = 1 and z = 2 (parallel gradients: rank 1 of 2).
    with pytest.raises(ModelError, match=r"inconsistent.*rank of C = dc/dq there: 1 of n_c = 2"):
        _point_model({"high": z - 1, "higher": z - 2})


def test_redundant_constraints_are_refused_with_the_rank_and_the_dependent_constraint():
    x, z = sp.symbols("x z", real=True)
    with pytest.raises(ModelError, match=r"redundant: at q = x=-1, z=1, s=-1.*rank 1 of n_c = 2.*'twice' depends"):
        _point_model({"line": z + x, "twice": 2 * z + 2 * x})


def test_constraints_that_lose_rank_along_the_motion_are_refused_with_time_configuration_and_rank():
    x, z = sp.symbols("x z", real=True)
    # z^2 = x^2: two lines crossing at the origin, where the gradient 2 (-x, z) vanishes.  The output x moves
    # from -1 to 1 and passes 0 at the middle of the maneuver, t = 1 s (a sample of the analysis).
    model = _point_model({"lines": z**2 - x**2})
    problem = servocon.ServoConstraintProblem(model, [x], servocon.RestToRest([-1.0], [1.0], duration=2.0))
    with pytest.raises(
        ModelError, match=r"lose rank along the prescribed motion: at t = 1 s, q = x=\S+, z=\S+.*rank 0"
    ):
        problem.analyze()


def test_an_overactuated_constrained_model_is_refused(arm_example):
    free_body = arm_example.build_model()
    T1, T2, T3 = sp.symbols("T1 T2 T3", real=True)
    over = servocon.MechanicalModel.from_matrices(
        free_body.coordinates,
        [T1, T2, T3],
        free_body.mass_matrix,
        free_body.dynamic_forces,
        free_body.applied_forces,
        sp.Matrix([[0, 0, 0], [0, 0, 0], [1, -1, 1], [0, 0, 0], [0, 0, 0], [0, 1, 0]]),
        parameters={str(k): v for k, v in free_body.parameters.items()},
        velocities=free_body.velocities,
        nominal_configuration=free_body.nominal_configuration,
        constraints=dict(zip(free_body.constraint_names, free_body.constraints, strict=True)),
    )
    angles = [over.coordinates[2], over.coordinates[5]]
    with pytest.raises(ModelError, match=r"passive constraints and is overactuated \(m = 3 inputs for f = 2"):
        servocon.ServoConstraintProblem(over, angles, servocon.RestToRest([0, 0], [1, 1], duration=1.0))


@pytest.mark.slow
def test_stable_inversion_of_the_free_body_arm_equals_the_minimal_arm(arm_example):
    """kappa = 0.5: unstable zero dynamics (+-2.45 1/s); the bounded non-causal inverse in both coordinate sets.
    Slow (about 80 s on one core: the collocation of 17 unknowns per point at dt = 1 ms)."""
    result = arm_example.build_problem(0.5).solve(formulation="stable-inversion")
    minimal = servocon.load("arm", kappa=0.5).solve(formulation="stable-inversion")
    np.testing.assert_array_equal(result.t, minimal.t)
    # 1e-5 relative: both are trapezoidal collocations at dt = 1 ms whose truncation errors (~(omega dt)^2 / 12 of
    # the torque, omega ~ 3: ~1e-6) differ between the coordinate sets; measured 3.5e-7.
    assert np.max(np.abs(result.u[:, 0] - minimal.u[:, 0])) < 1e-5 * np.max(np.abs(minimal.u))
    assert result.verification.ok and math.isclose(result.t[0], minimal.t[0])


ROUTES = [
    *((formulation, method) for formulation in ("projection", "coordinates", "index3") for method in METHODS[:-1]),
    *(("reduced", method) for method in METHODS[:-2]),
    *(("ode", method) for method in METHODS),
    ("flat", None),
    ("auto", None),
]


@pytest.mark.slow
@pytest.mark.parametrize("case", ["crane", "arm"])
def test_every_formulation_and_method_gives_the_minimal_coordinate_answer_or_its_refusal(case, crane, arm_example):
    """Every formulation and method at dt = 10 ms on the constrained model and on the same system in minimal
    coordinates.  The constrained model refuses only what the minimal one refuses (the same error) or cannot
    solve (its result fails its check); and its error against an accurate solution (crane2d's flat one; the arm's
    ODE by Radau) is of the size of the minimal one's by the same route.  The verdicts may differ at this coarse
    step: the crane's DAE (15) by BDF5 has inputs 5 % off in both coordinate sets, which crane2d's check passes
    and the Cartesian one's fails.  Slow: ~80 solves."""
    if case == "crane":
        problem, minimal, accurate = crane, servocon.load("crane2d"), {"formulation": "flat"}
    else:
        problem, minimal = arm_example.build_problem(1.0 / 3), servocon.load("arm")
        accurate = {"formulation": "ode", "method": "radau"}
    reference = minimal.solve(dt=0.01, **accurate)
    scale = np.max(np.abs(reference.u))
    compared = 0
    for formulation, method in ROUTES:
        options = {"formulation": formulation, "dt": 0.01} | ({"method": method} if method else {})
        outcomes = []
        for solved in (problem, minimal):
            try:
                outcomes.append(solved.solve(**options))
            except servocon.ServoconError as error:
                outcomes.append(type(error))
        ours, theirs = outcomes
        if isinstance(ours, type):
            assert ours is theirs or (not isinstance(theirs, type) and not theirs.verification.ok), options
            continue
        if isinstance(theirs, type):
            continue  # the constrained form solves what the minimal one cannot (the crane's index-3 form)
        error = np.max(np.abs(ours.u - reference.u)) / scale
        theirs_error = np.max(np.abs(theirs.u - reference.u)) / scale
        # The size of a method's truncation error changes with the coordinates, most for the index-3 form, whose
        # inputs are its index-3 variables (measured on the arm: 6 times by BDF2, 12 times by Radau, 1.7e-4 against
        # 1.5e-5): at most 20 times the minimal one's; 1e-5 relative where that is exact to rounding (flat,
        # reduced, ODE by Radau) and the BDF's error alone differs (2.6e-6).
        assert error <= 20 * theirs_error + 1e-5, (options, error, theirs_error)
        compared += 1
    assert compared >= 20


def test_plans_sweeps_and_c_export_take_a_constrained_problem(crane, tmp_path):
    """run_many with other loads, a sweep of the maneuver's duration and end, and the C export: each on the
    Cartesian crane as on crane2d (whose inputs are the reference)."""
    options = {"formulation": "flat", "dt": 0.01}
    moved = servocon.RestToRest([0.0, 4.0], [4.0, 1.5], duration=4.0, smoothness=4)
    plans = servocon.load("crane2d").prepare(**options), crane.prepare(**options)
    minimal, runs = ([*plan.run_many([{"mL": 50.0}]), *plan.run_many(trajectories=[moved])] for plan in plans)
    assert list(runs[0].peak_inputs) == ["F", "Mw"]  # the actuators: a reaction is no input the user applies
    # 1e-9 relative: pointwise Newton solutions of the same motion (as the flat solution's test).
    for ours, theirs in zip(runs, minimal, strict=True):
        for name, peak in theirs.peak_inputs.items():
            assert ours.peak_inputs[name] == pytest.approx(peak, rel=1e-9)
    swept = servocon.sweep(crane, grid={"tau": [4.0], "end_xL": [4.0]}, executor="serial", **options)
    assert swept["ok"].all()
    assert swept["peak_F"].iloc[0] == pytest.approx(minimal[1].peak_inputs["F"], rel=1e-9)
    from servocon.routes.c_export import export_c

    written = export_c(crane, tmp_path, t_end=1.0)
    assert {path.name for path in written} >= {"servocon_step.c", "main.c"}
