"""The closed-loop examples of examples/loops/ against references that do not use servocon's model.

* The four-bar with the elastic coupler (examples/loops/four_bar.py): its equations of motion in the minimal
  coordinates (theta1, theta4) are derived here from the geometry (the coupler angles in closed form, the
  inertia and convective terms by the chain rule), not from the model's Lagrangian; the motor torque that makes
  the tool follow its motion is then a scipy integration of the crank's equation.  servocon's analysis (in the
  redundant link angles, with the loop closure) and its solve must agree with them.
* The load on two trolleys (examples/loops/two_trolleys.py): its analysis as stated, a solve that verifies, and
  the rope forces and inputs at rest against the statics of the load.
"""

from __future__ import annotations

import math
import runpy
from pathlib import Path

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

LOOPS = Path(__file__).resolve().parents[1] / "examples" / "loops"


def _example(name: str) -> dict:
    return runpy.run_path(str(LOOPS / f"{name}.py"))


@pytest.fixture(scope="module")
def four_bar():
    return _example("four_bar")


class MinimalFourBar:
    """The four-bar in its minimal coordinates ``qm = (theta1, theta4)``, derived from the geometry alone.

    The coupler angles follow from the triangle ``B-C-D`` (knee up) by the law of cosines:
    ``theta2 = atan2(D - B) + acos((b1^2 + |D - B|^2 - b2^2) / (2 b1 |D - B|))`` and
    ``theta3 = atan2(D - B) - acos((b2^2 + |D - B|^2 - b1^2) / (2 b2 |D - B|))``; sympy gives their gradients
    ``J_i`` and Hessians ``H_i`` in ``qm``.  Every body point is ``r = r0 + sum_i L_i (cos theta_i, sin theta_i)``,
    so ``r' = Jr qm'`` with ``Jr = sum_i L_i (-sin, cos)(theta_i) J_i`` and its convective acceleration
    ``sum_i L_i ((-sin, cos) qm'^T H_i qm' - (cos, sin) (J_i qm')^2)``; the equations are ``M qm'' = Q - k`` with
    ``M = sum m Jr^T Jr + I Ja^T Ja`` (Kane's form of Lagrange's equations).
    """

    def __init__(self, values: dict):
        self.values = values
        a, b1, b2, e, r = (values[name] for name in ("a", "b1", "b2", "e", "r"))
        # theta2 and theta3 depend on the ground angles through the span D - B = (dx, dy) only.
        dx, dy = sp.symbols("dx dy", real=True)
        length2 = dx**2 + dy**2
        # In the triangle B-C-D (sides b1, b2 and |D - B|) the angles at B and at D by the law of cosines; knee
        # up, C lies to the left of B -> D: theta2 is the direction of D - B turned by +beta, theta3 (the
        # direction from C to D) that direction turned by -delta.
        direction = sp.atan2(dy, dx)
        beta = sp.acos((b1**2 + length2 - b2**2) / (2 * b1 * sp.sqrt(length2)))
        delta = sp.acos((b2**2 + length2 - b1**2) / (2 * b2 * sp.sqrt(length2)))
        coupler = [direction + beta, direction - delta]
        gradients = [[sp.diff(angle, z) for z in (dx, dy)] for angle in coupler]
        hessians = [[[sp.diff(angle, z, y) for y in (dx, dy)] for z in (dx, dy)] for angle in coupler]
        self._coupler = sp.lambdify([dx, dy], [coupler, gradients, hessians], modules="math", cse=True)
        v = values
        # The bodies: the four rods (centres) and the tool point.  arms[b, i]: the distance along link i on the
        # way from the body's fixed point (A or E) to it, so r = r0 + sum_i arms[b, i] (cos, sin)(theta_i).
        self.arms = np.array(
            [[a / 2, 0, 0, 0], [a, b1 / 2, 0, 0], [a, b1, b2 / 2, 0], [0, 0, 0, r / 2], [0, 0, 0, v["s"]]]
        )
        self.masses = np.array([v["m1"], v["m2"], v["m3"], v["m4"], v["mP"]])
        # Rods turn with their own link (inertia m L^2 / 12 about the centre); the tool is a point mass.
        self.inertias = np.array([v["m1"] * a**2, v["m2"] * b1**2, v["m3"] * b2**2, v["m4"] * r**2, 0.0]) / 12
        self.turning = [0, 1, 2, 3, 3]
        # The rest angle of the spring: the bend at theta1 = 90 deg, theta4 = 100 deg (the example's nominal).
        angles, _, _ = self.kinematics(math.pi / 2, math.radians(100.0))
        self.bend0 = angles[2] - angles[1]

    def kinematics(self, theta1: float, theta4: float):
        """The four link angles, their gradients ``J`` (4 x 2) and Hessians (4 x 2 x 2) in ``qm``, by the chain
        rule through the span ``z = D - B = (e + r cos theta4 - a cos theta1, r sin theta4 - a sin theta1)``."""
        a, e, r = self.values["a"], self.values["e"], self.values["r"]
        c1, s1, c4, s4 = math.cos(theta1), math.sin(theta1), math.cos(theta4), math.sin(theta4)
        (theta2, theta3), gradients, hessians = self._coupler(e + r * c4 - a * c1, r * s4 - a * s1)
        Jz = np.array([[a * s1, -r * s4], [-a * c1, r * c4]])  # dz/dqm
        # Second derivatives of z: only the diagonal entries (d^2/dtheta1^2 and d^2/dtheta4^2) are nonzero.
        Hz = np.zeros((2, 2, 2))
        Hz[:, 0, 0], Hz[:, 1, 1] = (a * c1, a * s1), (-r * c4, -r * s4)
        angles = np.array([theta1, theta2, theta3, theta4])
        G, Hc = np.array(gradients), np.array(hessians)
        J = np.vstack([[1.0, 0.0], G @ Jz, [0.0, 1.0]])
        H = np.zeros((4, 2, 2))
        H[1:3] = np.einsum("zq,izy,yr->iqr", Jz, Hc, Jz) + np.einsum("iz,zqr->iqr", G, Hz)
        return angles, J, H

    def terms(self, theta1: float, theta4: float, w: np.ndarray):
        """``M`` (2 x 2) and ``Q - k`` (gravity, spring, damper and the convective terms; the motor torque
        is the second generalised force, ``B = (0, 1)``)."""
        angles, J, H = self.kinematics(theta1, theta4)
        rates, convective = J @ w, np.einsum("x,ixy,y->i", w, H, w)
        along = np.column_stack([np.cos(angles), np.sin(angles)])  # (cos, sin) of each link
        across = np.column_stack([-along[:, 1], along[:, 0]])  # its derivative (-sin, cos)
        Jr = np.einsum("bi,ix,iq->bxq", self.arms, across, J)  # each body point's r' = Jr qm'
        conv = self.arms @ (across * convective[:, None] - along * rates[:, None] ** 2)
        Ja = J[self.turning]  # the angle each rigid body turns with
        M = np.einsum("b,bxq,bxr->qr", self.masses, Jr, Jr) + np.einsum("b,bq,br->qr", self.inertias, Ja, Ja)
        rhs = -np.einsum("b,bxq,bx->q", self.masses, Jr, conv) - (self.inertias * convective[self.turning]) @ Ja
        rhs -= self.values["g"] * self.masses @ Jr[:, 1, :]  # gravity along -y
        bend = J[2] - J[1]
        rhs -= self.values["k"] * (angles[2] - angles[1] - self.bend0) * bend + self.values["d"] * bend * (bend @ w)
        return M, rhs

    def crank_stiffness(self, theta1: float, theta4: float) -> tuple[float, float, float]:
        """``(M11, D11, K11)`` of the crank's linearised equation at rest with ``theta4`` held:
        ``K11 = d^2 V / dtheta1^2`` (gravity ``sum m g d^2 y / dtheta1^2`` with ``y = sum arms sin(theta_i)``,
        so ``y_11 = sum arms (cos H_i,11 - sin J_i1^2)``; the spring), ``D11 = d g1^2``."""
        angles, J, H = self.kinematics(theta1, theta4)
        height = self.arms @ (np.cos(angles) * H[:, 0, 0] - np.sin(angles) * J[:, 0] ** 2)
        g1 = J[2, 0] - J[1, 0]
        bend = angles[2] - angles[1] - self.bend0
        K11 = self.values["g"] * self.masses @ height + self.values["k"] * (g1**2 + bend * (H[2, 0, 0] - H[1, 0, 0]))
        M, _ = self.terms(theta1, theta4, np.zeros(2))
        return M[0, 0], self.values["d"] * g1**2, K11

    def rest_crank(self, theta4: float, guess: float) -> float:
        """The crank angle at rest with the rocker at ``theta4``: the crank's generalised force vanishes."""
        return brentq(lambda th1: self.terms(th1, theta4, np.zeros(2))[1][0], guess - 0.3, guess + 0.3, xtol=1e-15)


