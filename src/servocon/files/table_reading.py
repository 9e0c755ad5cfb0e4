"""Reading result tables back: :func:`read_table`, in bounded memory, refusing what is not a servocon table.

The file (and a CSV's ``NAME.csv.json`` sidecar) is read by :func:`servocon.files.reading.read_regular_file`: a
regular file of at most :data:`MAX_TABLE_BYTES`, never a pipe or a device.  Its bytes are parsed in memory by
the library of the format (numpy for CSV, :mod:`json`, :func:`scipy.io.loadmat`, netCDF4 / xarray, pyarrow);
whatever those parsers raise on malformed bytes becomes a :class:`~servocon.exceptions.ResultFileError` naming
the file and the format, and the parsed content is checked to be a table (named numeric columns of one length,
units as text, provenance as a mapping) before ``servocon show`` prints it.
"""

from __future__ import annotations

import io
import json
import warnings
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from servocon.exceptions import OptionError, ResourceLimitError, ResultFileError, ServoconError
from servocon.files.reading import read_regular_file

__all__ = ["FORMATS", "MAX_TABLE_BYTES", "PlottedTable", "SavedTable", "read_table", "sidecar_path", "table_suffix"]

# A table of 10^6 rows and 40 columns is about 0.8 GB of CSV; a file beyond a gibibyte is no table to print.
MAX_TABLE_BYTES = 1 << 30
# The sidecar holds the units and the provenance of a table: kilobytes; ten megabytes is far beyond any.
MAX_SIDECAR_BYTES = 10_000_000
RESERVED_MAT_NAMES = ("units", "provenance")

#: Extension -> what the file is.
FORMATS = {
    ".csv": "CSV text, units and provenance in the sidecar NAME.csv.json",
    ".mat": "MATLAB 5 (scipy.io.savemat)",
    ".nc": "netCDF (xarray)",
    ".parquet": "Parquet (pyarrow)",
}


@dataclass
class SavedTable:
    """A result table read back from a file: its columns, values (rows x columns), units and provenance."""

    path: Path
    columns: list[str]
    values: np.ndarray
    units: dict[str, str] = field(default_factory=dict)
    provenance: dict[str, Any] = field(default_factory=dict)

    def column(self, name: str) -> np.ndarray:
        return self.values[:, self.columns.index(name)]

    def as_plotted(self) -> PlottedTable:
        """The table split as a Result's (``t``, coordinates, their ``_dot``, inputs, outputs) for
        :func:`servocon.results.plotting.plot_result`; the columns must be in the order servocon writes them."""
        names = self.columns
        coordinates = [c for c in names if f"{c}_dot" in names]
        f = len(coordinates)
        rest = len(names) - 1 - 2 * f
        if names[:1] != ["t"] or rest < 0 or rest % 2 or names[1 : 1 + f] != coordinates:
            raise OptionError(
                f"{self.path} does not hold a servocon result table (t, coordinates, their _dot, inputs, outputs): "
                f"its columns are {names}."
            )
        m = rest // 2  # inputs and reactions, as many as the outputs and constraints c(q) after them
        n_c = len(_names(self.provenance.get("reactions", ())))  # the reactions of passive constraints
        table, u, y = self.values, 1 + 2 * f, 1 + 2 * f + m
        return PlottedTable(
            t=table[:, 0],
            q=table[:, 1 : 1 + f],
            v=table[:, 1 + f : u],
            u=table[:, u : y - n_c],
            reactions=table[:, y - n_c : y],
            y=table[:, y:],
            coordinate_names=coordinates,
            input_names=names[u : y - n_c],
            reaction_names=names[y - n_c : y],
            output_names=names[y:],
            units=self.units,
            provenance=self.provenance,
        )


