"""Independent baselines for the paper's scheme (19): backward Euler on DAE (15).

Nothing here uses servocon's solvers.  The models are typed in by hand in
numpy (closed-form M, k, g, B, Phi, H, h of the paper's three case studies;
:func:`check_model` compares them with servocon's numeric model API at random
states), the step equations are those of eq. (19) of Blajer, Seifried &
Kolodziejczyk (2015) with the unknowns ``z = (q, v, u)`` of the step::

    q - q_n - dt v                                    = 0   (f)
    G^T [M (v - v_n) - dt (g - k + B u)]              = 0   (f - m)
    H M^-1 (g - k + B u) + h - y~''(t_{n+1})          = 0   (m)
    Phi(q) - y~(t_{n+1})                              = 0   (m)

with ``G = [-H_a^-1 H_u; I]`` for the partition ``q = [q_a, q_u]`` (M^-1 by
``np.linalg.solve``).  servocon solves the same equations with the
accelerations as extra unknowns; eliminating them gives exactly these.

Baselines:

* :func:`fsolve_euler` -- a straightforward script: ``scipy.optimize.fsolve``
  (MINPACK hybrd) per step, warm-started from the previous step.
* :func:`newton_euler` -- per-step Newton with a forward-difference Jacobian,
  warm-started from the previous step.
* :func:`idas_index1` -- CasADi IDAS on the index-1 form (eq. 13 as a DAE:
  ``x = (q, v)``, ``z = (u, a)``, ``M a + k - g - B u = 0``,
  ``H a + h - y~''(t) = 0``) for orthogonal realizations (the arm); this is
  the exact DAE, not scheme (19), so it differs from backward Euler by the
  O(dt) discretization error of scheme (19) and serves as an accurate reference.
  Its y~''(t) is servocon's trajectory expression (:func:`servocon.routes.c_export.trajectory_expression`).
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field

import numpy as np
import scipy.optimize

# ---------------------------------------------------------------------------
# Hand-written models (numpy).  eval(q, v) -> M, k, g, B, Phi, H, h with
# M q'' + k = g + B u, y = Phi(q), H = dPhi/dq, h = H' v.
# ---------------------------------------------------------------------------


class TwoMass:
    """Eq. (30): masses m1, m2, spring c, damper d, rest length l0; F on m1; y = x2."""

    def __init__(self, p):
        self.m1, self.m2, self.c, self.d, self.l0 = (p[k] for k in ("m1", "m2", "c", "d", "l0"))
        self.M = np.diag([self.m1, self.m2])
        self.B = np.array([[1.0], [0.0]])
        self.H = np.array([[0.0, 1.0]])
        self.k = np.zeros(2)
        self.h = np.zeros(1)

    def eval(self, q, v):
        s = self.c * (q[1] - q[0] - self.l0) + self.d * (v[1] - v[0])
        g = np.array([s, -s])
        return self.M, self.k, g, self.B, q[1:2], self.H, self.h

    def closed_form(self, derivs):
        """Eq. (32) from y~ and its derivatives ``derivs`` (shape (5, N, 1)): x1, x2, v1, v2, F."""
        s, s1, s2, s3, s4 = (derivs[j][:, 0] for j in range(5))
        x1 = self.m2 / self.c * s2 + s - self.l0
        v1 = self.m2 / self.c * s3 + s1
        F = self.m1 * self.m2 / self.c * s4 + (self.m1 + self.m2) * s2
        return np.column_stack([x1, s]), np.column_stack([v1, s1]), F[:, None]


class Crane2D:
    """Sect. 4.2: q = (xT, l, theta); u = (F, Mw); y = (xT + l sin theta, l cos theta)."""

    def __init__(self, p):
        self.mT, self.mL, self.JW, self.rW, self.g, self.ds, self.dl = (
            p[k] for k in ("mT", "mL", "JW", "rW", "g", "ds", "dl")
        )
        self.B = np.array([[1.0, 0.0], [0.0, -1.0 / self.rW], [0.0, 0.0]])

    def eval(self, q, v):
        _, l, th = q
        vT, vl, w = v
        mT, mL = self.mT, self.mL
        s, c = np.sin(th), np.cos(th)
        M = np.array(
            [
                [mT + mL, mL * s, mL * l * c],
                [mL * s, mL + self.JW / self.rW**2, 0.0],
                [mL * l * c, 0.0, mL * l * l],
            ]
        )
        k = np.array([mL * (2 * c * vl * w - l * s * w * w), -mL * l * w * w, 2 * mL * l * vl * w])
        g = np.array([-self.ds * vT, mL * self.g * c - self.dl * vl, -mL * self.g * l * s])
        Phi = np.array([q[0] + l * s, l * c])
        H = np.array([[1.0, s, l * c], [0.0, c, -l * s]])
        h = np.array([2 * c * vl * w - l * s * w * w, -2 * s * vl * w - l * c * w * w])
        return M, k, g, self.B, Phi, H, h


class Arm:
    """Sect. 4.1: q = (theta1, theta2) absolute angles; torque T on link 1; passive spring-damper joint."""

    def __init__(self, p):
        self.a11 = p["JC1"] + p["m1"] * p["s1"] ** 2 + p["m2"] * p["l1"] ** 2
        self.a22 = p["JC2"] + p["m2"] * p["s2"] ** 2
        self.a12 = p["m2"] * p["l1"] * p["s2"]
        self.c, self.d, self.kappa = p["c"], p["d"], p["kappa"]
        self.B = np.array([[1.0], [0.0]])
        self.H = np.array([[1.0 - self.kappa, self.kappa]])
        self.h = np.zeros(1)

    def eval(self, q, v):
        delta = q[0] - q[1]
        c12, s12 = np.cos(delta), np.sin(delta)
        M = np.array([[self.a11, self.a12 * c12], [self.a12 * c12, self.a22]])
        k = np.array([self.a12 * s12 * v[1] ** 2, -self.a12 * s12 * v[0] ** 2])
        t = self.c * (q[1] - q[0]) + self.d * (v[1] - v[0])
        g = np.array([t, -t])
        Phi = np.array([(1.0 - self.kappa) * q[0] + self.kappa * q[1]])
        return M, k, g, self.B, Phi, self.H, self.h

    def casadi_terms(self, q, v):
        """The same terms as CasADi SX expressions (for IDAS)."""
        import casadi as ca

        delta = q[0] - q[1]
        c12, s12 = ca.cos(delta), ca.sin(delta)
        M = ca.vertcat(ca.horzcat(self.a11, self.a12 * c12), ca.horzcat(self.a12 * c12, self.a22))
        k = ca.vertcat(self.a12 * s12 * v[1] ** 2, -self.a12 * s12 * v[0] ** 2)
        t = self.c * (q[1] - q[0]) + self.d * (v[1] - v[0])
        g = ca.vertcat(t, -t)
        return M, k, g, ca.DM(self.B), ca.DM(self.H), ca.DM(self.h)


def servocon_terms(problem, q, v):
    """M, k, g, B, Phi, H, h of a servocon problem through its public numeric model API (each accessor
    is exercised: this is the reference the hand-written models are checked against)."""
    return (
        problem.mass_matrix(q),
        problem.dynamic_forces(q, v),
        problem.applied_forces(q, v),
        problem.input_matrix(q),
        problem.output(q),
        problem.output_jacobian(q),
        problem.output_bias(q, v),
    )


HAND_WRITTEN = {"two-mass": TwoMass, "crane2d": Crane2D, "arm": Arm}


def model_for(problem):
    """The hand-written numpy model of a paper problem (checked against servocon by :func:`check_model`)."""
    return HAND_WRITTEN[problem.name](problem.parameters)


def check_model(model, problem, samples: int = 20, seed: int = 0) -> float:
    """Largest relative difference of the hand-written terms to servocon's API at random states."""
    rng = np.random.default_rng(seed)
    f = problem.n_coordinates
    q0 = np.asarray(problem.model.nominal_configuration, dtype=float)
    worst = 0.0
    for _ in range(samples):
        q = q0 + rng.uniform(-0.5, 0.5, f)
        v = rng.uniform(-1.0, 1.0, f)
        for a, b in zip(model.eval(q, v), servocon_terms(problem, q, v), strict=True):
            a, b = np.atleast_1d(np.asarray(a, float)), np.atleast_1d(np.asarray(b, float))
            worst = max(worst, float(np.max(np.abs(a.reshape(b.shape) - b)) / max(1.0, float(np.max(np.abs(b))))))
    return worst


