"""Control singularities and the internal dynamics along the whole prescribed motion.

A rank of ``Y = H M^-1 B`` sampled at a few configurations misses a singularity between them: ``det Y`` of a
square ``Y`` can change sign, or the relevant singular value dip to zero, between two samples that both show
the full rank.  So the motion is followed instead, through the static equilibria with the outputs at
``y~(t)`` (:func:`servocon.analysis.rest.equilibria_along_motion`, the branch the motion starts on):

* at :data:`ALONG_SAMPLES` times the scaled singular value ``p`` of ``Y``
  (:func:`servocon.analysis.singularity.decoupling_singular_values`) is evaluated, signed by ``det Y`` where
  ``Y`` is square and of full rank ``p = m``;
* every sign change between two samples is bracketed and its time refined by :func:`scipy.optimize.brentq`;
* every local minimum of the unsigned value between samples is refined by
  :func:`scipy.optimize.minimize_scalar` on its two neighbouring intervals, and counts as a crossing where it
  reaches :data:`~servocon.analysis.singularity.RANK_RTOL` (a double root, ``Y ~ (t - t*)^2``, that no sample
  sees).

Each refinement re-solves the static equilibrium at the trial time, continued from the sample before it, so
the refined function is the one sampled.  The internal dynamics is classified at the start rest, at the end
rest and at every crossing found (the zero dynamics of the motion frozen there); the verdict of the problem is
the worst one seen, with the places where it is worse than stable named.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from servocon.analysis import recheck
from servocon.analysis.initial import static_equilibrium
from servocon.analysis.rest import equilibria_along_motion, zero_dynamics
from servocon.analysis.singularity import RANK_RTOL, decoupling_singular_values
from servocon.exceptions import ControlSingularityError

# Times along the maneuver at which Y is evaluated before bracketing (33 = 4 x 8 + 1: every sign change or
# dip wider than a 32nd of the maneuver has a sample on each side; narrower ones are found as minima).
ALONG_SAMPLES = 33
# Absolute tolerance on a refined time, relative to the maneuver's duration (far below what the 1e-6 s that a
# reported time needs, and above the rounding of the equilibrium solve that each evaluation makes).
TIME_RTOL = 1e-12
# A minimum is located to this fraction of the duration: a double root s ~ c (t - t*)^2 is then found below
# RANK_RTOL for c up to ~1e9 per squared duration.
MINIMUM_RTOL = 1e-9
# A sample is a dip when it lies this far (relative) below its larger neighbour; rounding of a constant value
# (eps cond(M) on the scaled Y) stays far below it.
DIP_RTOL = 1e-6
# Relative tolerance for "on the imaginary axis" of zero-dynamics eigenvalues.
STABILITY_RTOL = 1e-8
# An eigenvalue of the pencil this many times larger than every other is an infinite one that rounding made
# finite (beta ~ 1e-8 alpha instead of 0): seen at 6.9e7 beside zeros of magnitude <= 2 on a random 5-dof system.
SPURIOUS_EIGENVALUE_GAP = 1e4
# Verdicts on the internal dynamics from the best to the worst.
SEVERITY = ("none", "stable", "marginal", "undetermined", "unstable")


@dataclass(frozen=True)
class Crossing:
    """A control singularity along the prescribed motion: at ``time`` [s] and ``configuration`` (the static
    equilibrium with the outputs at ``y~(time)``), ``det Y`` changes sign (``kind = "sign change"``) or singular
    value ``p`` of ``Y`` touches zero (``kind = "minimum"``), or (``kind = "kinematic"``, a fully specified
    problem, :mod:`servocon.analysis.actuated`) ``H`` loses rank; ``value`` is that singular value there, scaled by the
    size of ``Y``'s factors."""

    time: float
    configuration: tuple[float, ...]
    kind: str
    value: float

    def describe(self) -> str:
        q = ", ".join(f"{x:.6g}" for x in self.configuration)
        what = "det(H M^-1 B) changes sign" if self.kind == "sign change" else "rank(H M^-1 B) drops"
        if self.kind == "kinematic":  # servocon.analysis.actuated: H itself, of a fully specified problem
            what = "rank H < f (a kinematic singularity)"
        return f"{what} at t = {self.time:.9g} s (q = [{q}], scaled singular value {self.value:.1e})"


