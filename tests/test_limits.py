"""Actuator limits and the fastest maneuver within them, against the crane's closed form.

The references are derived here, with sympy, from Newton's laws of the load and the trolley (not from servocon's
equations): the load (mass mL at x, z, z downward) hangs on a rope of tension T at the angle theta from the
vertical, ``mL x'' = -T sin(theta)``, ``mL z'' = mL g - T cos(theta)``; the trolley at ``xT = x - z tan(theta)``
obeys ``mT xT'' = F + T sin(theta)``.  So ``tan(theta) = -x'' / (g - z'')``, ``T = mL sqrt(x''^2 + (g - z'')^2)``
and ``F = mT xT'' + mL x''``.  The load moves on the rest-to-rest polynomial of the paper's eq. (26),
``S = 126 s^5 - 420 s^6 + 540 s^7 - 315 s^8 + 70 s^9``, ``s = t / tau``.
"""

from __future__ import annotations

import warnings
from functools import cache
from pathlib import Path

import numpy as np
import pytest
import sympy as sp
from numpy.polynomial import Polynomial
from scipy.interpolate import make_interp_spline
from scipy.optimize import bisect, brentq

import servocon
from servocon import ModelError, OptionError, PhysicalValidityError, PhysicalValidityWarning, RestToRest
from servocon.routes.base import Plan
from servocon.routes.compiled_bdf import CompiledPlan

PAPER = {"mT": 10.0, "mL": 100.0, "g": 9.81}  # the crane's data (the defaults of load("crane2d"), ds = dl = 0)
DENSE = np.linspace(0.0, 1.0, 20001)  # s-grid of the closed forms: peaks to ~1e-8 relative (spacing^2)


# The paper's eq. (26) and its derivatives, exact integer coefficients (numpy evaluates them in double).
PROFILE = Polynomial([0, 0, 0, 0, 0, 126, -420, 540, -315, 70])
JET = 6  # derivatives of the load path that F' needs (x, x', ..., x^(5))


@cache
def crane_jet_functions():
    """``(F, F', xT')`` as numpy functions of the load's jets ``(x, x', ..., x^(5))`` and ``(z, ...)``, derived by
    sympy from the module docstring's laws: ``D`` is the total time derivative on the jet."""
    X, Z = sp.symbols(f"x0:{JET}"), sp.symbols(f"z0:{JET}")
    mT, mL, g = PAPER["mT"], PAPER["mL"], PAPER["g"]

    def D(e):
        return sum(sp.diff(e, a) * b for jet in (X, Z) for a, b in zip(jet[:-1], jet[1:], strict=True))

    trolley = X[0] + Z[0] * X[2] / (g - Z[2])  # x - z tan(theta)
    F = mT * D(D(trolley)) + mL * X[2]
    return tuple(sp.lambdify([X, Z], e, "numpy") for e in (F, D(F), D(trolley)))


def crane_closed_form(start: tuple, end: tuple):
    """``(F, F', xT')`` as functions of ``(s, tau)`` for the load moving rest-to-rest from ``start`` to ``end`` in
    ``tau`` seconds: ``x^(j) = (end - start) S^(j)(s) / tau^j``."""

    def jets(s, tau):
        S = [PROFILE.deriv(j)(s) / tau**j for j in range(JET)]
        return [[a * (j == 0) + (b - a) * S[j] for j in range(JET)] for a, b in zip(start, end, strict=True)]

    return tuple((lambda s, tau, f=f: f(*jets(s, tau))) for f in crane_jet_functions())


def peak_force(tau: float, start=(0.0, 4.0), end=(5.0, 1.5)) -> float:
    return float(np.max(np.abs(crane_closed_form(start, end)[0](DENSE, tau))))


def paper_problem(**limits):
    return servocon.load("crane2d", **limits)


