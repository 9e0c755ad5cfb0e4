"""CSV export, atomic writes and figures of a hand-made Result (no solver involved)."""

import dataclasses
import os
import subprocess
import sys

import numpy as np
import pytest
from numpy.testing import assert_array_equal

import servocon.files.atomic
from servocon.exceptions import OptionError
from servocon.files.atomic import save_figure_atomic, write_csv, write_text_atomic
from servocon.results.plotting import RESIDUAL_FLOOR, plot_residuals, plot_result
from servocon.results.result import Result, SolverStats

PROVENANCE = {"model": "crane2d", "formulation": "projection", "method": "euler", "dt": 0.001, "maneuver_end": 3.0}
UNITS = {
    "t": "s", "xT": "m", "l": "m", "theta": "rad", "xT_dot": "m/s", "l_dot": "m/s", "theta_dot": "rad/s",
    "F": "N", "Mw": "N m", "x": "m", "z": "m",
}  # fmt: skip
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def make_result(scale: float = 1.0, provenance: dict | None = None) -> Result:
    """A crane-like Result: f = 3 coordinates, m = 2 inputs and outputs, 101 time points."""
    t = np.linspace(0.0, 4.0, 101)
    q = scale * np.column_stack([np.sin(t), 1.5 + 0.3 * np.cos(t), 0.05 * np.sin(3 * t)])
    v = scale * np.column_stack([np.cos(t), -0.3 * np.sin(t), 0.15 * np.cos(3 * t)])
    u = scale * np.column_stack([120 * np.sin(2 * t), 392.4 + np.cos(t) / 3])
    y = np.column_stack([q[:, 0] + q[:, 1] * np.sin(q[:, 2]), q[:, 1] * np.cos(q[:, 2])])
    residual = 1e-12 * np.column_stack([np.sin(7 * t), np.cos(5 * t)])
    residual[::10] = 0.0  # exact zeros must survive the log scale
    return Result(
        t=t,
        q=q,
        v=v,
        u=u,
        y=y,
        y_ref=y - residual,
        position_residual=residual,
        velocity_residual=10 * residual,
        acceleration_residual=100 * residual,
        coordinate_names=["xT", "l", "theta"],
        input_names=["F", "Mw"],
        output_names=["x", "z"],
        stats=SolverStats(steps=100),
        provenance=dict(PROVENANCE if provenance is None else provenance),
        units=dict(UNITS),
    )


@pytest.fixture
def result() -> Result:
    return make_result()


@pytest.fixture(autouse=True)
def close_figures():
    """Figures are pyplot-managed by default: close them, so that tests do not pile up open figures."""
    yield
    if "matplotlib.pyplot" in sys.modules:
        sys.modules["matplotlib.pyplot"].close("all")


def data_lines(ax):
    """The curves of an axes, without the maneuver-end marker and the prescribed y~."""
    return [line for line in ax.get_lines() if line.get_label() not in ("_maneuver_end", "_reference")]


# -- CSV ---------------------------------------------------------------------------


def test_csv_header_is_columns_and_values_round_trip_exactly(tmp_path, result):
    path = tmp_path / "result.csv"
    result.to_csv(path)
    header = path.read_text(encoding="utf-8").splitlines()[0]
    assert header.split(",") == result.columns
    assert_array_equal(np.loadtxt(path, skiprows=1, delimiter=","), result.as_array())


def test_csv_round_trips_awkward_floats(tmp_path):
    values = np.array([[1 / 3, -0.0, 5e-324, 1.7976931348623157e308, np.pi * 1e-17, -(2.0**-1074) * 3]])
    path = tmp_path / "awkward.csv"
    write_csv(path, [f"c{i}" for i in range(values.shape[1])], values)
    assert_array_equal(np.loadtxt(path, skiprows=1, delimiter=",", ndmin=2), values)


