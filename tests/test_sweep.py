"""servocon.sweep: design maps against the paper's eq. (24), the same table on every executor, failed points
as rows, resuming an interrupted sweep, samples, the command."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import sympy as sp
from typer.testing import CliRunner

import servocon
from servocon.exceptions import OptionError
from servocon.sweeps.points import sample_points

SRC = Path(__file__).resolve().parents[1] / "src"
TIMES = ["solve_time"]  # timings differ from run to run; every other column must be identical


def arm_numerator():
    """The numerator of the arm's ``Y = H M^-1 B`` (eq. 24), ``H adj(M) B``, derived here from the arm's
    kinetic energy (Fig. 4: link 1 about O, link 2 about A, centre C2 at s2 from A), not from servocon."""
    th1, th2, w1, w2 = sp.symbols("theta1 theta2 omega1 omega2", real=True)
    l1, m1, m2, s1, s2, J1, J2, kappa = sp.symbols("l1 m1 m2 s1 s2 J1 J2 kappa", positive=True)
    C2 = sp.Matrix([l1 * sp.cos(th1) + s2 * sp.cos(th2), l1 * sp.sin(th1) + s2 * sp.sin(th2)])
    vC2 = C2.diff(th1) * w1 + C2.diff(th2) * w2
    T = (J1 + m1 * s1**2) * w1**2 / 2 + m2 * (vC2.T * vC2)[0] / 2 + J2 * w2**2 / 2
    M = sp.hessian(T, (w1, w2))
    H = sp.Matrix([[1 - kappa, kappa]])  # gamma = (1 - kappa) theta1 + kappa theta2 (eq. 23)
    B = sp.Matrix([1, 0])  # the torque T drives link 1 against the fixed base
    numerator = sp.simplify((H * M.adjugate() * B)[0])
    return numerator, (th1, th2, l1, m1, m2, s1, s2, J1, J2, kappa)


def test_the_derived_numerator_is_the_papers_for_identical_homogeneous_links():
    numerator, (th1, th2, l1, m1, m2, s1, s2, J1, J2, kappa) = arm_numerator()
    m, l = sp.symbols("m l", positive=True)
    homogeneous = numerator.subs({l1: l, m2: m, s2: l / 2, J2: m * l**2 / 12})
    paper = m * l**2 * (2 * (1 - kappa) - 3 * kappa * sp.cos(th2 - th1)) / 6  # docs/paper-notes.md on eqs. (24)-(25)
    assert sp.simplify(sp.expand_trig(homogeneous - paper)) == 0


def _check_arm_design_map(ratios, inertias):
    """Over (s2/l, J_C2/(m l^2)) = ``ratios`` x ``inertias`` for kappa = 1/3 and 0.5: the sign of Y at rest at the
    start of the maneuver (theta1 = theta2 = 0: gamma = 0 with the spring relaxed) against the derived numerator."""
    numerator, (th1, th2, l1, m1, m2, s1, s2, J1, J2, kappa) = arm_numerator()
    sign_at_rest = sp.lambdify((s2, J2, kappa), numerator.subs({th1: 0, th2: 0, l1: 1.0, m2: 2.0}))
    table = servocon.sweep(
        "arm",
        grid={"kappa": [1 / 3, 0.5], "s2": ratios * 1.0, "JC2": inertias * 2.0},  # l = 1 m, m = 2 kg
        metrics=["Y_start", "internal_dynamics", "realization"],
        executor="serial",
        dt=2e-3,
    )
    assert len(table) == 2 * len(ratios) * len(inertias)
    expected = np.sign([sign_at_rest(r.s2, r.JC2, r.kappa) for r in table.itertuples()])
    # The grid keeps away from Y = 0 (the smallest |numerator| is 0.01 m^2 kg, Y_start is exact to rounding).
    assert np.min(np.abs([sign_at_rest(r.s2, r.JC2, r.kappa) for r in table.itertuples()])) > 5e-3
    assert np.array_equal(np.sign(table["Y_start"].to_numpy()), expected)
    assert {1.0, -1.0} <= set(expected[table.kappa.to_numpy() < 0.4])  # kappa = 1/3 has both signs here
    assert set(table["realization"]) == {"orthogonal"}  # Y != 0 at every point: p = m = 1
    paper_arm = table[(table.kappa < 0.4) & np.isclose(table.s2, 0.5) & np.isclose(table.JC2, 0.2)]
    assert paper_arm["internal_dynamics"].tolist() == ["marginal"]  # d = 0: bounded, not settling (Sect. 4.1)


def test_arm_design_map_agrees_with_the_sign_of_eq_24_point_by_point():
    # 12 of the 40 points of the full map (~0.55 s a point): both signs of the numerator for both kappa (at
    # kappa = 1/3, -0.04 and +0.08 m^2 kg at s2/l = 0.1), the paper's arm (0.5, 0.1), |numerator| >= 0.01.
    _check_arm_design_map(np.array([0.1, 0.5, 0.9]), np.array([0.01, 0.1]))


@pytest.mark.slow
def test_the_full_arm_design_map_agrees_with_the_sign_of_eq_24_point_by_point():
    _check_arm_design_map(np.linspace(0.1, 0.9, 5), np.array([0.01, 0.05, 0.1, 0.2]))  # s2/l, J_C2/(m l^2)


def test_the_same_table_on_one_and_two_processes_threads_and_a_dask_local_cluster():
    distributed = pytest.importorskip("distributed")
    options = dict(grid={"mL": [80.0, 120.0], "tau": [2.5, 3.0, 3.5]}, metrics=["peak", "final_error"], chunk_size=2)
    one = servocon.sweep("crane2d", executor="processes", workers=1, **options)
    two = servocon.sweep("crane2d", executor="processes", workers=2, **options)
    with ThreadPoolExecutor(2) as pool:
        threads = servocon.sweep("crane2d", executor=pool, **options)
    cluster = client = None
    try:
        cluster = distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
        )
        client = distributed.Client(cluster)
        dask = servocon.sweep("crane2d", executor=client, **options)
        by_address = servocon.sweep("crane2d", executor=cluster.scheduler_address, **options)  # its own Client
        with pytest.raises(OptionError, match="cannot be sent to other processes"):
            servocon.sweep(servocon.load("crane2d"), executor=client, **options)  # CasADi functions do not pickle
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    assert len(one) == 6 and one["ok"].all()
    assert (one["peak_F"] > 0).all()
    for other in (two, threads, dask, by_address):
        pd.testing.assert_frame_equal(one.drop(columns=TIMES), other.drop(columns=TIMES))


def test_failing_points_are_rows_with_their_error():
    table = servocon.sweep("arm", grid={"kappa": [1 / 3, 0.5, 1.5]}, executor="serial", dt=2e-3)
    assert table["ok"].tolist() == [True, False, False]
    assert table.loc[0, "error"] == ""
    assert table.loc[1, "error"].startswith("ControlSingularityError")  # kappa = 0.5: Y changes sign (Sect. 4.1)
    assert "ModelError" in table.loc[2, "error"] and "kappa" in table.loc[2, "error"]  # outside [0, 1)
    assert np.isfinite(table.loc[0, "peak_T"]) and np.isnan(table.loc[2, "peak_T"])


def _min_tension(result):
    return result.provenance["conditions"]["cable tension"]["minimum"]


class _Interrupt:
    at = None

    def __call__(self, result):
        if result.provenance["parameters"]["mL"] == self.at:
            raise KeyboardInterrupt  # as Ctrl-C in the middle of the sweep
        return _min_tension(result)


def test_an_interrupted_sweep_resumes_with_only_the_missing_points(tmp_path):
    masses = np.linspace(80.0, 120.0, 8)
    interrupt = _Interrupt()
    options = dict(grid={"mL": masses}, metrics=["peak", {"min_tension": interrupt}], executor="serial", chunk_size=2)
    out = tmp_path / "partial.parquet"
    interrupt.at = masses[5]  # in the third chunk
    with pytest.raises(KeyboardInterrupt):
        servocon.sweep("crane2d", out=out, **options)
    partial = pd.read_parquet(out)  # a valid table of the chunks that finished
    assert partial["point"].tolist() == [0, 1, 2, 3]
    interrupt.at = None
    resumed = servocon.sweep("crane2d", out=out, **options)
    assert resumed.attrs["computed"] == 4
    whole = servocon.sweep("crane2d", out=tmp_path / "whole.csv", **options)
    assert whole.attrs["computed"] == 8
    pd.testing.assert_frame_equal(resumed.drop(columns=TIMES), whole.drop(columns=TIMES))
    on_file = pd.read_csv(tmp_path / "whole.csv").set_index("point")
    pd.testing.assert_frame_equal(on_file.drop(columns=TIMES + ["error"]), whole.drop(columns=TIMES + ["error"]),
                                  check_dtype=False)  # fmt: skip


KILLED = """
import os, signal, sys
import numpy as np
import servocon
from servocon.sweeps import table

