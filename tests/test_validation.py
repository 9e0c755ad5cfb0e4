"""Bad requests to the Python API and the CLI are refused up front, with a servocon error that names the value,
the limit and the fix."""

import json
import math
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

import servocon
from servocon.exceptions import ModelError, OptionError, PhysicalValidityError, ResourceLimitError, ServoconError
from servocon.model.bounds import POSITIVE, Bound
from servocon.model.mechanical import MechanicalModel, make_symbols
from servocon.routes import options as validation
from servocon.routes.c_export import export_c
from servocon.solvers.newton import NewtonOptions

SRC = str(Path(servocon.__file__).resolve().parents[1])


@pytest.fixture(scope="module")
def two_mass():
    return servocon.load("two-mass")


def _run_python(code: str, timeout: float = 120) -> dict:
    """Run ``code`` in a fresh interpreter (with this checkout's servocon) and parse the JSON it prints last."""
    env = {**os.environ, "PYTHONPATH": SRC}
    done = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, timeout=timeout, env=env
    )
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


# -- the time grid ------------------------------------------------------------------------------------------------
def test_a_billion_steps_are_refused_without_allocating():
    """t_end = 1e6 s at dt = 1 ms (1e9 steps) once took 8 GB and ended in a MemoryError traceback."""
    measured = _run_python(
        """
        import json, resource, tracemalloc, servocon, servocon.routes.choose  # imported before measuring
        problem = servocon.load("two-mass")
        before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        tracemalloc.start()
        try:
            problem.solve(t_end=1e6)
        except servocon.exceptions.ResourceLimitError as exc:
            message = str(exc)
        peak = tracemalloc.get_traced_memory()[1]
        growth = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) * 1024
        print(json.dumps({"peak": peak, "growth": growth, "message": message}))
        """
    )
    # The smallest array of the run (its 1e9 times) is 8 GB: the arrays allocated while refusing stay below 1 MB
    # (measured 3 kB), and the peak RSS (imports included) grows by less than 20 MB.
    assert measured["peak"] < 1e6 and measured["growth"] < 20e6
    for words in ("1e+09 steps", "limit of 1e+08", "bytes", "Use dt >= 0.01 s or a shorter t_end"):
        assert words in measured["message"]


def test_the_cli_refuses_a_billion_steps_without_a_traceback():
    env = {**os.environ, "PYTHONPATH": SRC}
    done = subprocess.run(
        [sys.executable, "-m", "servocon.cli.app", "solve", "two-mass", "--t-end", "1e6", "--no-progress"],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )
    assert done.returncode != 0 and "Traceback" not in done.stderr
    assert "servocon: error:" in done.stderr and "1e+09 steps" in done.stderr


@pytest.mark.parametrize(
    "options, error, words",
    [
        ({"t_end": math.inf}, OptionError, "t_end must be a finite number, got inf"),
        ({"t_end": math.nan}, OptionError, "t_end must be a finite number"),
        ({"t_end": 1e300}, ResourceLimitError, "1e+303 steps"),
        ({"t_end": -5.0}, OptionError, "t_end = -5 s must be after the start of the trajectory"),
        ({"dt": 5.0, "t_end": 1.0}, OptionError, "dt = 5 s is longer than the time span t_end - t0 = 1 s"),
        ({"dt": 1e-12, "t_end": 1e-9}, OptionError, "below 1e-08 of the problem's time scale (6 s"),
        ({"dt": -1e-3}, OptionError, "dt must be a positive number"),
        ({"dt": "0.01"}, OptionError, "dt must be a real number, got '0.01' (str)"),
        ({"dt": True}, OptionError, "dt must be a real number, got True (bool)"),
        ({"t_end": 10, "dt": 1e-6, "adaptive": True, "method": "radau"}, None, None),  # adaptive: no step count
    ],
)
def test_time_grid_options(two_mass, options, error, words):
    if error is None:
        assert validation.time_grid(two_mass, options["t_end"], options["dt"], fixed_steps=False)[:2] == (0.0, 10.0)
        return
    with pytest.raises(error) as caught:
        two_mass.solve(**options)
    assert words in str(caught.value)


