"""Any index at machine accuracy: the flat parametrisation (21) and the reduced derivative array."""

import time

import numpy as np
import pytest
import sympy as sp
from typer.testing import CliRunner

import servocon
from servocon import RestToRest, TrajectoryError
from servocon.cli.app import app
from servocon.verification.simulate import simulate


def relative_error(computed, exact):
    return float(np.max(np.abs(np.asarray(computed) - exact)) / np.max(np.abs(exact)))


def test_two_mass_flat_matches_eq_32():
    problem = servocon.load("two-mass")
    r = problem.solve(formulation="flat")
    s = problem.trajectory.derivatives(r.t, 4)[:, :, 0]
    m1, m2, c, l0 = (problem.parameters[k] for k in ("m1", "m2", "c", "l0"))
    exact = {
        "x1": (r.q[:, 0], m2 / c * s[2] + s[0] - l0),
        "x2": (r.q[:, 1], s[0]),
        "v1": (r.v[:, 0], m2 / c * s[3] + s[1]),
        "v2": (r.v[:, 1], s[1]),
        "F": (r.u[:, 0], m1 * m2 / c * s[4] + (m1 + m2) * s[2]),
    }
    for name, (computed, reference) in exact.items():
        # Pointwise Newton to rounding (the paper's scheme (20): ~1e-3).
        assert relative_error(computed, reference) < 1e-9, name
    assert r.provenance["formulation"] == "flat" and r.provenance["array_level"] == 4


def crane_flat_solution(problem, t):
    """The crane's flat parametrisation derived here from the physics of the load, trolley and winch.

    Load: mL x'' = -T sin(theta), mL z'' = mL g - T cos(theta) (z downward), so
    theta = atan2(-x'', g - z''), T = mL sqrt(x''^2 + (g - z'')^2); l = z / cos(theta),
    xT = x - l sin(theta).  Trolley: mT xT'' = F - ds xT' + T sin(theta).  Winch (Mw
    hoisting): (JW / rW^2) l'' = T - dl l' - Mw / rW.
    """
    p = problem.parameters
    X = sp.symbols("x0:5")
    Z = sp.symbols("z0:5")
    g, mL, mT, JW, rW, ds, dl = (p[k] for k in ("g", "mL", "mT", "JW", "rW", "ds", "dl"))

    def D(e):  # total time derivative on the jet (x, x', ..., z, z', ...)
        return sum(sp.diff(e, a) * b for a, b in zip(X[:-1], X[1:], strict=True)) + sum(
            sp.diff(e, a) * b for a, b in zip(Z[:-1], Z[1:], strict=True)
        )

    theta = sp.atan2(-X[2], g - Z[2])
    tension = mL * sp.sqrt(X[2] ** 2 + (g - Z[2]) ** 2)
    length = Z[0] / sp.cos(theta)
    trolley = X[0] - length * sp.sin(theta)
    F = mT * D(D(trolley)) + ds * D(trolley) - tension * sp.sin(theta)
    Mw = rW * (tension - dl * D(length) - JW / rW**2 * D(D(length)))
    columns = [trolley, length, theta, D(trolley), D(length), D(theta), F, Mw]
    fn = sp.lambdify([X, Z], columns, "numpy")
    d = problem.trajectory.derivatives(t, 4)
    values = fn([d[j, :, 0] for j in range(5)], [d[j, :, 1] for j in range(5)])
    return np.column_stack([np.broadcast_to(v, t.shape) for v in values])


@pytest.mark.parametrize("damping", [0.0, 50.0])
def test_crane_flat_matches_closed_form(damping):
    problem = servocon.load("crane2d", ds=damping, dl=damping)
    r = problem.solve(formulation="flat")
    reference = crane_flat_solution(problem, r.t)
    computed = np.column_stack([r.q, r.v, r.u])
    for j, name in enumerate(["xT", "l", "theta", "xT_dot", "l_dot", "theta_dot", "F", "Mw"]):
        # Rounding of the Newton solves (the paper's scheme (19): ~2e-3 in F).
        assert relative_error(computed[:, j], reference[:, j]) < 1e-9, name