# Eq. (26): S = 126 s^5 - 420 s^6 + 540 s^7 - 315 s^8 + 70 s^9 (smoothness 4), and its derivatives.
PROFILE = [np.polynomial.Polynomial([0, 0, 0, 0, 0, 126, -420, 540, -315, 70])]
PROFILE += [PROFILE[0].deriv(), PROFILE[0].deriv(2)]


def _rest_to_rest(t, start, end, duration):
    """``y, y', y''`` of the rest-to-rest motion of eq. (26) from ``start`` to ``end`` in ``duration``."""
    s = min(max(t / duration, 0.0), 1.0)
    h = end - start
    return start + h * PROFILE[0](s), h * PROFILE[1](s) / duration, h * PROFILE[2](s) / duration**2


def _minimal_torque(example, minimal: MinimalFourBar, times: np.ndarray) -> np.ndarray:
    """The motor torque from the minimal equations: ``theta4(t)`` from the tool's motion
    (``x = e + s cos theta4``), the crank's equation integrated from rest by DOP853, then the rocker's row."""
    v = example["PARAMETERS"]
    e, s = v["e"], v["s"]
    start, end = example["tool_x"](example["ARM_START"]), example["tool_x"](example["ARM_END"])
    duration = example["DURATION"]

    def rocker(t):
        y, dy, ddy = _rest_to_rest(t, start, end, duration)
        th4 = math.acos((y - e) / s)
        dth4 = -dy / (s * math.sin(th4))
        return th4, dth4, -(ddy + s * math.cos(th4) * dth4**2) / (s * math.sin(th4))

    def crank(t, x):
        th4, dth4, ddth4 = rocker(t)
        M, rhs = minimal.terms(x[0], th4, np.array([x[1], dth4]))
        return [x[1], (rhs[0] - M[0, 1] * ddth4) / M[0, 0]]

    theta1 = minimal.rest_crank(example["ARM_START"], math.pi / 2)
    # rtol/atol 1e-10: DOP853's error (~1e-10 of the crank's swing) is 3 orders below the 1e-7 asked of servocon.
    ode = solve_ivp(crank, (0.0, times[-1]), [theta1, 0.0], method="DOP853", rtol=1e-10, atol=1e-10, t_eval=times)
    assert ode.success
    torque = []
    for t, th1, w1 in zip(times, ode.y[0], ode.y[1], strict=True):
        th4, dth4, ddth4 = rocker(t)
        M, rhs = minimal.terms(th1, th4, np.array([w1, dth4]))
        ddth1 = (rhs[0] - M[0, 1] * ddth4) / M[0, 0]
        torque.append(M[1, 0] * ddth1 + M[1, 1] * ddth4 - rhs[1])
    return np.array(torque)