def test_step_counts_beyond_the_double_range_are_refused_with_their_count(two_mass, tmp_path):
    """span / dt beyond the double range (inf), or an integer count too large to print as a float, was an
    OverflowError; it is the limit's ResourceLimitError, with the count, in the solve and before an export."""
    from servocon.routes.c_export import export_c

    for t_end, dt, count in ((133757.0, 1e-300, "1.34e+305 steps"), (1e300, 5e-324, "inf steps")):
        with pytest.raises(ResourceLimitError, match=count.replace("+", r"\+")):
            validation.time_grid(two_mass, t_end, dt)
    with pytest.raises(ResourceLimitError, match=r"1.34e\+305 steps"):
        two_mass.solve(t_end=133757.0, dt=1e-300)
    with pytest.raises(ResourceLimitError, match=r"1.34e\+305 steps"):
        export_c(two_mass, tmp_path / "out", t_end=133757.0, dt=1e-300)
    assert not (tmp_path / "out").exists()


def test_smallest_step_sits_above_where_newton_stagnates(two_mass, monkeypatch):
    """The bound is measured: 1.1 x MIN_DT_RELATIVE x tau still solves; without the bound, 1.7e-10 tau (dt = 1e-9 s
    for tau = 6 s) ends in a Newton failure at rounding, the misleading error the bound replaces."""
    tau = two_mass.trajectory.t_end - two_mass.trajectory.t_start
    dt = 1.1 * validation.MIN_DT_RELATIVE * tau
    result = two_mass.solve(dt=dt, t_end=200 * dt)
    assert np.all(np.isfinite(result.u))
    monkeypatch.setattr(validation, "MIN_DT_RELATIVE", 0.0)
    with pytest.raises(servocon.ConvergenceError, match="Newton did not converge"):
        two_mass.solve(dt=1e-9, t_end=200e-9)


def test_memory_estimate_refuses_what_does_not_fit(two_mass, monkeypatch):
    monkeypatch.setattr(validation, "available_memory", lambda: 10**8)  # 100 MB available
    with pytest.raises(ResourceLimitError) as caught:
        two_mass.solve(dt=1e-4)  # 100 001 steps x 1344 bytes = 134 MB > 80 MB
    message = str(caught.value)
    for words in ("100,000 steps", "134,400,000 bytes", "100,000,000 bytes) are available", "Use dt >= 0.000168 s"):
        assert words in message
    monkeypatch.setattr(validation, "available_memory", lambda: None)  # unknown: not checked
    assert validation.time_grid(two_mass, None, 1e-4)[2] == 100_000


def test_memory_estimate_is_near_the_measured_peak():
    """The estimate (bytes_per_step) against the peak of the numpy arrays (tracemalloc) of a real 50 000-step solve:
    measured 0.44 of the estimate on two-mass (0.34 on crane2d); the estimate also covers what tracemalloc does not
    see (CasADi's buffers, allocator overhead): the peak RSS growth measured 0.73-0.9 of it.  Above 1 the estimate
    would undercount the arrays alone and let a solve run out of memory; below 0.2 it would overstate by more
    than 5 and refuse solves that fit.  (The peak RSS is a high-water mark that an earlier, larger peak of the
    process can hide, so the suite measures the arrays.)"""
    measured = _run_python(
        """
        import json, tracemalloc, servocon
        from servocon.routes.options import bytes_per_step
        problem = servocon.load("two-mass")
        problem.solve(dt=1e-3, t_end=0.05)  # analysis, compiled functions, consistent start
        tracemalloc.start()
        problem.solve(dt=1e-4, t_end=5.0)
        peak = tracemalloc.get_traced_memory()[1]
        print(json.dumps({"peak": peak, "estimate": 50_000 * bytes_per_step(2, 1)}))
        """
    )
    assert 0.2 < measured["peak"] / measured["estimate"] < 1.0


