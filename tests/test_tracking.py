"""Closing the loop (servocon.track): every controller against a plant, checked against references nobody
tuned: the integration accuracy on a perfect model, the error dynamics fitted to the requested poles
(Prony's method, no poles assumed), the feedforward alone on a perturbed plant, and the refusals."""

import warnings

import casadi as ca
import numpy as np
import pytest

import servocon
from servocon.exceptions import OptionError, RealizationError
from servocon.results.result import Result
from servocon.tracking import BandLimitedNoise, Plant, Step
from servocon.tracking.gains import error_dynamics

warnings.filterwarnings("ignore", category=servocon.ServoconWarning)


@pytest.fixture(scope="module")
def crane():
    return servocon.load("crane2d")


@pytest.fixture(scope="module")
def arm():
    return servocon.load("arm")


@pytest.fixture(scope="module")
def two_mass():
    return servocon.load("two-mass")


def fitted_characteristic_polynomial(t, e, order: int, step: float) -> np.ndarray:
    """Prony's method: the linear recurrence ``e_(k+order) = sum c_j e_(k+j)`` of the samples of ``e`` every
    ``step`` seconds, by least squares, mapped back to the monic continuous-time characteristic polynomial
    ``s^order + ...`` (its roots are log(z) / step).  Nothing about the requested poles goes in."""
    stride = int(round(step / (t[1] - t[0])))
    samples = e[::stride]
    A = np.column_stack([samples[j : samples.size - order + j] for j in range(order)])
    c = np.linalg.lstsq(A, samples[order:], rcond=None)[0]
    z = np.roots(np.concatenate([[1.0], -c[::-1]]))
    return np.real(np.poly(np.log(z.astype(complex)) / step))


def requested_polynomial(poles) -> np.ndarray:
    return np.real(np.poly(poles))


# -- perfect model, exact start ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "model, controller, bound",
    [
        # Flat parametrisation (exact to its Newton tolerance 1e-10) as input, cubic spline between the 1 ms
        # points (O(dt^4 u'''') ~ 1e-8 of u), DOP853 at rtol 1e-9: measured 5.3e-7 (x), 3.8e-10 (z).
        ("crane2d", "feedforward", 1e-5),
        # BDF4 on DAE (15) of index 1 as input: its verification error 3e-10; measured 4.5e-9.
        ("arm", "feedforward", 1e-6),
        # Law (12) inside the right-hand side: exact up to the integration tolerance (measured 7.6e-11).
        ("arm", "computed-input", 1e-8),
        # Sampled at 1 kHz with the input held: O(h) per sample, corrected by the law at the next one.
        # Measured 9.1e-5 (crane flat), 6.8e-4 (crane dae: backward Euler's O(h) on top), 1.3e-4 (arm dae),
        # 2.3e-6 / 7.6e-5 (two-mass flat / dae); the bound is 3x the measured value, the O(h) is tested below.
        ("crane2d", "flat-feedback", 3e-4),
        ("crane2d", "dae", 2e-3),
        ("arm", "dae", 4e-4),
        ("two-mass", "flat-feedback", 1e-5),
        ("two-mass", "dae", 3e-4),
    ],
)
def test_every_controller_tracks_a_perfect_model_to_the_integration_accuracy(model, controller, bound):
    problem = servocon.load(model)
    result = servocon.track(problem, controller=controller, t_end=problem.trajectory.t_end)
    for name in result.output_names:
        assert result.metrics[f"max_error_{name}"] <= bound, (name, result.metrics)
    assert isinstance(result, Result) and result.controller == controller
    assert np.all(np.isfinite(result.u))


def _assert_first_order_in_the_sample_interval(crane, rates):
    # Sample and hold delays the input by about h / 2: the error of a perfect-model run is O(h).
    errors = [
        max(servocon.track(crane, controller="flat-feedback", rate=rate, t_end=3.0).metrics[k] for k in
            ("max_error_x", "max_error_z"))
        for rate in rates
    ]  # fmt: skip
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all((orders > 0.8) & (orders < 1.3)), (errors, orders)