# -- limits on one solve ---------------------------------------------------------------------------------------
def test_the_paper_maneuver_is_flagged_where_the_force_first_exceeds_100_newton():
    F = crane_closed_form((0.0, 4.0), (5.0, 1.5))[0]
    tau = 3.0
    # The exact first crossing of |F| = 100 N: the first sign change on the dense grid, refined by brentq.
    values = np.abs(F(DENSE, tau)) - 100.0
    i = int(np.argmax(values > 0))
    crossing = tau * brentq(lambda s: abs(F(s, tau)) - 100.0, DENSE[i - 1], DENSE[i])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        # The flat parametrisation (21) gives F to rounding, so the check alone decides the time it reports.
        result = paper_problem(limits={"F": (-100, 100)}).solve(formulation="flat")
    messages = [str(w.message) for w in caught if issubclass(w.category, PhysicalValidityWarning)]
    assert len(messages) == 1 and "-100 <= F <= 100 N" in messages[0], messages
    record = result.provenance["limits"]["F"]
    dt = result.provenance["dt"]
    # The first time point outside the band is the first grid point after the exact crossing: to one step.
    assert crossing <= record["first"] + 1e-12 and record["first"] - crossing <= dt, (record["first"], crossing)
    assert f"first at t = {record['first']:.6g} s" in messages[0]
    # By how much: the exact peak minus the limit; the peak sampled on the 1 ms grid (F is flat at its peak:
    # a sample within 0.5 ms of it is lower by ~F'' dt^2 / 8, below 1e-6 of the peak).
    assert record["excess"] == pytest.approx(peak_force(tau) - 100.0, rel=1e-6)
    assert not result.limits_ok
    with pytest.raises(PhysicalValidityError, match=r"F outside \[-100, 100\] first at t = "):
        result.check_limits()