# -- options of solve, analyze, export_c ------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "options, words",
    [
        ({"method": 5}, "Unknown method 5. Methods: euler"),
        ({"method": "rk4"}, "Unknown method 'rk4'. Methods: euler, bdf2"),
        ({"formulation": ["ode"]}, "Unknown formulation ['ode']. Formulations: ode, projection"),
        ({"newton": "abc"}, "newton must be a servocon.solvers.newton.NewtonOptions or None, got 'abc'"),
        ({"newton": NewtonOptions(max_iterations=0)}, "NewtonOptions.max_iterations must be a whole number from 1"),
        ({"newton": NewtonOptions(rtol=math.nan)}, "NewtonOptions.rtol must be a finite number"),
        ({"rtol": -1}, "rtol must be a positive number, got -1"),
        ({"rtol": 1e-20}, "rtol = 1e-20 must be from 2.2e-14"),
        ({"rtol": 2.0}, "rtol = 2 must be from"),
        ({"atol": "small"}, "atol must be a real number"),
        ({"adaptive": "yes"}, "adaptive must be True or False, got 'yes'"),
        ({"progress": 1}, "progress must be True, False or None, got 1"),
        ({"compiled": "fast"}, "compiled must be 'auto' (or None), True, False or 'jit', got 'fast'"),
        ({"partition": "x2"}, "partition must be a list of 1 coordinate names out of x1, x2, got 'x2'"),
        ({"partition": ["x3"]}, "partition must name 1 distinct coordinates out of x1, x2; got ['x3']"),
        ({"initial_state": 5}, "initial_state must be a pair (q0, v0) of 2 numbers each, got 5"),
        ({"initial_state": ([0, "a"], [0, 0])}, "initial_state q0 must be 2 real numbers"),
        ({"initial_state": ([0, 0.5], [0, math.inf])}, "initial_state v0 must be finite"),
        ({"step": 0.1}, "unexpected keyword argument 'step'. Valid arguments: problem, formulation, method, dt"),
    ],
)
def test_bad_solve_options(two_mass, options, words):
    with pytest.raises(OptionError) as caught:
        two_mass.solve(**options)
    assert words in str(caught.value)


def test_cvodes_tolerance_is_checked_before_casadi_sees_it():
    """rtol = -1 reached CVODES, which failed with CV_ILL_INPUT inside a CasADi RuntimeError."""
    with pytest.raises(OptionError, match="rtol must be a positive number, got -1"):
        servocon.load("arm").solve(formulation="ode", method="cvodes", rtol=-1, t_end=0.1)


def test_unknown_keywords_name_the_valid_ones(two_mass, tmp_path):
    with pytest.raises(OptionError, match="analyze\\(\\) got unknown option\\(s\\) foo. Valid options: max_level"):
        two_mass.analyze(foo=1)
    with pytest.raises(OptionError, match="max_level must be a whole number from 0 to 6, got 1000"):
        two_mass.analyze(max_level=1000)  # the index of DAE (11) is at most 2f + 1 = 5
    with pytest.raises(OptionError, match="export_c\\(\\): got an unexpected keyword argument 'step'"):
        export_c(two_mass, tmp_path, step=1e-3)
    assert isinstance(OptionError("x"), TypeError)  # code catching Python's TypeError keeps working


@pytest.mark.parametrize(
    "t_end, error, words",
    [(-5.0, OptionError, "t_end = -5 s must be after"), (1e30, ResourceLimitError, "1e+33 steps")],
)
def test_export_c_validates_like_solve_before_writing(two_mass, tmp_path, t_end, error, words):
    """--t-end -5 wrote N_STEPS -5000, 1e30 a constant gcc rejects."""
    target = tmp_path / "out"
    with pytest.raises(error, match=re.escape(words)):
        export_c(two_mass, target, t_end=t_end)
    assert not target.exists()


# -- parameters ---------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "model, structure, name, value, bound",
    [
        ("two-mass", {}, "m1", -1.0, "> 0"),
        ("two-mass", {}, "c", -10.0, "> 0"),
        ("two-mass", {}, "c", 0.0, "> 0"),
        ("two-mass", {}, "d", -0.1, ">= 0"),
        ("three-mass", {}, "m3", 0.0, "> 0"),
        ("chain", {"n": 3}, "m", -1.0, "> 0"),
        ("chain", {"n": 3}, "l0", -0.5, ">= 0"),
        ("crane2d", {}, "mL", -100.0, "> 0"),
        ("crane2d", {}, "rW", 0.0, "> 0"),
        ("crane2d", {}, "g", -9.81, ">= 0"),
        ("arm", {}, "l1", -1.0, "> 0"),
        ("arm", {}, "JC2", -0.1, ">= 0"),
        ("arm", {}, "kappa", 1.0, "in [0, 1)"),
        ("arm", {}, "kappa", -0.2, "in [0, 1)"),
        ("serial-arm", {"n": 2}, "l", -0.5, "> 0"),
        ("serial-arm", {"n": 2}, "c", -5.0, "> 0"),
    ],
)
def test_parameters_outside_their_bounds(model, structure, name, value, bound):
    with pytest.raises(ModelError) as caught:
        servocon.load(model, **structure, **{name: value})
    assert f"Parameter '{name}' of model '{model}' must be {bound}, got {name} = {value:g}" in str(caught.value)


