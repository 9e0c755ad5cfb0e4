"""The plant of a model with passive constraints (servocon.verification.constrained): driven by its actuators
only, it computes the reactions itself.  Checked against the same systems in minimal coordinates: a pendulum
written in Cartesian coordinates with a rod constraint against its angle equation integrated by scipy here, and
the crane in Cartesian coordinates against crane2d (same inputs, same motion, the rope force against crane2d's
tension); the drift of c(q) over 20 s; the verification's simulation check on right and wrong inputs; ``track``
on the Cartesian crane against ``track`` on crane2d."""

import importlib.util
import warnings
from pathlib import Path

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicSpline

import servocon
from servocon import MechanicalModel, RestToRest, ServoConstraintProblem
from servocon.exceptions import OptionError
from servocon.tracking import Plant, Step
from servocon.verification import constrained
from servocon.verification.checks import verify
from servocon.verification.plant import integrate, plant_rhs
from servocon.verification.simulate import simulate

warnings.filterwarnings("ignore", category=servocon.ServoconWarning)

ROOT = Path(__file__).resolve().parents[1]
PENDULUM = {"m": 2.0, "g": 9.81, "L": 0.7}
PHI0 = 0.4  # the pendulum's initial angle [rad]


def force(t):
    """The horizontal force on the pendulum's bob [N]: smooth, of the size of its weight's swing component."""
    return 3.0 * np.sin(2.0 * np.asarray(t))


@pytest.fixture(scope="module")
def pendulum():
    """A pendulum (mass m on a rod of length L, pivot at the origin, z downward) in the Cartesian coordinates
    of its bob, with the rod as the constraint; a horizontal force F on the bob.  Its reaction is the rod
    tension [N] (the constraint has unit gradient)."""
    (x, z), (vx, vz) = servocon.make_symbols(["x", "z"])
    m, g, L = sp.symbols("m g L", real=True)
    F = sp.Symbol("F", real=True)
    model = MechanicalModel.from_lagrangian(
        [x, z], [vx, vz], [F], m * (vx**2 + vz**2) / 2, -m * g * z, 0, [F, 0], parameters=PENDULUM,
        nominal_configuration=[0.3, 0.6], constraints={"rod": sp.sqrt(x**2 + z**2) - L}, name="cartesian-pendulum",
    )  # fmt: skip
    return ServoConstraintProblem(model, [x], RestToRest([0.0], [0.1], duration=1.0))


def minimal_pendulum(times, rtol=1e-12):
    """The same pendulum in its angle phi (x = L sin phi, z = L cos phi): m L^2 phi'' = -m g L sin phi +
    F L cos phi, by scipy at a tolerance far below the plant's; and the rod tension from the radial equation,
    T = m g cos phi + m L phi'^2 + F sin phi."""
    m, g, L = PENDULUM["m"], PENDULUM["g"], PENDULUM["L"]

    def rhs(t, s):
        return [s[1], (-m * g * L * np.sin(s[0]) + force(t) * L * np.cos(s[0])) / (m * L**2)]

    sol = solve_ivp(rhs, (times[0], times[-1]), [PHI0, 0.0], method="DOP853", rtol=rtol, atol=1e-14, t_eval=times)
    phi, w = sol.y
    tension = m * g * np.cos(phi) + m * L * w**2 + force(times) * np.sin(phi)
    return L * np.sin(phi), L * np.cos(phi), tension


def pendulum_start():
    L = PENDULUM["L"]
    return np.array([L * np.sin(PHI0), L * np.cos(PHI0), 0.0, 0.0])


def test_the_cartesian_pendulum_moves_as_its_angle_equation_and_its_reaction_is_the_rod_tension(pendulum):
    times = np.linspace(0.0, 20.0, 2001)
    sol = integrate(pendulum, lambda t, x: force([t]), (0.0, 20.0), pendulum_start(), times, "DOP853", 1e-10, 1e-12)
    assert sol.success
    x, z, tension = minimal_pendulum(times)
    # DOP853 at rtol 1e-10 over 12 swings (period 1.7 s) of a bob 0.7 m from the pivot: a global error of a few
    # rtol per swing; measured 6.7e-10 m.
    assert np.max(np.abs(sol.y[0] - x)) < 1e-8
    assert np.max(np.abs(sol.y[1] - z)) < 1e-8
    # The tension (up to 25 N) from the same states: their error times its sensitivity m L w^2 / phi ~ 1e2 N;
    # measured 1.5e-8 N.
    assert np.max(np.abs(sol.reactions[:, 0] - tension)) < 1e-6 * np.max(np.abs(tension))


