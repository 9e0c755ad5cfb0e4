"""A run's route, verdicts and result depend only on its own inputs, not on what ran before in the process.

Plans are shared between parameter values of one structure; the verdicts a route rests on (the internal
dynamics at the rests, crossings along the motion) are checked for each run's values
(:func:`servocon.analysis.along.route_key`).  The cart-pendulum is marginal at a = 0.5 and 0.6 and unstable at
a = 0.9; the arm is marginal at kappa = 0.3 and unstable at 0.45.
"""

from __future__ import annotations

import json
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import servocon

CALLS = [("cart-pendulum", "a", 0.5), ("cart-pendulum", "a", 0.9), ("cart-pendulum", "a", 0.6),
         ("arm", "kappa", 0.3), ("arm", "kappa", 0.45), ("arm", "kappa", 0.35)]  # fmt: skip
ORDERS = [[0, 1, 2, 3, 4, 5], [1, 4, 2, 5, 0, 3], [5, 2, 4, 1, 3, 0]]
# In CI: the cart-pendulum's three calls in three orders (the arm's stable inversion at kappa = 0.45 is long).
FAST_ORDERS = [[0, 1, 2], [1, 2, 0], [2, 0, 1]]


def _call(model: str, name: str, value: float):
    """The arrays of the auto route's result, or the refusal as (type, message)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            result = servocon.load(model, **{name: value}).solve(formulation="auto")
        except servocon.ServoconError as error:
            return (type(error).__name__, str(error))
    return {"route": result.provenance["formulation"], **{k: getattr(result, k) for k in ("t", "q", "v", "u")}}


def _same(a, b) -> bool:
    if isinstance(a, tuple) or isinstance(b, tuple):
        return a == b
    return a["route"] == b["route"] and all(np.array_equal(a[k], b[k]) for k in ("t", "q", "v", "u"))


def _in_orders(orders):
    """Each call's outcome in each order, in this process (whatever ran before it)."""
    return [{i: _call(*CALLS[i]) for i in order} for order in orders]


@pytest.fixture(scope="module")
def in_process():
    return _in_orders(FAST_ORDERS)


def test_the_routes_follow_each_runs_own_stability(in_process):
    first = in_process[0]
    assert first[0]["route"] == first[2]["route"] == "projection"  # marginal: a causal route
    assert first[1]["route"] == "stable-inversion"  # unstable


def test_three_orders_in_one_process_give_bitwise_equal_results_or_equal_refusals(in_process):
    for outcomes in in_process[1:]:
        assert all(_same(in_process[0][i], outcomes[i]) for i in outcomes)


@pytest.mark.slow
def test_the_six_calls_of_both_models_in_three_orders_and_alone_in_fresh_processes(tmp_path):
    outcomes = _in_orders(ORDERS)
    assert outcomes[0][3]["route"] == "projection"  # the arm, marginal at kappa = 0.3
    for other in outcomes[1:]:
        assert all(_same(outcomes[0][i], other[i]) for i in range(len(CALLS)))
    for i in range(len(CALLS)):
        folder = tmp_path / str(i)
        folder.mkdir()
        assert _same(outcomes[0][i], _fresh([i], folder)[i])


SCRIPT = """
import json, sys, warnings
import numpy as np
sys.path.insert(0, {tests!r})
from test_history import CALLS, _call
out = {{}}
for i in {indices!r}:
    outcome = _call(*CALLS[i])
    if isinstance(outcome, tuple):
        out[i] = list(outcome)
    else:
        np.savez({folder!r} + f"/{{i}}.npz", **{{k: outcome[k] for k in ("t", "q", "v", "u")}})
        out[i] = outcome["route"]
print(json.dumps(out))
"""


def _fresh(indices, folder: Path) -> dict:
    code = SCRIPT.format(tests=str(Path(__file__).parent), indices=list(indices), folder=str(folder))
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    outcomes = {}
    for key, value in json.loads(done.stdout.strip().splitlines()[-1]).items():
        if isinstance(value, list):
            outcomes[int(key)] = tuple(value)
        else:
            arrays = np.load(folder / f"{key}.npz")
            outcomes[int(key)] = {"route": value, **{k: arrays[k] for k in ("t", "q", "v", "u")}}
    return outcomes


def test_a_fresh_process_gives_what_this_process_gave(in_process, tmp_path):
    """The call whose answer used to depend on history (a = 0.5 after a = 0.9), first in a fresh process."""
    fresh = _fresh([0], tmp_path)
    assert all(_same(in_process[0][i], fresh[i]) for i in fresh)


@pytest.mark.parametrize("prepared", [0.5, 0.9])
def test_a_sweep_answers_each_point_as_its_single_solve(in_process, prepared):
    """The sweep's plan is prepared at one side of the stability change (a = 0.5 marginal, 0.9 unstable); each
    point is answered by the route of its own verdicts, with the peaks its single solve gives."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        table = servocon.sweep(
            ("cart-pendulum", {"a": prepared}), grid={"a": [0.5, 0.6, 0.9]}, formulation="auto",
            executor="serial", metrics=["peak"],
        )  # fmt: skip
    singles = {CALLS[i][2]: in_process[0][i] for i in range(3)}
    for a, row in zip(table["a"], table.itertuples(), strict=True):
        single = singles[a]
        assert row.ok, row.error
        peak = float(np.max(np.abs(single["u"])))
        # The batched machine-code march and the single run step the same scheme from starts equal to rounding
        # (each a Newton on the static equilibrium to 4 eps): the peaks agree to a few ulps of ~3 N.
        assert abs(row.peak_F - peak) <= 1e-12 * peak, (a, row.peak_F, peak)


def test_a_sweep_point_whose_own_route_refuses_is_refused_as_its_single_solve():
    """Within t_end = 0.3 s the unstable a = 0.9 run (zero dynamics +-6.48 1/s) of the marginal plan (a = 0.5)
    does not blow up, so the batch would answer it: only its own verdicts (unstable: stable inversion, which
    takes no t_end) tell that the plan's route cannot."""
    singles = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for a in (0.5, 0.9):
            try:
                singles[a] = servocon.load("cart-pendulum", a=a).solve(formulation="auto", t_end=0.3)
            except servocon.ServoconError as error:
                singles[a] = f"{type(error).__name__}: {error}"
        table = servocon.sweep(
            ("cart-pendulum", {"a": 0.5}), grid={"a": [0.5, 0.9]}, formulation="auto", t_end=0.3,
            executor="serial", metrics=["peak"],
        )  # fmt: skip
    assert isinstance(singles[0.9], str) and "stable-inversion" in singles[0.9]
    refused = table[table["a"] == 0.9].iloc[0]
    assert not refused["ok"] and refused["error"] == singles[0.9]
    answered = table[table["a"] == 0.5].iloc[0]
    peak = float(np.max(np.abs(singles[0.5].u)))
    assert abs(answered["peak_F"] - peak) <= 1e-12 * peak  # the same scheme from starts equal to rounding