def label(time: float) -> str:
    """The key of a point along the motion in ``Analysis.stability_at``."""
    return f"t = {time:.6g} s"


def classify(eigenvalues: np.ndarray) -> str:
    """``none`` (no eigenvalues), ``stable`` (all in the open left half plane), ``unstable`` (one in the right),
    ``marginal`` otherwise; "on the axis" relative to the largest magnitude (:data:`STABILITY_RTOL`)."""
    if eigenvalues.size == 0:
        return "none"
    scale = max(1.0, float(np.max(np.abs(eigenvalues))))
    real = eigenvalues.real / scale
    if np.any(real > STABILITY_RTOL):
        return "unstable"
    if np.all(real < -STABILITY_RTOL):
        return "stable"
    return "marginal"


def without_spurious_infinite(eigenvalues: np.ndarray, free: int) -> np.ndarray:
    """The ``free`` eigenvalues of smallest magnitude where the pencil gave more and the surplus lies beyond
    :data:`SPURIOUS_EIGENVALUE_GAP` times the rest (infinite eigenvalues perturbed by rounding); unchanged
    otherwise (the analysis then notes the mismatch)."""
    if free < 0 or eigenvalues.size <= free:
        return eigenvalues
    ordered = eigenvalues[np.argsort(np.abs(eigenvalues))]
    kept, dropped = ordered[:free], ordered[free:]
    largest_kept = float(np.max(np.abs(kept))) if kept.size else 1.0
    if float(np.min(np.abs(dropped))) > SPURIOUS_EIGENVALUE_GAP * max(largest_kept, 1.0):
        return kept
    return eigenvalues


def verdict_at(problem, equilibrium, free: int) -> tuple[str, np.ndarray | None, str | None]:
    """``(verdict, eigenvalues, note)`` of the zero dynamics linearised at ``equilibrium = (q, u)`` (None: none
    found, the verdict is ``undetermined`` and ``note`` says why)."""
    eigenvalues, note = zero_dynamics(problem, equilibrium)
    if eigenvalues is None:
        return "undetermined", None, note
    eigenvalues = without_spurious_infinite(eigenvalues, free)
    if eigenvalues.size < free:  # finite zeros lost among the infinite ones (terms beyond double precision)
        return (
            "undetermined",
            eigenvalues,
            (
                f"{eigenvalues.size} of the {free} zero-dynamics eigenvalues were told apart from the pencil's "
                "infinite ones; the model's terms span too many orders of magnitude for the rest"
            ),
        )
    return classify(eigenvalues), eigenvalues, None


def worst(verdicts) -> str:
    """The worst of ``verdicts`` in the order of :data:`SEVERITY`."""
    return max(verdicts, key=SEVERITY.index, default="none")


def _signed_value(problem, q: np.ndarray, p: int, signed: bool) -> float:
    """Singular value ``p`` of the scaled ``Y(q)``, times ``sign(det Y)`` where ``signed``."""
    M, _, _, B = problem._dynamics(q)
    values = decoupling_singular_values(problem.output_jacobian(q), M, B)
    s = float(values.singular_values[p - 1])
    return s * float(values.det_sign) if signed else s