def test_the_sampled_loop_converges_at_first_order_in_the_sample_interval(crane):
    # The run costs its number of samples: 125 to 500 Hz is a quarter of the samples of 500 to 2000 Hz.  The O(h)
    # holds there already, h omega <= 8 ms * 2.1 1/s = 0.017 at the default bandwidth (measured orders 1.02 and
    # 1.01, errors 7.4e-4, 3.6e-4, 1.8e-4; at 250-1000 Hz 1.01 and 1.00), so the bounds stay.
    _assert_first_order_in_the_sample_interval(crane, (125.0, 250.0, 500.0))


@pytest.mark.slow
def test_the_sampled_loop_converges_at_first_order_up_to_two_kilohertz(crane):
    _assert_first_order_in_the_sample_interval(crane, (500.0, 1000.0, 2000.0))


class _PlainFunction:
    """A CasADi function called as a user would, with numpy arrays converted to DM and back: what the closed
    loop's function buffers (servocon.solvers.buffered) must reproduce to the last bit."""

    def __init__(self, function):
        self.function = function

    def __call__(self, *args):
        f = self.function
        inputs = [ca.DM.zeros(f.sparsity_in(i)) if f.numel_in(i) == 0 else ca.DM(np.reshape(a, f.size_in(i)))
                  for i, a in enumerate(args)]  # fmt: skip
        # In the buffers' column-major layout: numpy's reductions and products sum in an order that follows it.
        return tuple(np.asfortranarray(out.full()) for out in f.call(inputs))


@pytest.mark.parametrize("controller", ["flat-feedback", "dae", "computed-input"])
def test_the_buffered_sampled_loop_gives_the_bits_of_plain_calls(crane, arm, monkeypatch, controller):
    """The sampled loop calls the plant's CVODES step, the DAE controller's Newton step, the output jet and the
    laws through function buffers (no conversion per call): the same runs with every call converted are equal to
    the last bit, with measurement noise, an offset, a disturbance and a wrong load mass in the loop."""
    import servocon.tracking.controllers as controllers_module
    import servocon.tracking.jet as jet_module
    import servocon.tracking.plant as plant_module

    problem = arm if controller == "computed-input" else crane
    model = problem.model
    plant = Plant(parameters={"mL": 110.0} if problem is crane else {}, offset={model.coordinate_names[0]: 0.02},
                  noise=1e-4, seed=3, disturbances=(Step(0.5, time=0.1, input=model.input_names[0]),))  # fmt: skip
    # One feedforward for both: a solve may run machine code once its background compile has finished.
    feedforward = problem.solve(progress=False)
    options = {"controller": controller, "plant": plant, "rate": 500.0, "t_end": 0.3, "feedforward": feedforward}
    buffered = servocon.track(problem, **options)
    for module in (controllers_module, jet_module, plant_module):
        monkeypatch.setattr(module, "BufferedFunction", _PlainFunction)
    plain = servocon.track(problem, **options)
    assert buffered.t.size == plain.t.size == 151
    for name in ("q", "v", "u", "y"):
        assert np.array_equal(getattr(buffered, name), getattr(plain, name)), name


# -- the crane with a heavier load and an offset ----------------------------------------------------------


@pytest.fixture(scope="module")
def perturbed_crane_runs(crane):
    # The test reads the errors at the end of the maneuver (3 s), not of the default run (4.5 s): the loop is
    # causal, so a run to 3 s is the first 3001 samples of the longer one (the same end errors to the last bit
    # with feedback, to 1e-11 open loop, whose plant is integrated over the whole run) at 2/3 of the cost.
    plant = Plant(parameters={"mL": 110.0}, offset={"xT": 0.05})
    feedforward = crane.solve(formulation="flat", progress=False)
    end = crane.trajectory.t_end
    runs = {"feedforward": servocon.track(crane, controller="feedforward", plant=plant, feedforward=feedforward,
                                          t_end=end)}  # fmt: skip
    for name in ("flat-feedback", "dae"):
        runs[name] = servocon.track(
            crane, controller=name, plant=plant, bandwidth=10.0, feedforward=feedforward, t_end=end
        )
    return runs