@pytest.mark.parametrize("at_once", [servocon.files.atomic._CSV_VALUES_AT_ONCE, 1, 25])
@pytest.mark.parametrize("rows", [0, 1, 7, 400])
def test_csv_text_is_that_of_numpy_savetxt(tmp_path, monkeypatch, at_once, rows):
    """write_csv formats blocks of rows at once; the file holds the bytes np.savetxt writes row by row, on
    awkward values and with comments, whatever the blocks' size (1 value at once: a row per block)."""
    monkeypatch.setattr(servocon.files.atomic, "_CSV_VALUES_AT_ONCE", at_once)
    awkward = [np.nan, np.inf, -np.inf, -0.0, 0.0, 5e-324, -(2.0**-1074) * 3, 2.2250738585072014e-308, 1 / 3]
    awkward += [1.7976931348623157e308, -1e-300, 1e16, 123456789012345678.0, 0.1, np.pi * 1e-17]
    generator = np.random.default_rng(7)
    values = generator.standard_normal((rows, 11)) * 10.0 ** generator.integers(-30, 30, (rows, 11))
    values.ravel()[: min(values.size, len(awkward))] = awkward[: values.size]
    columns = [f"c{i}" for i in range(values.shape[1])]
    path, expected = tmp_path / "written.csv", tmp_path / "savetxt.csv"
    write_csv(path, columns, values, comments=["one comment", "another"])
    with open(expected, "w", encoding="utf-8", newline="") as fh:
        header = "\n".join([",".join(columns), "# one comment", "# another"])
        np.savetxt(fh, values, delimiter=",", header=header, comments="", fmt="%.17g")
    assert path.read_bytes() == expected.read_bytes()


def test_dataframe_columns_equal_csv_header(tmp_path, result):
    path = tmp_path / "result.csv"
    result.to_csv(path)
    header = path.read_text(encoding="utf-8").splitlines()[0].split(",")
    frame = result.to_dataframe()
    assert list(frame.columns) == header
    assert_array_equal(frame.to_numpy(), result.as_array())


def test_csv_rejects_column_count_mismatch(tmp_path):
    with pytest.raises(OptionError, match="2 column names for an array with 3 columns"):
        write_csv(tmp_path / "bad.csv", ["a", "b"], np.zeros((4, 3)))
    assert list(tmp_path.iterdir()) == []


def test_csv_rejects_names_that_break_the_header(tmp_path):
    with pytest.raises(ValueError, match="must not contain commas"):
        write_csv(tmp_path / "bad.csv", ["a,b", "c"], np.zeros((1, 2)))


def test_csv_rejects_non_table(tmp_path):
    with pytest.raises(OptionError, match="2-D array"):
        write_csv(tmp_path / "bad.csv", ["a"], np.zeros(3))


# -- atomic writes -----------------------------------------------------------------


def test_atomic_write_leaves_no_temp_files(tmp_path, result):
    path = tmp_path / "result.csv"
    result.to_csv(path)
    result.to_csv(path)  # replacing an existing file
    write_text_atomic(tmp_path / "notes.txt", "a\nb\n")
    assert sorted(os.listdir(tmp_path)) == ["notes.txt", "result.csv", "result.csv.json"]
    assert (tmp_path / "notes.txt").read_bytes() == b"a\nb\n"


def test_failed_csv_write_keeps_previous_file(tmp_path, result, monkeypatch):
    path = tmp_path / "result.csv"
    path.write_text("previous,content\n1,2\n", encoding="utf-8")

    def broken_rows(fh, table):
        fh.write("0.5,")  # a partial row, as if the process died mid-write
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(servocon.files.atomic, "_write_rows", broken_rows)
    with pytest.raises(RuntimeError, match="disk on fire"):
        result.to_csv(path)
    assert path.read_text(encoding="utf-8") == "previous,content\n1,2\n"
    assert os.listdir(tmp_path) == ["result.csv"]


def test_failed_figure_save_keeps_previous_file(tmp_path, result, monkeypatch):
    path = tmp_path / "result.png"
    path.write_bytes(b"old")
    fig = plot_result(result)

    def broken_savefig(fh, **kwargs):
        fh.write(PNG_SIGNATURE)
        raise KeyboardInterrupt

    monkeypatch.setattr(fig, "savefig", broken_savefig)
    with pytest.raises(KeyboardInterrupt):
        save_figure_atomic(fig, path)
    assert path.read_bytes() == b"old"
    assert os.listdir(tmp_path) == ["result.png"]


def test_missing_directory_raises_oserror(tmp_path, result):
    with pytest.raises(FileNotFoundError):
        result.to_csv(tmp_path / "no" / "such" / "dir" / "result.csv")


@pytest.mark.skipif(os.name != "posix", reason="POSIX permission bits")
def test_atomic_file_gets_ordinary_permissions(tmp_path):
    plain = tmp_path / "plain.txt"
    plain.write_text("x")
    write_text_atomic(tmp_path / "atomic.txt", "x")
    assert (tmp_path / "atomic.txt").stat().st_mode == plain.stat().st_mode