def _column(result, name: str) -> np.ndarray:
    """The column ``name`` of a Result's table (an input, a reaction, a coordinate or an output)."""
    return result.as_array()[:, result.columns.index(name)]


def _analysis_as_stated(problem, expected: dict, also: tuple[str, ...]):
    """The problem's analysis, after checking n, n_c, f of its model and the analysis' m, p, realization, index,
    internal dynamics (and the fields ``also``) against an example's ``EXPECTED``."""
    model = problem.model
    counts = (model.n_coordinates, model.n_constraints, model.n_degrees_of_freedom)
    assert counts == (expected["n"], expected["n_c"], expected["f"])
    analysis = problem.analyze()
    for name in ("m", "p", "realization", "index", "internal_dynamics_dim", "internal_dynamics", *also):
        assert getattr(analysis, name) == expected[name], name
    return analysis


@pytest.fixture(scope="module")
def four_bar_problem(four_bar):
    return four_bar["problem"]()


@pytest.fixture(scope="module")
def minimal(four_bar):
    return MinimalFourBar(four_bar["PARAMETERS"])


def test_four_bar_analysis_is_the_minimal_coordinates_one(four_bar, four_bar_problem, minimal):
    """p, realization, index, flatness and the internal dynamics as derived in the example's docstring; the
    zero-dynamics eigenvalues and the rest they are taken at equal the minimal coordinates' roots of
    ``M11 s^2 + D11 s + K11`` (gravity, spring and damper of the crank with the rocker held)."""
    expected = four_bar["EXPECTED"]
    analysis = _analysis_as_stated(four_bar_problem, expected, ("flat",))
    # The analysis linearises at the end rest (the rocker at 110 deg); the crank's rest there from the minimal
    # equations (brentq to 1e-15 rad).  1e-9 rad: both are Newton/bracketing solutions, exact to ~1e-14.
    theta4 = four_bar["ARM_END"]
    rest = minimal.rest_crank(theta4, analysis.rest_configuration[0])
    assert analysis.rest_configuration[3] == pytest.approx(theta4, abs=1e-9)
    assert analysis.rest_configuration[0] == pytest.approx(rest, abs=1e-9)
    roots = sorted(np.roots(minimal.crank_stiffness(rest, theta4)), key=lambda z: z.imag)
    found = sorted(analysis.zero_dynamics_eigenvalues, key=lambda z: z.imag)
    # 1e-8 relative (the bound): both are exact derivatives evaluated in double precision.
    np.testing.assert_allclose(found, roots, rtol=1e-8)
    # The start rest's eigenvalues as the docstring states them (to its 4 digits).
    start = minimal.rest_crank(four_bar["ARM_START"], math.pi / 2)
    at_start = sorted(np.roots(minimal.crank_stiffness(start, four_bar["ARM_START"])), key=lambda z: z.imag)
    np.testing.assert_allclose(at_start, sorted(expected["start_eigenvalues"], key=lambda z: z.imag), rtol=1e-3)