def test_the_constraint_drift_over_20_s_stays_at_the_integrators_tolerance_and_grows_without_projection(
    pendulum, monkeypatch
):
    rtol, atol, times = 1e-10, 1e-12, np.linspace(0.0, 20.0, 4001)
    L = PENDULUM["L"]

    def drift():
        sol = integrate(pendulum, lambda t, x: force([t]), (0.0, 20.0), pendulum_start(), times, "DOP853", rtol, atol)
        c = np.hypot(sol.y[0], sol.y[1]) - L
        velocity = (sol.y[0] * sol.y[2] + sol.y[1] * sol.y[3]) / np.hypot(sol.y[0], sol.y[1])  # C v
        return np.max(np.abs(c)), np.max(np.abs(velocity)), sol.projections

    c, velocity, projections = drift()
    # The projection holds |c| and |C v| within DRIFT_FACTOR times the integrator's allowance for them,
    # |C| (atol + rtol |q|) <= 1e-12 + 0.7e-10 (|C| = 1: a unit gradient along the rod), whatever the duration.
    allowance = constrained.DRIFT_FACTOR * (atol + rtol * L)
    assert c <= allowance and projections >= 1
    velocity_allowance = constrained.DRIFT_FACTOR * (atol + rtol * np.sqrt(2 * PENDULUM["g"] * L))  # |v| <= 2.6 m/s
    assert velocity <= velocity_allowance
    # Without the projection (its threshold never reached) the same integration drifts further: reported beside.
    monkeypatch.setattr(constrained, "DRIFT_FACTOR", np.inf)
    free_c, free_velocity, free_projections = drift()
    assert free_projections == 0
    assert free_c > c
    print(f"|c| over 20 s: projected {c:.2e} m, unprojected {free_c:.2e} m; |C v| {velocity:.2e} / {free_velocity:.2e}")


def test_the_sampled_plant_holds_the_input_over_each_sample_as_the_angle_equation_does(pendulum):
    h, steps = 0.01, 300
    bound = Plant(rtol=1e-10, atol=1e-12).bind(pendulum, pendulum_start(), 0.0, h * steps)
    m, g, L = PENDULUM["m"], PENDULUM["g"], PENDULUM["L"]
    x, phi = bound.x0, np.array([PHI0, 0.0])
    worst = 0.0
    for k in range(steps):
        held = float(force(k * h + 0.5 * h))  # as the plant holds it: the value mid-interval
        x = bound.sample_step(x, np.array([held, 0.0]), k * h, h)

        def rhs(t, s, held=held):
            return [s[1], (-m * g * np.sin(s[0]) + held * np.cos(s[0])) / (m * L)]

        phi = solve_ivp(rhs, (0.0, h), phi, method="DOP853", rtol=1e-12, atol=1e-14).y[:, -1]
        worst = max(worst, abs(x[0] - L * np.sin(phi[0])), abs(x[1] - L * np.cos(phi[0])))
        assert abs(np.hypot(x[0], x[1]) - L) < 1e-14  # projected after each sample: c(q) = 0 to rounding
    # CVODES (BDF) at rtol 1e-10 over 300 samples, each restarted: measured 5.1e-9 m.
    assert worst < 1e-7


def test_a_disturbance_on_a_reaction_is_refused_and_an_offset_start_is_projected_onto_the_constraint(pendulum):
    with pytest.raises(OptionError, match="reaction of a passive constraint"):
        Plant(disturbances=(Step(1.0, input="rod"),)).check_for(pendulum)
    bound = Plant(offset={"x": 0.05}).bind(pendulum, pendulum_start(), 0.0, 1.0)
    q = bound.x0[:2]
    assert abs(np.hypot(*q) - PENDULUM["L"]) < 1e-12 and bound.x0[0] != pendulum_start()[0]


# -- the crane in Cartesian coordinates against crane2d --------------------------------------------------------


