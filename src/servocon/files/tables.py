"""Result tables as files: CSV, MATLAB ``.mat``, netCDF ``.nc`` and Parquet, chosen by the extension.

Every format holds the same table (the columns of :attr:`servocon.results.result.Result.columns`, one row per time
point, every float exactly), the unit of each column and the provenance of the result:

- ``.csv``: plain CSV, one header line of the column names, then one line of numbers per row, as
  ``pandas.read_csv(path)``, ``numpy.genfromtxt(path, delimiter=",", names=True)``, spreadsheets and MATLAB's
  ``readtable`` read it without options.  The units and the provenance go to the sidecar ``NAME.csv.json``
  beside it (:func:`sidecar_path`): ``{"columns": [...], "units": {column: unit}, "provenance": {...}}``.
  Both files are written in full before either replaces its predecessor.  Tables of older servocon versions,
  with ``# units:`` and ``# provenance:`` comment lines after the header, are still read.
- ``.mat`` (:func:`scipy.io.savemat`, MATLAB 5 format): one column vector per column name, a struct
  ``units`` (column -> unit text) and a struct ``provenance`` of strings and numbers.
- ``.nc`` (xarray; the ``servocon[files]`` extra): one variable per column along the dimension ``t``, each
  with a ``units`` attribute, and the provenance as global attributes (nested keys joined by ``.``).
- ``.parquet`` (pyarrow; the ``servocon[files]`` extra): one float column per name, each field's metadata
  holding its ``unit``, and the units and the provenance as JSON in the schema metadata under ``servocon``.

All files are written atomically (:mod:`servocon.files.atomic`).  :func:`read_table` reads any of them back as a
:class:`SavedTable` (``servocon show`` prints and plots those).
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from servocon.exceptions import OptionError
from servocon.files.atomic import (
    _atomic_file,
    _new_file_mode,
    atomic_files,
    scratch_directory,
    write_csv,
    write_text_atomic,
)

__all__ = [
    "FORMATS",
    "SavedTable",
    "check_format_available",
    "flat_provenance",
    "read_table",
    "sidecar_path",
    "write_table",
]

#: Extension -> what the file is.
FORMATS = {
    ".csv": "CSV text, units and provenance in the sidecar NAME.csv.json",
    ".mat": "MATLAB 5 (scipy.io.savemat)",
    ".nc": "netCDF (xarray)",
    ".parquet": "Parquet (pyarrow)",
}
_MATLAB_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,62}")
_RESERVED_MAT_NAMES = ("units", "provenance")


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
        m = rest // 2
        table = self.values
        return PlottedTable(
            t=table[:, 0],
            q=table[:, 1 : 1 + f],
            v=table[:, 1 + f : 1 + 2 * f],
            u=table[:, 1 + 2 * f : 1 + 2 * f + m],
            y=table[:, 1 + 2 * f + m :],
            coordinate_names=coordinates,
            input_names=names[1 + 2 * f : 1 + 2 * f + m],
            output_names=names[1 + 2 * f + m :],
            units=self.units,
            provenance=self.provenance,
        )


@dataclass
class PlottedTable:
    """A saved table in the shape :func:`servocon.results.plotting.plot_result` reads (no prescribed ``y~`` saved)."""

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    u: np.ndarray
    y: np.ndarray
    coordinate_names: list[str]
    input_names: list[str]
    output_names: list[str]
    units: dict[str, str]
    provenance: dict[str, Any]
    y_ref: None = None


def _suffix(path) -> str:
    suffix = Path(path).suffix.lower()
    if suffix not in FORMATS:
        found = f"extension '{Path(path).suffix}'" if Path(path).suffix else "no extension"
        raise OptionError(
            f"'{path}' has {found}; servocon writes result tables as {', '.join(FORMATS)}. Choose a file name "
            f"with one of these extensions."
        )
    return suffix


def _need(module: str, suffix: str):
    """Import ``module`` for the ``suffix`` format, or explain which extra installs it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise OptionError(
            f"writing and reading {suffix} files needs the Python package '{module}', which is not installed: "
            f"pip install 'servocon[files]' (or pip install {module}), or choose a .csv or .mat file."
        ) from exc


#: The packages each format needs beyond servocon's core dependencies.
_PACKAGES = {".nc": "xarray", ".parquet": "pyarrow.parquet"}


def check_format_available(path) -> None:
    """Refuse, before any work, a table format whose library is not installed (an OptionError naming the
    ``servocon[files]`` extra)."""
    suffix = _suffix(path)
    if suffix in _PACKAGES:
        _need(_PACKAGES[suffix], suffix)