def test_four_bar_torque_matches_the_minimal_coordinates(four_bar, four_bar_problem, minimal):
    """The motor torque of the redundant model (projection, BDF4 at dt = 1 ms) equals the one from the
    minimal equations integrated by scipy to 1e-7 of its peak; the solve verifies; the loop stays closed; at
    rest the reactions are the pin force of the free bodies' statics."""
    result = four_bar_problem.solve(formulation="projection", method="bdf4", dt=1e-3)
    assert result.verification.ok
    every = slice(0, None, 10)  # every 10 ms: the torque is smooth; fewer reference evaluations
    reference = _minimal_torque(four_bar, minimal, result.t[every])
    torque = _column(result, "tau")[every]
    # 1e-7 (the issue's bound): BDF4's global error at dt = 1 ms measured 1.5e-9 of the peak torque, falling
    # 16x when dt halves (4th order); the reference's own error is ~1e-10.
    assert np.max(np.abs(torque - reference)) <= 1e-7 * np.max(np.abs(reference))
    # The loop stayed closed: the gap at the pin D [m] at rounding (Newton's increments are below 1e-10 of the
    # coordinates, and the links are < 1 m).
    gap, _ = _loop_gap(four_bar["PARAMETERS"], result)
    assert np.max(gap) <= 1e-10
    # At the start (rest) the pin force and the torque are the statics of the free bodies; 1e-9 relative: the
    # start is a Newton solution of the equilibrium, exact to ~1e-14.
    statics = _pin_statics(four_bar["PARAMETERS"], result.q[0], minimal.bend0)
    found = [_column(result, name)[0] for name in ("pin_x", "pin_y", "tau")]
    np.testing.assert_allclose(found, statics, rtol=1e-9, atol=1e-9 * np.max(np.abs(statics)))