def test_feedforward_alone_leaves_an_error_that_feedback_removes_tenfold(perturbed_crane_runs):
    ff = perturbed_crane_runs["feedforward"].metrics
    # The 10 % heavier load is not held by the model's winch torque: metres, not millimetres.
    assert ff["end_error_z"] > 1.0 and ff["end_error_x"] > 0.1
    for name in ("flat-feedback", "dae"):
        closed = perturbed_crane_runs[name].metrics
        for output in ("x", "z"):
            assert closed[f"end_error_{output}"] * 10 <= ff[f"end_error_{output}"], (name, output, closed)


@pytest.mark.parametrize("controller", ["flat-feedback", "dae"])
def test_the_crane_error_decays_with_the_requested_poles(crane, controller):
    poles = [-3.0, -4.0, -5.0, -6.0]
    offset = servocon.track(crane, controller=controller, poles=poles, plant={"offset": {"xT": 0.05}}, t_end=1.5)
    nominal = servocon.track(crane, controller=controller, poles=poles, t_end=1.5)
    # The response to the offset alone: the difference removes the O(h) floor of sampling, common to both.
    e = offset.error[:, 0] - nominal.error[:, 0]
    fitted = fitted_characteristic_polynomial(offset.t, e, 4, 0.02)
    # Coefficients, not roots: four close roots are ill-conditioned, the polynomial is not.  Measured within
    # 0.3 % (flat) and 0.6 % (dae, its backward Euler step).
    assert np.allclose(fitted, requested_polynomial(poles), rtol=0.05), fitted


# -- the two-mass system: order-4 feedback (33) -------------------------------------------------------------


def test_two_mass_order_four_error_dynamics_match_the_requested_poles(two_mass):
    poles = [-1.0, -1.5, -2.0, -2.5]
    # The fit reads the first 6 s only: the causal loop run to 6 s gives those samples to the last bit, at 3/5
    # of the default 10 s run's cost.
    result = servocon.track(
        two_mass, controller="flat-feedback", poles=poles, plant=Plant(offset={"x1": 0.05}), t_end=6.0
    )
    window = result.t <= 6.0
    fitted_roots = np.sort(
        np.roots(fitted_characteristic_polynomial(result.t[window], result.error[window, 0], 4, 0.1))
    )
    # Distinct real poles: compare the roots themselves (measured within 0.6 %).
    assert np.allclose(np.real(fitted_roots), np.sort(poles), rtol=0.05), fitted_roots
    assert np.max(np.abs(np.imag(fitted_roots))) < 0.05


# -- the arm: computed input (8) and unstable internal dynamics ------------------------------------------------


def test_arm_computed_input_converges_from_a_one_degree_error(arm):
    result = servocon.track(arm, controller="computed-input", plant=Plant(offset={"theta2": np.radians(1.0)}))
    # Error dynamics e'' + a1 e' + a0 e = 0 with a double pole at -4 pi / 6 s: the 1 deg (0.0175 rad) error is
    # ~1e-5 of itself after the 6 s maneuver; the internal (elastic) motion stays bounded (marginal).
    assert result.metrics["max_error_gamma"] <= np.radians(1.0) * 1.01
    assert result.metrics["end_error_gamma"] < 1e-5
    assert np.max(np.abs(result.q)) < 2 * np.pi


@pytest.mark.parametrize("controller", ["computed-input", "dae"])
def test_arm_with_unstable_internal_dynamics_is_refused(controller):
    problem = servocon.load("arm", kappa=0.5)
    with pytest.raises(RealizationError, match="unstable internal dynamics"):
        servocon.track(problem, controller=controller)


# -- measurement noise, disturbances -----------------------------------------------------------------------


