"""What the two time-stepping routes (compiled blocks and the Python loop) share: the formulations they
step, built once per partition, the start from rest, the Result of a run and the explanation of a failed step."""

from __future__ import annotations

import dataclasses
import time
import warnings

import numpy as np

from servocon.analysis.singularity import check_along, explain_failure, mass_matrix_rank
from servocon.exceptions import OptionError, ServoconWarning
from servocon.formulations import BUILDERS, choose_partition
from servocon.model.mass import singular_mass_matrix
from servocon.results.postprocess import build_result, motion_terms
from servocon.routes.base import finite_or_raise, needed_rank, riding
from servocon.solvers.bdf import BDF
from servocon.solvers.radau import RadauIIA

# From this index on, BDF-k (k > 1) and Radau IIA are dominated by rounding
# noise amplified like dt^-(index-1) (measured on the two-mass system, DAE 11).
HIGH_INDEX = 5


def solver_class(method: str):
    """The solver class of a fixed-step or adaptive method name, and its options."""
    if method == "radau":
        return RadauIIA, {}
    if method == "euler":
        return BDF, {"order": 1}
    if method.startswith("bdf") and method[3:].isdigit() and 2 <= int(method[3:]) <= 6:
        return BDF, {"order": int(method[3:])}
    raise OptionError(f"Unknown method '{method}'.")


class FormulationCache:
    """The formulation of a problem structure per partition, built once (its template serves every data set)."""

    def __init__(self, problem, analysis, formulation: str, partition):
        self.problem, self.analysis, self.name, self.partition = problem, analysis, formulation, partition
        self._built: dict[tuple[int, ...], object] = {}

    def for_run(self, problem, q0, bind: bool = True):
        """The formulation bound to ``problem``'s data (``bind``; else bound to the prepared data: for its
        template only), with the partition chosen at ``q0`` as a fresh solve would choose it."""
        actuated = ()
        if self.name in ("projection", "coordinates"):
            actuated = choose_partition(problem, q0, self.partition)
        if actuated not in self._built:
            self._built[actuated] = BUILDERS[self.name](self.problem, self.analysis.index, actuated)
        form = self._built[actuated]
        return form if problem is self.problem or not bind else form.bind(problem)


def rest_history(x0: np.ndarray, order: int) -> list[np.ndarray]:
    """The states before ``t0`` of a motion that starts from rest: the prescribed outputs are constant before
    the maneuver and the system rests, so BDF-k takes its ``k - 1`` past states as ``x0`` (exact; no
    starting steps of another method)."""
    return [x0] * max(order - 1, 0)


def warn_high_index(problem, form) -> None:
    if form.system.index >= HIGH_INDEX:
        warnings.warn(
            f"The {form.name} system of '{problem.name}' has index {form.system.index}: rounding errors in the "
            f"step equations are amplified like dt^-{form.system.index - 1}, so every method, backward Euler "
            f"included, can return inputs that are wrong by orders of magnitude while the step residuals stay "
            f"small. Use formulation='flat' (flat problems) or 'reduced' (any index), which keep the hidden "
            f"constraints exact.",
            ServoconWarning,
            stacklevel=5,
        )


def finish(plan, problem, form, output, start, t0, t_end, check: bool = False):
    """The Result of a time-stepping run (``output``: the solver's), with the singularity check along it;
    ``check``: the independent check will follow, and its row terms are evaluated with the solve's own
    (:mod:`servocon.verification.riding`)."""
    t, X = output.t, output.x
    Q, V, U = form.split(X)
    # After a machine-code loop, the terms in machine code too: compiled now where it was asked for
    # (compiled="jit"), else in the background while the virtual machine evaluates them.
    jit = output.compiled == "machine code" and ("auto" if getattr(plan, "jit", None) == "auto" else True)
    Phi, H, h, A, terms = motion_terms(problem, Q, V, U, t, jit=jit, check=riding(check))
    M, _, _, B = terms
    rank = needed_rank(plan.analysis, form.name)
    check_along(problem, t, Q, H, M, B, rank, form.actuated, decoupling=terms.decoupling)
    stats = dataclasses.replace(output.stats, wall_time=time.perf_counter() - start)  # setup included
    control = plan.options.error_control
    details = {"adaptive": control.adaptive, "index": form.system.index, "loop": output.compiled}
    if control.adaptive:
        details.update(rtol=control.rtol, atol=control.atol)
    if form.actuated:
        details["partition"] = [problem.model.coordinate_names[i] for i in form.actuated]
    details.update(output.details)
    info = plan.provenance(problem, plan.method, t0, t_end, **details)
    result = build_result(problem, t, Q, V, U, stats, info, batched=(Phi, H, h, A), terms=terms)
    finite_or_raise(result, terms)
    return result, terms


def explain_step_failure(problem, analysis, form, solver, failure) -> None:
    """Turn a Newton failure at a control singularity (or where M itself is singular) into the servocon
    error it is: :class:`ControlSingularityError` or a ModelError naming the singular mass matrix."""
    q = form.split(solver.x)[0]
    if np.all(np.isfinite(q)):
        M = problem.mass_matrix(q)
        if mass_matrix_rank(M) < problem.n_coordinates:  # Newton failed where the model itself is singular
            raise singular_mass_matrix(problem, M, q, solver.t) from failure
    q_start = form.split(solver.states[0])[0]
    p = needed_rank(analysis, form.name)
    times = [solver.times[0], *solver.times[-2:]]
    Q = [q_start, *(form.split(x)[0] for x in solver.states[-2:])]
    explain_failure(problem, p, times, Q, analysis.internal_dynamics, failure)