def _pin_statics(values, theta, bend0) -> np.ndarray:
    """``(pin_x, pin_y, tau)`` holding the linkage at rest at the link angles ``theta``, by the moments of the
    free bodies: the pin force ``lambda`` acts at D on the rocker and ``-lambda`` on the coupler (the closure is
    c = D(coupler side) - D(rocker side), so ``-C^T lambda`` is the work of ``-lambda`` on the coupler's D).

    * the coupler's half CD about C: spring ``-k (theta3 - theta2 - phi0)``, its weight, ``-lambda`` at D;
    * crank and coupler together about A (the crank turns freely): their weights and ``-lambda`` at D;
    * the rocker with the tool about E: ``tau``, their weights and ``lambda`` at D.
    """
    v = values
    th1, th2, th3, th4 = theta

    def u(angle):
        return np.array([math.cos(angle), math.sin(angle)])

    B, E = v["a"] * u(th1), np.array([v["e"], 0.0])
    C = B + v["b1"] * u(th2)
    D = C + v["b2"] * u(th3)
    g = v["g"]

    def cross(arm):  # the moment of a unit force along x and along y at the lever ``arm``
        return np.array([-arm[1], arm[0]])

    def weight(mass, at, about):  # the moment of the weight (0, -m g) at ``at`` about ``about``
        return -mass * g * (at - about)[0]

    centres = [v["a"] / 2 * u(th1), B + v["b1"] / 2 * u(th2), C + v["b2"] / 2 * u(th3)]
    masses = [v["m1"], v["m2"], v["m3"]]
    rows = np.zeros((3, 3))
    rhs = np.zeros(3)
    rows[0, :2] = -cross(D - C)
    rhs[0] = -(-v["k"] * (th3 - th2 - bend0) + weight(v["m3"], centres[2], C))
    rows[1, :2] = -cross(D)
    rhs[1] = -sum(weight(m, c, np.zeros(2)) for m, c in zip(masses, centres, strict=True))
    rows[2, :2], rows[2, 2] = cross(D - E), 1.0
    rhs[2] = -(weight(v["m4"], E + v["r"] / 2 * u(th4), E) + weight(v["mP"], E + v["s"] * u(th4), E))
    return np.linalg.solve(rows, rhs)


def _loop_gap(values, result) -> tuple[np.ndarray, np.ndarray]:
    """``|c(q)|`` [m], the gap at the pin D where the loop closes, and ``|C v|`` [m/s], its rate, along
    ``result``, from the geometry: ``c = a u(theta1) + b1 u(theta2) + b2 u(theta3) - (e, 0) - r u(theta4)``."""
    lengths = np.array([values["a"], values["b1"], values["b2"], -values["r"]])
    th, w = result.q.T, result.v.T
    gap = np.hypot(lengths @ np.cos(th) - values["e"], lengths @ np.sin(th))
    rate = np.hypot(lengths @ (-np.sin(th) * w), lengths @ (np.cos(th) * w))
    return gap, rate