def test_measurement_noise_keeps_the_loop_bounded_and_the_error_scales_with_it(crane):
    rms = []
    for sigma in (0.0, 1e-4, 1e-3):
        result = servocon.track(crane, controller="flat-feedback", bandwidth=5.0, plant=Plant(noise=sigma, seed=1))
        rms.append(max(result.metrics["rms_error_x"], result.metrics["rms_error_z"]))
        assert np.all(np.isfinite(result.q)) and np.all(np.isfinite(result.u))
        # The loop filters the noise (bandwidth 5 1/s against white noise at 1 kHz): the output error stays
        # below the noise itself (measured RMS 1.2e-5 at 1e-4, 1.9e-4 at 1e-3, over the 2.3e-5 floor).
        assert rms[-1] <= max(sigma, 3e-5)
    assert rms[0] < rms[2] and rms[1] < rms[2]
    assert rms[2] > 3 * rms[0]  # noise of 1e-3 is seen above the sampling floor


def test_a_step_disturbance_is_rejected_by_feedback_but_not_by_feedforward(arm):
    plant = Plant(disturbances=(Step(0.2, time=2.0),))
    ff = servocon.track(arm, controller="feedforward", plant=plant)
    closed = servocon.track(arm, controller="computed-input", plant=plant)
    assert closed.metrics["final_error_gamma"] * 10 < ff.metrics["final_error_gamma"]
    assert np.allclose(closed.disturbance[closed.t >= 2.0], 0.2)


def test_seeded_noise_is_reproducible(two_mass):
    plant = Plant(noise=1e-4, seed=7, disturbances=(BandLimitedNoise(0.1, bandwidth=2.0),))
    # 1 s is 1000 samples, each with a draw of the measurement noise, and 2 periods of the disturbance's band.
    a = servocon.track(two_mass, controller="flat-feedback", plant=plant, t_end=1.0)
    b = servocon.track(two_mass, controller="flat-feedback", plant=plant, t_end=1.0)
    assert np.array_equal(a.q, b.q) and np.array_equal(a.u, b.u)


# -- gains and refusals --------------------------------------------------------------------------------------


def test_gains_are_the_coefficients_of_the_requested_poles():
    dynamics = error_dynamics(2, poles=[-2.0, -3.0])
    assert np.allclose(dynamics.gains, [6.0, 5.0])  # s^2 + 5 s + 6
    assert np.allclose(error_dynamics(4, bandwidth=2.0).gains, [16.0, 32.0, 24.0, 8.0])  # (s + 2)^4
    complex_pair = error_dynamics(2, poles=[-1 + 2j, -1 - 2j])
    assert np.allclose(complex_pair.gains, [5.0, 2.0])
    with_integral = error_dynamics(2, poles=[-1.0, -2.0, -3.0], integral=True)  # s^3 + 6 s^2 + 11 s + 6
    assert np.allclose(with_integral.gains, [11.0, 6.0]) and with_integral.integral_gain == 6.0
    assert with_integral.order == 2


@pytest.mark.parametrize(
    "options, match",
    [
        ({"poles": [-1.0, 2.0]}, "left half plane"),
        ({"poles": [-1.0, -2.0, -3.0]}, "order 2"),
        ({"poles": [-1 + 1j, -2.0]}, "conjugate pairs"),
        ({"poles": [-1.0, -2.0], "bandwidth": 3.0}, "not both"),
        ({"bandwidth": -1.0}, "positive"),
        ({"controller": "pid"}, "Unknown controller"),
        ({"rate": 0.0}, "sample rate"),
        ({"poles": [-500.0, -600.0], "rate": 1000.0}, "too fast for the sample interval"),
        ({"plant": {"mass": 3}}, "Unknown plant option"),
        ({"plant": Plant(offset={"phi": 0.1})}, "Unknown state 'phi'"),
        ({"plant": {"noise": -1.0}}, "non-negative"),  # a Plant itself refuses it when made (below)
        ({"plant": Plant(disturbances=(Step(1.0, input="Mw"),))}, "Unknown input 'Mw'"),
        ({"colour": "red"}, "unknown|unexpected"),
        ({"controller": "feedforward", "integral": True}, "no feedback"),
    ],
)
def test_bad_tracking_options_are_refused(arm, options, match):
    options = {"controller": "computed-input", **options}
    with pytest.raises(OptionError, match=match):
        servocon.track(arm, **options)