@pytest.fixture(scope="module")
def cranes():
    spec = importlib.util.spec_from_file_location("cartesian_crane", ROOT / "examples" / "loops" / "cartesian_crane.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    cartesian, minimal = module.build_problem(), servocon.load("crane2d")
    return cartesian, minimal, cartesian.solve(formulation="flat"), minimal.solve(formulation="flat")


def crane_tension(problem, X, U):
    """crane2d's rope tension T = mL (g cos theta - xT'' sin theta - l'' + l theta'^2) (its rope condition),
    the accelerations from crane2d's own (unconstrained) plant at the states X under the inputs U."""
    p = problem.parameter_vector
    rhs = plant_rhs(problem.compiled).map(X.shape[0])
    A = np.array(rhs(X.T, U.T, np.repeat(p[:, None], X.shape[0], axis=1))).T[:, 3:]
    mL, g = problem.parameters["mL"], problem.parameters["g"]
    l, theta, w = X[:, 1], X[:, 2], X[:, 5]
    return mL * (g * np.cos(theta) - A[:, 0] * np.sin(theta) - A[:, 1] + l * w**2)


def test_the_cartesian_crane_driven_by_crane2ds_inputs_moves_as_crane2d_with_its_rope_tension(cranes):
    cartesian, minimal, _, reference = cranes
    spline = CubicSpline(reference.t, reference.u, axis=0)
    q0, v0 = reference.q[0], reference.v[0]
    xT, l, th = q0
    start = ([xT, l, xT + l * np.sin(th), l * np.cos(th)], [*v0[:2], 0.0, 0.0])  # at rest: theta' = 0
    assert np.all(v0 == 0.0)
    moved = simulate(cartesian, lambda t: spline(t), t_span=(reference.t[0], reference.t[-1]), initial_state=start,
                     t_eval=reference.t)  # fmt: skip
    expected = simulate(minimal, lambda t: spline(t), t_span=(reference.t[0], reference.t[-1]),
                        initial_state=(q0, v0), t_eval=reference.t)  # fmt: skip
    # Both at simulate's rtol 1e-10 over 4.5 s on motions of 5 m: measured 8.9e-11 m.
    assert np.max(np.abs(moved.y[:, :2] - expected.y)) < 1e-8
    assert np.max(np.abs(moved.q[:, 0] - expected.q[:, 0])) < 1e-8  # the trolley too
    tension = crane_tension(minimal, np.hstack([expected.q, expected.v]), expected.u)
    # The rope force (about 1.3 kN) from states equal to 1e-10: measured 4.8e-8 N.
    assert np.max(np.abs(moved.reactions[:, 0] - tension)) < 1e-9 * 1e3 * np.max(np.abs(tension))


def test_the_simulation_check_passes_the_cartesian_cranes_inputs_and_fails_wrong_ones(cranes):
    cartesian, minimal, result, reference = cranes
    assert result.verification.ok
    check = verify(cartesian, result)
    assert check.ok and check.simulation_error is not None
    # The same RK4 check on crane2d's inputs: the same physical motion, so errors of the same size (RK4 error of
    # the same motion, here at rounding of the 1 ms grid's interpolated inputs).
    assert check.simulation_error <= 10 * max(reference.verification.simulation_error, 1e-9)
    wrong = result.u.copy()  # the actuators' inputs (the reactions are result.reactions)
    wrong[:, 0] *= 1.01  # 1 % more trolley force: the load swings off the prescribed path
    spoiled = verify(cartesian, _with_inputs(result, wrong), simulate=True)
    assert not spoiled.ok and spoiled.simulation_error > spoiled.tolerance["simulation"]


def _with_inputs(result, U):
    import dataclasses

    return dataclasses.replace(result, u=U)


def test_track_on_the_cartesian_crane_equals_track_on_crane2d(cranes):
    cartesian, minimal, result, reference = cranes
    heavier = {"parameters": {"mL": 110.0}}  # a plant 10 % heavier than the model: the tracking errors are metres
    a = servocon.track(cartesian, controller="feedforward", plant=heavier, feedforward=result, progress=False)
    b = servocon.track(minimal, controller="feedforward", plant=heavier, feedforward=reference, progress=False)
    # Both plants at Plant's rtol 1e-9 on errors of up to 9.5 m over 4.5 s; measured 2.6e-9 m.
    assert np.max(np.abs(b.error)) > 1.0
    assert np.max(np.abs(a.error[:, :2] - b.error)) < 1e-7
    assert np.max(np.abs(a.error[:, 2])) < 1e-7  # c(q) = 0 along the plant's motion
    # The reported rope force is the heavier plant's own, crane2d's tension on its states (the inputs the same):
    # states equal to the plants' rtol 1e-9, measured 1.4e-6 N of 1.36 kN.
    tension = crane_tension(minimal.with_parameters(mL=110.0), np.hstack([b.q, b.v]), b.u)
    assert np.max(np.abs(a.reactions[:, 0] - tension)) < 1e-6 * np.max(np.abs(tension))


def test_an_offset_start_where_the_constraint_cannot_hold_is_refused(pendulum):
    start = pendulum_start()
    # The bob moved onto the pivot, where the rod's gradient (x, z) / |(x, z)| is not defined.
    with pytest.raises(servocon.ConvergenceError, match="cannot be brought onto its constraints"):
        Plant(offset={"x": -start[0], "z": -start[1]}).bind(pendulum, start, 0.0, 1.0)


def test_state_feedback_on_the_cartesian_crane_places_the_requested_poles_for_crane2d(cranes):
    """The gain of the constrained plant (Cartesian coordinates, poles placed on the tangent space of the rope
    constraint), mapped to crane2d's state through the kinematics written here, gives crane2d's own linearisation
    the requested closed-loop poles: the same physical loop in the other coordinate set."""
    from servocon.tracking.design import design
    from servocon.tracking.state_feedback import StateFeedback, _linearisation

    cartesian, minimal, result, reference = cranes
    analysis = cartesian.analyze()
    assert analysis.f == 3
    dynamics = design("state-feedback", analysis, cartesian.trajectory, None, 4.0, 0.01, False)
    law = StateFeedback(cartesian, result, dynamics)
    # At the start's rest (a gain time): there the frozen-time linearisations of one system in two coordinate sets
    # are similar (away from a rest they differ by the derivative of the coordinate map along the motion).
    t = 0.0
    K = law.gain(t)[:2]  # the actuators' rows (the reactions' rows are zero: the plant computes them)
    k = int(np.argmin(np.abs(reference.t - t)))
    assert abs(reference.t[k] - t) < 1e-12
    xT, l, th, vT, vl, w = sp.symbols("xT l theta vT vl w")
    cartesian_state = sp.Matrix([xT, l, xT + l * sp.sin(th), l * sp.cos(th)])
    velocity = cartesian_state.jacobian([xT, l, th]) * sp.Matrix([vT, vl, w])
    mapping = sp.Matrix([*cartesian_state, *velocity]).jacobian([xT, l, th, vT, vl, w])
    point = dict(zip([xT, l, th, vT, vl, w], [*reference.q[k], *reference.v[k]], strict=True))
    J = np.array(mapping.subs(point), dtype=float)
    x2d = np.concatenate([reference.q[k], reference.v[k]])
    A, B, _ = (a.copy() for a in _linearisation(minimal)(x2d, reference.u[k], minimal.parameter_vector))
    closed = np.sort_complex(np.linalg.eigvals(A - B @ K @ J))
    requested = np.sort_complex(np.asarray(dynamics.poles, dtype=complex))
    # Six poles of radius 4 1/s placed on a 6x6 system at the same rest (the flat solutions' inputs agree to
    # 1e-12): the eigenvalues of a non-normal matrix move by up to the condition of its eigenvectors times the
    # perturbation; 1e-6 of the radius leaves a factor 1e6 for that condition.
    assert np.max(np.abs(closed - requested)) < 1e-6 * 4.0


@pytest.mark.slow  # the output jet of each crane is compiled to machine code first: ~35 s on a loaded machine
def test_flat_feedback_on_the_cartesian_crane_tracks_as_on_crane2d(cranes):
    cartesian, minimal, result, reference = cranes
    heavier = {"parameters": {"mL": 110.0}}
    options = {"controller": "flat-feedback", "plant": heavier, "rate": 100.0, "progress": False}
    a = servocon.track(cartesian, feedforward=result, **options)
    b = servocon.track(minimal, feedforward=reference, **options)
    assert a.controller == b.controller == "flat-feedback" and a.reaction_names == ["rope"]
    # Law (33) of order 4 on the same flat outputs with the same poles: equal in exact arithmetic.  The laws'
    # discrete dynamic extension is first order in the sample interval in each coordinate set (measured: the runs
    # differ by 3.6e-7 of the error at 1 kHz, 8e-6 at 100 Hz, whatever the plant's rtol, 1e-9 or 1e-11).
    size = np.max(np.abs(b.error))
    assert size > 0.1  # the 10 % heavier load: errors of decimetres, which the feedback corrects
    assert np.max(np.abs(a.error[:, :2] - b.error)) < 1e-4 * size
    assert np.max(np.abs(a.u - b.u)) < 1e-4 * np.max(np.abs(b.u))
    assert a.metrics["peak_rope"] > 1000.0  # the rope holds 110 kg and more while it accelerates