def crossings(problem, p: int, equilibria: list) -> list[Crossing]:
    """The control singularities along the motion (module docstring) from the static equilibria ``equilibria``
    at :data:`ALONG_SAMPLES` evenly spaced times (None from where the branch ends: the search stops there)."""
    if p == 0:
        return []
    traj = problem.trajectory
    times = np.linspace(traj.t_start, traj.t_end, len(equilibria))
    known = [i for i, e in enumerate(equilibria) if e is not None]
    known = known[: next((k for k, i in enumerate(known) if i != k), len(known))]  # up to the first gap
    if len(known) < 2:
        return []
    signed = p == problem.n_inputs
    Q = [equilibria[i][0] for i in known]
    t = times[: len(known)]
    s = np.array([_signed_value(problem, q, p, signed) for q in Q])
    duration = max(traj.t_end - traj.t_start, 1.0)
    xtol = TIME_RTOL * duration

    def at(time: float, i: int) -> tuple[np.ndarray | None, float]:
        equilibrium = static_equilibrium(problem, traj(time), q_guess=Q[i])
        if equilibrium is None:
            return None, np.nan
        return equilibrium[0], _signed_value(problem, equilibrium[0], p, signed)

    import scipy.optimize  # here: ~0.5 s to import (with scipy.linalg), and most solves cross nothing

    found: list[Crossing] = []
    for i in np.flatnonzero(s[:-1] * s[1:] < 0):
        when = scipy.optimize.brentq(lambda x, i=i: at(x, i)[1], t[i], t[i + 1], xtol=xtol)
        q, value = at(when, i)
        if q is not None:
            found.append(Crossing(float(when), tuple(float(x) for x in q), "sign change", abs(value)))
    for i in _dips(np.abs(s)):
        if any(t[i - 1] <= c.time <= t[i + 1] for c in found):
            continue  # the dip of a sign change already found
        best = scipy.optimize.minimize_scalar(
            lambda x, i=i: abs(at(x, i - 1)[1]),
            bounds=(t[i - 1], t[i + 1]),
            method="bounded",
            options={"xatol": MINIMUM_RTOL * duration},
        )
        q, value = at(float(best.x), i - 1)
        if q is not None and abs(value) <= RANK_RTOL:
            found.append(Crossing(float(best.x), tuple(float(x) for x in q), "minimum", abs(value)))
    return sorted(found, key=lambda c: c.time)


def _dips(a: np.ndarray) -> np.ndarray:
    """The indices of the samples ``a`` (unsigned values) that are local minima and dip (a value constant along
    the motion, as a cart's is, has none to refine)."""
    lower = (a[1:-1] <= a[:-2]) & (a[1:-1] <= a[2:]) & (a[1:-1] < (1 - DIP_RTOL) * np.maximum(a[:-2], a[2:]))
    return np.flatnonzero(lower) + 1


def stability_along(problem, start, end, found: list[Crossing], free: int) -> tuple[dict, dict, list[str]]:
    """``(stability_at, eigenvalues_at, notes)``: the verdict and eigenvalues of the zero dynamics at the start
    rest, at the end rest and at each crossing (keys ``"start"``, ``"end"``, :func:`label`)."""
    points = {"start": start, "end": end}
    for crossing in found:
        q = np.array(crossing.configuration)
        points[label(crossing.time)] = static_equilibrium(problem, problem.trajectory(crossing.time), q_guess=q)
    stability_at, eigenvalues_at, notes = {}, {}, []
    for where, equilibrium in points.items():
        verdict, eigenvalues, note = verdict_at(problem, equilibrium, free)
        stability_at[where] = verdict
        eigenvalues_at[where] = [] if eigenvalues is None else [complex(z) for z in np.sort_complex(eigenvalues)]
        if note and where != "end":  # the end's note is the analysis' own
            notes.append(f"at the {where}: {note}")
    return stability_at, eigenvalues_at, notes


def stability_note(stability_at: dict) -> str | None:
    """A note naming where the internal dynamics is worse than stable, when the verdicts differ."""
    verdicts = set(stability_at.values())
    if len(verdicts) <= 1:
        return None
    named = ", ".join(f"{verdict} at {where}" for where, verdict in stability_at.items() if verdict != "stable")
    return f"the internal dynamics differs along the motion ({named}); the verdict is the worst one, {worst(verdicts)}."