def _names(value) -> list[str]:
    """A list of names from the provenance of any format: a list (CSV's sidecar, Parquet) or the text
    ``"a, b"`` (MAT and netCDF flatten lists)."""
    if isinstance(value, str):
        return [name.strip() for name in value.split(",") if name.strip()]
    return [str(name) for name in np.atleast_1d(value).ravel()] if value is not None else []


@dataclass
class PlottedTable:
    """A saved table in the shape :func:`servocon.results.plotting.plot_result` reads (no prescribed ``y~`` saved)."""

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    u: np.ndarray
    reactions: np.ndarray
    y: np.ndarray
    coordinate_names: list[str]
    input_names: list[str]
    reaction_names: list[str]
    output_names: list[str]
    units: dict[str, str]
    provenance: dict[str, Any]
    y_ref: None = None


def table_suffix(path) -> str:
    """The extension of the table ``path`` (lower case), or OptionError for one servocon does not write."""
    suffix = Path(path).suffix.lower()
    if suffix not in FORMATS:
        found = f"extension '{Path(path).suffix}'" if Path(path).suffix else "no extension"
        raise OptionError(
            f"'{path}' has {found}; servocon writes result tables as {', '.join(FORMATS)}. Choose a file name "
            f"with one of these extensions."
        )
    return suffix


def need_module(module: str, suffix: str):
    """Import ``module`` for the ``suffix`` format, or explain which extra installs it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise OptionError(
            f"writing and reading {suffix} files needs the Python package '{module}', which is not installed: "
            f"pip install 'servocon[files]' (or pip install {module}), or choose a .csv or .mat file."
        ) from exc


def netcdf_engine() -> str:
    """netCDF4 (HDF5-based netCDF-4) where installed, else h5netcdf, else scipy's netCDF-3 writer."""
    import importlib.util

    for module, engine in (("netCDF4", "netcdf4"), ("h5netcdf", "h5netcdf")):
        if importlib.util.find_spec(module) is not None:
            return engine
    return "scipy"


def sidecar_path(path) -> Path:
    """The sidecar of the CSV table ``path``, which holds its units and provenance: ``NAME.csv.json``."""
    path = Path(path)
    return path.with_name(f"{path.name}.json")


def read_table(path) -> SavedTable:
    """Read a file written by :func:`servocon.files.tables.write_table` (any of its formats).

    Parameters
    ----------
    path : str or path-like
        A ``.csv`` (with its optional ``.csv.json`` sidecar), ``.mat``, ``.nc`` or ``.parquet`` file.

    Returns
    -------
    SavedTable
        Its columns, values (rows x columns), units and provenance.

    Raises
    ------
    OptionError
        For an extension servocon does not write, or a format whose library is not installed.
    FileNotFoundError
        For a path where nothing is.
    ResultFileError
        For a file that cannot be opened, is not a regular file, is larger than :data:`MAX_TABLE_BYTES`, or whose
        content is not a table of that format.
    ResourceLimitError
        When the parser of the format runs out of memory on the file.
    """
    suffix = table_suffix(path)
    path = Path(path)
    if not path.exists() and not path.is_symlink():
        raise FileNotFoundError(2, "No such file", str(path))
    data = read_regular_file(path, MAX_TABLE_BYTES, "result table", ResultFileError)
    reader = {".csv": _read_csv, ".mat": _read_mat, ".nc": _read_netcdf, ".parquet": _read_parquet}[suffix]
    return _checked(reader(path, data))


@contextmanager
def _parsing(path: Path, what: str) -> Iterator[None]:
    """Errors of a foreign parser (numpy, json, scipy.io, netCDF4, pyarrow) on malformed bytes, as
    ResultFileError; servocon's own errors pass, and running out of memory is a ResourceLimitError."""
    try:
        yield
    except ServoconError:
        raise
    except MemoryError:
        raise ResourceLimitError(f"{path}: reading it as {what} needs more memory than the machine gives.") from None
    except RecursionError:
        raise ResultFileError(f"{path}: not {what}: its content is nested too deeply to be read.") from None
    except Exception as exc:  # each parser has its own exception classes for malformed input
        raise ResultFileError(f"{path}: not {what}: {type(exc).__name__}: {exc}".rstrip() + ".") from None