def test_controllers_the_structure_does_not_admit_are_refused_with_the_alternative(crane, arm):
    with pytest.raises(RealizationError, match="orthogonal realization.*Use controller='dae'"):
        servocon.track(crane, controller="computed-input")
    with pytest.raises(RealizationError, match="differentially flat.*Use controller='dae' or 'computed-input'"):
        servocon.track(arm, controller="flat-feedback")
    with pytest.raises(OptionError, match="no feedback"):
        servocon.track(arm, controller="feedforward", poles=[-1.0, -2.0])


def test_auto_chooses_by_the_realization(crane, arm):
    assert servocon.track(arm, t_end=1.0).controller == "computed-input"
    assert servocon.track(crane, t_end=0.5).controller == "flat-feedback"


def test_tracking_result_has_the_result_interface_metrics_table_and_figure(crane, tmp_path):
    from servocon.tracking.compare import compare

    results, table = compare(crane, ["feedforward", "computed-input", "flat-feedback"], t_end=1.0)
    assert list(table.index) == ["feedforward", "flat-feedback"]
    assert "computed-input" in table.attrs["refused"]
    assert {"max_error_x", "rms_error_z", "end_error_x", "peak_F", "peak_rate_Mw", "internal_settling"} <= set(
        table.columns
    )
    result = results[1]
    frame = result.to_dataframe()
    assert list(frame.columns) == result.columns and len(frame) == result.t.size
    result.to_csv(tmp_path / "run.csv")
    fig = result.plot()
    labels = [ax.get_ylabel() for ax in fig.axes if ax.get_visible()]
    assert (
        labels[:2] == ["x [m]", "z [m]"] and labels[2] == "error x [m]" and "F [N]" in labels and "Mw [N m]" in labels
    )
    assert result.units["theta"] == "rad" and result.units["xT_dot"] == "m/s"
    result.save(tmp_path / "run.mat")
    from scipy.io import loadmat

    assert np.array_equal(loadmat(tmp_path / "run.mat")["x"].ravel(), result.y[:, 0])
    assert "TrackingResult(crane2d: controller=flat-feedback" in repr(result)


# -- the command ------------------------------------------------------------------------------------------------


def test_track_command_runs_a_perturbed_crane_and_writes_the_run(tmp_path):
    import pandas as pd
    from typer.testing import CliRunner

    from servocon.cli.app import app

    out, fig = tmp_path / "run.csv", tmp_path / "run.png"
    # 1 s of the loop (1000 samples): the command's options, table and figure, not the loop's accuracy (above).
    args = ["track", "crane2d", "--plant", "mL=110", "--offset", "xT=0.05", "--bandwidth", "10", "--t-end", "1"]
    result = CliRunner().invoke(app, [*args, "--out", str(out), "--plot", str(fig), "--no-progress"])
    assert result.exit_code == 0, result.output
    assert "controller=flat-feedback" in result.output and "tracking error: x: max" in result.output
    table = pd.read_csv(out, comment="#")
    assert {"t", "xT", "F", "x", "z"} <= set(table.columns) and table["t"].iloc[-1] == pytest.approx(1.0)
    assert fig.stat().st_size > 10_000


def test_track_command_compares_controllers_and_reports_the_refused():
    from typer.testing import CliRunner

    from servocon.cli.app import app

    args = ["track", "crane2d", "--t-end", "0.5", "--no-progress", "--controller", "feedforward"]
    result = CliRunner().invoke(app, [*args, "--controller", "computed-input", "--controller", "dae"])
    assert result.exit_code == 0, result.output
    assert "computed-input: not admitted" in result.output
    assert "max_error_x" in result.output and "feedforward" in result.output and "dae" in result.output


