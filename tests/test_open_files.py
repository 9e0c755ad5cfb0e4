"""servocon's files open in the usual readers without options: plain CSV with a JSON sidecar for units and
provenance, MATLAB files for ``scipy.io.loadmat``; ``servocon show`` reads the CSV with its sidecar, and the
tables of older versions (units and provenance in comment lines) too."""

import json
import os

import numpy as np
import pytest
from numpy.testing import assert_array_equal
from typer.testing import CliRunner

from servocon.cli.app import app
from servocon.exceptions import OutputPathError
from servocon.files.atomic import write_csv
from servocon.files.tables import read_table, sidecar_path
from test_plotting_io import PROVENANCE, UNITS, make_result

runner = CliRunner()


@pytest.fixture
def result():
    return make_result()


def test_pandas_reads_the_csv_without_options(tmp_path, result):
    pd = pytest.importorskip("pandas")
    path = tmp_path / "result.csv"
    result.save(path)
    frame = pd.read_csv(path)
    assert list(frame.columns) == result.columns
    assert frame.dtypes.map(lambda dtype: dtype.kind).eq("f").all()
    assert_array_equal(frame.to_numpy(), result.as_array())


def test_numpy_genfromtxt_reads_the_csv_with_its_names(tmp_path, result):
    path = tmp_path / "result.csv"
    result.save(path)
    table = np.genfromtxt(path, delimiter=",", names=True)
    assert list(table.dtype.names) == result.columns
    for name, column in zip(result.columns, result.as_array().T, strict=True):
        assert_array_equal(table[name], column)


def test_scipy_loadmat_reads_the_mat_file_without_options(tmp_path, result):
    from scipy.io import loadmat

    path = tmp_path / "result.mat"
    result.save(path)
    content = loadmat(path)
    for name, column in zip(result.columns, result.as_array().T, strict=True):
        assert content[name].shape == (len(result.t), 1)
        assert_array_equal(content[name][:, 0], column)
    assert str(content["units"]["theta"][0, 0][0]) == "rad"
    assert str(content["provenance"]["model"][0, 0][0]) == "crane2d"


def test_the_sidecar_round_trips_units_and_provenance(tmp_path, result):
    path = tmp_path / "result.csv"
    result.save(path)
    assert sidecar_path(path) == tmp_path / "result.csv.json"
    sidecar = json.loads(sidecar_path(path).read_text(encoding="utf-8"))
    assert sidecar == {"columns": result.columns, "units": UNITS, "provenance": PROVENANCE}
    saved = read_table(path)
    assert (saved.columns, saved.units, saved.provenance) == (result.columns, UNITS, PROVENANCE)
    assert_array_equal(saved.values, result.as_array())


def test_a_failed_write_keeps_the_previous_table_and_sidecar(tmp_path, result, monkeypatch):
    import servocon.files.atomic

    path = tmp_path / "result.csv"
    result.save(path)
    before = {name: (tmp_path / name).read_bytes() for name in os.listdir(tmp_path)}

    def broken_rows(fh, table):
        fh.write("0.5,")
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(servocon.files.atomic, "_write_rows", broken_rows)
    with pytest.raises(RuntimeError, match="disk on fire"):
        make_result(scale=2.0).save(path)
    assert {name: (tmp_path / name).read_bytes() for name in os.listdir(tmp_path)} == before


def test_a_missing_directory_names_the_table(tmp_path, result):
    target = tmp_path / "no" / "result.csv"
    with pytest.raises(OutputPathError) as info:  # refused before anything is written, naming path and directory
        result.save(target)
    assert str(target) in str(info.value) and "does not exist" in str(info.value)
    assert not target.parent.exists()


def test_tables_of_older_versions_with_comment_lines_are_still_read(tmp_path, result):
    path = tmp_path / "old.csv"
    comments = [f"units: {','.join(UNITS[c] for c in result.columns)}", f"provenance: {json.dumps(PROVENANCE)}"]
    write_csv(path, result.columns, result.as_array(), comments=comments)
    saved = read_table(path)
    assert (saved.units, saved.provenance) == (UNITS, PROVENANCE)
    assert_array_equal(saved.values, result.as_array())
    shown = runner.invoke(app, ["show", str(path)])
    assert shown.exit_code == 0, shown.output
    assert "[rad]" in shown.stdout and "model: crane2d" in shown.stdout


def test_a_plain_csv_without_sidecar_shows_without_units(tmp_path):
    path = tmp_path / "plain.csv"
    path.write_text("t,x\n0,1\n1,2\n", encoding="utf-8")
    shown = runner.invoke(app, ["show", str(path)])
    assert shown.exit_code == 0, shown.output
    assert "  x  [-]  1 .. 2" in shown.stdout


def test_solve_out_csv_writes_table_and_sidecar_and_show_prints_the_units(tmp_path):
    pd = pytest.importorskip("pandas")
    out = tmp_path / "x.csv"
    solved = runner.invoke(app, ["solve", "crane2d", "--t-end", "0.5", "--no-progress", "--out", str(out)])
    assert solved.exit_code == 0, solved.output
    assert sorted(os.listdir(tmp_path)) == ["x.csv", "x.csv.json"]
    frame = pd.read_csv(out)
    assert list(frame.columns) == ["t", "xT", "l", "theta", "xT_dot", "l_dot", "theta_dot", "F", "Mw", "x", "z"]
    assert len(frame) == 501 and frame["t"].iloc[-1] == pytest.approx(0.5)
    sidecar = json.loads((tmp_path / "x.csv.json").read_text(encoding="utf-8"))
    assert sidecar["units"]["F"] == "N" and sidecar["provenance"]["model"] == "crane2d"

    shown = runner.invoke(app, ["show", str(out)])
    assert shown.exit_code == 0, shown.output
    assert "time span: 0 s to 0.5 s" in shown.stdout and "model: crane2d" in shown.stdout
    for name, unit in sidecar["units"].items():
        assert f"[{unit}]" in next(line for line in shown.stdout.splitlines() if line.startswith(f"  {name} "))