def _text(path: Path, data: bytes, what: str) -> str:
    try:
        return data.decode("utf-8").removeprefix("\ufeff")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise ResultFileError(
            f"{path}, line {line}: the byte at offset {exc.start} is not UTF-8; {what} is UTF-8 text."
        ) from None


def _json(path: Path, text: str, what: str) -> dict:
    with _parsing(path, f"valid JSON ({what})"):
        content = json.loads(text)
    if not isinstance(content, dict):
        raise ResultFileError(f"{path}: {what} must be a JSON object, got {type(content).__name__}.")
    return content


def _checked(saved: SavedTable) -> SavedTable:
    """The table as ``servocon show`` prints it: named columns, a float array of their number of columns,
    units as text by column, provenance as a mapping."""
    path = saved.path
    if not saved.columns or any(not isinstance(c, str) or not c.strip() for c in saved.columns):
        raise ResultFileError(f"{path}: the table has no columns or an empty column name: {saved.columns[:10]}.")
    if saved.values.ndim != 2 or saved.values.shape[1] != len(saved.columns):
        raise ResultFileError(
            f"{path}: the table names {len(saved.columns)} columns but holds values of shape {saved.values.shape}."
        )
    if not isinstance(saved.units, Mapping) or not all(isinstance(u, str) for u in saved.units.values()):
        raise ResultFileError(f"{path}: the units must map column names to text.")
    if not isinstance(saved.provenance, Mapping):
        raise ResultFileError(f"{path}: the provenance must be a mapping, got {type(saved.provenance).__name__}.")
    saved.units = {str(k): v for k, v in saved.units.items()}
    saved.provenance = dict(saved.provenance)
    return saved


