"""What every formulation hands the solver, and the pieces they share."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from itertools import combinations

import casadi as ca
import numpy as np

from servocon.exceptions import ControlSingularityError, ModelError
from servocon.solvers.system import ImplicitSystem, SystemTemplate

# A partition is usable when the smallest singular value of H_a (and B_a)
# relative to the norm of H (B) exceeds this; below it H' of eq. (16) is
# numerically singular.
PARTITION_RTOL = 1e-8


@dataclass(frozen=True)
class Formulation:
    """A numeric system with the layout of its unknowns.

    ``x = [q, v, u, ...]``: the first ``2f + m`` components are always
    ``q``, ``v`` and ``u``; formulations that carry the accelerations
    ``a = M^-1 (g - k + B u)`` as unknowns (instead of a symbolic ``M^-1``)
    append them.
    """

    name: str
    system: ImplicitSystem
    f: int
    m: int
    carries_accelerations: bool
    actuated: tuple[int, ...] = ()
    template: SystemTemplate | None = None

    def bind(self, problem) -> Formulation:
        """The same formulation on the parameter values and the trajectory of ``problem`` (a problem of the
        same model and outputs): only the data change, nothing is derived again."""
        system = bind_system(self.template, problem)
        return dataclasses.replace(self, system=system)

    def split(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        f, m = self.f, self.m
        return X[..., :f], X[..., f : 2 * f], X[..., 2 * f : 2 * f + m]

    def assemble(self, q, v, u, a) -> np.ndarray:
        parts = [q, v, u] + ([a] if self.carries_accelerations else [])
        return np.concatenate(parts)


@dataclass
class Symbols:
    """SX of the unknowns, the parameters ``p`` and the model terms (functions of them)."""

    q: ca.SX
    v: ca.SX
    u: ca.SX
    a: ca.SX
    p: ca.SX
    qd: ca.SX
    vd: ca.SX
    ud: ca.SX
    ad: ca.SX
    y: ca.SX
    yd: ca.SX
    ydd: ca.SX
    M: ca.SX
    k: ca.SX
    g: ca.SX
    B: ca.SX
    Phi: ca.SX
    H: ca.SX
    h: ca.SX
    # ``(q, v, a, p) -> M a + k - g`` of a kinematic tree (CompiledProblem.inverse_dynamics), or None.  Called here
    # on SX, its per-link functions are inlined: recursive Newton-Euler, a third of the operations of M a + k - g
    # from the matrices for a 6-joint chain (a quarter at 12), and the step Jacobian shrinks alike.
    inverse_dynamics: ca.Function | None = None
    mass_times: ca.Function | None = None  # (q, x) -> M x, with inverse_dynamics

    def inertial_forces(self, acceleration) -> ca.SX:
        """``M a + k - g`` at ``acceleration``, by the tree's inverse dynamics where the model has one."""
        if self.inverse_dynamics is None:
            return ca.mtimes(self.M, acceleration) + self.k - self.g
        return self.inverse_dynamics(self.q, self.v, acceleration, self.p)

    def equations_of_motion_residual(self, acceleration) -> ca.SX:
        """``M a + k - g - B u`` (eq. 1)."""
        if self.inverse_dynamics is None:  # (the expression of the matrices, in its order of operations)
            return ca.mtimes(self.M, acceleration) + self.k - self.g - ca.mtimes(self.B, self.u)
        return self.inertial_forces(acceleration) - ca.mtimes(self.B, self.u)

    def mass_times_difference(self, b, c) -> ca.SX:
        """``M (b - c)``, by the tree's recursion where the model has one."""
        if self.mass_times is None:
            return ca.mtimes(self.M, b - c)
        return self.mass_times(self.q, b - c)

    def acceleration_constraint(self) -> ca.SX:
        """``H a + h - y~''`` (eq. 15_3)."""
        return ca.mtimes(self.H, self.a) + self.h - self.ydd


def make_symbols(problem) -> Symbols:
    compiled = problem.compiled
    f, m = problem.n_coordinates, problem.n_inputs
    q, v, u, a = (ca.SX.sym(n, size) for n, size in (("q", f), ("v", f), ("u", m), ("a", f)))
    qd, vd, ud, ad = ca.SX.sym("qd", f), ca.SX.sym("vd", f), ca.SX.sym("ud", m), ca.SX.sym("ad", f)
    y, yd, ydd = ca.SX.sym("y", m), ca.SX.sym("yd", m), ca.SX.sym("ydd", m)
    # The parameters stay symbols: a formulation is built once and serves every parameter set (bind).
    p = ca.SX.sym("p", problem.parameter_vector.size)
    M, k, g, B = compiled.dynamics(q, v, p)
    Phi, H, h = compiled.outputs(q, v, p)
    tree = (getattr(compiled, "inverse_dynamics", None), getattr(compiled, "mass_times", None))
    return Symbols(q, v, u, a, p, qd, vd, ud, ad, y, yd, ydd, M, k, g, B, Phi, H, h, *tree)


def exogenous_function(problem, order: int = 2):
    """``t -> [y~, y~', ..., y~^(order)]`` stacked, shape ``(N, (order + 1) m)``."""
    trajectory = problem.trajectory

    def exogenous(t: np.ndarray) -> np.ndarray:
        d = trajectory.derivatives(np.atleast_1d(t), order)  # (order + 1, N, m)
        return np.concatenate(list(d), axis=1)

    return exogenous


