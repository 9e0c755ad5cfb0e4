"""The analysis of a model with passive constraints ``c(q) = 0``, in the constrained space.

servocon solves such a model as its augmented model: inputs ``[u, lambda]``, input matrix ``[B, -C^T]``
(``C = dc/dq``), servo-constraints ``[Phi; c] = [y~; 0]`` (:mod:`servocon.problem.constrained`).  The analysis of
:mod:`servocon.analysis.structure` runs on that system; this module states its verdicts for the constrained one.

With ``H`` the output Jacobian, the decoupling matrix of the augmented system is::

    Y_a = [H; C] M^-1 [B, -C^T] = [[H M^-1 B, -H M^-1 C^T], [C M^-1 B, -S]],    S = C M^-1 C^T.

``S`` is invertible when ``C`` has full rank ``n_c`` (``M`` is positive definite), and the Schur complement of
``-S`` in ``Y_a`` is ``H M^-1 B - H M^-1 C^T S^-1 C M^-1 B = H P M^-1 B`` with the (``M``-orthogonal)
projector ``P = I - M^-1 C^T S^-1 C`` onto the accelerations ``C q'' = 0`` that keep the constraints.  So
``rank Y_a = n_c + rank(H P M^-1 B)``: the constrained ``p`` is the augmented rank minus ``n_c``, and so are
``m`` and ``f`` (``f = n - n_c``).  The index, the flatness order, the internal dynamics (its dimension and
the zero dynamics' eigenvalues, linearised with the geometric stiffness ``-d(C^T lambda_0)/dq`` of the static
reactions, which the linearisation of ``[B, -C^T] [u; lambda]`` contains) are those of the augmented DAE,
which is the constrained system's DAE itself.  See docs/analysis.md, "Passive constraints".
"""

from __future__ import annotations

import numpy as np

from servocon.exceptions import ModelError
from servocon.model.constraints import CONSTRAINT_RANK_RTOL, configuration_text


def realization(p: int, m: int) -> str:
    """Sect. 3.2: ``p = m`` orthogonal, ``p = 0`` tangential, else mixed."""
    if p == m:
        return "orthogonal"
    return "tangential" if p == 0 else "mixed"


def in_constrained_space(problem, fields: dict) -> dict:
    """The fields of an :class:`~servocon.analysis.structure.Analysis` of the solved (augmented) system,
    ``f = n``, ``m = m + n_c``, ``p = p + n_c``, stated for the constrained system: ``f = n - n_c``, ``m``,
    ``p = rank(H P M^-1 B)`` (the ranks and their range less ``n_c``), the realization from ``p`` against
    ``m``, and ``n_constraints``.  Unchanged (but the realization) for a model without constraints."""
    n_c = len(problem.model.reactions)
    fields = dict(fields)
    for key in ("f", "m", "p"):
        fields[key] -= n_c
    fields["p_range"] = tuple(int(r) - n_c for r in fields.get("p_range", (n_c, n_c)))
    if fields.get("p_symbolic") is not None:
        fields["p_symbolic"] -= n_c
    fields.setdefault("realization", realization(fields["p"], fields["m"]))  # a fully specified one is its own
    fields["n_constraints"] = n_c
    return fields


def constrained_rows(analysis) -> list[tuple[str, object]]:
    """The rows of the analysis table that a constrained model adds: its coordinates and constraints."""
    if not analysis.n_constraints:
        return []
    return [("coordinates n", analysis.n), ("passive constraints n_c", analysis.n_constraints)]


def constraint_rank_check(problem):
    """``check(t, q)``, which refuses (ModelError) the configuration ``q`` at time ``t`` of the prescribed motion
    where ``C = dc/dq`` has lost rank, naming the time, the configuration and the rank: the reactions are not
    unique there and the degrees of freedom change.  Called on the analysis' samples in their order, so that it
    refuses at the first such sample, before a search for the next configuration starts from a singular one.
    Nothing for a model without constraints."""
    model = problem.model
    n_c = len(model.reactions)
    # Each constraint's gradient measured against its largest size at the samples so far: a rank relative to the
    # largest singular value at one configuration cannot see a single gradient vanish (1e-16 has "rank 1").
    sizes = np.zeros(n_c)

    def check(t: float, q: np.ndarray) -> None:
        if not n_c:
            return
        C = problem.output_jacobian(q)[-n_c:]
        finite = bool(np.all(np.isfinite(C)))
        if finite:
            np.maximum(sizes, np.linalg.norm(C, axis=1), out=sizes)
        scaled = C / np.where(sizes > 0, sizes, 1.0)[:, None]
        rank = int(np.sum(np.linalg.svd(scaled, compute_uv=False) > CONSTRAINT_RANK_RTOL)) if finite else 0
        if rank < n_c:
            raise ModelError(
                f"The constraints of '{problem.name}' lose rank along the prescribed motion: at t = {t:.6g} s, "
                f"q = {configuration_text(model, q)}, C = dc/dq has rank {rank} of n_c = {n_c} (the mechanism "
                "passes a singular position, where its reactions are not unique and its degrees of freedom "
                "change). Keep the motion away from that position, or write the model in coordinates in which "
                "its constraints stay independent."
            )

    return check