def chain_closed_form(problem, t):
    """Positions, velocities and force of an undamped chain, by the chain's recursion.

    From the last mass backwards, x_{i-1} = x_i - l0 + (m_i x_i'' + c_i (x_i - x_{i+1} + l0)) / c_{i-1},
    starting at x_n = s; F = m_1 x_1'' - c_1 (x_2 - x_1 - l0).  Each x_i is kept as the coefficients
    of s, s'', s'''', ... so the result is exact up to the evaluation of the trajectory's derivatives.
    """
    n = problem.n_coordinates
    p = problem.parameters
    mass = [p.get(f"m{i + 1}", p.get("m")) for i in range(n)]
    spring = [p.get(f"c{i + 1}", p.get("c")) for i in range(n - 1)]
    l0 = p["l0"]
    order = 2 * n
    S = problem.trajectory.derivatives(t, order + 1)[:, :, 0]
    A = np.zeros((n, order + 2))
    b = np.zeros(n)
    A[n - 1, 0] = 1.0

    def dd(row):
        return np.concatenate([[0.0, 0.0], row[:-2]])

    for i in range(n - 1, 0, -1):  # mass i (0-based) determines x_{i-1}
        inner = A[i] - A[i + 1] if i + 1 < n else 0.0
        inner_b = b[i] - b[i + 1] + l0 if i + 1 < n else 0.0
        right = spring[i] if i + 1 < n else 0.0
        A[i - 1] = A[i] + (mass[i] * dd(A[i]) + right * inner) / spring[i - 1]
        b[i - 1] = b[i] - l0 + right * inner_b / spring[i - 1]
    Fa = mass[0] * dd(A[0]) - spring[0] * (A[1] - A[0])
    Fb = -spring[0] * (b[1] - b[0] - l0)
    X = A[:, : order + 1] @ S[: order + 1] + b[:, None]
    V = A[:, : order + 1] @ S[1 : order + 2]
    F = Fa[: order + 1] @ S[: order + 1] + Fb
    return X.T, V.T, F


@pytest.mark.parametrize("n", [2, 3, 4, 5, 6, 7, 8, 9, 10])
def test_chain_flat_matches_the_recursion(n, record_property):
    problem = servocon.load("chain", n=n)
    start = time.perf_counter()
    r = problem.solve(t_end=6.0, dt=0.02)  # auto: flat
    elapsed = time.perf_counter() - start
    assert r.provenance["formulation"] == "flat" and r.provenance["array_level"] == 2 * n
    X, V, F = chain_closed_form(problem, r.t)
    # Measured <= 4e-14 up to n = 10 (arrays of level 20, 441 equations).
    assert relative_error(r.q, X) < 1e-8
    assert relative_error(r.v, V) < 1e-8
    assert relative_error(r.u[:, 0], F) < 1e-8
    record_property("seconds_per_point", elapsed / len(r.t))


def test_three_mass_flat_matches_the_recursion():
    problem = servocon.load("three-mass")
    r = problem.solve()
    assert r.provenance["formulation"] == "flat"
    X, V, F = chain_closed_form(problem, r.t)
    assert relative_error(r.q, X) < 1e-8 and relative_error(r.v, V) < 1e-8
    assert relative_error(r.u[:, 0], F) < 1e-8
    # Flat: the rest is reached exactly at t = tau.
    end = np.argmin(np.abs(r.t - 6.0))
    assert np.allclose(r.q[end], [2.5, 3.0, 3.5], atol=1e-12) and abs(r.u[end, 0]) < 1e-9


def test_trajectory_not_smooth_enough_is_refused():
    """Eq. (26) (smoothness 4) for the three-mass chain (r = 6) would make F jump."""
    problem = servocon.load("three-mass").with_trajectory(RestToRest([1.0], [3.5], 6.0, smoothness=4))
    for formulation in ("flat", "projection", "auto"):
        with pytest.raises(TrajectoryError, match=r"flat of order r = 6.*at least 6 continuous derivatives"):
            problem.solve(formulation=formulation)