# ---------------------------------------------------------------------------
# Scheme (19)
# ---------------------------------------------------------------------------


@dataclass
class BaselineResult:
    name: str
    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    u: np.ndarray
    loop_time: float  # seconds in the time-stepping loop only
    steps: int
    info: dict = field(default_factory=dict)

    @property
    def time_per_step(self) -> float:
        return self.loop_time / self.steps


class Scheme19:
    """Residual of eq. (19) for one step, z = (q, v, u)."""

    def __init__(self, model, f: int, m: int, actuated, dt: float):
        self.model, self.f, self.m, self.dt = model, f, m, dt
        self.act = list(actuated)
        self.una = [i for i in range(f) if i not in self.act]

    def residual(self, z, q_n, v_n, y, ydd):
        f, dt = self.f, self.dt
        q, v, u = z[:f], z[f : 2 * f], z[2 * f :]
        M, k, g, B, Phi, H, h = self.model.eval(q, v)
        rhs = g - k + B @ u
        a = np.linalg.solve(M, rhs)
        # G = [-H_a^-1 H_u; I] in the partition q = [q_a, q_u]: G^T w = w_u - H_u^T H_a^-T w_a
        w = M @ (v - v_n) - dt * rhs
        Ha, Hu = H[:, self.act], H[:, self.una]
        tangential = w[self.una] - Hu.T @ np.linalg.solve(Ha.T, w[self.act])
        return np.concatenate([q - q_n - dt * v, tangential, H @ a + h - ydd, Phi - y])