@pytest.mark.parametrize(
    "args, code, text",
    [
        (["--poles", "-1,x"], 2, "--poles expects comma-separated numbers"),
        (["--poles", "-1,-2"], 2, "2 pole(s) given"),
        (["--plant", "mL"], 2, "--plant expects NAME=VALUE"),
        (["--offset", "phi=1"], 2, "Unknown state 'phi'"),
        (["--step", "Q=1@2"], 2, "Unknown input 'Q'"),
        (["--controller", "computed-input"], 5, "orthogonal realization"),  # RealizationError
    ],
)
def test_track_command_errors_are_one_line(args, code, text):
    from typer.testing import CliRunner

    from servocon.cli.app import app

    result = CliRunner().invoke(app, ["track", "crane2d", "--t-end", "0.2", "--no-progress", *args])
    assert result.exit_code == code, result.output
    assert text in result.output


def test_integral_action_removes_the_steady_error_of_a_wrong_load_mass(crane):
    plant = Plant(parameters={"mL": 110.0})
    # Sampled at 500 Hz, not the default 1 kHz: half the samples; h |pole| = 0.02 is still small (the discrete loop
    # decays as the continuous one: measured at 6 s 7.1e-8 with the integral, 3.9e-8 at 1 kHz, 4.5e-7 at
    # 250 Hz; 0.0535 without it at every rate).
    runs = {
        integral: servocon.track(
            crane, controller="flat-feedback", plant=plant, bandwidth=10.0, integral=integral, t_end=6.0, rate=500.0
        )
        for integral in (False, True)
    }
    # Without it the law (33) settles where a_0 e balances a_2 times the acceleration the model believes
    # (the cable force of 110 kg on 100 kg): centimetres.  With it the integral takes that up: a 5-fold pole
    # at -10 1/s leaves ~1e-6 of the 5 cm 3 s after the maneuver (measured 7.1e-8).
    assert runs[False].metrics["final_error_z"] > 0.01
    assert runs[True].metrics["final_error_z"] < 1e-6
    assert "integral action" in runs[True].provenance["error_dynamics"]
    assert len(error_dynamics(4, bandwidth=10.0, integral=True).poles) == 5


def test_a_model_written_by_the_user_gets_the_requested_error_dynamics():
    """A single elastic joint (motor inertia Jm driving a link through a spring c, gravity on the link; output
    the link angle): tangential, flat with r = 4, never seen by the controllers before."""
    import sympy as sp

    from servocon.model.mechanical import make_symbols

    (qm, ql), (vm, vl) = make_symbols(["qm", "ql"])
    Jm, Jl, c, mgl, T = sp.symbols("Jm Jl c mgl T", real=True)
    model = servocon.MechanicalModel.from_lagrangian(
        [qm, ql], [vm, vl], [T],
        kinetic_energy=(Jm * vm**2 + Jl * vl**2) / 2,
        potential_energy=c * (qm - ql) ** 2 / 2 - mgl * sp.cos(ql),
        input_forces=[T, 0],
        parameters={"Jm": 0.5, "Jl": 1.0, "c": 50.0, "mgl": 2.0},
        name="elastic-joint",
    )  # fmt: skip
    problem = servocon.ServoConstraintProblem(model, [ql], servocon.RestToRest([0.0], [1.0], duration=2.0))
    analysis = problem.analyze()
    assert (analysis.realization, analysis.flat, analysis.flatness_order) == ("tangential", True, 4)
    poles = [-4.0, -5.0, -6.0, -7.0]
    offset = servocon.track(problem, controller="flat-feedback", poles=poles, plant={"offset": {"ql": 0.02}}, t_end=2.0)
    nominal = servocon.track(problem, controller="flat-feedback", poles=poles, t_end=2.0)
    fitted = fitted_characteristic_polynomial(offset.t, offset.error[:, 0] - nominal.error[:, 0], 4, 0.02)
    # The model is nonlinear (cos ql) but the law linearizes it exactly: the fitted polynomial is the requested one.
    assert np.allclose(fitted, requested_polynomial(poles), rtol=0.05), fitted