# -- figures -----------------------------------------------------------------------


def test_plot_result_grid_and_labels(result):
    fig = result.plot()
    assert len(fig.axes) == 3 + 3 + 2 + 2 + 1
    assert [ax.get_ylabel() for ax in fig.axes] == [
        "xT [m]", "l [m]", "theta [rad]", "xT_dot [m/s]", "l_dot [m/s]", "theta_dot [rad/s]", "F [N]", "Mw [N m]",
        "x [m]", "z [m]", "y - y~ [m]",
    ]  # fmt: skip
    # The time label sits at the bottom of each column: under the outputs and the tracking error.
    assert [ax.get_xlabel() for ax in fig.axes] == [""] * 8 + ["t [s]"] * 3
    assert fig.get_suptitle() == "crane2d — projection, euler, dt = 0.001 s"
    expected = [*result.q.T, *result.v.T, *result.u.T, *result.y.T]
    for ax, column in zip(fig.axes[:10], expected, strict=True):
        (line,) = data_lines(ax)
        assert line.get_linestyle() == "-"
        assert_array_equal(line.get_xdata(), result.t)
        assert_array_equal(line.get_ydata(), column)
        markers = [line for line in ax.get_lines() if line.get_label() == "_maneuver_end"]
        assert len(markers) == 1
        assert markers[0].get_linestyle() == ":"
        assert_array_equal(markers[0].get_xdata(), [3.0, 3.0])
    for ax, reference in zip(fig.axes[8:10], result.y_ref.T, strict=True):
        (line,) = [line for line in ax.get_lines() if line.get_label() == "_reference"]
        assert line.get_linestyle() == "--"
        assert_array_equal(line.get_ydata(), reference)
    errors = data_lines(fig.axes[10])
    assert [line.get_label() for line in errors] == ["x", "z"]
    for line, column in zip(errors, (result.y - result.y_ref).T, strict=True):
        assert_array_equal(line.get_ydata(), column)
    assert fig.axes[0].get_xlim() == (0.0, 4.0)
    (legend,) = fig.legends
    assert [text.get_text() for text in legend.get_texts()] == ["prescribed y~", "end of maneuver (t = 3 s)"]


def test_plot_result_draws_others_dashed_with_legend(result):
    undamped = make_result(scale=0.9)
    fig = plot_result(result, others=[undamped], labels=["damped", "undamped"])
    assert len(fig.axes) == 11
    expected = [*undamped.q.T, *undamped.v.T, *undamped.u.T, *undamped.y.T]
    for ax, column in zip(fig.axes[:10], expected, strict=True):
        solid, dashed = data_lines(ax)
        assert solid.get_linestyle() == "-"
        assert dashed.get_linestyle() == "--"
        assert_array_equal(dashed.get_ydata(), column)
    (legend,) = fig.legends
    assert [text.get_text() for text in legend.get_texts()] == [
        "damped", "undamped", "prescribed y~", "end of maneuver (t = 3 s)",
    ]  # fmt: skip


def _wide_result(f: int, m: int) -> Result:
    """A Result with f coordinates and m inputs/outputs (the shape of serial-arm n = 10: f = 10, m = 9)."""
    t = np.linspace(0.0, 1.0, 11)
    ones = np.ones((len(t), 1))
    return Result(
        t=t, q=t[:, None] * np.ones((1, f)), v=np.ones((len(t), f)), u=ones * np.arange(m), y=ones * np.arange(m),
        y_ref=ones * np.arange(m), position_residual=np.zeros((len(t), m)), velocity_residual=np.zeros((len(t), m)),
        acceleration_residual=np.zeros((len(t), m)), coordinate_names=[f"theta{i + 1}" for i in range(f)],
        input_names=[f"T{i + 1}" for i in range(m)], output_names=[f"y{i + 1}" for i in range(m)],
    )  # fmt: skip


def test_many_components_wrap_into_rows_of_at_most_four_panels():
    fig = plot_result(_wide_result(10, 9), managed=False)
    # Rows: 10 coordinates -> 3, 10 velocities -> 3, 9 inputs -> 3, 9 outputs + the error panel -> 3.
    assert len(fig.axes) == 10 + 10 + 9 + 10
    grid = fig.axes[0].get_subplotspec().get_gridspec()
    assert grid.get_geometry() == (12, 4)
    width, height = fig.get_size_inches()
    # 4 panels of 3.0 in (+ 0.6 in margin), 12 rows of 1.8 in (+ 1.2 in title and legend): never a strip.
    assert (width, height) == pytest.approx((4 * 3.0 + 0.6, 12 * 1.8 + 1.2))
    assert width * 120 < 1600  # at the command's dpi of 120
    # A small model keeps one row per group: crane2d's three coordinates in three columns.
    assert make_result().plot(managed=False).axes[0].get_subplotspec().get_gridspec().get_geometry() == (4, 3)


