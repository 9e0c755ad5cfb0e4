"""Structural analysis of a servo-constraint problem.

What :func:`analyze` computes, and how:

* **Realization** (eq. 9-10): ``p = rank(Y)``, ``Y = H M^-1 B``, by SVD, with
  singular values measured against the sizes of Y's factors (tolerance
  :data:`servocon.analysis.singularity.RANK_RTOL`, see :mod:`servocon.analysis.singularity`) at configurations on
  the servo-constraint manifold along the prescribed motion and at random
  perturbations of them; for small models (f <= 4) also symbolically, as the
  rank of the numerator ``H adj(M) B`` simplified by sympy.  ``p = m``:
  orthogonal, ``0 < p < m``: mixed, ``p = 0``: tangential.  The necessary
  condition ``m <= (f + p) / 2`` (Sect. 3.3) is checked.
* **Linear time-invariant problems** (constant ``M``, ``B``, ``H``, affine forces) are classified
  exactly from their transfer function instead (:mod:`servocon.analysis.linear`); the rest of this
  list describes the numeric path for all other problems.
* **Index, flatness, internal dynamics** by rank tests on the derivative
  array of DAE (11) (Campbell & Gear 1995, the paper's ref. [24]) with exact
  AD Jacobians.  The tests are made at a *consistent* point of the array at a
  time inside the maneuver, found by Gauss-Newton from the configuration on
  the servo-constraint manifold, and after row/column equilibration of the
  Jacobian (at inconsistent points, or without equilibration, the ranks are
  wrong for nonlinear models such as the crane).  At level ``j``, with
  ``J = dF_j/dz`` split into the columns of ``x`` and of ``w = (x', ...)``:

  - the number of free states is ``d_j = n - (rank J - rank J_w)``;
  - the array determines ``x'`` (is *1-full*) iff
    ``rank J_w - rank J_(w without x') = n``; the least such ``j`` is the
    differentiation index;
  - the problem is flat of order ``r`` iff ``d_r = 0`` (all of ``q, v, u`` are
    fixed by ``y~ ... y~^(r)``, eq. 21); then index = ``r + 1``.

  Each rank decision keeps its singular values; :mod:`servocon.analysis.certainty` marks the verdict
  ``certain = False`` when one is too close to the threshold to trust.
  Limits: the result holds at the tested point; singular configurations
  (e.g. a crane rope exactly vertical at rest) can show other ranks, which is
  why the test point lies inside the maneuver.  Levels are tried up to
  ``2 f + 2``.
* **Control singularities at rest**: ``rank Y`` at the static equilibria at
  the start and the end of the motion; below ``p`` it is noted and warned
  (solve() refuses such problems).
* **Stability of the internal dynamics**: the DAE (11) is linearised at the
  static equilibrium with the outputs at rest at their final values, on the
  branch of equilibria followed from the start of the motion through its
  outputs (``Analysis.rest_configuration``, ``rest_inputs``); the
  finite generalized eigenvalues of the pencil ``(A, E)`` are the invariant
  zeros of the linearised system, i.e. the eigenvalues of its zero dynamics.
  All with negative real part: ``stable``; some on the imaginary axis:
  ``marginal``; some positive: ``unstable`` (non-minimum phase).  Their number
  is checked against ``d``.
"""

from __future__ import annotations

import json
import warnings
from dataclasses import asdict, dataclass, field

import numpy as np

from servocon.analysis import along, certainty
from servocon.analysis.actuated import ACTUATION_NOTES, actuated_analysis
from servocon.analysis.along import Crossing
from servocon.analysis.array_ranks import derivative_array_test
from servocon.analysis.constrained import constrained_rows, constraint_rank_check, in_constrained_space
from servocon.analysis.linear import linear_structure
from servocon.analysis.rest import equilibria_along_motion, rest_equilibria, rest_singularity_notes, zero_dynamics
from servocon.analysis.singularity import RANK_RTOL, decoupling_rank, mass_matrix_rank
from servocon.analysis.symbolic_rank import symbolic_rank
from servocon.exceptions import (
    ConvergenceError,
    RealizationError,
    ServoconError,
    ServoconWarning,
    UncertainAnalysisError,
)

