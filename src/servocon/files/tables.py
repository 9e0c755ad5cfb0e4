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
from servocon.files.output_paths import check_output_path, file_path
from servocon.files.table_reading import FORMATS, RESERVED_MAT_NAMES, SavedTable, read_table, sidecar_path
from servocon.files.table_reading import need_module as _need
from servocon.files.table_reading import netcdf_engine as _netcdf_engine
from servocon.files.table_reading import table_suffix as _suffix

__all__ = [
    "FORMATS",
    "SavedTable",
    "check_format_available",
    "flat_provenance",
    "read_table",
    "sidecar_path",
    "write_table",
]

_MATLAB_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,62}")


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
    path = file_path(path, "the table path")
    if suffix is None:  # Result.save: the path checked as --out is, before anything is written
        check_output_path(path, "table", "the table path")
    suffix = _suffix(path) if suffix is None else suffix
    columns = [str(c) for c in columns]
    values = np.asarray(values, dtype=float)
    units = {c: str(units.get(c, "")) for c in columns}
    provenance = _plain(dict(provenance))
    writer = {".csv": _write_csv, ".mat": _write_mat, ".nc": _write_netcdf, ".parquet": _write_parquet}[suffix]
    writer(path, columns, values, units, provenance)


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
def _write_csv(path, columns, values, units, provenance) -> None:
    sidecar = {"columns": columns, "units": units, "provenance": provenance}
    with atomic_files(path, sidecar_path(path)) as (table, description):
        write_csv(table, columns, values)
        write_text_atomic(description, json.dumps(sidecar, indent=2) + "\n")


# -- MATLAB -------------------------------------------------------------------------------------------------
def _write_mat(path, columns, values, units, provenance) -> None:
    from scipy.io import savemat

    bad = [c for c in columns if not _MATLAB_NAME.fullmatch(c) or c in RESERVED_MAT_NAMES]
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


# -- netCDF -------------------------------------------------------------------------------------------------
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
