"""scipy's linalg, optimize, interpolate and sparse take ~0.8 s to import together: ``import servocon`` and a
solve on a warm cache need none of them (they are imported where a route or an analysis uses them), and the
static LU's row order is kept on disk, so that a new process's first solve does not import scipy.linalg."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from scipy.linalg import lu_factor

from servocon.solvers import static_lu

SLOW_TO_IMPORT = ("scipy.linalg", "scipy.optimize", "scipy.interpolate", "scipy.sparse")

SOLVE = """
import json, sys
import servocon
imported = [name for name in {names!r} if name in sys.modules]
if {solve}:
    servocon.load("crane2d").solve(t_end=1.0, compiled=True)  # the loop in the virtual machine: no compile
print(json.dumps({{"at import": imported, "after": [name for name in {names!r} if name in sys.modules]}}))
"""


def _imported(cache, solve: bool) -> dict:
    code = SOLVE.format(names=SLOW_TO_IMPORT, solve=solve)
    environment = {**os.environ, "SERVOCON_CACHE": str(cache)}
    done = subprocess.run([sys.executable, "-c", code], env=environment, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.splitlines()[-1])


def test_import_and_a_warm_solve_import_no_slow_part_of_scipy(tmp_path):
    assert _imported(tmp_path, solve=False) == {"at import": [], "after": []}
    first = _imported(tmp_path, solve=True)  # derives, analyses and finds the row order: scipy where it must
    assert first["at import"] == []
    assert _imported(tmp_path, solve=True) == {"at import": [], "after": []}, first


def _pivots_of_lapack(J):
    _, swaps = lu_factor(J, check_finite=False)
    order = list(range(J.shape[0]))
    for i, j in enumerate(swaps):
        order[i], order[j] = order[j], order[i]
    return tuple(order)


@pytest.mark.parametrize("n", [1, 3, 11, 40])
def test_the_kept_row_order_is_lapacks_and_a_broken_entry_is_found_again(tmp_path, monkeypatch, n):
    monkeypatch.setenv("SERVOCON_CACHE", str(tmp_path))
    J = np.random.default_rng(n).standard_normal((n, n))
    expected = _pivots_of_lapack(J)
    assert static_lu.kept_pivots(J) == expected  # computed and stored
    (entry,) = tmp_path.glob("pivots-*.json")
    assert static_lu.kept_pivots(J) == expected  # read back
    for broken in ('{"key": "other", "value": [0]}', "not json", json.dumps({"key": "", "value": [0] * n})):
        entry.write_text(broken.replace('""', json.dumps(entry.stem.split("-", 1)[1])))
        assert static_lu.kept_pivots(J) == expected
    # Another matrix, however close, has an entry of its own.
    K = J.copy()
    K[0, 0] = np.nextafter(K[0, 0], np.inf)
    assert static_lu.kept_pivots(K) == _pivots_of_lapack(K)
    assert len(list(tmp_path.glob("pivots-*.json"))) == 2
    # After a process's first few, the orders are factored, not stored: a sweep writes no entry per run.
    monkeypatch.setattr(static_lu, "_kept_calls", static_lu.KEPT_PER_PROCESS)
    L = np.random.default_rng(n + 100).standard_normal((n, n))
    assert static_lu.static_pivots(L) == _pivots_of_lapack(L)
    assert len(list(tmp_path.glob("pivots-*.json"))) == 2
    monkeypatch.setattr(static_lu, "_kept_calls", 0)
    assert static_lu.static_pivots(L) == _pivots_of_lapack(L)
    assert len(list(tmp_path.glob("pivots-*.json"))) == 3
