"""Reading a file a user names, in bounded time and memory: regular files only, at most a cap of bytes.

A path can name something that is not a file of bytes on a disk: a link to ``/dev/zero`` (endless bytes,
while ``stat`` says 0), a named pipe (a read blocks until a writer comes), a directory or a device.
:func:`read_regular_file` opens the path without blocking (``O_NONBLOCK``, so that opening a FIFO returns at
once), asks the *opened descriptor* what it is (``fstat``: the answer is about the file that will be read,
not about whatever the name points to a moment later) and refuses all but regular files.  It then reads at
most ``cap + 1`` bytes: the cap binds the bytes actually read, never the size the file system reports
(``/proc`` files are regular and report 0 bytes).
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

__all__ = ["KINDS", "file_kind", "read_regular_file"]

#: What ``stat`` calls each kind of file that is not a regular one, for the messages.
KINDS = (
    (stat.S_ISDIR, "a directory"),
    (stat.S_ISFIFO, "a named pipe (FIFO)"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)
# Bytes asked of the operating system per read: a few pages, so a capped read never allocates the cap at once.
_CHUNK = 1 << 20


def file_kind(mode: int) -> str:
    """What the ``st_mode`` ``mode`` describes: ``"a regular file"``, ``"a directory"``, ``"a named pipe"``, ..."""
    if stat.S_ISREG(mode):
        return "a regular file"
    return next((name for test, name in KINDS if test(mode)), "not a regular file")


def read_regular_file(path: str | os.PathLike[str], cap: int, what: str, error: type[Exception]) -> bytes:
    """The bytes of the regular file ``path``, at most ``cap`` of them, or ``error`` naming the problem.

    Parameters
    ----------
    path : str or path-like
        The file to read.
    cap : int
        The most bytes the file may hold; reading stops after ``cap + 1`` bytes.
    what : str
        What the file is, for the messages (``"model file"``, ``"result table"``).
    error : exception class
        The servocon exception raised (called with the message).

    Returns
    -------
    bytes
        The whole content of the file.

    Raises
    ------
    error
        When the path does not exist or cannot be opened, names a directory, a pipe, a device or a socket
        (refused before any byte is read), or holds more than ``cap`` bytes.
    """
    path = Path(path)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0) | getattr(os, "O_BINARY", 0)
    try:
        descriptor = os.open(path, flags)
    except OSError as exc:
        raise error(f"{path}: the {what} cannot be read: {exc.strerror or exc}.") from None
    try:
        status = os.fstat(descriptor)
        mode = status.st_mode
        if not stat.S_ISREG(mode):
            raise error(
                f"{path}: the {what} is {file_kind(mode)}, not a regular file; servocon reads {what}s only from "
                f"regular files. Give the path of the file itself."
            )
        if status.st_size > cap:  # a regular file's reported size, where it is honest, refuses without reading
            raise error(f"{path}: the file has {status.st_size} bytes; {what}s are read up to {cap}.")
        os.set_blocking(descriptor, True)
        chunks, total = [], 0
        while total <= cap:
            chunk = os.read(descriptor, min(_CHUNK, cap + 1 - total))
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
    except OSError as exc:
        raise error(f"{path}: the {what} cannot be read: {exc.strerror or exc}.") from None
    finally:
        os.close(descriptor)
    if total > cap:
        raise error(
            f"{path}: the {what} holds more than {cap} bytes (though the file system reports {status.st_size}); "
            f"{what}s are read up to {cap}."
        )
    return b"".join(chunks)