@pytest.mark.parametrize("factor, ok", [(1.01, True), (0.99, False)])
def test_a_limit_just_above_the_exact_peak_passes_and_just_below_is_flagged(factor, ok):
    # 1 % either side of the closed-form peak: beyond the scheme's error in F (~2e-3 of the peak).
    peak = peak_force(3.0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = paper_problem(limits={"F": (-factor * peak, factor * peak)}).solve()
    flagged = [w for w in caught if issubclass(w.category, PhysicalValidityWarning)]
    assert result.limits_ok is ok and (not flagged) is ok
    if ok:
        assert result.check_limits() is result


def test_rate_and_velocity_limits_against_the_closed_form():
    _, dF, dxT = crane_closed_form((0.0, 4.0), (5.0, 1.5))
    tau = 3.0
    rate, speed = (float(np.max(np.abs(f(DENSE, tau)))) for f in (dF, dxT))
    # 5 % either side: the rate is a difference quotient over 1 ms of a force accurate to ~2e-3.
    limits = {"rate_limits": {"F": 1.05 * rate}, "velocity_limits": {"xT": 0.95 * speed}}
    result = paper_problem(**limits).solve()
    records = result.provenance["limits"]
    assert records["rate of F"]["first"] is None and records["rate of F"]["kind"] == "input rate"
    assert records["velocity of xT"]["first"] is not None
    assert records["velocity of xT"]["excess"] == pytest.approx(0.05 * speed, rel=0.05)
    assert paper_problem(rate_limits={"F": 0.95 * rate}).solve().provenance["limits"]["rate of F"]["first"] is not None


def test_run_many_summaries_keep_what_the_limits_need_as_the_closed_form_gives_it(monkeypatch):
    """The batched run_many's summaries of three durations: each input's range, each rate's and velocity's peak
    and the cable tension's minimum, with their times, against the closed form; and equal to the summaries of
    the Results of single runs (self-consistency: the batch tracks them step by step as a Result records them)."""
    import servocon.routes.many as many
    from servocon.routes.summary import summarize
    from servocon.sweeps.fastest import scaled

    alone = []
    monkeypatch.setattr(many, "_run_alone", lambda *a: alone.append(1) or pytest.fail("a run went alone"))
    crane = paper_problem()
    plan = crane.prepare()
    taus = [2.4, 3.0, 3.6]  # 1.5 tau a whole number of 1 ms steps: every run fits the batch
    summaries = plan.run_many(trajectories=[scaled(crane.trajectory, tau) for tau in taus], verify=False)
    F, dF, dxT = crane_closed_form((0.0, 4.0), (5.0, 1.5))
    for tau, summary in zip(taus, summaries, strict=True):
        assert summary.ok, summary.error
        exact = F(DENSE, tau)
        low, t_low, high, t_high = summary.input_ranges["F"]
        # 5e-3 of the peak: the scheme's error in F (~2e-3); the times to 2 % of the move (flat extrema).
        assert low == pytest.approx(np.min(exact), abs=5e-3 * np.max(np.abs(exact)))
        assert high == pytest.approx(np.max(exact), abs=5e-3 * np.max(np.abs(exact)))
        assert t_low == pytest.approx(DENSE[np.argmin(exact)] * tau, abs=0.02 * tau)
        assert t_high == pytest.approx(DENSE[np.argmax(exact)] * tau, abs=0.02 * tau)
        # The rate: a 1 ms difference quotient of a force accurate to ~2e-3 (5 %, as for the rate limits).
        assert summary.peak_rates["F"][0] == pytest.approx(np.max(np.abs(dF(DENSE, tau))), rel=0.05)
        assert summary.peak_velocities["xT"][0] == pytest.approx(np.max(np.abs(dxT(DENSE, tau))), rel=5e-3)
        # The tension T = mL sqrt(x''^2 + (g - z'')^2) of the module docstring's laws, its minimum to 5e-3.
        S2 = PROFILE.deriv(2)(DENSE) / tau**2
        tension = PAPER["mL"] * np.hypot(5.0 * S2, PAPER["g"] + 2.5 * S2)
        assert summary.condition_minima["cable tension"][0] == pytest.approx(np.min(tension), rel=5e-3)
        single = summarize(plan.run(trajectory=scaled(crane.trajectory, tau), verify=False), None, 0.0)
        for field in ("input_ranges", "peak_rates", "peak_velocities", "condition_minima", "peak_inputs"):
            batch, alone_run = getattr(summary, field), getattr(single, field)
            assert batch.keys() == alone_run.keys(), field
            # The same steps: equal to the rounding of the states (~1e-13 of |u|); a rate divides a difference of
            # two inputs by dt = 1 ms, which turns that into ~1e-13 |u| / (dt |u'|) ~ 1e-7 of the peak rate.
            rtol = 1e-6 if field == "peak_rates" else 1e-9
            for key in batch:
                np.testing.assert_allclose(batch[key], alone_run[key], rtol=rtol, atol=1e-9, err_msg=f"{field} {key}")
    assert alone == []


# -- the fastest maneuver --------------------------------------------------------------------------------------
def _counted(monkeypatch) -> list:
    """Counts the plan runs: each ``run_on`` and each data set of a ``run_many`` (its runs alone not again)."""
    runs, inside = [], []
    original = Plan.run_on

    def counting(self, *args, **kwargs):
        if not inside:
            runs.append(1)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(Plan, "run_on", counting)
    for plan_class in (Plan, CompiledPlan):
        many = plan_class.run_many

        def counting_many(self, parameter_sets=None, trajectories=None, *args, many=many, **kwargs):
            if not inside:
                runs.extend([1] * len(trajectories if trajectories is not None else parameter_sets))
            inside.append(1)
            try:
                return many(self, parameter_sets, trajectories, *args, **kwargs)
            finally:
                inside.pop()

        monkeypatch.setattr(plan_class, "run_many", counting_many)
    return runs


def test_fastest_paper_move_with_a_force_limit_agrees_with_the_closed_form(monkeypatch):
    limit = 2000.0
    # The test's own bisection on the exact peak force (it falls with the duration on this move).
    exact = bisect(lambda tau: peak_force(tau) - limit, 1.0, 5.0, xtol=1e-9)
    runs = _counted(monkeypatch)
    found = servocon.fastest(paper_problem(), limits={"F": (-limit, limit)}, between=(1.2, 6.0), grid=8)
    # 0.5 %: the scheme's error in F (~2e-3, F ~ 1/tau^2 halves it in tau) plus the search's rtol 1e-3.
    assert found.duration == pytest.approx(exact, rel=5e-3)
    assert found.limiting == "F" and found.feasible[0][0] == found.duration and found.feasible[-1][1] == 6.0
    assert len(runs) == found.runs <= 40
    result = found.result
    assert result.verification is not None and result.verification.ok and result.limits_ok
    assert result.provenance["maneuver_end"] == pytest.approx(found.duration)
    # It binds where the exact force peaks at that duration (the peak is flat: to 2 % of the maneuver).
    s_peak = DENSE[np.argmax(np.abs(crane_closed_form((0.0, 4.0), (5.0, 1.5))[0](DENSE, exact)))]
    assert found.time == pytest.approx(s_peak * exact, abs=0.02 * exact)


# A path of the load through a via point, at rest at its ends (the crane's stations), in 3 s before scaling.
VIA_TIMES, VIA_POINTS = np.array([0.0, 1.2, 3.0]), np.array([[0.0, 4.0], [2.0, 2.0], [5.0, 1.5]])


def via_path_margin(tau: float, limit: float) -> tuple[float, str]:
    """The smallest normalised margin of the via path run in ``tau`` seconds, from the module docstring's laws
    on the path's own derivatives (the test's own spline through the points: degree 9, its first four derivatives
    zero at the ends), and which quantity it is: ``|F| <= limit`` or the tension ``T > 0`` (``g - z'' > 0``)."""
    clamped = [(j, np.zeros(2)) for j in range(1, 5)]  # smoothness 4: degree 9, 4 derivatives zero at the ends
    spline = make_interp_spline(VIA_TIMES, VIA_POINTS, k=9, bc_type=(clamped, clamped))
    t = np.linspace(0.0, VIA_TIMES[-1], 30001)  # the path's own time; the run's is t tau / 3
    speed = VIA_TIMES[-1] / tau
    jets = [spline.derivative(j)(t) * speed**j if j else spline(t) for j in range(JET)]
    X, Z = [jet[:, 0] for jet in jets], [jet[:, 1] for jet in jets]
    force = crane_jet_functions()[0](X, Z)
    margins = {"F": (limit - np.max(np.abs(force))) / limit, "cable tension": np.min(PAPER["g"] - Z[2]) / PAPER["g"]}
    worst = min(margins, key=margins.get)
    return float(margins[worst]), worst


def test_fastest_scales_a_waypoint_path_and_agrees_with_the_closed_form_of_its_inputs(monkeypatch):
    """End to end on a Waypoints path through a via point: the search (batched scan, verified refinement)
    against the test's own bisection on the flat inputs of the test's own spline of the same path."""
    limit = 2000.0
    exact = brentq(lambda tau: via_path_margin(tau, limit)[0], 1.0, 6.0, xtol=1e-9)
    binding = via_path_margin(exact * 0.99, limit)[1]  # what fails just below the exact duration
    runs = _counted(monkeypatch)
    path = servocon.Waypoints(VIA_TIMES, VIA_POINTS, smoothness=4)
    problem = paper_problem().with_trajectory(path)
    found = servocon.fastest(problem, limits={"F": (-limit, limit)}, between=(1.2, 8.0), grid=8)
    # 0.5 %: the scheme's error in F at dt = 1 ms (~2e-3 relative, F ~ 1/tau^2 halves it in tau) plus the
    # search's rtol 1e-3 (as on the rest-to-rest move).
    assert found.duration == pytest.approx(exact, rel=5e-3)
    assert found.limiting == binding
    assert len(runs) == found.runs <= 40
    assert found.result.verification is not None and found.result.verification.ok
    assert found.result.provenance["maneuver_end"] == pytest.approx(found.duration)


def test_fastest_lowering_reports_the_cable_tension_binding_before_the_force():
    # Lowering the load straight down by 2.5 m: the trolley never moves (F = 0), and the rope goes slack where
    # the load would fall faster than g: T = mL (g - z''), z'' = 2.5 S''(s) / tau^2.
    curvature = PROFILE.deriv(2)(DENSE)
    exact = float(np.sqrt(2.5 * np.max(curvature) / PAPER["g"]))
    problem = paper_problem().with_trajectory(RestToRest([0.0, 1.5], [0.0, 4.0], duration=3.0, smoothness=4))
    found = servocon.fastest(problem, limits={"F": (-100, 100)}, between=(1.2, 6.0), grid=6)
    assert found.limiting == "cable tension"
    assert found.duration == pytest.approx(exact, rel=5e-3)  # the search's rtol 1e-3 and the 1 ms grid
    assert found.margins["F"] > 0.4  # F stays near 0: far from its limit
    assert found.result.provenance["conditions"]["cable tension"]["minimum"] > 0
    assert found.time == pytest.approx(DENSE[np.argmax(curvature)] * found.duration, abs=0.02 * exact)


def test_fastest_reports_every_feasible_interval_and_what_limits_when_none(monkeypatch):
    """The search's logic on a margin known in closed form (the runs replaced): feasible on [1.5, 2.5] and
    [4, 10] of [1, 10]; then infeasible everywhere."""
    from servocon.sweeps import fastest as module

    def margin(tau):
        return min(tau - 1.5, 2.5 - tau) if tau < 3.25 else (tau - 4.0) / 10

    def fake_run(self, tau, verify):
        self.runs += 1
        return module._Point(tau, {"F": float(np.clip(margin(tau) - self.shift, -1, 1))}, {"F": 0.5}, verified=verify)

    monkeypatch.setattr(module._Search, "run", fake_run)
    monkeypatch.setattr(module._Search, "scan", lambda self, taus: [fake_run(self, tau, False) for tau in taus])
    monkeypatch.setattr(module._Search, "shift", 0.0, raising=False)
    found = servocon.fastest(paper_problem(), limits={"F": (-1, 1)}, between=(1.0, 10.0), grid=20)
    assert len(found.feasible) == 2
    for (a, b), (lo, hi) in zip(found.feasible, [(1.5, 2.5), (4.0, 10.0)], strict=True):
        assert a == pytest.approx(lo, rel=2e-3) and b == pytest.approx(hi, rel=2e-3) and a >= lo and b <= hi
    assert found.duration == found.feasible[0][0] and found.limiting == "F" and found.runs <= 40
    monkeypatch.setattr(module._Search, "shift", 1.0, raising=False)  # below 0 everywhere
    nothing = servocon.fastest(paper_problem(), limits={"F": (-1, 1)}, between=(1.0, 10.0), grid=20)
    assert nothing.duration is None and nothing.feasible == [] and nothing.limiting == "F"
    assert "nothing feasible" in repr(nothing)


# -- refusals --------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "limits, message",
    [
        ({"limits": {"G": (-1, 1)}}, "has no input G: limits are given by input name. Valid names: F, Mw"),
        ({"rate_limits": {"xT": 5}}, "has no input xT: rate_limits"),
        ({"velocity_limits": {"F": 5}}, "has no coordinate F: velocity_limits"),
        ({"limits": {"F": (100, -100)}}, "lo = 100 > hi = -100"),
        ({"limits": {"F": (-np.inf, 100)}}, "the lower limit of input 'F' must be a finite number"),
        ({"limits": {"F": (-100, np.nan)}}, "the upper limit of input 'F' must be a finite number"),
        ({"limits": {"F": ("-100", 100)}}, "must be a number, got '-100'"),
        ({"limits": {"F": 100}}, r"must be a pair \(lo, hi\)"),
        ({"rate_limits": {"F": np.inf}}, "must be a finite number"),
        ({"rate_limits": {"F": -5}}, "must be positive"),
    ],
)
def test_limits_for_unknown_names_reversed_or_non_finite_are_refused(limits, message):
    with pytest.raises(ModelError, match=message):
        paper_problem(**limits)