def _grid(t0: float, dt: float, steps: int) -> np.ndarray:
    return t0 + dt * np.arange(steps + 1)  # by index, as servocon does


def _scheme19_result(name, t, Z, f, loop, steps, work) -> BaselineResult:
    """The run of a scheme-(19) baseline with unknowns ``z = (q, v, u)`` at every step (rows of ``Z``)."""
    return BaselineResult(name, t, Z[:, :f], Z[:, f : 2 * f], Z[:, 2 * f :], loop, steps, work)


def fsolve_euler(model, problem, actuated, dt, steps, q0, v0, u0, xtol: float = 1e-10) -> BaselineResult:
    """Scheme (19) with ``scipy.optimize.fsolve`` per step, warm-started from the previous step."""
    f, m = problem.n_coordinates, problem.n_inputs
    scheme = Scheme19(model, f, m, actuated, dt)
    t = _grid(problem.trajectory.t_start, dt, steps)
    d = problem.trajectory.derivatives(t, 2)
    Z = np.empty((steps + 1, 2 * f + m))
    Z[0] = np.concatenate([q0, v0, u0])
    nfev = 0
    not_converged = 0
    residual = scheme.residual
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # "not making progress" at rounding level: counted below
        for n in range(steps):
            z_n = Z[n]
            args = (z_n[:f], z_n[f : 2 * f], d[0, n + 1], d[2, n + 1])
            z, info, ier, _ = scipy.optimize.fsolve(residual, z_n, args=args, xtol=xtol, full_output=True)
            nfev += info["nfev"]
            if ier != 1:
                not_converged += 1
            Z[n + 1] = z
    loop = time.perf_counter() - start
    work = {"residual evaluations/step": nfev / steps, "steps with ier != 1": not_converged}
    return _scheme19_result("fsolve script", t, Z, f, loop, steps, work)