@dataclass(frozen=True)
class AlongMotion:
    """What :func:`examine` found: the crossings, the verdict at each examined point, and notes; ``samples``: the
    static equilibria ``(q, u)`` (rows) at the :data:`ALONG_SAMPLES` times where all were found (they start the
    quick check of other data, :func:`route_key`)."""

    crossings: tuple[Crossing, ...]
    stability_at: dict
    notes: tuple[str, ...]
    samples: np.ndarray | None = field(default=None, compare=False, repr=False)

    @property
    def stability(self) -> str:
        """The worst verdict seen (``none`` where nothing was examined: a flat problem)."""
        return worst(self.stability_at.values())

    @property
    def route_key(self) -> tuple[str, bool]:
        """What a route choice rests on: the worst verdict and whether the motion crosses a singularity."""
        return self.stability, bool(self.crossings)


def structure_of(analysis) -> tuple[int, int, bool]:
    """``(p, free, flat)`` of the system the solvers step, on which :func:`examine` works: the rank of its ``Y``
    (``p + n_c`` with passive constraints), the internal states and flatness."""
    return analysis.solved_rank, analysis.internal_dynamics_dim, analysis.flat


def examination_key(p: int, free: int, flat: bool) -> tuple:
    """The key under which :func:`examine` keeps its examination in a problem's data cache."""
    return ("along motion", p, free, flat)


def examine(problem, p: int, free: int, flat: bool) -> AlongMotion:
    """The crossings along the motion and the internal dynamics at the rests and at them, for ``problem``'s own
    parameter values and maneuver, given the structure ``p``, ``free`` (internal states) and ``flat``; kept in
    the problem's data cache (the analysis and the route choice ask for the same)."""
    return problem.data_cache.get(examination_key(p, free, flat), lambda: _examined(problem, p, free, flat))


def _examined(problem, p: int, free: int, flat: bool) -> AlongMotion:
    equilibria = equilibria_along_motion(problem, ALONG_SAMPLES)
    found = tuple(crossings(problem, p, equilibria))
    samples = None
    if all(e is not None for e in equilibria):
        samples = np.array([np.concatenate(e) for e in equilibria])
    if flat:
        return AlongMotion(found, {}, (), samples)
    stability_at, _, notes = stability_along(problem, equilibria[0], equilibria[-1], list(found), free)
    note = stability_note(stability_at)
    return AlongMotion(found, stability_at, (*notes, *([note] if note else [])), samples)


def route_key(problem, analysis, reference: AlongMotion | None = None) -> tuple[str, bool]:
    """:attr:`AlongMotion.route_key` of ``problem``'s own values on the structure of ``analysis`` (that of a
    problem of the same model, outputs and zero pattern), kept in the problem's data cache: from the samples of
    ``reference`` (the examination of other data of this structure) by :func:`quick_route_key` where that
    decides, else by :func:`examine`."""
    p, free, flat = structure_of(analysis)

    def decided():
        quick = None if reference is None else quick_route_key(problem, p, free, flat, reference)
        return quick if quick is not None else examine(problem, p, free, flat).route_key

    return problem.data_cache.get(("route key", p, free, flat), decided)


def quick_route_key(problem, p: int, free: int, flat: bool, reference: AlongMotion) -> tuple[str, bool] | None:
    """The route key of ``problem``'s own values from the samples of ``reference``
    (:mod:`servocon.analysis.recheck`): the equilibria followed to these values by one batched Newton, ``Y``
    along them in one call, the zero dynamics at the two rests; None where :func:`examine` must decide (a sample
    not followed, a sign change or a dip between samples: a crossing may lie there)."""
    if reference.samples is None:
        return None
    Z = recheck.followed_samples(problem, reference.samples)
    if Z is None:
        return None
    f = problem.n_coordinates
    if p > 0:
        s = recheck.signed_values(problem, Z[:, :f], p, p == problem.n_inputs)
        if not np.all(np.isfinite(s)) or np.any(s[:-1] * s[1:] < 0) or _dips(np.abs(s)).size:
            return None
    if flat:
        return "none", False
    rests = {"start": (Z[0, :f], Z[0, f:]), "end": (Z[-1, :f], Z[-1, f:])}
    return worst(verdict_at(problem, rest, free)[0] for rest in rests.values()), False


