"""Result files by extension: CSV with units, MATLAB .mat, netCDF .nc and Parquet round-trip the same numbers
(exactly), units and provenance; writes are atomic; `servocon show` summarises and plots a saved result."""

import json
import os
import sys

import numpy as np
import pytest
from numpy.testing import assert_array_equal
from typer.testing import CliRunner

import servocon
from servocon.cli.app import app
from servocon.exceptions import OptionError
from servocon.files.tables import read_table
from test_plotting_io import UNITS, make_result

runner = CliRunner()


@pytest.fixture
def result():
    return make_result()


def columns_of(result) -> dict[str, np.ndarray]:
    return dict(zip(result.columns, result.as_array().T, strict=True))


def test_mat_round_trips_through_loadmat_with_units_and_provenance(tmp_path, result):
    from scipy.io import loadmat

    path = tmp_path / "result.mat"
    result.save(path)
    content = loadmat(path, simplify_cells=True)
    for name, column in columns_of(result).items():
        # A column vector per name, as MATLAB's tables hold them; the doubles are stored bit for bit.
        assert content[name].shape == (len(result.t),)
        assert_array_equal(content[name], column)
    raw = loadmat(path)
    assert raw["xT"].shape == (len(result.t), 1)
    assert content["units"] == UNITS
    assert content["provenance"]["model"] == "crane2d"
    assert content["provenance"]["dt"] == 0.001
    assert content["provenance"]["maneuver_end"] == 3.0
    assert os.listdir(tmp_path) == ["result.mat"]


def test_netcdf_round_trips_through_xarray_with_units_and_provenance(tmp_path, result):
    xr = pytest.importorskip("xarray")
    path = tmp_path / "result.nc"
    result.save(path)
    with xr.open_dataset(path) as dataset:
        assert list(dataset.dims) == ["t"]
        assert_array_equal(dataset["t"].values, result.t)
        for name, column in columns_of(result).items():
            assert_array_equal(dataset[name].values, column)
            assert dataset[name].attrs["units"] == UNITS[name]
        assert dataset.attrs["model"] == "crane2d"
        assert dataset.attrs["formulation"] == "projection"
        assert float(dataset.attrs["dt"]) == 0.001
    assert os.listdir(tmp_path) == ["result.nc"]


def test_netcdf3_through_scipy_where_no_netcdf4_library_is_installed(tmp_path, result, monkeypatch):
    xr = pytest.importorskip("xarray")
    monkeypatch.setattr("servocon.files.tables._netcdf_engine", lambda: "scipy")
    path = tmp_path / "result.nc"
    result.save(path)
    assert path.read_bytes()[:3] == b"CDF"  # the classic netCDF format
    with xr.open_dataset(path, engine="scipy") as dataset:
        for name, column in columns_of(result).items():
            assert_array_equal(dataset[name].values, column)
            assert dataset[name].attrs["units"] == UNITS[name]
        assert dataset.attrs["model"] == "crane2d"


def test_csv_carries_units_and_provenance_in_its_sidecar(tmp_path, result):
    pd = pytest.importorskip("pandas")
    path = tmp_path / "result.csv"
    result.save(path)
    lines = path.read_text(encoding="utf-8").splitlines()
    assert lines[0].split(",") == result.columns
    assert len(lines) == 1 + len(result.t)  # the header, then numbers only
    sidecar = json.loads((tmp_path / "result.csv.json").read_text(encoding="utf-8"))
    assert sidecar["units"] == UNITS and sidecar["columns"] == result.columns
    assert sidecar["provenance"]["model"] == "crane2d"
    # The documented readers: pandas without options, numpy skipping the header.
    frame = pd.read_csv(path)
    assert list(frame.columns) == result.columns
    assert_array_equal(frame.to_numpy(), result.as_array())
    assert result.to_dataframe().attrs["units"] == UNITS
    assert_array_equal(np.loadtxt(path, delimiter=",", skiprows=1), result.as_array())


def test_parquet_round_trips_with_units(tmp_path, result):
    parquet = pytest.importorskip("pyarrow.parquet")
    path = tmp_path / "result.parquet"
    result.save(path)
    table = parquet.read_table(path)
    assert table.column_names == result.columns
    for name, column in columns_of(result).items():
        assert_array_equal(table.column(name).to_numpy(), column)
        assert table.schema.field(name).metadata[b"unit"].decode() == UNITS[name]


@pytest.mark.parametrize("suffix", [".csv", ".mat", ".nc", ".parquet"])
def test_every_format_reads_back_as_the_same_table(tmp_path, result, suffix):
    path = tmp_path / f"result{suffix}"
    result.save(path)
    saved = read_table(path)
    assert saved.columns == result.columns
    assert_array_equal(saved.values, result.as_array())
    assert saved.units == UNITS
    assert saved.provenance["model"] == "crane2d"