# Configurations along the maneuver at which rank(Y) is sampled.
RANK_SAMPLES_ALONG_MOTION = 9
RANDOM_RANK_SAMPLES = 8
# Where inside the maneuver the derivative-array test is made (fraction of tau).
TEST_POINT_FRACTION = 0.4


@dataclass
class Analysis:
    """Result of :func:`analyze`; ``str()`` prints it as a table, ``to_json()`` serialises it."""

    model: str
    f: int
    m: int
    p: int
    realization: str
    index: int
    flat: bool
    flatness_order: int | None
    internal_dynamics_dim: int
    internal_dynamics: str
    zero_dynamics_eigenvalues: list[complex] = field(default_factory=list)
    p_symbolic: int | None = None
    p_range: tuple[int, int] = (0, 0)
    test_time: float = 0.0
    free_states_by_level: list[int] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    # False when a rank decision was too close to call (see ``rank_gaps``); solve() then refuses to act on it.
    certain: bool = True
    # Why the analysis is uncertain, one line per doubtful decision.
    uncertainty: list[str] = field(default_factory=list)
    # The singular-value gap (ratio of the last kept to the first dropped singular value) of each rank
    # decision, by name ("Y", "array level 3", ...).
    rank_gaps: dict[str, float] = field(default_factory=dict)
    # The rest configuration (and inputs) at which the zero dynamics was linearised.
    rest_configuration: list[float] | None = None
    rest_inputs: list[float] | None = None
    # The control singularities along the motion (servocon.analysis.along); solve() refuses them up front.
    crossings: list[Crossing] = field(default_factory=list)
    # The verdict on the internal dynamics where it was examined: "start", "end" and each crossing ("t = ... s").
    stability_at: dict[str, str] = field(default_factory=dict)
    # Table 1 of the paper: "underactuated", "fully actuated" or "overactuated" (servocon.analysis.actuated).
    actuation: str = "underactuated"
    # Passive constraints c(q) = 0: f, m and p above are those of the constrained system (f = n - n_c degrees of
    # freedom, p = rank(H P M^-1 B)); the solved (augmented) system has n coordinates, m + n_c inputs and
    # rank p + n_c (servocon.analysis.constrained).
    n_constraints: int = 0

    @property
    def n(self) -> int:
        """The number of coordinates, ``f + n_c``."""
        return self.f + self.n_constraints

    @property
    def solved_inputs(self) -> int:
        """The inputs of the system the solvers step: ``m`` and the ``n_c`` reactions."""
        return self.m + self.n_constraints

    @property
    def solved_rank(self) -> int:
        """``rank([H; C] M^-1 [B, -C^T]) = p + n_c``: the rank of Y of the system the solvers step."""
        return self.p + self.n_constraints

    @property
    def fully_specified(self) -> bool:
        """Whether the outputs fix the whole configuration (``m >= f``, ``f`` outputs): no internal dynamics."""
        return self.actuation != "underactuated"

    def to_dict(self) -> dict:
        data = asdict(self)
        data["zero_dynamics_eigenvalues"] = [[float(z.real), float(z.imag)] for z in self.zero_dynamics_eigenvalues]
        data["p_range"] = list(self.p_range)
        return data

    def to_json(self, **kwargs) -> str:
        return json.dumps(self.to_dict(), **kwargs)

    def __str__(self) -> str:
        rows = self._rows()
        width = max(len(r[0]) for r in rows)
        lines = [f"{k:<{width}}  {v}" for k, v in rows]
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)

    def _repr_html_(self) -> str:
        """The rows of ``str()`` as an HTML table, for Jupyter."""
        from servocon.results.display import html_table

        return html_table("Analysis", [*self._rows(), *(("warning", w) for w in self.warnings)])

    def _rows(self) -> list[tuple[str, object]]:
        eig = ", ".join(f"{z.real:.4g}{z.imag:+.4g}j" for z in self.zero_dynamics_eigenvalues) or "-"
        rows = [
            ("model", self.model),
            *constrained_rows(self),
            ("degrees of freedom f", self.f),
            ("inputs / outputs m", f"{self.m} inputs, {self.f} outputs" if self.m > self.f else self.m),
            (
                "p = rank(H P M^-1 B)" if self.n_constraints else "p = rank(H M^-1 B)",
                f"{self.p}" + (f" (symbolic: {self.p_symbolic})" if self.p_symbolic is not None else ""),
            ),
            ("actuation", self.actuation + ACTUATION_NOTES.get(self.actuation, "")),
            ("realization", self.realization),
            ("index of DAE (11)", self.index),
            ("differentially flat", "yes" if self.flat else "no"),
            ("flatness order r", self.flatness_order if self.flatness_order is not None else "-"),
            ("internal dynamics dimension", self.internal_dynamics_dim),
            ("internal dynamics", self.internal_dynamics),
            ("zero-dynamics eigenvalues", eig),
            (
                "linearised at rest at q",
                "-" if self.rest_configuration is None else ", ".join(f"{x:.6g}" for x in _rest_shown(self)),
            ),
            ("internal dynamics at", ", ".join(f"{k}: {v}" for k, v in self.stability_at.items()) or "-"),
            ("control singularities", "; ".join(c.describe() for c in self.crossings) or "none along the motion"),
            ("certain", "yes" if self.certain else "NO: " + "; ".join(self.uncertainty)),
        ]
        return rows