def decide_route_keys(problems: list, analysis, reference: AlongMotion | None) -> None:
    """:func:`route_key` of many ``problems`` (other data of ``analysis``'s structure, as a plan's runs), by
    :func:`quick_route_key` over chunks of runs at once: one batched Newton and one mapped ``Y`` per chunk
    (:func:`servocon.analysis.recheck.followed_samples_many`).  Each decided key is the one
    :func:`quick_route_key` gives the run alone, kept in its data cache; runs the quick check does not decide
    are left to :func:`route_key` (which then examines them)."""
    if reference is None or reference.samples is None or not problems:
        return
    p, free, flat = structure_of(analysis)
    key = ("route key", p, free, flat)
    waiting = [problem for problem in problems if key not in problem.data_cache]
    for first in range(0, len(waiting), recheck.CHUNK):
        chunk = waiting[first : first + recheck.CHUNK]
        padded = chunk + chunk[-1:] * (recheck.CHUNK - len(chunk))  # one map size for every chunk
        try:
            followed = recheck.followed_samples_many(padded, reference.samples)[: len(chunk)]
        except np.linalg.LinAlgError:
            continue  # a singular stacked solve: each run of the chunk is checked alone
        done = [(problem, Z) for problem, Z in zip(chunk, followed, strict=True) if Z is not None]
        if not done:
            continue
        f = chunk[0].n_coordinates
        S = reference.samples.shape[0]
        if p > 0:
            Q = np.array([Z[:, :f] for _, Z in done] + [done[-1][1][:, :f]] * (recheck.CHUNK - len(done)))
            values = recheck.signed_values_many(
                [problem for problem, _ in done] + [done[-1][0]] * (recheck.CHUNK - len(done)),
                Q.reshape(recheck.CHUNK, S, f),
                p,
                p == chunk[0].n_inputs,
            )
        for j, (problem, Z) in enumerate(done):
            if p > 0:
                s = values[j]
                if not np.all(np.isfinite(s)) or np.any(s[:-1] * s[1:] < 0) or _dips(np.abs(s)).size:
                    continue
            if flat:
                decided = ("none", False)
            else:
                rests = ((Z[0, :f], Z[0, f:]), (Z[-1, :f], Z[-1, f:]))
                decided = (worst(verdict_at(problem, rest, free)[0] for rest in rests), False)
            problem.data_cache.get(key, lambda decided=decided: decided)


# The data-cache key that marks a problem whose analysis was adopted from a plan of another parameter set.
ADOPTED = ("analysis adopted from a plan",)


def own_analysis(problem):
    """``problem``'s analysis computed for its own values (its cached one unless a plan lent it another set's)."""
    if problem._analysis is not None and ADOPTED not in problem.data_cache:
        return problem._analysis

    def analyzed():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # warned by analyze() when the user calls it
            return problem.analyze()

    return problem.data_cache.get(("own analysis",), analyzed)


def refuse_crossings(problem, found) -> None:
    """Raise :class:`ControlSingularityError` at the first crossing in ``found`` (a route that steps through the
    motion cannot pass one: the inputs it computes would be unbounded there)."""
    if not found:
        return
    first = found[0]
    raise ControlSingularityError(
        f"The prescribed motion of '{problem.name}' crosses a control singularity: {first.describe()}"
        + (f" (and {len(found) - 1} more)" if len(found) > 1 else "")
        + ". There the inputs lose their action on the outputs and a causal inverse has unbounded inputs. Choose "
        "another output point (one whose Y keeps its sign along the motion), another trajectory, or "
        "formulation='stable-inversion' where the internal dynamics is unstable."
    )
