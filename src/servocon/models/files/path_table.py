"""A prescribed path as a CSV table: a column ``t`` and one column per output, by the output's name.

Used by model files (``maneuver: {samples: FILE.csv}``) and by the command line (``--waypoints FILE.csv``,
``--samples FILE.csv``).  The table is read with the byte cap of model files and refused, before any work,
where its times do not increase, a column is unknown or missing, or a value is not a finite number.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from servocon.exceptions import TrajectoryError
from servocon.models.files.reader import MAX_FILE_BYTES

__all__ = ["TIME_COLUMN", "read_path_table"]

TIME_COLUMN = "t"
# Two rows make the shortest path (one segment); what fits a smoothing spline is for the trajectory to say.
MIN_ROWS = 2


def read_path_table(path, outputs: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """The times and output values of the CSV file at ``path``.

    Parameters
    ----------
    path : str or os.PathLike
        A ``.csv`` file of at most :data:`~servocon.models.files.reader.MAX_FILE_BYTES` UTF-8 bytes: a header
        row with ``t`` and every name of ``outputs`` (in any order), then one row per time.
    outputs : list of str
        The output names of the problem, in its order.

    Returns
    -------
    t : numpy.ndarray
        The times, shape ``(n,)``, strictly increasing.
    y : numpy.ndarray
        The outputs at those times, shape ``(n, len(outputs))``, in the order of ``outputs``.

    Raises
    ------
    TrajectoryError
        Naming the file (and the row or column): not a readable UTF-8 ``.csv`` file within the cap, no column
        ``t``, a column that is no output, an output without a column, a column twice, fewer than two rows, a
        value that is not a finite number, times that do not increase.
    """
    import pandas as pd

    path = Path(path)
    frame = _read_frame(path, pd)
    header = [str(name).strip() for name in frame.iloc[0]]
    body = frame.iloc[1:]
    twice = sorted({name for name in header if header.count(name) > 1})
    if twice:
        raise TrajectoryError(f"{path}: the column {twice[0]} appears twice; give each column once.")
    expected = [TIME_COLUMN, *outputs]
    unknown = [name for name in header if name not in expected]
    missing = [name for name in expected if name not in header]
    if unknown or missing:
        problem = f"unknown column {', '.join(unknown)}" if unknown else f"no column {', '.join(missing)}"
        raise TrajectoryError(
            f"{path}: {problem}; a path table has the column {TIME_COLUMN} and one column per output "
            f"({', '.join(outputs)}), named in the header row."
        )
    if len(body) < MIN_ROWS:
        raise TrajectoryError(f"{path}: {len(body)} rows of data; a path needs at least {MIN_ROWS} (times).")
    values = np.empty((len(body), len(expected)))
    for column, name in enumerate(expected):
        text = body.iloc[:, header.index(name)]
        numbers = pd.to_numeric(text.str.strip(), errors="coerce").to_numpy(dtype=float)
        bad = np.flatnonzero(~np.isfinite(numbers))
        if bad.size:
            row = int(bad[0]) + 1
            raise TrajectoryError(
                f"{path}: row {row} of data, column {name}: {_shorten(text.iloc[bad[0]])!r} is not a finite number."
            )
        values[:, column] = numbers
    t = values[:, 0]
    steps = np.flatnonzero(np.diff(t) <= 0)
    if steps.size:
        row = int(steps[0]) + 2
        raise TrajectoryError(
            f"{path}: the times must increase from row to row; row {row} of data has t = {t[row - 1]:g} after "
            f"t = {t[row - 2]:g}."
        )
    return t, values[:, 1:]


def _read_frame(path: Path, pd):
    """The cells of the table as text (the header is the first row), or TrajectoryError."""
    if path.suffix.lower() != ".csv":
        raise TrajectoryError(f"{path}: a path table is a .csv file (a column t and one column per output).")
    try:
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise TrajectoryError(f"{path}: the file has {size} bytes; path tables are read up to {MAX_FILE_BYTES}.")
        raw = path.read_bytes()[: MAX_FILE_BYTES + 1]
    except OSError as exc:
        raise TrajectoryError(f"{path}: the path table cannot be read: {exc.strerror or exc}.") from exc
    try:
        text = raw.decode("utf-8").removeprefix("\ufeff")
    except UnicodeDecodeError as exc:
        raise TrajectoryError(f"{path}: the byte at offset {exc.start} is not UTF-8; path tables are UTF-8.") from exc
    try:
        frame = pd.read_csv(io.StringIO(text), header=None, dtype=str, keep_default_na=False)
    except pd.errors.EmptyDataError:
        raise TrajectoryError(f"{path}: the file is empty; a path table has a header row t,<outputs>.") from None
    except pd.errors.ParserError as exc:
        raise TrajectoryError(f"{path}: not a CSV table: {exc}".rstrip(".") + ".") from None
    return frame


def _shorten(text: str, limit: int = 40) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."