def test_four_bar_loop_does_not_drift_in_20_s(four_bar):
    """Over a 20 s swing, projection (DAE 15, which holds c(q) = 0 itself) keeps the loop closed at the solver's
    tolerance, and its rate C v at the method's accuracy (benchmarks/loops.py has the table of every form, the
    pure index-3 form and the ODE (13) beside it)."""
    swinging = four_bar["swinging"]()
    # verify=False: this test is about the constraints (the verification's plant simulation of a constrained
    # model is a separate part of servocon).  dt = 2 ms keeps the test short.
    result = swinging.solve(formulation="projection", method="bdf4", dt=2e-3, verify=False)
    assert result.t[-1] == pytest.approx(20.0)
    gap, rate = _loop_gap(four_bar["PARAMETERS"], result)
    # Newton stops when its increments are below 1e-10 of the coordinates (~2 rad), and the links are < 1 m:
    # 1e-10 m bounds what a form holding c(q) = 0 may leave, at any dt; measured ~2e-16.
    assert np.max(gap) <= 1e-10
    # C v = 0 is not an equation of DAE (15): it holds to BDF4's error, 1.2e-12 m/s at dt = 1 ms and 16x that
    # at 2 ms (4th order); 1e-9 m/s leaves a factor ~50.
    assert np.max(rate) <= 1e-9
    # Nor does the gap creep: the last two seconds are no worse than the first two, to rounding (1e-14 m).
    assert np.max(gap[result.t >= 18.0]) <= np.max(gap[result.t <= 2.0]) + 1e-14


@pytest.fixture(scope="module")
def two_trolleys():
    return _example("two_trolleys")


@pytest.fixture(scope="module")
def two_trolleys_problem(two_trolleys):
    return two_trolleys["problem"]()


def test_two_trolleys_analysis_as_stated(two_trolleys, two_trolleys_problem):
    """Fully actuated (m = f = 4), p = 4, orthogonal, index 3, flat of order 2, no internal dynamics (module
    docstring)."""
    _analysis_as_stated(two_trolleys_problem, two_trolleys["EXPECTED"], ("actuation", "flat", "flatness_order"))


def _statics(load, trolleys, values) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rope tensions, trolley forces and winch torques holding the load at rest, by hand: the unit
    vectors ``e_i = (x_i - x, -z) / l_i`` from the load to each trolley, ``T1 e1 + T2 e2 = (0, -mL g)``
    (``z`` downward, gravity along +z), ``F_i = T_i (x_i - x) / l_i``, ``M_i = rW T_i``."""
    x, z = load
    ropes = np.array([[xi - x, -z] for xi in trolleys])
    lengths = np.linalg.norm(ropes, axis=1)
    tensions = np.linalg.solve((ropes / lengths[:, None]).T, [0.0, -values["mL"] * values["g"]])
    forces = tensions * ropes[:, 0] / lengths
    return tensions, forces, values["rW"] * tensions


def test_two_trolleys_solve_verifies_with_the_static_rope_forces_at_rest(two_trolleys, two_trolleys_problem):
    """The default solve verifies; at both rests the rope forces (the reactions) and the inputs equal the
    statics of the load, and the ropes stay at their lengths throughout."""
    result = two_trolleys_problem.solve()
    assert result.verification.ok
    assert list(result.reaction_names) == ["rope1", "rope2"]
    values = two_trolleys["PARAMETERS"]
    for row, outputs in ((0, two_trolleys["START"]), (-1, two_trolleys["END"])):
        tensions, forces, torques = _statics(outputs[:2], outputs[2:], values)
        found = [[_column(result, f"{kind}{i}")[row] for i in (1, 2)] for kind in ("rope", "F", "M")]
        # 1e-9 relative: at rest the pointwise solve is exact algebra on y~ (its derivatives vanish exactly).
        for value, reference in zip(found, (tensions, forces, torques), strict=True):
            np.testing.assert_allclose(value, reference, rtol=1e-9)
    # At the start the load hangs midway: T = mL g l / (2 z) (the docstring's 523.9 N).
    assert _column(result, "rope1")[0] == pytest.approx(100 * 9.81 * math.hypot(1.5, 4.0) / 8.0, rel=1e-12)
    # The ropes hold the load at their lengths along the motion (|c| at rounding of the 4-6 m coordinates).
    q = {name: _column(result, name) for name in ("x1", "x2", "l1", "l2", "x", "z")}
    for i in (1, 2):
        assert np.max(np.abs(np.hypot(q["x"] - q[f"x{i}"], q["z"]) - q[f"l{i}"])) <= 1e-12