def test_track_command_takes_a_model_file(tmp_path):
    from pathlib import Path

    from typer.testing import CliRunner

    from servocon.cli.app import app

    path = Path(__file__).resolve().parents[1] / "examples" / "models" / "cart_pendulum.yaml"
    out = tmp_path / "run.nc"
    args = ["track", str(path), "--offset", "x=0.02", "--t-end", "2", "--no-progress", "--out", str(out)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "TrackingResult(cart-pendulum: controller=computed-input" in result.output
    import xarray

    with xarray.open_dataset(out) as saved:
        assert saved["x"].attrs["units"] == "m" and saved["t"].values[-1] == pytest.approx(2.0)


def test_the_jet_converges_from_a_start_the_prediction_is_far_from():
    """Two elastic joints, 0.01 rad offset on a motor: the measured jet (the spring twists the links) is far
    from the predicted rest; the normal equations alone stagnate there at a scaled residual of 2.5e-3."""
    problem = servocon.load("flexible-joint", n=2)
    offset = {problem.model.coordinate_names[0]: 0.01}
    result = servocon.track(problem, controller="flat-feedback", plant={"offset": offset}, t_end=0.1)
    assert np.all(np.isfinite(result.u)) and result.t[-1] == pytest.approx(0.1)


def test_a_run_past_its_given_feedforward_is_refused(arm):
    feedforward = arm.solve(t_end=2.0, progress=False)
    with pytest.raises(OptionError, match="after the end of the given feedforward"):
        servocon.track(arm, controller="computed-input", feedforward=feedforward, t_end=3.0)
    with pytest.raises(OptionError, match="must be a servocon Result"):
        servocon.track(arm, controller="computed-input", feedforward=np.zeros(3))


# -- state feedback around the stable inverse (unstable internal dynamics) ---------------------------------------


@pytest.fixture(scope="module")
def arm_end_point_auto():
    """The arm's end point tracked with controller="auto" and no feedforward: track solves the stable inverse
    itself (~5 s), as ``problem.solve(formulation="stable-inversion")`` with the same default dt."""
    problem = servocon.load("arm", kappa=0.5)
    return problem, servocon.track(problem, t_end=-7.0)


@pytest.fixture(scope="module")
def arm_end_point_runs(arm_end_point_auto):
    # The stable inverse the auto run solved is problem.solve(formulation="stable-inversion", progress=False)
    # bit for bit (checked: t, q, v, u and the provenance equal): it is not solved a second time.
    problem, auto = arm_end_point_auto
    feedforward = auto.feedforward
    plant = Plant(offset={"theta2": 0.01})
    runs = {name: servocon.track(problem, controller=name, plant=plant, feedforward=feedforward)
            for name in ("feedforward", "state-feedback")}  # fmt: skip
    return problem, feedforward, runs


def test_state_feedback_keeps_the_stable_inverse_of_the_arm_end_point_under_a_perturbation(arm_end_point_runs):
    problem, feedforward, runs = arm_end_point_runs
    assert feedforward.t[0] < problem.trajectory.t_start  # pre-actuation: the stable inverse starts early
    open_loop, closed = runs["feedforward"].metrics, runs["state-feedback"].metrics
    # Open loop the 0.01 rad error in theta2 stays (the plant is marginally stable): ~3e-3 rad in gamma.
    assert open_loop["end_error_gamma"] > 1e-3 and open_loop["final_error_gamma"] > 1e-3
    # Four Butterworth poles at the default bandwidth (4 pi / 6 s = 2.1 1/s) over the 13.5 s from the start to
    # the end of the maneuver: ~exp(-0.8 * 13.5) ~ 2e-5 of the offset is left (measured 5.3e-7 rad).
    assert closed["end_error_gamma"] < 1e-5 and closed["final_error_gamma"] < 1e-7
    assert closed["peak_T"] < 5.0  # bounded: the stable inverse peaks at 3.1 N m


def test_auto_chooses_state_feedback_where_the_internal_dynamics_is_unstable_and_refuses_what_cannot_work(
    arm_end_point_auto,
):
    problem, auto = arm_end_point_auto  # no feedforward given: track solved the stable inverse
    assert auto.controller == "state-feedback"
    assert auto.feedforward.provenance["formulation"] == "stable-inversion"
    with pytest.raises(OptionError, match="no integral action"):
        servocon.track(problem, controller="state-feedback", integral=True)
    # The poles are refused after the feedforward is solved: given the one of the run above, it is not solved again.
    with pytest.raises(RealizationError, match="cannot be given the requested poles"):
        poles = [-1.0, -1.0, -1.0, -1.0]
        servocon.track(problem, controller="state-feedback", poles=poles, t_end=-7.0, feedforward=auto.feedforward)


@pytest.mark.parametrize(
    "options, match",
    [
        ({"controller": "state-feedback", "bandwidth": -1.0}, "bandwidth must be a positive number, got -1.0"),
        ({"bandwidth": np.nan}, "bandwidth must be a finite number"),
        ({"bandwidth": True}, "bandwidth must be a real number"),
        ({"bandwidth": "3"}, "bandwidth must be a real number"),
        ({"controller": "state-feedback", "poles": "-1,-2"}, "give a list of numbers"),
        ({"poles": []}, "give a list of numbers"),
        ({"poles": [-1.0, None]}, "every pole must be a number"),
        ({"poles": [-1.0, np.inf]}, "every pole must be finite"),
        ({"controller": 3}, "Unknown controller 3"),
        ({"integral": "yes"}, "integral must be True or False"),
        ({"rate": -5.0}, "sample rate as a positive number"),
        ({"dt": 0.0}, "dt must be a positive number"),
        ({"t_end": np.inf}, "t_end must be a finite number"),
        ({"progress": 1}, "progress must be True, False or None"),
        ({"feedforward": "ff.csv"}, "must be a servocon Result"),
        ({"plant": {"parameters": {"mass": 3.0}}}, "Unknown plant parameter"),
        ({"plant": {"offset": {"theta1": "a"}}}, "offset 'theta1' must be a real number"),
    ],
)
def test_every_track_option_is_refused_before_the_analysis(arm, monkeypatch, options, match):
    def no_work(*args, **kwargs):
        raise AssertionError("the analysis ran before the options were checked")

    monkeypatch.setattr(type(arm), "analyze", no_work)
    with pytest.raises(OptionError, match=match):
        servocon.track(arm, **options)


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: Plant(seed=-1), "seed must be a whole number"),
        (lambda: Plant(seed=1.5), "seed must be a whole number"),
        (lambda: Plant(rtol=0.0), "rtol must be a positive number"),
        (lambda: Plant(atol=2.0), "small positive tolerance"),
        (lambda: Plant(method="euler"), "Unknown plant integration method 'euler'"),
        (lambda: Plant(noise="loud"), "a number or a mapping"),
        (lambda: Plant(noise={"x": -1.0}), "non-negative"),
        (lambda: Plant(parameters=[1.0]), "a mapping of names to numbers"),
        (lambda: Plant(parameters={"mL": np.nan}), "finite"),
        (lambda: Plant(disturbances=(1.0,)), "must be servocon.tracking.Step"),
        (lambda: Plant(disturbances="step"), "tuple of Step"),
        (lambda: Step(np.inf), "Step magnitude must be a finite number"),
        (lambda: Step(1.0, time="2"), "Step time must be a real number"),
        (lambda: Step(1.0, input=3), "input is an input name"),
        (lambda: BandLimitedNoise(-1.0), "rms = -1.0"),
        (lambda: BandLimitedNoise(1.0, bandwidth=0.0), "bandwidth = 0.0 Hz"),
    ],
)
def test_plant_fields_are_refused_when_the_plant_is_made(make, match):
    with pytest.raises(OptionError, match=match):
        make()