def write_table(
    path,
    columns: Sequence[str],
    values: np.ndarray,
    units: Mapping[str, str],
    provenance: Mapping[str, Any],
    suffix: str | None = None,
) -> None:
    """Write a result table to ``path`` in the format of its extension (or of ``suffix``, e.g. ``".csv"``;
    see the module), atomically."""
    suffix = _suffix(path) if suffix is None else suffix
    columns = [str(c) for c in columns]
    values = np.asarray(values, dtype=float)
    units = {c: str(units.get(c, "")) for c in columns}
    provenance = _plain(dict(provenance))
    writer = {".csv": _write_csv, ".mat": _write_mat, ".nc": _write_netcdf, ".parquet": _write_parquet}[suffix]
    writer(path, columns, values, units, provenance)


def read_table(path) -> SavedTable:
    """Read a file written by :func:`write_table` (any of its formats)."""
    suffix = _suffix(path)
    if not Path(path).is_file():
        raise FileNotFoundError(2, "No such file", str(path))
    reader = {".csv": _read_csv, ".mat": _read_mat, ".nc": _read_netcdf, ".parquet": _read_parquet}[suffix]
    return reader(Path(path))


# -- provenance as plain data ---------------------------------------------------------------------------------
def _plain(value: Any) -> Any:
    """``value`` as JSON-like data: dicts of str keys, lists, str, int, float (None becomes "")."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, bool | np.bool_):
        return int(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        return float(value)
    if value is None:
        return ""
    return str(value)


def flat_provenance(provenance: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested provenance as one level of ``"a.b.c": value`` (lists of scalars as comma-separated text)."""
    flat: dict[str, Any] = {}
    for key, value in provenance.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flat_provenance(value, f"{name}."))
        elif isinstance(value, list | tuple):
            flat[name] = ", ".join(str(v) for v in value)
        else:
            flat[name] = value
    return flat


def _matlab_field(key: str) -> str:
    """A MATLAB struct field name for ``key`` (``"rope length"`` -> ``"rope_length"``)."""
    name = re.sub(r"\W", "_", key)
    if not name or not name[0].isalpha():
        name = f"f_{name}"
    return name[:63]


def _matlab_struct(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {_matlab_field(k): _matlab_struct(v) for k, v in value.items()}
    if isinstance(value, list):
        if all(isinstance(v, int | float) for v in value) and value:
            return np.asarray(value, dtype=float)
        return ", ".join(str(v) for v in value)
    return value


# -- CSV ----------------------------------------------------------------------------------------------------
def sidecar_path(path) -> Path:
    """The sidecar of the CSV table ``path``, which holds its units and provenance: ``NAME.csv.json``."""
    path = Path(path)
    return path.with_name(f"{path.name}.json")


def _write_csv(path, columns, values, units, provenance) -> None:
    sidecar = {"columns": columns, "units": units, "provenance": provenance}
    with atomic_files(path, sidecar_path(path)) as (table, description):
        write_csv(table, columns, values)
        write_text_atomic(description, json.dumps(sidecar, indent=2) + "\n")


def _read_csv(path: Path) -> SavedTable:
    with open(path, encoding="utf-8") as fh:
        columns = fh.readline().strip().split(",")
    values = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)  # skips the comment lines of older tables
    sidecar = sidecar_path(path)
    if sidecar.is_file():
        try:
            description = json.loads(sidecar.read_text(encoding="utf-8"))
        except ValueError as exc:
            raise OptionError(f"{sidecar} (the units and provenance of {path}) is not valid JSON: {exc}.") from exc
        units, provenance = description.get("units", {}), description.get("provenance", {})
    else:
        units, provenance = _comment_lines(path, columns)
    return SavedTable(path, columns, values, dict(units), dict(provenance))


def _comment_lines(path: Path, columns: list[str]) -> tuple[dict[str, str], dict[str, Any]]:
    """Units and provenance of a table of older servocon versions: ``# units:`` and ``# provenance:`` lines
    after the header (none in a plain CSV without sidecar)."""
    units: dict[str, str] = {}
    provenance: dict[str, Any] = {}
    with open(path, encoding="utf-8") as fh:
        fh.readline()
        for line in fh:
            if not line.startswith("#"):
                break
            key, _, text = line[1:].strip().partition(": ")
            if key == "units":
                units = dict(zip(columns, text.split(","), strict=False))
            elif key == "provenance":
                provenance = json.loads(text)
    return units, provenance