def _numeric_columns(path: Path, arrays: Mapping[str, Any], what: str) -> np.ndarray:
    """The named ``arrays`` as the columns of one float table; each must be numbers, all of one length."""
    columns = []
    for name, array in arrays.items():
        try:
            column = np.asarray(array, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise ResultFileError(f"{path}: the {what} '{name}' does not hold numbers.") from None
        columns.append(column)
    lengths = sorted({len(c) for c in columns})
    if len(lengths) > 1:
        raise ResultFileError(f"{path}: the {what}s have different lengths ({lengths}); a table has one length.")
    if not columns:
        raise ResultFileError(f"{path}: no {what} holds a column of the table.")
    return np.column_stack(columns)


# -- CSV ----------------------------------------------------------------------------------------------------
def _read_csv(path: Path, data: bytes) -> SavedTable:
    text = _text(path, data, "a CSV table")
    columns = text.split("\n", 1)[0].strip().split(",")
    with _parsing(path, "a CSV table of numbers"), warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "input contained no data": a table of no rows is one
        values = np.loadtxt(io.StringIO(text), delimiter=",", skiprows=1, ndmin=2)  # skips older comment lines
    if values.size == 0:
        values = np.empty((0, len(columns)))
    sidecar = sidecar_path(path)
    if sidecar.exists() or sidecar.is_symlink():
        sidecar_data = read_regular_file(sidecar, MAX_SIDECAR_BYTES, "sidecar", ResultFileError)
        what = f"the units and provenance of {path.name}"
        description = _json(sidecar, _text(sidecar, sidecar_data, "a sidecar"), what)
        units, provenance = description.get("units", {}), description.get("provenance", {})
        if not isinstance(units, dict) or not isinstance(provenance, dict):
            raise ResultFileError(f"{sidecar}: 'units' and 'provenance' must be JSON objects ({what}).")
    else:
        units, provenance = _comment_lines(path, text, columns)
    return SavedTable(path, columns, values, units, provenance)


def _comment_lines(path: Path, text: str, columns: list[str]) -> tuple[dict[str, str], dict[str, Any]]:
    """Units and provenance of a table of older servocon versions: ``# units:`` and ``# provenance:`` lines
    after the header (none in a plain CSV without sidecar)."""
    units: dict[str, str] = {}
    provenance: dict[str, Any] = {}
    for line in text.splitlines()[1:]:
        if not line.startswith("#"):
            break
        key, _, value = line[1:].strip().partition(": ")
        if key == "units":
            units = dict(zip(columns, value.split(","), strict=False))
        elif key == "provenance":
            provenance = _json(path, value, "the '# provenance:' line")
    return units, provenance


# -- MATLAB -------------------------------------------------------------------------------------------------
def _read_mat(path: Path, data: bytes) -> SavedTable:
    from scipy.io import loadmat

    with _parsing(path, "a MATLAB 5 file"):
        content = loadmat(io.BytesIO(data), simplify_cells=True)
    columns = [k for k in content if not k.startswith("__") and k not in RESERVED_MAT_NAMES]
    values = _numeric_columns(path, {c: content[c] for c in columns}, "variable")
    units = content.get("units", {})
    if not isinstance(units, dict):
        raise ResultFileError(f"{path}: the variable 'units' must be a struct of column units.")
    units = {str(k): str(v) if not isinstance(v, np.ndarray) else "" for k, v in units.items()}
    provenance = content.get("provenance", {})
    if not isinstance(provenance, dict):
        raise ResultFileError(f"{path}: the variable 'provenance' must be a struct.")
    return SavedTable(path, columns, values, units, provenance)


# -- netCDF -------------------------------------------------------------------------------------------------
def _read_netcdf(path: Path, data: bytes) -> SavedTable:
    xr = need_module("xarray", ".nc")
    engine = netcdf_engine()
    with _parsing(path, f"a netCDF file ({engine})"):
        if engine == "netcdf4":
            import netCDF4

            store = xr.backends.NetCDF4DataStore(netCDF4.Dataset(path.name, mode="r", memory=data))
            dataset = xr.open_dataset(store)
        else:
            dataset = xr.open_dataset(io.BytesIO(data), engine=engine)
        with dataset:
            if "t" not in dataset.variables:
                raise ResultFileError(f"{path}: the netCDF file has no variable 't' (time); it is no servocon table.")
            columns = ["t", *(str(name) for name in dataset.data_vars)]
            arrays = {c: dataset[c].values for c in columns}
            units = {c: str(dataset[c].attrs.get("units", "")) for c in columns}
            provenance = {str(k): _scalar(v) for k, v in dataset.attrs.items()}
    return SavedTable(path, columns, _numeric_columns(path, arrays, "variable"), units, provenance)


def _scalar(value: Any) -> Any:
    return value.item() if isinstance(value, np.generic) else value


# -- Parquet ------------------------------------------------------------------------------------------------
def _read_parquet(path: Path, data: bytes) -> SavedTable:
    pa = need_module("pyarrow", ".parquet")
    parquet = need_module("pyarrow.parquet", ".parquet")
    with _parsing(path, "a Parquet file"):
        table = parquet.read_table(pa.BufferReader(data))
        columns = [str(c) for c in table.column_names]
        arrays = {c: table.column(c).to_numpy() for c in columns}
        meta_text = (table.schema.metadata or {}).get(b"servocon", b"{}").decode("utf-8")
    meta = _json(path, meta_text, "the servocon metadata of the Parquet schema")
    units, provenance = meta.get("units", {}), meta.get("provenance", {})
    if not isinstance(units, dict) or not isinstance(provenance, dict):
        raise ResultFileError(f"{path}: the servocon metadata's 'units' and 'provenance' must be JSON objects.")
    return SavedTable(path, columns, _numeric_columns(path, arrays, "column"), units, provenance)