def test_plot_result_without_provenance_has_no_title_or_marker():
    bare = make_result(provenance={})
    fig = plot_result(bare)
    assert fig.get_suptitle() == ""
    assert not [line for ax in fig.axes for line in ax.get_lines() if line.get_label() == "_maneuver_end"]
    (legend,) = fig.legends
    assert [text.get_text() for text in legend.get_texts()] == ["prescribed y~"]
    assert plot_result(make_result(), title="").get_suptitle() == ""
    assert plot_result(make_result(), title="Fig. 5").get_suptitle() == "Fig. 5"


def test_plot_result_rejects_mismatched_labels_and_others(result):
    with pytest.raises(OptionError, match="2 labels for 3 results"):
        plot_result(result, others=[result, result], labels=["a", "b"])
    other = dataclasses.replace(result, coordinate_names=["x1", "x2", "x3"])
    with pytest.raises(OptionError, match="same model"):
        plot_result(result, others=[other])
    with pytest.raises(OptionError, match="max_columns must be at least 1"):
        plot_result(result, max_columns=0)


def test_plot_result_into_given_figure(result):
    from matplotlib.figure import Figure

    fig = Figure()  # no layout engine: the legend must still be placed
    assert plot_result(result, others=[result], labels=["a", "b"], fig=fig) is fig
    assert len(fig.axes) == 11
    assert len(fig.legends) == 1


def test_plot_residuals_floors_zeros_on_log_scale(result):
    fig = plot_residuals(result)
    assert len(fig.axes) == 3
    levels = [result.position_residual, result.velocity_residual, result.acceleration_residual]
    for ax, residual in zip(fig.axes, levels, strict=True):
        assert ax.get_yscale() == "log"
        lines = data_lines(ax)
        assert [line.get_label() for line in lines] == ["x", "z"]
        for line, column in zip(lines, residual.T, strict=True):
            assert_array_equal(line.get_ydata(), np.maximum(np.abs(column), RESIDUAL_FLOOR))
    assert fig.axes[-1].get_xlabel() == "t [s]"
    assert [ax.get_ylabel().splitlines()[0] for ax in fig.axes] == [
        "position [m]", "velocity [m/s]", "acceleration [m/s^2]",
    ]  # fmt: skip
    (legend,) = fig.legends
    assert [text.get_text() for text in legend.get_texts()] == ["x", "z", "end of maneuver (t = 3 s)"]


@pytest.mark.parametrize(
    ("name", "signature"),
    [("result.png", PNG_SIGNATURE), ("result.pdf", b"%PDF"), ("result.svg", b"<?xml")],
)
def test_save_figure_atomic_writes_the_format_of_the_suffix(tmp_path, result, name, signature):
    path = tmp_path / name
    save_figure_atomic(plot_result(result), path, dpi=50)
    content = path.read_bytes()
    assert len(content) > len(signature)
    assert content.startswith(signature)
    assert os.listdir(tmp_path) == [name]


def test_save_figure_atomic_explicit_format_appends_no_extension(tmp_path, result):
    path = tmp_path / "figure"
    save_figure_atomic(plot_residuals(result), path, format="png", dpi=50)
    assert os.listdir(tmp_path) == ["figure"]
    assert path.read_bytes().startswith(PNG_SIGNATURE)


# -- import weight -----------------------------------------------------------------