def test_flexible_joint_declares_its_bounds():
    """Checked on the model's bounds, not by loading: its build takes ~1.5 s."""
    from servocon.models import flexible_joint

    assert flexible_joint.BOUNDS["k"] is POSITIVE and 0.0 in flexible_joint.BOUNDS["d"]
    assert set(flexible_joint.BOUNDS) == set(flexible_joint.PARAMETERS)


@pytest.mark.parametrize(
    "value, words",
    [
        ("one", "must be a number, got 'one'"),
        (math.nan, "must be a finite number, got nan"),
        (math.inf, "must be a finite number, got inf"),
        (True, "must be a number, got True"),
        (1 + 2j, "must be a number, got (1+2j)"),
        (1e300, "= 1e+300 is out of range: servocon accepts values up to 1e+100"),
    ],
)
def test_parameter_values_that_are_not_usable_numbers(two_mass, value, words):
    with pytest.raises(ModelError, match="Parameter 'm1' of model 'two-mass'") as caught:
        two_mass.with_parameters(m1=value)
    assert words in str(caught.value)
    with pytest.raises(ModelError) as again:
        servocon.load("two-mass", m1=value)
    assert words in str(again.value)


def test_nan_damping_is_named_instead_of_unreachable_outputs(two_mass):
    """c = nan was reported as "the inputs do not reach the outputs"."""
    with pytest.raises(ModelError, match="Parameter 'c' of model 'two-mass' must be a finite number, got nan"):
        two_mass.with_parameters(c=math.nan)


@pytest.mark.parametrize("m1", [1e20, 1e-300])
def test_badly_scaled_mass_matrix_is_called_out_of_range_not_singular(two_mass, m1):
    """m1 = 1e300 (now refused by the magnitude bound) and 1e20 were reported as "M is singular": M = diag(m1, 2)
    is regular, but its spread beyond 1/RANK_RTOL defeats the rank tests."""
    with pytest.raises(ModelError) as caught:
        two_mass.with_parameters(m1=m1)
    message = str(caught.value)
    assert "out of range" in message and "singular" not in message.split("regular")[0]
    assert f"m1 = {m1:g}" in message and "x1" in message


def test_a_truly_singular_but_badly_scaled_mass_matrix_is_still_called_singular():
    """M = [[1e10, 1e5], [1e5, 1]] has a zero determinant: after equilibration it is still singular."""
    (x1, x2), (v1, v2) = make_symbols(["x1", "x2"])
    F, a = sp.symbols("F a", real=True)
    model = MechanicalModel.from_lagrangian(
        [x1, x2], [v1, v2], [F], (a * v1 + v2) ** 2 / 2, (x2 - x1) ** 2 / 2, input_forces=[F, 0], parameters={"a": 1e5}
    )
    with pytest.raises(ModelError, match="mass matrix M is singular"):
        servocon.ServoConstraintProblem(model, [x2], servocon.RestToRest([0], [1], 1.0))


def test_user_models_declare_bounds_and_default_to_finite():
    (x1, x2), (v1, v2) = make_symbols(["x1", "x2"])
    F, m1, c = sp.symbols("F m1 c", real=True)

    def model(parameters, bounds=None):
        return MechanicalModel.from_lagrangian(
            [x1, x2], [v1, v2], [F], (m1 * v1**2 + v2**2) / 2, c * (x2 - x1) ** 2 / 2, input_forces=[F, 0],
            parameters=parameters, parameter_bounds=bounds,
        )  # fmt: skip

    bounded = model({"m1": 1.0, "c": 10.0}, {"m1": POSITIVE, "c": (0.0, math.inf, False)})
    assert bounded.parameter_bounds["c"] == Bound(0.0, math.inf, False, False)
    with pytest.raises(ModelError, match="Parameter 'c' of model 'model' must be > 0, got c = -1"):
        bounded.parameter_values({"c": -1.0})
    with pytest.raises(ModelError, match="Parameter 'm1' of model 'model' must be > 0, got m1 = 0"):
        model({"m1": 0.0, "c": 10.0}, {"m1": POSITIVE})  # the defaults are checked too
    with pytest.raises(ModelError, match="parameter_bounds names k, which are not parameters"):
        model({"m1": 1.0, "c": 10.0}, {"k": POSITIVE})
    with pytest.raises(ModelError, match="bound of parameter 'c' is empty"):
        model({"m1": 1.0, "c": 10.0}, {"c": (1.0, 0.0)})
    free = model({"m1": 1.0, "c": 10.0})
    assert free.parameter_values({"c": -3.0})["c"] == -3.0  # no bound declared: any finite number
    with pytest.raises(ModelError, match="must be a finite number, got nan"):
        model({"m1": math.nan, "c": 10.0})