def _partial_then_fail(target, *args, **kwargs):
    """A writer that dies half-way: some bytes out, then an error."""
    if hasattr(target, "write"):
        target.write(b"partial")
    else:
        with open(target, "wb") as fh:
            fh.write(b"partial")
    raise RuntimeError("disk on fire")


@pytest.mark.parametrize(
    ("suffix", "writer"),
    [
        (".mat", "scipy.io.savemat"),
        (".nc", "xarray.Dataset.to_netcdf"),
        (".parquet", "pyarrow.parquet.write_table"),
    ],
)
def test_failed_write_keeps_the_previous_file_and_leaves_no_temporary(tmp_path, result, suffix, writer, monkeypatch):
    pytest.importorskip(writer.split(".")[0])
    path = tmp_path / f"result{suffix}"
    path.write_bytes(b"previous")
    # savemat(file, content), Dataset.to_netcdf(self, path), write_table(table, file): the target's position.
    position = 0 if writer == "scipy.io.savemat" else 1
    monkeypatch.setattr(writer, lambda *args, **kwargs: _partial_then_fail(args[position]))
    with pytest.raises(RuntimeError, match="disk on fire"):
        result.save(path)
    assert path.read_bytes() == b"previous"
    assert os.listdir(tmp_path) == [path.name]


def test_columns_that_are_not_matlab_names_are_refused(tmp_path):
    import dataclasses

    odd = dataclasses.replace(make_result(), coordinate_names=["xT", "l", "2theta"])
    with pytest.raises(OptionError, match=r"'2theta_dot'.*cannot be MATLAB variable names"):
        odd.save(tmp_path / "odd.mat")
    assert list(tmp_path.iterdir()) == []


def test_missing_netcdf_library_names_the_extra(tmp_path, result, monkeypatch):
    # A None entry in sys.modules makes "import xarray" raise ImportError, as when it is not installed.
    monkeypatch.setitem(sys.modules, "xarray", None)
    with pytest.raises(OptionError, match=r"pip install 'servocon\[files\]'"):
        result.save(tmp_path / "result.nc")
    assert list(tmp_path.iterdir()) == []
    # The command refuses it before the solve.
    monkeypatch.setattr(servocon.ServoConstraintProblem, "solve", lambda *a, **k: pytest.fail("solved"))
    refused = runner.invoke(app, ["solve", "two-mass", "--out", str(tmp_path / "result.nc")])
    assert refused.exit_code == 2 and "servocon[files]" in refused.stderr


def test_unknown_extension_is_refused(tmp_path, result):
    with pytest.raises(OptionError, match=r"\.csv, \.mat, \.nc, \.parquet"):
        result.save(tmp_path / "result.xlsx")


def test_to_csv_writes_csv_whatever_the_name(tmp_path, result):
    path = tmp_path / "table.txt"
    result.to_csv(path)
    assert path.read_text(encoding="utf-8").splitlines()[0].split(",") == result.columns


# -- the command line -----------------------------------------------------------------------------------------


def test_solve_out_mat_writes_matlab_and_show_summarises_and_plots_it(tmp_path):
    from scipy.io import loadmat

    out, figure = tmp_path / "two-mass.mat", tmp_path / "shown.png"
    solved = runner.invoke(app, ["solve", "two-mass", "--dt", "0.01", "--out", str(out)])
    assert solved.exit_code == 0, solved.output
    content = loadmat(out, simplify_cells=True)
    reference = servocon.load("two-mass").solve(dt=0.01)
    for name, column in columns_of(reference).items():
        assert_array_equal(content[name], column)  # the same deterministic solve, the same doubles
    assert content["provenance"]["model"] == "two-mass"
    assert set(content["units"]) == set(reference.columns)

    shown = runner.invoke(app, ["show", str(out), "--plot", str(figure)])
    assert shown.exit_code == 0, shown.output
    assert "MATLAB 5" in shown.stdout and "time span: 0 s to 10 s" in shown.stdout
    assert "model: two-mass" in shown.stdout
    for name in reference.columns:
        assert f"  {name} " in shown.stdout
    assert figure.read_bytes().startswith(b"\x89PNG")


def test_show_refuses_a_missing_file_and_a_foreign_table(tmp_path):
    missing = runner.invoke(app, ["show", str(tmp_path / "none.csv")])
    assert missing.exit_code == 12 and "none.csv" in missing.stderr
    foreign = tmp_path / "foreign.csv"
    foreign.write_text("a,b\n1,2\n", encoding="utf-8")
    plotted = runner.invoke(app, ["show", str(foreign), "--plot", str(tmp_path / "f.png")])
    assert plotted.exit_code == 2 and "does not hold a servocon result table" in plotted.stderr


def test_csv_comments_must_be_single_lines(tmp_path):
    from servocon.files.atomic import write_csv

    with pytest.raises(OptionError, match="single lines"):
        write_csv(tmp_path / "x.csv", ["t"], np.zeros((1, 1)), comments=["a\nb"])
    assert list(tmp_path.iterdir()) == []