table.WRITE_INTERVAL = 0.0  # every finished chunk on file, so that the kill finds some
table.WRITE_SHARE = float("inf")  # however fast the points are (machine code from the cache) against a write
def bomb(result):
    if result.provenance["parameters"]["mL"] > 100.0:
        os.kill(os.getpid(), signal.SIGKILL)  # no finally, no cleanup: as a killed job
    return 0.0
servocon.sweep("crane2d", grid={"mL": np.linspace(80.0, 120.0, 6)}, metrics=["peak", {"m": bomb}],
               executor="serial", chunk_size=1, out=sys.argv[1])
"""


def test_a_killed_sweep_leaves_a_valid_table_and_resumes(tmp_path):
    out = tmp_path / "killed.csv"
    environment = {**os.environ, "PYTHONPATH": str(SRC)}
    done = subprocess.run([sys.executable, "-c", textwrap.dedent(KILLED), str(out)], env=environment, timeout=120)
    assert done.returncode == -signal.SIGKILL
    partial = pd.read_csv(out)
    assert partial["point"].tolist() == [0, 1, 2]  # 80, 88, 96 kg finished; 104 kg is over 100 kg, the bomb
    resumed = servocon.sweep(
        "crane2d", grid={"mL": np.linspace(80.0, 120.0, 6)}, metrics=["peak", {"m": lambda r: 0.0}],
        executor="serial", chunk_size=1, out=out,
    )  # fmt: skip
    assert resumed.attrs["computed"] == 3 and resumed["ok"].all()


def test_latin_hypercube_samples_are_seeded_and_stratified():
    names, values = sample_points({"tau": (2.0, 4.0), "mL": (80.0, 120.0)}, 8, seed=3)
    again = sample_points({"tau": (2.0, 4.0), "mL": (80.0, 120.0)}, 8, seed=3)[1]
    assert names == ["tau", "mL"] and np.array_equal(values, again)
    assert not np.array_equal(values, sample_points({"tau": (2.0, 4.0), "mL": (80.0, 120.0)}, 8, seed=4)[1])
    for column, (low, high) in zip(values.T, [(2.0, 4.0), (80.0, 120.0)], strict=True):
        strata = np.floor((column - low) / (high - low) * 8).astype(int)
        assert sorted(strata) == list(range(8))  # one point in each eighth of each range
    table = servocon.sweep(
        "crane2d", samples={"end_x": (3.0, 5.0)}, count=3, seed=1, metrics=["peak"], executor="serial"
    )
    assert list(table.columns[:3]) == ["end_x", "peak_F", "peak_Mw"] and table["ok"].all()


@pytest.mark.parametrize(
    "options, message",
    [
        (dict(grid={"nothing": [1.0]}), "not a parameter"),
        (dict(grid={"mL": [1.0]}, metrics=["speed"]), "Unknown metric"),
        (dict(grid={"mL": [1.0]}, metrics=["verified"]), "verify=True"),
        (dict(grid={"mL": [1.0]}, samples={"mL": (1.0, 2.0)}), "either grid"),
        (dict(samples={"mL": (1.0, 2.0)}), "count"),
        (dict(grid={"mL": [1.0]}, executor=42), "executor must be"),
        (dict(grid={"mL": [1.0]}, out="table.xlsx"), ".parquet or .csv"),
        (dict(grid={"mL": [1.0]}, chunk_size=0), "chunk_size"),
    ],
)
def test_sweep_options_are_checked_before_any_work(options, message):
    with pytest.raises(OptionError, match=message):
        servocon.sweep("crane2d", **options)


def test_a_partial_file_of_another_sweep_is_refused(tmp_path):
    out = tmp_path / "t.csv"
    servocon.sweep("crane2d", grid={"mL": [90.0]}, metrics=["peak"], executor="serial", out=out)
    with pytest.raises(OptionError, match="another sweep"):
        servocon.sweep("crane2d", grid={"mL": [95.0]}, metrics=["peak"], executor="serial", out=out)


def test_the_sweep_command_writes_the_table_and_the_map(tmp_path):
    from servocon.cli.app import app

    out, figure = tmp_path / "arm.csv", tmp_path / "map.png"
    arguments = ["sweep", "arm", "--grid", "s2=0.3:0.7:2", "--grid", "JC2=0.1:0.3:2", "--metric", "Y_start"]
    arguments += ["--metric", "internal_dynamics", "--dt", "0.002", "--workers", "1", "--out", str(out)]
    result = CliRunner().invoke(app, [*arguments, "--plot", str(figure), "--no-progress"])
    assert result.exit_code == 0, result.output
    table = pd.read_csv(out)
    assert len(table) == 4 and list(table.columns[:4]) == ["point", "s2", "JC2", "Y_start"]
    assert figure.stat().st_size > 1000
    again = CliRunner().invoke(app, [*arguments, "--no-progress"])
    assert "0 computed, 4 resumed" in again.output
    bad = CliRunner().invoke(app, ["sweep", "arm", "--grid", "s2=0.3:0.7", "--out", str(out)])
    assert bad.exit_code == 2 and "START:STOP:COUNT" in bad.output


def test_maneuver_data_need_a_rest_to_rest_maneuver():
    from types import SimpleNamespace

    from servocon.sweeps.points import check_names

    other = SimpleNamespace(name="stub", parameters={"a": 1.0}, output_names=["y"], trajectory=object())
    check_names(other, ["a"])  # a parameter is fine whatever the maneuver
    with pytest.raises(OptionError, match="only a RestToRest maneuver"):
        check_names(other, ["tau"])


def test_verified_points_carry_the_verdict_of_the_independent_check():
    table = servocon.sweep("two-mass", grid={"d": [0.0, 10.0]}, verify=True, executor="serial")
    assert "verified" in table.columns and table["verified"].tolist() == [True, True]
    assert table["ok"].all()


@pytest.mark.parametrize(
    "grid, message",
    [
        ({"mL": ["90"]}, "real numbers"),
        ({"mL": [True, False]}, "real numbers"),
        ({"mL": [90.0, np.nan]}, "finite"),
        ({"mL": [90.0, np.inf]}, "finite"),
        ({"mL": [1j]}, "real numbers"),
        ({"mL": np.zeros((2, 2))}, "one-dimensional"),
        ({"mL": "90"}, "sequence of real numbers"),
        ({"mL": []}, "non-empty"),
        ({"mL": [90.0, 95.0, 90.0]}, "repeats 90"),
        ({3: [1.0]}, "non-empty string"),
    ],
)
def test_grid_values_are_checked_before_any_work(monkeypatch, grid, message):
    from servocon.sweeps import worker

    def no_work(*args):
        raise AssertionError("the problem was built before the grid was checked")

    monkeypatch.setattr(worker, "problem_of", no_work)
    with pytest.raises(OptionError, match=message):
        servocon.sweep("crane2d", grid=grid, executor="serial")


def test_a_repeated_value_is_computed_twice_where_duplicates_are_meant():
    table = servocon.sweep("crane2d", grid={"mL": [90.0, 90.0]}, metrics=["peak"], executor="serial", duplicates=True)
    assert len(table) == 2 and table["ok"].all()
    # the same point solved twice by the same plan: the same numbers to the last bit
    assert table.drop(columns=TIMES).iloc[0].equals(table.drop(columns=TIMES).iloc[1])


def test_a_sweep_too_large_is_refused_with_its_size_before_anything_is_allocated(monkeypatch):
    from servocon.exceptions import ResourceLimitError
    from servocon.sweeps import points

    def no_product(*args):
        raise AssertionError("the grid was expanded before its size was checked")

    monkeypatch.setattr(points.itertools, "product", no_product)
    # ranges of 1e9 values each: converting one of them would take 8 GB, so a refusal here allocated nothing
    with pytest.raises(ResourceLimitError, match=r"1,000,000,000,000,000,000 points"):
        servocon.sweep("crane2d", grid={"mL": range(10**9), "tau": range(10**9)}, executor="serial")
    with pytest.raises(ResourceLimitError, match=r"2,000,000 points"):
        servocon.sweep("crane2d", samples={"mL": (80.0, 120.0)}, count=2_000_000, executor="serial")
    with pytest.raises(ResourceLimitError, match="GiB"):  # under the point cap, over the table's memory
        points.check_size(points.MAX_POINTS, names=2, columns=10_000)


def test_the_sweep_command_refuses_a_huge_grid_before_linspace_and_writes_nothing(tmp_path):
    from servocon.cli.app import app

    out = tmp_path / "huge.csv"
    result = CliRunner().invoke(app, ["sweep", "crane2d", "--grid", "mL=80:120:10000000000", "--out", str(out)])
    assert result.exit_code == 8, result.output  # ResourceLimitError's exit code
    assert "10,000,000,000 points" in result.output and not out.exists()
    twice = CliRunner().invoke(
        app, ["sweep", "crane2d", "--grid", "mL=80:120:2", "--grid", "mL=1:2:2", "--out", str(out)]
    )
    assert twice.exit_code == 2 and "given twice" in twice.output


def test_an_unknown_metric_is_refused_listing_the_known_ones():
    from servocon.sweeps.metrics import ANALYSIS_METRICS, SOLVE_METRICS

    with pytest.raises(OptionError, match="Unknown metric 'speed'") as refused:
        servocon.sweep("crane2d", grid={"mL": [90.0]}, metrics=["peak", "speed"], executor="serial")
    assert all(name in str(refused.value) for name in ANALYSIS_METRICS + SOLVE_METRICS)


class _NotAScheduler:
    """A TCP server on 127.0.0.1 that is not a Dask scheduler: it echoes what it gets, or answers every
    message as a web server would.  Bounded: each connection times out, and the server stops on exit."""

    def __init__(self, mode: str):
        import socketserver
        import threading

        class Handler(socketserver.BaseRequestHandler):
            def handle(self):
                self.request.settimeout(2.0)
                try:
                    while data := self.request.recv(65536):
                        self.request.sendall(data if mode == "echo" else b"HTTP/1.0 400 Bad Request\r\n\r\n")
                except OSError:
                    pass

        self.server = socketserver.ThreadingTCPServer(("127.0.0.1", 0), Handler)
        self.server.daemon_threads = True
        self.thread = threading.Thread(target=self.server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)

    def __enter__(self) -> str:
        self.thread.start()
        return f"tcp://127.0.0.1:{self.server.server_address[1]}"

    def __exit__(self, *exc):
        self.server.shutdown()
        self.server.server_close()
        self.thread.join(timeout=5)


@pytest.mark.parametrize("mode", ["echo", "http"])  # http: the length header read as 3 EiB of frames
def test_a_scheduler_address_where_no_scheduler_answers_is_refused_and_leaves_no_table(tmp_path, monkeypatch, mode):
    from servocon.cli.app import app
    from servocon.sweeps import worker

    out = tmp_path / "table.csv"
    with _NotAScheduler(mode) as address:
        monkeypatch.setattr(worker, "problem_of", lambda source: pytest.fail("work began before the handshake"))
        with pytest.raises(OptionError, match=f"No Dask scheduler answers at '{address}'"):
            servocon.sweep("crane2d", grid={"mL": [90.0]}, executor=address, out=out)
        monkeypatch.undo()
        result = CliRunner().invoke(
            app, ["sweep", "crane2d", "--grid", "mL=80:90:2", "--scheduler", address, "--out", str(out)]
        )
    assert result.exit_code == 2 and address in result.output and "Unable to allocate" not in result.output
    assert not out.exists()


def test_compiled_auto_decides_once_for_the_whole_sweep_before_any_chunk(monkeypatch):
    """compiled="auto" weighs the sweep's points together (a chunk's own run_many would weigh only its own): the
    decision is taken in the calling process with the number of points to compute, before the first chunk runs,
    and the table says what it was."""
    from servocon.routes.compiled_bdf import CompiledPlan

    calls = []
    original = CompiledPlan.compile_if_pays

    def recorded(self, runs, steps=None, **options):
        decision = original(self, runs, steps, **options)
        calls.append((runs, decision))
        return decision

    monkeypatch.setattr(CompiledPlan, "compile_if_pays", recorded)
    table = servocon.sweep("crane2d", grid={"mL": [80.0, 90.0, 100.0, 120.0]}, executor="serial", chunk_size=2)
    assert table["ok"].all()
    assert calls[0][0] == 4  # the whole sweep first; then each chunk of 2 asks again (and finds the same loop)
    assert [runs for runs, _ in calls[1:]] == [2, 2]
    assert table.attrs["compile"] == calls[0][1]