def state_names(problem, accelerations: bool) -> tuple[str, ...]:
    names = problem.model.coordinate_names
    parts = names + [f"{c}_dot" for c in names] + problem.model.input_names
    if accelerations:
        parts += [f"{c}_ddot" for c in names]
    return tuple(parts)


def equation_labels(problem, *blocks: tuple[str, list[int] | None]) -> tuple[str, ...]:
    """Labels of residual rows: ``(kind, indices)`` per block; coordinate blocks name coordinates,
    constraint blocks (indices None) name outputs."""
    coordinates, outputs = problem.model.coordinate_names, problem.output_names
    labels = []
    for kind, indices in blocks:
        names = outputs if indices is None else [coordinates[i] for i in indices]
        labels += [f"{kind} [{n}]" for n in names]
    return tuple(labels)


def make_formulation(
    name: str,
    problem,
    sym: Symbols,
    F: ca.SX,
    differential,
    index: int,
    equations,
    accelerations: bool = True,
    actuated: tuple[int, ...] = (),
) -> Formulation:
    """The formulation ``name`` with residual ``F`` of ``x = [q, v, u(, a)]``, ``x'`` and ``w = [y~, y~', y~'']``."""
    parts = [(sym.q, sym.qd), (sym.v, sym.vd), (sym.u, sym.ud)] + ([(sym.a, sym.ad)] if accelerations else [])
    x, xdot = (ca.vertcat(*column) for column in zip(*parts, strict=True))
    w = ca.vertcat(sym.y, sym.yd, sym.ydd)
    template = SystemTemplate(
        residual=ca.Function("F", [x, xdot, w, sym.p], [F], ["x", "xdot", "w", "p"], ["F"]),
        exogenous=problem.trajectory.symbolic_template(2),
        differential=np.asarray(differential, dtype=bool),
        index=index,
        names=state_names(problem, accelerations),
        equations=equations,
    )
    f, m = problem.n_coordinates, problem.n_inputs
    system = bind_system(template, problem)
    return Formulation(name, system, f, m, accelerations, tuple(actuated), template)


def bind_system(template: SystemTemplate, problem) -> ImplicitSystem:
    """``template`` on the parameter values and the trajectory of ``problem``."""
    trajectory = problem.trajectory
    return template.bind(problem.parameter_vector, exogenous_function(problem), trajectory.symbolic_function(2))


def _smallest_relative_singular_value(A: np.ndarray, scale: float) -> float:
    if A.size == 0:
        return 1.0
    return float(np.linalg.svd(A, compute_uv=False)[-1] / max(scale, np.finfo(float).tiny))


def choose_partition(problem, q0: np.ndarray, given=None) -> tuple[int, ...]:
    """Actuated coordinates ``q_a`` (m of them) with ``det H_a != 0`` at ``q0``.

    ``H' = [H; 0 I]`` of eq. (16) is invertible iff ``det H_a != 0``; among
    such partitions one with ``det B_a != 0`` (the paper's choice) is
    preferred, then the best conditioned.  For tangential realizations both
    cannot always hold (two-mass system: B_a = [1] needs q_a = x1, but
    H_a = [0]); ``det H_a != 0`` is the one the formulations need.
    ``given`` is a list of coordinate names.
    """
    f, m = problem.n_coordinates, problem.n_inputs
    names = problem.model.coordinate_names
    H = problem.output_jacobian(q0)
    B = problem.input_matrix(q0)
    h_scale, b_scale = np.linalg.norm(H, 2), np.linalg.norm(B, 2)
    if given is not None:
        given = list(given)
        unknown = [g for g in given if g not in names]
        if unknown or len(given) != m:
            raise ModelError(f"partition must name {m} of the coordinates {', '.join(names)}; got {given}.")
        chosen = tuple(names.index(g) for g in given)
        if _smallest_relative_singular_value(H[:, chosen], h_scale) <= PARTITION_RTOL:
            raise ControlSingularityError(
                f"The partition q_a = {given} has det(H_a) = 0 at the initial configuration: the outputs do not "
                f"determine these coordinates, so H' of eq. (16) is singular. Choose other actuated coordinates "
                f"or leave partition=None to choose automatically."
            )
        return chosen
    best, best_score = None, None
    for chosen in combinations(range(f), m):
        sh = _smallest_relative_singular_value(H[:, chosen], h_scale)
        if sh <= PARTITION_RTOL:
            continue
        sb = _smallest_relative_singular_value(B[list(chosen), :], b_scale)
        score = (sb > PARTITION_RTOL, min(sh, 1.0) * (min(sb, 1.0) if sb > PARTITION_RTOL else 1.0))
        if best_score is None or score > best_score:
            best, best_score = chosen, score
    if best is None:
        raise ControlSingularityError(
            "No m coordinates have det(H_a) != 0 at the initial configuration: H is singular there (the outputs "
            "are not independent at rest); choose other outputs."
        )
    return best


def unactuated(f: int, actuated: tuple[int, ...]) -> list[int]:
    return [i for i in range(f) if i not in actuated]