def test_limits_on_the_model_constructors():
    model = servocon.MechanicalModel.from_matrices(
        ["x1", "x2"], ["F"], [[1, 0], [0, 1]], [0, 0], ["-(x1 - x2)", "x1 - x2"], [1, 0], limits={"F": (-2, 2)}
    )
    assert model.limits == {"F": (-2.0, 2.0)} and model.with_limits(rate_limits={"F": 3}).rate_limits == {"F": 3.0}
    with pytest.raises(ModelError, match="lo = 2 > hi = -2"):
        model.with_limits({"F": (2, -2)})


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda p: servocon.fastest(p), "has no actuator limits and no conditions"),
        (lambda p: servocon.fastest(p, limits={"F": (-1, 1)}, between=(3, 2)), "tau_lo must be shorter"),
        (lambda p: servocon.fastest(p, limits={"F": (-1, 1)}, between=(0, 2)), "tau_lo must be a positive"),
        (lambda p: servocon.fastest(p, limits={"F": (-1, 1)}, t_end=5), "sets each run's t_end"),
        (lambda p: servocon.fastest(p, limits={"F": (-1, 1)}, grid=2), "grid must be a whole number from 3"),
        (lambda p: servocon.fastest(p, limits={"F": (-1, 1)}, rtol=0.7), "rtol = 0.7 is no refinement"),
    ],
)
def test_fastest_refuses_bad_requests_before_any_run(call, message, monkeypatch):
    runs = _counted(monkeypatch)
    problem = servocon.load("two-mass")
    with pytest.raises(OptionError, match=message):
        call(problem)
    assert runs == []