# -- MATLAB -------------------------------------------------------------------------------------------------
def _write_mat(path, columns, values, units, provenance) -> None:
    from scipy.io import savemat

    bad = [c for c in columns if not _MATLAB_NAME.fullmatch(c) or c in _RESERVED_MAT_NAMES]
    if bad:
        raise OptionError(
            f"the columns {bad} cannot be MATLAB variable names (a letter, then letters, digits or '_', at most "
            f"63 characters; not 'units' or 'provenance'). Rename these coordinates, inputs or outputs, or write "
            f"a .csv or .nc file."
        )
    content: dict[str, Any] = {c: values[:, [j]] for j, c in enumerate(columns)}  # column vectors, as MATLAB's
    content["units"] = {c: units[c] for c in columns}
    content["provenance"] = _matlab_struct(provenance)
    with _atomic_file(path, "wb") as fh:
        savemat(
            getattr(fh, "file", fh), content, format="5", long_field_names=True, do_compression=False, oned_as="column"
        )


def _read_mat(path: Path) -> SavedTable:
    from scipy.io import loadmat

    content = loadmat(path, simplify_cells=True)
    columns = [k for k in content if not k.startswith("__") and k not in _RESERVED_MAT_NAMES]
    values = np.column_stack([np.asarray(content[c], dtype=float).reshape(-1) for c in columns])
    units = {str(k): str(v) if not isinstance(v, np.ndarray) else "" for k, v in content.get("units", {}).items()}
    return SavedTable(path, columns, values, units, dict(content.get("provenance", {})))


# -- netCDF -------------------------------------------------------------------------------------------------
def _netcdf_engine() -> str:
    """netCDF4 (HDF5-based netCDF-4) where installed, else h5netcdf, else scipy's netCDF-3 writer."""
    import importlib.util

    for module, engine in (("netCDF4", "netcdf4"), ("h5netcdf", "h5netcdf")):
        if importlib.util.find_spec(module) is not None:
            return engine
    return "scipy"


def _write_netcdf(path, columns, values, units, provenance) -> None:
    xr = _need("xarray", ".nc")
    target = Path(path)
    time = values[:, columns.index("t")] if "t" in columns else np.arange(len(values), dtype=float)
    data = {c: ("t", values[:, j], {"units": units[c]}) for j, c in enumerate(columns) if c != "t"}
    dataset = xr.Dataset(data, coords={"t": ("t", time, {"units": units.get("t", "s")})})
    # Attribute names of word characters and dots, as every netCDF library (netCDF-3 included) accepts them.
    dataset.attrs = {re.sub(r"[^\w.]", "_", key): value for key, value in flat_provenance(provenance).items()}
    # netCDF libraries write to a path: write into a scratch directory next to the target, then rename.
    with scratch_directory(target.parent) as scratch:
        temporary = scratch / target.name
        dataset.to_netcdf(temporary, engine=_netcdf_engine())
        os.chmod(temporary, _new_file_mode(target))
        os.replace(temporary, target)


def _read_netcdf(path: Path) -> SavedTable:
    xr = _need("xarray", ".nc")
    with xr.open_dataset(path, engine=_netcdf_engine()) as dataset:
        columns = ["t", *(str(name) for name in dataset.data_vars)]
        values = np.column_stack([dataset["t"].values, *(dataset[c].values for c in columns[1:])])
        units = {c: str(dataset[c].attrs.get("units", "")) for c in columns}
        provenance = {k: _scalar(v) for k, v in dataset.attrs.items()}
    return SavedTable(path, columns, values.astype(float), units, provenance)


def _scalar(value: Any) -> Any:
    return value.item() if isinstance(value, np.generic) else value


# -- Parquet ------------------------------------------------------------------------------------------------
def _write_parquet(path, columns, values, units, provenance) -> None:
    pa = _need("pyarrow", ".parquet")
    parquet = _need("pyarrow.parquet", ".parquet")
    fields = [pa.field(c, pa.float64(), metadata={"unit": units[c]}) for c in columns]
    metadata = {"servocon": json.dumps({"units": units, "provenance": provenance})}
    schema = pa.schema(fields, metadata=metadata)
    table = pa.Table.from_arrays([pa.array(values[:, j]) for j in range(len(columns))], schema=schema)
    with _atomic_file(path, "wb") as fh:
        parquet.write_table(table, fh)


def _read_parquet(path: Path) -> SavedTable:
    parquet = _need("pyarrow.parquet", ".parquet")
    table = parquet.read_table(path)
    meta = json.loads((table.schema.metadata or {}).get(b"servocon", b"{}"))
    columns = [str(c) for c in table.column_names]
    values = np.column_stack([table.column(c).to_numpy() for c in columns]).astype(float)
    return SavedTable(path, columns, values, dict(meta.get("units", {})), dict(meta.get("provenance", {})))