def test_automatic_smoothness_and_formulation():
    base = servocon.load("chain", n=5)
    problem = base.with_trajectory(RestToRest([2.0], [4.5], 6.0))  # smoothness "auto"
    assert problem.analyze().flatness_order == 10
    solution = problem.solve(dt=0.05)
    assert solution.provenance["formulation"] == "flat"
    # The pointwise flat solve needs y~ in C^r, r = 10: the solve's trajectory; the problem's own is unchanged.
    assert solution.provenance["smoothness"]["value"] == 10 and problem.trajectory.auto_smoothness
    assert (
        servocon.load("arm").with_parameters().solve(formulation="auto", t_end=1.0).provenance["formulation"]
        == "projection"
    )
    damped = servocon.load("chain", n=4, d=1.0)
    assert damped.solve(t_end=1.0, dt=0.05).provenance["formulation"] == "reduced"


def test_reduced_formulation_on_the_damped_two_mass_agrees_with_dae_15():
    problem = servocon.load("two-mass", d=10.0)
    a = problem.solve(formulation="reduced", method="bdf3", dt=1e-3)
    b = problem.solve(formulation="projection", method="bdf3", dt=1e-3)
    # Both BDF3 at dt = 1 ms; DAE (15) has index 2 here: they agree to the O(dt) kink error.
    assert np.max(np.abs(a.q - b.q)) < 1e-6
    assert np.max(np.abs(a.u - b.u)) < 1e-3
    # The reduced array holds every constraint level exactly.
    assert max(a.max_residuals().values()) < 1e-12


def _self_convergence_slope(problem, method, dts):
    """Richardson: e(dt) = max |x_dt - x_{dt/2}| on the common grid ~ C dt^p."""
    solutions = [problem.solve(formulation="reduced", method=method, dt=dt, t_end=8.0) for dt in dts]
    differences = [np.max(np.abs(a.q - b.q[::2])) for a, b in zip(solutions[:-1], solutions[1:], strict=True)]
    return np.polyfit(np.log(dts[:-1]), np.log(differences), 1)[0], solutions[-1]


@pytest.fixture(scope="module")
def damped_chain():
    """n = 4 with dampers: non-flat, index 6, 3 internal states; a smoother maneuver (smoothness 12)
    so that BDF4's order is not limited by the trajectory."""
    problem = servocon.load("chain", n=4, d=1.0)
    return problem.with_trajectory(RestToRest([1.5], [4.0], 6.0, smoothness=12), default_t_end=8.0)


@pytest.mark.parametrize("method, order", [("euler", 1), ("bdf2", 2), ("bdf3", 3), ("bdf4", 4)])
def test_reduced_converges_at_nominal_order(damped_chain, method, order):
    analysis = damped_chain.analyze()
    assert (analysis.index, analysis.flat, analysis.internal_dynamics_dim) == (6, False, 3)
    slope, finest = _self_convergence_slope(damped_chain, method, [0.04, 0.02, 0.01])
    # Measured 0.98-0.99, 2.0, 3.0 and 3.9 on the smooth maneuver.
    assert slope == pytest.approx(order, abs=0.25)
    # The hidden constraints hold exactly at every step, whatever the order.
    assert max(finest.max_residuals().values()) < 1e-12


@pytest.mark.parametrize("n, bound", [(4, 1e-7), (6, 1e-6)])
def test_reduced_round_trip(n, bound):
    """BDF4, dt = 10 ms: the feedforward drives the plant along y~ (n = 6 has index 8)."""
    problem = servocon.load("chain", n=n, d=1.0)
    analysis = problem.analyze()
    assert analysis.index == n + 2 and not analysis.flat
    r = problem.solve(formulation="reduced", method="bdf4", dt=1e-2)
    sim = simulate(problem, r)
    # Measured 1.3e-8 (n = 4): BDF4 error of the internal dynamics plus the cubic-spline
    # interpolation of u (O(dt^4)) fed to DOP853 at rtol 1e-10.
    assert np.max(np.abs(sim.position_residual)) < bound


def test_cli_chain_of_eight():
    runner = CliRunner()
    result = runner.invoke(app, ["analyze", "chain", "--set", "n=8", "--json"])
    assert result.exit_code == 0, result.output
    assert '"flatness_order": 16' in result.output and '"index": 17' in result.output
    result = runner.invoke(app, ["solve", "chain", "--set", "n=8", "--no-progress"])
    assert result.exit_code == 0, result.output
    assert "formulation=flat" in result.output
    result = runner.invoke(app, ["solve", "chain", "--set", "n=2.5"])
    assert result.exit_code == 3 and "whole number" in result.output  # a ModelError: exit code 3