# -- structure -----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "model, structure, words",
    [
        ("chain", {"n": 1e30}, "'n' selects the model's structure and must be a whole number from 2 to 20, got 1e+30"),
        ("chain", {"n": 1000}, "whole number from 2 to 20, got 1000"),
        ("chain", {"n": 21}, "from 2 to 20"),
        ("chain", {"n": "4"}, "got '4'"),
        ("flexible-joint", {"n": 5}, "whole number from 0 to 4, got 5"),
        ("serial-arm", {"n": 1e30}, "whole number from 0 to 1000000, got 1e+30"),
        ("flexible-joint", {"endpoint": math.nan}, "got nan"),
    ],
)
def test_structural_parameters_are_bounded(model, structure, words):
    """chain n = 1000 hung, n = 1e30 ended in an OverflowError: both are refused before any building."""
    with pytest.raises(ModelError) as caught:
        servocon.load(model, **structure)
    assert words in str(caught.value)


# -- configurations and singular mass matrices -------------------------------------------------------------------------
@pytest.mark.parametrize(
    "q, words",
    [
        (["a", "b"], "must be real numbers, got ['a', 'b']"),
        ([1 + 2j, 0], "entries of type complex128"),
        (None, "must be real numbers, got None"),
        ([[1], [1, 2]], "inhomogeneous"),
        ([0.0, math.nan], "must be finite"),
        ([0.0], "has 2 values"),
    ],
)
def test_configurations_must_be_real_vectors(two_mass, q, words):
    for method in (two_mass.decoupling_matrix, two_mass.mass_matrix, two_mass.input_matrix, two_mass.output):
        with pytest.raises(ModelError) as caught:
            method(q)
        assert words in str(caught.value)


def test_crane_rope_reaching_zero_length_names_time_and_configuration():
    """RestToRest([0, 4], [5, 0]) lowers the load onto the trolley: the rope length l reaches 0, where the rope
    angle has no inertia.  This was a ConvergenceError advising a smaller dt.  The crane declares the load
    depth as a condition, so it is refused before solving; a model without that declaration meets the
    singular mass matrix and names it."""
    crane = servocon.load("crane2d")
    trajectory = servocon.RestToRest([0.0, 4.0], [5.0, 0.0], duration=3.0)
    with pytest.raises(PhysicalValidityError, match="first at t = 3 s"):
        crane.with_trajectory(trajectory, default_t_end=3.2).solve(formulation="coordinates")
    undeclared = servocon.ServoConstraintProblem(
        crane.model.with_conditions(), crane.output_function, trajectory, output_names=["x", "z"], default_t_end=3.2
    )
    with pytest.raises(ModelError) as caught:
        undeclared.solve(formulation="coordinates")
    message = str(caught.value)
    assert "mass matrix M of 'crane2d' is singular at t = 3" in message
    assert "the direction of theta carries no inertia" in message and "q = [5.0, 0.0, " in message


def test_crane_starting_at_zero_rope_length_is_a_model_error():
    """From z = 0 the consistent start solved with a singular M: numpy's LinAlgError('Singular matrix')."""
    crane = servocon.load("crane2d")
    trajectory = servocon.RestToRest([0.0, 0.0], [5.0, 4.0], duration=3.0)
    with pytest.raises(PhysicalValidityError, match="first at t = 0 s"):  # the crane declares z > 0
        crane.with_trajectory(trajectory).solve()
    undeclared = servocon.ServoConstraintProblem(
        crane.model.with_conditions(), crane.output_function, trajectory, output_names=["x", "z"]
    )
    with pytest.raises(ModelError, match=r"singular at q = \[0.0, 0.0, 0.0\]: the direction of theta"):
        undeclared.solve()
    with pytest.raises(ModelError, match="mass matrix M of 'crane2d' is singular"):
        crane.decoupling_matrix([0.0, 0.0, 0.0])


def test_other_problem_methods_check_their_numbers(two_mass):
    with pytest.raises(ModelError, match="The outputs y of 'two-mass' must be 1 real numbers"):
        two_mass.configuration_for_output(["a"])
    with pytest.raises(OptionError, match="t0 must be a real number"):
        two_mass.consistent_start("a", 3)
    with pytest.raises(OptionError, match="index must be a whole number"):
        two_mass.consistent_start(0.0, -1)
    with pytest.raises(servocon.TrajectoryError, match="default_t_end must be a real number"):
        two_mass.with_trajectory(two_mass.trajectory, default_t_end="x")
    with pytest.raises(servocon.TrajectoryError, match="default_t_end = -1 s must be after"):
        two_mass.with_trajectory(two_mass.trajectory, default_t_end=-1)


