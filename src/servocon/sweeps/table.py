"""The table of a sweep: its columns and types, its partial file, and resuming from that file.

The partial file (``.parquet`` or ``.csv``) is rewritten atomically (a temporary beside it, then
``os.replace``, :mod:`servocon.files.atomic`) as chunks finish, so whatever stops the sweep leaves a valid table of the
points done.  A sweep given the same file again reads it, checks that its points are points of this sweep,
and computes only the others.  A ``.csv`` table is plain, as servocon's result tables are (docs/files.md): one
header line of the column names, then one line per point, which ``pandas.read_csv(path)`` reads without options.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from servocon.exceptions import OptionError
from servocon.files.output_paths import check_output_path, file_path
from servocon.sweeps.metrics import INTEGER_COLUMNS, TEXT_COLUMNS

FORMATS = (".parquet", ".csv")
# Rewrite the partial file at most every second, and never spend more than a tenth of the time on it.
WRITE_INTERVAL = 1.0
WRITE_SHARE = 0.1


def check_format(path) -> None:
    """Refuse, before any work, an ``out`` that is not a path, not .parquet or .csv, or where no table could be
    written (a missing or read-only directory, a pipe or device in its place)."""
    if path is None:
        return
    file_path(path, "A sweep's out")
    if Path(path).suffix.lower() not in FORMATS:
        raise OptionError(f"A sweep's table is written as .parquet or .csv, got '{path}'.")
    check_output_path(path, "table", "the sweep's out")


def frame(rows: list[dict], names: list[str], columns: list[str]):
    """The rows as a DataFrame in point order: ``point``, the swept names, the metric and status columns."""
    import pandas as pd

    table = pd.DataFrame(rows, columns=["point", *names, *columns])
    return typed(table).sort_values("point", kind="stable").reset_index(drop=True)


def typed(table):
    """The same types whatever rows are present (an empty or all-failed chunk included)."""
    for column in table.columns:
        if column == "point":
            table[column] = table[column].astype("int64")
        elif column in INTEGER_COLUMNS:
            table[column] = table[column].astype("Int64")
        elif column in TEXT_COLUMNS:
            table[column] = table[column].where(table[column].notna(), "").astype(str)
        elif column in ("ok", "verified"):
            table[column] = table[column].astype("boolean")
        elif table[column].dtype == object and _numeric(table[column]):
            table[column] = table[column].astype(float)
    return table


def _numeric(series) -> bool:
    return all(value is None or isinstance(value, int | float | np.number) for value in series)


def read_done(path, names: list[str], values: np.ndarray) -> list[dict]:
    """The rows of ``path`` (a partial table of this sweep), or none where it does not exist."""
    if path is None or not Path(path).exists():
        return []
    import pandas as pd

    try:
        done = pd.read_parquet(path) if Path(path).suffix.lower() == ".parquet" else pd.read_csv(path)
    except Exception as error:  # a damaged file: never overwrite what the user may want
        raise OptionError(
            f"Cannot read the partial sweep table '{path}' ({error}). Move it away or delete it."
        ) from error
    missing = [c for c in ("point", *names) if c not in done.columns]
    if missing:
        raise OptionError(
            f"'{path}' is not a table of this sweep (no column {', '.join(missing)}): choose another file."
        )
    points = done["point"].to_numpy()
    if len(points) and (points.min() < 0 or points.max() >= len(values)):
        raise OptionError(f"'{path}' holds points that this sweep does not have: choose another file, or delete it.")
    stored = done[names].to_numpy(dtype=float)
    if not np.allclose(stored, values[points], rtol=1e-12, atol=0.0):
        raise OptionError(
            f"'{path}' holds another sweep (its points have other values of {', '.join(names)}): choose another "
            "file, or delete it to start again."
        )
    return done.to_dict("records")


class PartialWriter:
    """Writes the rows done so far atomically, throttled (see :data:`WRITE_INTERVAL`)."""

    def __init__(self, path, names: list[str], columns: list[str]):
        self.path, self.names, self.columns = path, names, columns
        self.last, self.cost = 0.0, 0.0

    def maybe_write(self, rows: list[dict]) -> None:
        now = time.perf_counter()
        if self.path is not None and now - self.last >= max(WRITE_INTERVAL, self.cost / WRITE_SHARE):
            self.write(rows)

    def write(self, rows: list[dict]):
        table = frame(rows, self.names, self.columns)
        if self.path is not None:
            start = time.perf_counter()
            write_table(table, self.path)
            self.last = time.perf_counter()
            self.cost = self.last - start
        return table


def write_table(table, path) -> None:
    """``table`` to ``path`` (.parquet or .csv) through a temporary in the same directory and ``os.replace``."""
    from servocon.files.atomic import scratch_directory

    target = Path(path)
    with scratch_directory(target.parent if str(target.parent) else ".") as scratch:
        temporary = scratch / f"partial{target.suffix}"
        if target.suffix.lower() == ".parquet":
            table.to_parquet(temporary, index=False)
        else:
            table.to_csv(temporary, index=False)
        os.replace(temporary, target)