def test_fastest_refuses_a_trajectory_it_cannot_scale():
    problem = servocon.load("two-mass")
    problem = problem.with_trajectory(servocon.Expression({"s": "0.5 + 0.1*t"}, t_end=2.0))
    with pytest.raises(OptionError, match="scales a RestToRest move or a Waypoints path"):
        servocon.fastest(problem, limits={"F": (-1, 1)})


# -- model files and the command line --------------------------------------------------------------------------
CRANE_FILE = Path(__file__).resolve().parents[1] / "examples" / "models" / "crane2d.yaml"


def _crane_file(tmp_path, limits: str):
    path = tmp_path / "crane.yaml"
    path.write_text(CRANE_FILE.read_text(encoding="utf-8") + "\nlimits:\n" + limits, encoding="utf-8")
    return path


def test_a_model_file_declares_limits_in_yaml_and_toml(tmp_path):
    path = _crane_file(tmp_path, "  F: {low: -100, high: 100, rate: 1.0e+6}\n  xT: {velocity: 10}\n")
    model = servocon.load(str(path)).model
    assert model.limits == {"F": (-100.0, 100.0)} and model.rate_limits == {"F": 1e6}
    assert model.velocity_limits == {"xT": 10.0}
    toml = tmp_path / "two_mass.toml"
    toml.write_text(
        'coordinates = {x1 = {}, x2 = {}}\ninputs = {F = {unit = "N"}}\nparameters = {m = 1, c = 10}\n'
        'kinetic_energy = "m*x1_dot**2/2 + m*x2_dot**2/2"\npotential_energy = "c*(x2 - x1)**2/2"\n'
        'generalized_forces = {x1 = "F"}\noutputs = {s = "x2"}\n'
        "trajectory = {start = [0], end = [1], duration = 6, smoothness = 4}\n"
        "[limits]\nF = {low = -0.5, high = 0.5}\n",
        encoding="utf-8",
    )
    assert servocon.load(str(toml)).model.limits == {"F": (-0.5, 0.5)}