def test_every_new_error_is_a_servocon_error():
    for error in (OptionError, ResourceLimitError, ModelError):
        assert issubclass(error, ServoconError)


def test_a_singular_row_of_a_batch_is_named_with_its_time(two_mass):
    """The batched solve of the result's accelerations (and the forward simulation's) names the first singular row."""
    from servocon.model.mass import solve_mass_matrix

    M = np.stack([np.eye(2), np.diag([1.0, 0.0]), np.eye(2)])
    Q = np.array([[0.0, 0.5], [1.0, 1.5], [2.0, 2.5]])
    with pytest.raises(ModelError, match=r"singular at t = 0.2 s, q = \[1.0, 1.5\]: the direction of x2 carries"):
        solve_mass_matrix(two_mass, M, np.ones((3, 2, 1)), Q, np.array([0.1, 0.2, 0.3]))
    assert np.allclose(solve_mass_matrix(two_mass, 2 * M[[0, 2]], np.ones((2, 2, 1)), Q[[0, 2]]), 0.5)


@pytest.mark.parametrize(
    "options, words",
    [
        ({"inputs": 5}, "inputs must be a servocon Result or a function u(t), got 5"),
        ({"method": "rk4"}, "Unknown method 'rk4'. Methods: RK45, RK23, DOP853"),
        ({"rtol": 0.0}, "rtol must be a positive number"),
        ({"t_span": (1.0, 0.0)}, "t_span = (1.0, 0.0) must end after it starts"),
        ({"t_span": "ab"}, "t_span must be a pair (t0, t1)"),
        ({"t_span": (0.0, math.inf)}, "t_span[1] must be a finite number"),
        ({"initial_state": ([0.0], [0.0])}, "initial_state q0 has 2 values; got 1"),
        ({"t_eval": ["a"]}, "t_eval must be real numbers"),
        ({"max_step": 0.1}, "unexpected keyword argument 'max_step'"),
    ],
)
def test_bad_simulation_options(two_mass, options, words):
    from servocon.verification.simulate import simulate

    call = {"inputs": lambda t: np.zeros(1), "t_span": (0.0, 1.0), "initial_state": ([0.0, 0.5], [0.0, 0.0])}
    with pytest.raises(OptionError) as caught:
        simulate(two_mass, **{**call, **options})
    assert words in str(caught.value)


@pytest.mark.parametrize(
    "arguments, words",
    [
        (["solve", "two-mass", "--set", "m1=-1"], "Parameter 'm1' of model 'two-mass' must be > 0, got m1 = -1"),
        (["solve", "two-mass", "--set", "c=nan"], "Parameter 'c' of model 'two-mass' must be a finite number"),
        (["solve", "chain", "--set", "n=1e30"], "whole number from 2 to 20"),
        (["solve", "two-mass", "--dt", "5", "--t-end", "1"], "dt = 5 s is longer than the time span"),
        (["export-c", "two-mass", "-o", "unused", "--t-end", "-5"], "t_end = -5 s must be after"),
    ],
)
def test_the_cli_reports_refusals_from_the_library(arguments, words, tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from servocon.cli.app import app

    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(app, [*arguments, "--no-progress"] if arguments[0] == "solve" else arguments)
    assert result.exit_code != 0 and words in result.output
    assert isinstance(result.exception, SystemExit)  # the CLI's own exit, not an exception escaping it
    assert not (tmp_path / "unused").exists()


def test_output_names_that_take_a_column_of_the_result_table_are_refused():
    crane = servocon.load("crane2d")
    trajectory = servocon.RestToRest([0, 0], [1, 1], 1.0)
    for names, taken in ((["xT", "z"], "xT"), (["x", "x"], "x"), (["x", "tau_dot"], None)):
        if taken is None:  # a name like a velocity of no coordinate is free
            servocon.ServoConstraintProblem(crane.model, crane.output_function, trajectory, output_names=names)
            continue
        with pytest.raises(ModelError, match=f"Output names {taken} are taken"):
            servocon.ServoConstraintProblem(crane.model, crane.output_function, trajectory, output_names=names)