def newton_euler(model, problem, actuated, dt, steps, q0, v0, u0, tol=1e-10, max_iter=20) -> BaselineResult:
    """Scheme (19) with Newton's method per step, forward-difference Jacobian, warm start.

    Converged when the increment is below ``tol`` relative (servocon's test), or when it stops
    shrinking (at the rounding floor of the index-3 step equations, ~eps * cond(J)).
    """
    f, m = problem.n_coordinates, problem.n_inputs
    n_z = 2 * f + m
    scheme = Scheme19(model, f, m, actuated, dt)
    t = _grid(problem.trajectory.t_start, dt, steps)
    d = problem.trajectory.derivatives(t, 2)
    Z = np.empty((steps + 1, n_z))
    Z[0] = np.concatenate([q0, v0, u0])
    residual = scheme.residual
    eps = np.sqrt(np.finfo(float).eps)
    iterations = 0
    not_converged = 0
    J = np.empty((n_z, n_z))
    start = time.perf_counter()
    for n in range(steps):
        z = Z[n].copy()
        args = (Z[n, :f], Z[n, f : 2 * f], d[0, n + 1], d[2, n + 1])
        r = residual(z, *args)
        previous = np.inf
        for it in range(max_iter):  # noqa: B007 - the count is used after the loop
            for j in range(n_z):
                hj = eps * max(1.0, abs(z[j]))
                zj = z.copy()
                zj[j] += hj
                J[:, j] = (residual(zj, *args) - r) / hj
            dz = np.linalg.solve(J, -r)
            z += dz
            r = residual(z, *args)
            size = np.max(np.abs(dz))
            if size <= tol * (1.0 + np.max(np.abs(z))):
                break
            if size > 0.5 * previous and size <= 1e3 * tol * (1.0 + np.max(np.abs(z))):
                break  # stagnating at rounding level
            previous = size
        else:
            not_converged += 1
        iterations += it + 1
        Z[n + 1] = z
    loop = time.perf_counter() - start
    work = {"Newton iterations/step": iterations / steps, "steps not converged": not_converged}
    return _scheme19_result("numpy Newton (FD Jacobian)", t, Z, f, loop, steps, work)


# ---------------------------------------------------------------------------
# CasADi IDAS on the index-1 form (orthogonal realization)
# ---------------------------------------------------------------------------


def index1_dae(problem, terms) -> dict:
    """The index-1 DAE of eq. (12)-(13) for ``casadi.integrator``: x = (q, v), z = (u, a), with
    ``terms(q, v) -> (M, k, g, B, H, h)`` as CasADi expressions and servocon's y~''(t)."""
    import casadi as ca

    from servocon.routes.c_export import trajectory_expression

    f, m = problem.n_coordinates, problem.n_inputs
    q, v, u, a, t = ca.SX.sym("q", f), ca.SX.sym("v", f), ca.SX.sym("u", m), ca.SX.sym("a", f), ca.SX.sym("t")
    M, k, g, B, H, h = terms(q, v)
    ydd = trajectory_expression(problem.trajectory, t, 2)[2]
    return {
        "x": ca.vertcat(q, v),
        "z": ca.vertcat(u, a),
        "t": t,
        "ode": ca.vertcat(v, a),
        "alg": ca.vertcat(ca.mtimes(M, a) + k - g - ca.mtimes(B, u), ca.mtimes(H, a) + h - ydd),
    }


def idas_index1(model, problem, dt, steps, q0, v0, u0, rtol=1e-8, atol=1e-10) -> BaselineResult:
    """``casadi.integrator('idas')`` on x = (q, v), z = (u, a): M a + k - g - B u = 0, H a + h - y~''(t) = 0."""
    import casadi as ca

    f, m = problem.n_coordinates, problem.n_inputs
    dae = index1_dae(problem, model.casadi_terms)
    grid = _grid(problem.trajectory.t_start, dt, steps)
    Mn, kn, gn, Bn, *_ = model.eval(q0, v0)
    a0 = np.linalg.solve(Mn, gn - kn + Bn @ u0)
    build = time.perf_counter()
    integrator = ca.integrator(
        "idas_arm", "idas", dae, float(grid[0]), grid[1:], {"reltol": rtol, "abstol": atol, "max_num_steps": 100000}
    )
    build = time.perf_counter() - build
    start = time.perf_counter()
    out = integrator(x0=np.concatenate([q0, v0]), z0=np.concatenate([u0, a0]))
    loop = time.perf_counter() - start
    X = np.hstack([np.concatenate([q0, v0])[:, None], np.array(out["xf"])]).T
    Zs = np.hstack([np.concatenate([u0, a0])[:, None], np.array(out["zf"])]).T
    stats = integrator.stats()
    return BaselineResult(
        "CasADi IDAS (index 1)",
        grid,
        X[:, :f],
        X[:, f:],
        Zs[:, :m],
        loop,
        steps,
        {"internal steps": int(stats.get("nsteps", -1)), "build s": build, "rtol": rtol, "atol": atol},
    )