@pytest.mark.parametrize(
    "limits, message",
    [
        ("  G: {low: -1, high: 1}\n", r"key 'limits.G': 'G' is neither an input \(F, Mw\) nor a coordinate"),
        ("  F: {low: -1}\n", "give both low and high for input 'F'"),
        ("  F: {velocity: 3}\n", "give high or low or rate for 'F'"),
        ("  xT: {low: -1, high: 1}\n", "give velocity for 'xT'"),
        ("  F: {low: 100, high: -100}\n", "lo = 100 > hi = -100"),
        ("  F: {low: -.inf, high: 100}\n", "must be a finite number"),
        ("  F: {low: '-1', high: 1}\n", "limits.F.low"),
    ],
)
def test_a_model_file_with_bad_limits_is_refused_with_its_line(tmp_path, limits, message):
    with pytest.raises(servocon.ModelFileError, match=message):
        servocon.load(str(_crane_file(tmp_path, limits)))


def test_the_command_line_checks_limits_and_finds_the_fastest_duration(tmp_path):
    from typer.testing import CliRunner

    from servocon.cli.app import app

    runner = CliRunner()
    with warnings.catch_warnings():
        warnings.simplefilter("always", PhysicalValidityWarning)  # the suite quiets them (conftest)
        solved = runner.invoke(app, ["solve", "crane2d", "--limit", "F=-100:100"])
    assert solved.exit_code == 0 and "exceeds the limit -100 <= F <= 100 N first at t = " in solved.output
    strict = runner.invoke(app, ["solve", "crane2d", "--limit", "F=-100:100", "--strict"])
    assert strict.exit_code != 0 and "exceeds its actuator limits: F outside [-100, 100]" in strict.output
    assert runner.invoke(app, ["solve", "crane2d", "--limit", "F=-1000:1000", "--strict"]).exit_code == 0
    assert "expected LO:HI" in runner.invoke(app, ["solve", "crane2d", "--limit", "F=100"]).output
    figure = tmp_path / "fastest.png"
    found = runner.invoke(
        app,
        ["fastest", "crane2d", "--limit", "F=-2000:2000", "--between", "1.8:2.2", "--grid", "3", "--plot", str(figure)],
    )
    assert found.exit_code == 0, found.output
    assert "fastest duration: 1.9" in found.output and "limited by: F at t = " in found.output
    assert figure.stat().st_size > 0