def _rest_shown(analysis: Analysis) -> list[float]:
    """The rest configuration without rounding noise relative to its largest entry (crane2d's theta came out
    as -1.3e-82)."""
    from servocon.results.display import without_noise

    q = analysis.rest_configuration
    return list(without_noise(q, max((abs(x) for x in q), default=0.0)))


def _motion_configurations(problem, equilibria) -> list[np.ndarray]:
    """Configurations with the outputs on the prescribed motion at the samples: the static equilibria
    followed along it where they exist (physical ones: a Gauss-Newton search for Phi(q) = y~ alone moves
    a pendulum's angle by many turns over a cart's maneuver), else the configuration with those outputs
    nearest the previous sample."""
    traj = problem.trajectory
    configurations = []
    guess = None
    times = np.linspace(traj.t_start, traj.t_end, len(equilibria))
    check = constraint_rank_check(problem)  # passive constraints: refused where C loses rank
    for t, y, equilibrium in zip(times, traj(times), equilibria, strict=True):
        guess = equilibrium[0] if equilibrium is not None else problem.configuration_for_output(y, guess)
        check(t, guess)
        configurations.append(guess)
    return configurations


def _decoupling_rank(problem, configurations) -> tuple[int, tuple[int, int], list[str], float]:
    """``p = rank Y`` (the largest rank seen), its range, notes, and the singular-value gap of the sample
    that decided ``p`` (the clearest one).  Ranks are scaled by the sizes of Y's factors
    (:mod:`servocon.analysis.singularity`), so a Y that vanishes is seen even when it is 1 x 1."""
    rng = np.random.default_rng(0)  # fixed seed: the analysis is reproducible
    samples = list(configurations)
    for _ in range(RANDOM_RANK_SAMPLES):
        base = samples[rng.integers(len(configurations))]
        samples.append(base + 0.1 * (1 + np.abs(base)) * rng.standard_normal(base.shape))
    ranks, gaps = [], []
    for q in samples:
        M, _, _, B = problem._dynamics(q)
        if mass_matrix_rank(M) < problem.n_coordinates:
            continue  # random sample hit a singular configuration; not informative
        rank, gap = decoupling_rank(problem.output_jacobian(q), M, B, RANK_RTOL)  # Y, eq. (9)
        ranks.append(rank)
        gaps.append(gap)
    notes = []
    on_motion = ranks[: len(configurations)]
    if min(on_motion) != max(ranks):
        notes.append(
            f"rank(H M^-1 B) varies between {min(ranks)} and {max(ranks)} over the sampled configurations; "
            f"the realization changes along the motion (control singularity)."
        )
    p = max(ranks)
    return p, (min(ranks), p), notes, max(g for r, g in zip(ranks, gaps, strict=True) if r == p)


