"""When a numerical rank decision of the analysis can be trusted, and refusing to act on one that cannot.

The derivative-array test (:mod:`servocon.analysis.structure`) decides ranks by counting the singular values of
the equilibrated Jacobian above ``threshold = 100 max(rows, cols) eps ||J||``
(:func:`servocon.solvers.array.rank_threshold`).  A decision is *certain* when

* every dropped singular value is at most :data:`DROPPED_MAX` x threshold,
* every kept one at least :data:`KEPT_MIN` x threshold, and at least :data:`RESIDUAL_MARGIN` times what
  the remaining inconsistency of the test point (the Gauss-Newton residual, relative to ``||J||``) could
  lift a vanishing singular value to.

What "certain" cannot mean: a true singular value far below rounding (a structure that differs from the
computed one by 1e-20) is invisible to any double-precision test; certain says the decision has margins
far beyond the rounding level measured on this project's models, not that the model is generic.

Measured (equilibrated arrays at the consistent test point; units of the threshold): the dropped singular
values of every correctly classified model lie at <= 2.5e-4 (crane, arm, two-mass, three-mass,
flexible-joint, chains n <= 10, damped chains), i.e. at rounding; the smallest kept ones at 9e7 (crane),
7.7e9 (arm), 5.6e4 (flexible-joint, 3 links), 567 (8-mass chain, level 16), 35 (n = 9), 2.2 (n = 10).
The wrong verdicts (chains n >= 11) all have singular values within a factor 2 of the threshold on both
sides (kept 1.0-1.1, dropped 0.5-0.99).  The bounds below therefore keep two decades on each side of the
threshold (a gap of >= 1e4 between kept and dropped) and four decades above the rounding level seen.
With them the derivative-array test alone (``analyze(..., exact=False)``) is certain on the chains up to
n = 7 and refuses n = 8 ... 14 (right up to n = 10, wrong beyond); the shipped nonlinear models are
certain.  Linear models do not depend on this: they are analysed exactly (:mod:`servocon.analysis.linear`).
"""

from __future__ import annotations

from servocon.exceptions import UncertainAnalysisError
from servocon.solvers.array import RankDecision

# A kept singular value must be this many thresholds above the threshold (two decades; measured >= 567 on
# every certain verdict above, 1.0-1.1 on the wrong ones).
KEPT_MIN = 1e2
# A dropped singular value must be this far below it (measured <= 2.5e-4: rounding; 0.5-0.99 on the wrong ones).
DROPPED_MAX = 1e-2
# A kept singular value must exceed the point's relative Gauss-Newton residual x ||J|| by this factor: off
# the consistent manifold, singular values that vanish on it grow in proportion to the distance.  Measured
# ratios on right verdicts: >= 40 (flexible-joint n = 3, level 4: residual 1.3e-9 at the rounding floor of
# the high derivatives; 7-mass chain, level 11); 5.6 on the 8-mass chain (exact=False), which is refused.
RESIDUAL_MARGIN = 1e1
# Doubtful decisions listed by name in the messages (the rest are counted).
LISTED_DOUBTS = 4


def doubt(name: str, decision: RankDecision, residual: float) -> str | None:
    """Why ``decision`` is not certain, or None when it is."""
    kept_clear = decision.rank == 0 or (
        decision.kept >= KEPT_MIN and decision.kept * decision.threshold >= RESIDUAL_MARGIN * residual * decision.scale
    )
    if kept_clear and decision.dropped <= DROPPED_MAX:
        return None
    return (
        f"{name}: rank {decision.rank} with the smallest kept singular value at {decision.kept:.3g} and the largest "
        f"dropped one at {decision.dropped:.3g} times the threshold {decision.threshold:.3g} (certain needs "
        f">= {KEPT_MIN:g} and <= {DROPPED_MAX:g}; the point's residual is {residual:.2g})"
    )


def assess(levels: list[tuple[int, dict[str, RankDecision], float]]) -> tuple[dict[str, float], list[str]]:
    """``(rank_gaps, doubts)`` of the derivative-array levels ``(level, decisions, residual)``.

    ``rank_gaps`` holds the kept/dropped ratio of every decision that dropped and kept singular values.
    """
    gaps: dict[str, float] = {}
    doubts: list[str] = []
    for level, decisions, residual in levels:
        for key, decision in decisions.items():
            name = f"array level {level} rank({key})"
            if decision.dropped > 0 and decision.rank > 0:
                gaps[name] = decision.gap
            reason = doubt(name, decision, residual)
            if reason:
                doubts.append(reason)
    return gaps, doubts


def summary(doubts: list[str]) -> list[str]:
    """The first :data:`LISTED_DOUBTS` doubts and a count of the rest."""
    if len(doubts) <= LISTED_DOUBTS:
        return list(doubts)
    return doubts[:LISTED_DOUBTS] + [f"... and {len(doubts) - LISTED_DOUBTS} more rank decisions as close"]


def require_certain(analysis, trust_analysis: bool) -> None:
    """Raise :class:`UncertainAnalysisError` unless the analysis is certain or the caller trusts it anyway."""
    if analysis.certain or trust_analysis:
        return
    raise UncertainAnalysisError(
        f"The analysis of '{analysis.model}' (index {analysis.index}, "
        f"{'flat' if analysis.flat else f'{analysis.internal_dynamics_dim} internal states'}) rests on rank "
        f"decisions too close to call in double precision: {'; '.join(analysis.uncertainty)}. A solve built on it "
        f"may be wrong without any residual showing it. If you know the structure is right (e.g. from a closed "
        f"form), pass trust_analysis=True to solve(); otherwise rescale the model (units near 1), use fewer "
        f"degrees of freedom, or write the model with constant M, B, H and linear forces so it is analysed exactly."
    )
