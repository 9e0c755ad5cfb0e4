"""CSV export, atomic writes and figures of a hand-made Result (no solver involved)."""

import dataclasses
import os
import subprocess
import sys

import numpy as np
import pytest
from numpy.testing import assert_array_equal

import servocon.io
from servocon.io import save_figure_atomic, write_csv, write_text_atomic
from servocon.plotting import RESIDUAL_FLOOR, plot_residuals, plot_result
from servocon.result import Result, SolverStats

PROVENANCE = {"model": "crane2d", "formulation": "projection", "method": "euler", "dt": 0.001, "maneuver_end": 3.0}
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
        y_ref=y.copy(),
        position_residual=residual,
        velocity_residual=10 * residual,
        acceleration_residual=100 * residual,
        coordinate_names=["xT", "l", "theta"],
        input_names=["F", "Mw"],
        output_names=["x", "z"],
        stats=SolverStats(steps=100),
        provenance=dict(PROVENANCE if provenance is None else provenance),
    )


@pytest.fixture
def result() -> Result:
    return make_result()


def data_lines(ax):
    """The curves of an axes, without the maneuver-end marker."""
    return [line for line in ax.get_lines() if line.get_label() != "_maneuver_end"]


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


def test_dataframe_columns_equal_csv_header(tmp_path, result):
    path = tmp_path / "result.csv"
    result.to_csv(path)
    header = path.read_text(encoding="utf-8").splitlines()[0].split(",")
    frame = result.to_dataframe()
    assert list(frame.columns) == header
    assert_array_equal(frame.to_numpy(), result.as_array())


def test_csv_rejects_column_count_mismatch(tmp_path):
    with pytest.raises(ValueError, match="2 column names for an array with 3 columns"):
        write_csv(tmp_path / "bad.csv", ["a", "b"], np.zeros((4, 3)))
    assert list(tmp_path.iterdir()) == []


def test_csv_rejects_names_that_break_the_header(tmp_path):
    with pytest.raises(ValueError, match="must not contain commas"):
        write_csv(tmp_path / "bad.csv", ["a,b", "c"], np.zeros((1, 2)))


def test_csv_rejects_non_table(tmp_path):
    with pytest.raises(ValueError, match="2-D array"):
        write_csv(tmp_path / "bad.csv", ["a"], np.zeros(3))


# -- atomic writes -----------------------------------------------------------------


def test_atomic_write_leaves_no_temp_files(tmp_path, result):
    path = tmp_path / "result.csv"
    result.to_csv(path)
    result.to_csv(path)  # replacing an existing file
    write_text_atomic(tmp_path / "notes.txt", "a\nb\n")
    assert sorted(os.listdir(tmp_path)) == ["notes.txt", "result.csv"]
    assert (tmp_path / "notes.txt").read_bytes() == b"a\nb\n"


def test_failed_csv_write_keeps_previous_file(tmp_path, result, monkeypatch):
    path = tmp_path / "result.csv"
    path.write_text("previous,content\n1,2\n", encoding="utf-8")

    def broken_savetxt(fh, *args, **kwargs):
        fh.write("t,xT\n0.5,")  # a partial row, as if the process died mid-write
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(servocon.io.np, "savetxt", broken_savetxt)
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
    assert len(fig.axes) == 3 + 3 + 2
    assert [ax.get_ylabel() for ax in fig.axes] == [
        "xT", "l", "theta", "xT_dot", "l_dot", "theta_dot", "F", "Mw",
    ]  # fmt: skip
    # The time label sits at the bottom of each column: under F, Mw and, with no third input, theta_dot.
    assert [ax.get_xlabel() for ax in fig.axes] == ["", "", "", "", "", "t [s]", "t [s]", "t [s]"]
    assert fig.get_suptitle() == "crane2d — projection, euler, dt = 0.001 s"
    expected = [*result.q.T, *result.v.T, *result.u.T]
    for ax, column in zip(fig.axes, expected, strict=True):
        (line,) = data_lines(ax)
        assert line.get_linestyle() == "-"
        assert_array_equal(line.get_xdata(), result.t)
        assert_array_equal(line.get_ydata(), column)
        markers = [line for line in ax.get_lines() if line.get_label() == "_maneuver_end"]
        assert len(markers) == 1
        assert markers[0].get_linestyle() == ":"
        assert_array_equal(markers[0].get_xdata(), [3.0, 3.0])
    assert fig.axes[0].get_xlim() == (0.0, 4.0)
    assert not fig.legends


def test_plot_result_draws_others_dashed_with_legend(result):
    undamped = make_result(scale=0.9)
    fig = plot_result(result, others=[undamped], labels=["damped", "undamped"])
    assert len(fig.axes) == 8
    expected = [*undamped.q.T, *undamped.v.T, *undamped.u.T]
    for ax, column in zip(fig.axes, expected, strict=True):
        solid, dashed = data_lines(ax)
        assert solid.get_linestyle() == "-"
        assert dashed.get_linestyle() == "--"
        assert_array_equal(dashed.get_ydata(), column)
    (legend,) = fig.legends
    assert [text.get_text() for text in legend.get_texts()] == ["damped", "undamped"]


def test_plot_result_without_provenance_has_no_title_or_marker():
    bare = make_result(provenance={})
    fig = plot_result(bare)
    assert fig.get_suptitle() == ""
    assert all(len(ax.get_lines()) == 1 for ax in fig.axes)
    assert plot_result(make_result(), title="").get_suptitle() == ""
    assert plot_result(make_result(), title="Fig. 5").get_suptitle() == "Fig. 5"


def test_plot_result_rejects_mismatched_labels_and_others(result):
    with pytest.raises(ValueError, match="2 labels for 3 results"):
        plot_result(result, others=[result, result], labels=["a", "b"])
    other = dataclasses.replace(result, coordinate_names=["x1", "x2", "x3"])
    with pytest.raises(ValueError, match="same model"):
        plot_result(result, others=[other])


def test_plot_result_into_given_figure(result):
    from matplotlib.figure import Figure

    fig = Figure()  # no layout engine: the legend must still be placed
    assert plot_result(result, others=[result], labels=["a", "b"], fig=fig) is fig
    assert len(fig.axes) == 8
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
        "import sys, servocon, servocon.result, servocon.io, servocon.plotting; "
        "heavy = [m for m in ('matplotlib', 'pandas') if m in sys.modules]; "
        "assert not heavy, heavy"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_plotting_does_not_use_pyplot(tmp_path):
    code = (
        "import sys\n"
        "sys.path.insert(0, sys.argv[1])\n"
        "from test_plotting_io import make_result\n"
        "from servocon.io import save_figure_atomic\n"
        "from servocon.plotting import plot_residuals\n"
        "r = make_result()\n"
        "save_figure_atomic(r.plot(others=[r], labels=['a', 'b']), sys.argv[2] + '/a.png', dpi=30)\n"
        "save_figure_atomic(plot_residuals(r), sys.argv[2] + '/b.png', dpi=30)\n"
        "assert 'matplotlib.pyplot' not in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code, os.path.dirname(__file__), str(tmp_path)], check=True)