def analyze(problem, max_level: int | None = None, exact: bool = True) -> Analysis:
    """Classify the servo-constraint problem (see the module docstring).

    Linear time-invariant problems are analysed in exact arithmetic (:mod:`servocon.analysis.linear`)
    unless ``exact=False``; the others by the derivative-array rank tests, whose verdict is marked
    ``certain = False`` when a rank decision is too close to call (:mod:`servocon.analysis.certainty`).

    Raises :class:`RealizationError` when the servo-constraints cannot be
    realized by the inputs.  Emits :class:`ServoconWarning` for non-minimum
    phase (unstable internal dynamics) and control singularities.
    """
    f, m = problem.n_coordinates, problem.n_inputs  # of the solved system (augmented by passive constraints)
    if m >= f:  # f outputs fix the configuration: eqs. (4)-(7) pointwise, no derivative array
        analysis = Analysis(**in_constrained_space(problem, actuated_analysis(problem)))
        for note in analysis.warnings:
            warnings.warn(note, ServoconWarning, stacklevel=2)
        return analysis
    notes: list[str] = []
    equilibria = equilibria_along_motion(problem, RANK_SAMPLES_ALONG_MOTION)
    configurations = _motion_configurations(problem, equilibria)
    p, p_range, rank_notes, gap_Y = _decoupling_rank(problem, configurations)
    notes += rank_notes
    rank_gaps = {"Y": gap_Y}
    start, rest = rest_equilibria(equilibria)
    rests = {label: e[0] for label, e in (("start", start), ("end", rest)) if e is not None}
    rest_notes, rest_gaps = rest_singularity_notes(problem, p, rests)
    notes += rest_notes
    rank_gaps.update(rest_gaps)
    p_symbolic = symbolic_rank(problem)
    if p_symbolic is not None and p_symbolic != p:
        notes.append(f"symbolic rank(H M^-1 B) = {p_symbolic} differs from the numerical rank {p} at the samples.")
    if 2 * m > f + p:  # the same inequality in the constrained space: 2 (m - n_c) > (f - n_c) + (p - n_c)
        n_c = problem.model.n_constraints
        fc, mc, pc = f - n_c, m - n_c, p - n_c
        raise RealizationError(
            f"The servo-constraints of '{problem.name}' cannot be realized: with f = {fc}, m = {mc} and "
            f"p = rank(H {'P ' if n_c else ''}M^-1 B) = {pc}, the {mc - pc} tangentially realized outputs need at "
            f"least as many unspecified directions (f - m = {fc - mc}), i.e. m <= (f + p)/2 (Sect. 3.3). Use fewer "
            f"outputs, outputs the inputs act on directly, or more degrees of freedom."
        )
    traj = problem.trajectory
    t_test = traj.t_start + TEST_POINT_FRACTION * (traj.t_end - traj.t_start)
    q_test = configurations[int(round(TEST_POINT_FRACTION * (len(configurations) - 1)))]
    max_level = 2 * f + 2 if max_level is None else max_level
    linear = linear_structure(problem, max_level) if exact else None
    gaps, doubts = {}, []
    if linear is not None:
        index, order, free = linear.index, linear.flatness_order, linear.internal_dynamics_dim
        free_by_level = linear.free_states_by_level
    else:
        try:
            index, order, free, free_by_level, levels = derivative_array_test(problem, q_test, t_test, max_level)
        except ServoconError:
            raise
        except RuntimeError as exc:  # CasADi evaluation failures
            raise ConvergenceError(f"The derivative-array test of '{problem.name}' failed: {exc}") from exc
        gaps, doubts = certainty.assess(levels)
    if index is None and doubts:
        raise UncertainAnalysisError(
            f"The derivative-array test of '{problem.name}' found no index up to level {max_level}, but its rank "
            f"decisions are too close to call in double precision: {'; '.join(certainty.summary(doubts))}."
        )
    if index is None:
        raise RealizationError(
            f"The servo-constraints of '{problem.name}' cannot be realized: the derivative array of DAE (11) "
            f"does not determine the inputs up to level {max_level} (index > {max_level}). The inputs do not "
            f"influence the outputs; choose other outputs or inputs."
        )
    if linear is None and p == m and (index, free) != (3, 2 * (f - m)):
        # Y regular (orthogonal realization): every output has relative degree 2, so DAE (11) has index 3 and
        # 2 (f - m) internal states (Sect. 3).  An array test that says otherwise decided a rank double precision
        # could not resolve (the cart-pendulum with gravity * 1e6 gave "index 5, flat").
        raise UncertainAnalysisError(
            f"The derivative-array test of '{problem.name}' gives index {index} with {free} free states, but Y = "
            f"H M^-1 B has full rank {m} (orthogonal realization), for which DAE (11) has index 3 and {2 * (f - m)} "
            f"internal states: its rank decisions lie beyond double precision here. Express the model in units in "
            f"which its terms are nearer 1."
        )
    flat = free == 0
    if flat and order is not None and index != order + 1:
        notes.append(f"flatness order r = {order} but index {index} != r + 1; the test point may be singular.")
    eigenvalues, eig_note = (linear.zeros, None) if linear is not None else zero_dynamics(problem, rest)
    if eigenvalues is None:
        eigenvalues = np.zeros(0)
        if not flat:
            notes.append(eig_note)
    else:
        eigenvalues = along.without_spurious_infinite(eigenvalues, free)
        if eigenvalues.size != free:
            notes.append(
                f"the linearised zero dynamics has {eigenvalues.size} eigenvalues but the derivative array "
                f"leaves {free} free states; the rest configuration may be singular."
            )
    if linear is not None:  # constant Y (no crossings), one rest; exact on the imaginary axis
        motion = along.AlongMotion((), {} if flat else {"start": linear.stability, "end": linear.stability}, ())
    else:
        motion = along.examine(problem, p, free, flat)
    notes += [*motion.notes, *(f"control singularity along the motion: {c.describe()}." for c in motion.crossings)]
    stability = motion.stability
    if doubts:
        notes.append(f"the analysis is uncertain (solve() refuses it): {'; '.join(certainty.summary(doubts))}.")
    if stability == "unstable":
        notes.append(
            "the internal dynamics is unstable: the problem is non-minimum phase. The feedforward computed by "
            "forward integration (ODE 13 or DAEs 15/18) grows without bound; change the outputs (e.g. a point "
            "nearer the actuated joint) or the design of the system."
        )
    fields = dict(
        model=problem.name,
        f=f,
        m=m,
        p=p,
        index=index,
        flat=flat,
        flatness_order=order if flat else None,
        internal_dynamics_dim=free,
        internal_dynamics=stability,
        zero_dynamics_eigenvalues=[complex(z) for z in np.sort_complex(eigenvalues)],
        p_symbolic=p_symbolic,
        p_range=p_range,
        test_time=float(t_test),
        free_states_by_level=free_by_level,
        warnings=notes,
        certain=not doubts,
        uncertainty=certainty.summary(doubts),
        rank_gaps={**rank_gaps, **gaps},
        rest_configuration=None if rest is None else [float(x) for x in rest[0]],
        rest_inputs=None if rest is None else [float(x) for x in rest[1]],
        crossings=list(motion.crossings),
        stability_at=motion.stability_at,
    )
    analysis = Analysis(**in_constrained_space(problem, fields))
    for note in notes:
        warnings.warn(note, ServoconWarning, stacklevel=2)
    return analysis