def test_a_sweep_reports_limits_ok_as_the_closed_form_peak_decides():
    # Durations 10 % or more away from where the exact peak crosses 500 N (tau = 2.94 s): the scheme's ~2e-3
    # error in F cannot move a verdict.
    taus = [2.5, 3.3, 4.0]
    table = servocon.sweep(
        paper_problem(limits={"F": (-500, 500)}), grid={"tau": taus}, metrics=["limits_ok"], workers=1
    )
    assert table["limits_ok"].tolist() == [peak_force(tau) <= 500 for tau in taus] == [False, True, True]


def test_a_urdf_gives_its_effort_and_velocity_limits(tmp_path):
    source = (Path(__file__).resolve().parents[1] / "examples" / "robots" / "cartpole.urdf").read_text()
    tag = '<limit lower="-2" upper="2" effort="100" velocity="5"/>'
    assert tag in source
    path = tmp_path / "cartpole.urdf"
    path.write_text(source.replace(tag, '<limit lower="-2" upper="2" effort="8" velocity="2.5"/>'), encoding="utf-8")
    problem = servocon.from_urdf(path, actuated=["cart"]).with_trajectory(RestToRest([0.0], [1.5], duration=1.0))
    assert problem.model.limits == {"tau_cart": (-8.0, 8.0)} and problem.model.velocity_limits == {"cart": 2.5}
    result = problem.solve()
    records = result.provenance["limits"]
    # Self-consistency with the result's own columns: the check reports where they leave the bounds.
    force, speed = np.abs(result.u[:, 0]), np.abs(result.v[:, 0])
    assert records["tau_cart"]["first"] == result.t[np.argmax(force > 8)] and force.max() > 8
    assert records["velocity of cart"]["first"] == result.t[np.argmax(speed > 2.5)] and speed.max() > 2.5
    path.write_text(source.replace(tag, '<limit lower="-2" upper="2" effort="0" velocity="0"/>'), encoding="utf-8")
    unlimited = servocon.from_urdf(path, actuated=["cart"]).model
    assert unlimited.limits == {} and unlimited.velocity_limits == {}  # 0 reads as not given


def test_a_waypoint_path_is_scaled_in_time_with_its_points_and_stops():
    from servocon.sweeps.fastest import scaled

    path = servocon.Waypoints([1.0, 2.0, 4.0], [[0.0, 4.0], [2.0, 3.0], [5.0, 1.5]], stops="all", smoothness=4)
    longer = scaled(path, 6.0)
    np.testing.assert_array_equal(longer.times, [1.0, 3.0, 7.0])  # times from the start stretched by 6 / 3
    np.testing.assert_array_equal(longer.points, path.points)
    assert longer.stops == path.stops and longer.smoothness == 4
    # y~ at the stretched times is y~ at the original ones; velocities shrink by the factor.
    t = np.linspace(1.0, 4.0, 7)
    np.testing.assert_allclose(longer(1.0 + 2.0 * (t - 1.0)), path(t), rtol=0, atol=1e-12)
    np.testing.assert_allclose(
        longer.derivatives(1.0 + 2.0 * (t - 1.0), 1)[1], path.derivatives(t, 1)[1] / 2, atol=1e-12
    )