def test_import_servocon_loads_neither_matplotlib_nor_pandas():
    code = (
        "import sys, servocon, servocon.results.result, servocon.files.atomic, servocon.results.plotting; "
        "heavy = [m for m in ('matplotlib', 'pandas') if m in sys.modules]; "
        "assert not heavy, heavy"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_unmanaged_figures_do_not_use_pyplot(tmp_path):
    code = (
        "import sys\n"
        "sys.path.insert(0, sys.argv[1])\n"
        "from test_plotting_io import make_result\n"
        "from servocon.files.atomic import save_figure_atomic\n"
        "from servocon.results.plotting import plot_residuals\n"
        "r = make_result()\n"
        "save_figure_atomic(r.plot(others=[r], labels=['a', 'b'], managed=False), sys.argv[2] + '/a.png', dpi=30)\n"
        "save_figure_atomic(plot_residuals(r, managed=False), sys.argv[2] + '/b.png', dpi=30)\n"
        "assert 'matplotlib.pyplot' not in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code, os.path.dirname(__file__), str(tmp_path)], check=True)


def test_plot_returns_a_pyplot_figure_that_plt_show_displays(result):
    import matplotlib.pyplot as plt

    fig = result.plot()
    # plt.show() and Jupyter's inline backend show the figures pyplot manages: this one is among them.
    assert fig.number in plt.get_fignums()
    assert plt.gcf() is fig
    residuals = plot_residuals(result)
    assert residuals.number in plt.get_fignums()


# -- a real result -----------------------------------------------------------------------------------------

# The crane's SI units, as MechanicalModel.units of the built-in crane2d declares them.
CRANE_UNITS = {"xT": "m", "l": "m", "theta": "rad", "F": "N", "Mw": "N m", "x": "m", "z": "m"}


def test_crane2d_figure_labels_every_axis_with_its_unit(monkeypatch):
    import servocon
    import servocon.model.units

    problem = servocon.load("crane2d")
    if not getattr(problem.model, "units", None):
        # A model without declared units gives empty ones; this test is about the figure, so give the crane's.
        monkeypatch.setattr(servocon.model.units, "model_units", lambda p: dict(CRANE_UNITS))
    result = problem.solve(dt=0.01)
    fig = result.plot(managed=False)
    assert [ax.get_ylabel() for ax in fig.axes] == [
        "xT [m]", "l [m]", "theta [rad]", "xT_dot [m/s]", "l_dot [m/s]", "theta_dot [rad/s]", "F [N]", "Mw [N m]",
        "x [m]", "z [m]", "y - y~ [m]",
    ]  # fmt: skip
    assert sorted({ax.get_xlabel() for ax in fig.axes}) == ["", "t [s]"]
    assert [ax.get_xlabel() for ax in fig.axes][-3:] == ["t [s]"] * 3
    # The outputs panels draw y and the prescribed y~ of the solve, the error panel their difference.
    x_panel, error_panel = fig.axes[8], fig.axes[10]
    (y_line,) = [line for line in x_panel.get_lines() if line.get_label() == "_result0"]
    (reference,) = [line for line in x_panel.get_lines() if line.get_label() == "_reference"]
    assert_array_equal(y_line.get_ydata(), result.y[:, 0])
    assert_array_equal(reference.get_ydata(), result.y_ref[:, 0])
    x_error = data_lines(error_panel)[0]
    assert_array_equal(x_error.get_ydata(), result.y[:, 0] - result.y_ref[:, 0])
    (legend,) = fig.legends
    assert [text.get_text() for text in legend.get_texts()] == ["prescribed y~", "end of maneuver (t = 3 s)"]
    residuals = plot_residuals(result, managed=False)
    assert residuals.axes[0].get_ylabel().startswith("position [m]")


@pytest.mark.parametrize("kind", ["pipe", "link to a device", "dangling link"])
def test_an_output_path_that_is_not_a_regular_file_is_refused_before_work(tmp_path, kind):
    """An atomic write puts a new file in the target's place: over a pipe or a link to a device that would
    replace what the user pointed at, so the path is refused when it is checked, before any solve."""
    from servocon.exceptions import OutputPathError
    from servocon.files.output_paths import check_output_path

    target = tmp_path / "out.csv"
    if kind == "pipe":
        os.mkfifo(target)
    elif kind == "link to a device":
        target.symlink_to("/dev/null")
    else:
        target.symlink_to(tmp_path / "missing.csv")
    with pytest.raises(OutputPathError, match="cannot write --out"):
        check_output_path(target, "table", "--out")


def test_a_link_to_a_regular_file_is_replaced_and_the_file_it_named_is_kept(tmp_path):
    from servocon.files.output_paths import check_output_path

    real = tmp_path / "real.csv"
    real.write_text("kept\n")
    link = tmp_path / "link.csv"
    link.symlink_to(real)
    assert check_output_path(link, "table", "--out") == link
    servocon.load("two-mass").solve(t_end=0.2, verify=False).save(link)
    assert not link.is_symlink() and real.read_text() == "kept\n"
