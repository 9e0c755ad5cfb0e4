"""Machine code built in the background while CasADi's virtual machine runs (``compiled="auto"``).

A function that is not in the disk cache yet is saved as it is (its virtual-machine form, serialized) and a
separate Python process compiles it with the system C compiler and writes the machine code to its cache
entry.  A process, not a thread: the compile then neither holds this interpreter's lock nor slows the solve
that asked for it beyond the processor it shares, it can be stopped by a signal, and it finishes (and serves
the next run) even after the process that started it has exited.  The child runs at the lowest scheduling
priority (``nice`` 19, and ``SCHED_IDLE`` on Linux), so on a busy machine it takes only idle time.

Sharing: the cache directory may be shared by many processes (sweep workers, Dask workers on one machine).
A compile holds a lock file next to its entry, created exclusively, so two processes do not compile the same
function; a lock whose process is gone, or that is older than ``STALE_LOCK_SECONDS``, is taken over.  The
entry itself is written to a temporary file in the same directory and renamed (``os.replace``), so a reader
sees the whole entry or none, and a compile stopped by SIGINT or SIGTERM leaves neither an entry nor its lock.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import casadi as ca

# Background compiles this process runs at once: one keeps the second core of a 2-core machine for the
# solves (a compile is single-threaded), and a test suite or sweep that meets many new blocks queues none.
MAX_RUNNING = 1
# A lock older than this is taken over even if its process seems alive (another machine's process, whose
# id means nothing here): longer than any compile servocon starts in the background.
STALE_LOCK_SECONDS = 1800.0
# Compile on idle time only (nice 19, SCHED_IDLE): a background compile must not slow the solves beside it.
# False runs it at normal priority, for a caller that waits for it (a test of the compile itself).
LOW_PRIORITY = True

# The child: load the virtual-machine form, compile it (the options come from servocon.symbolic.jit), copy the
# shared library to a temporary file, check that it loads, rename it into place (the entry's form:
# servocon.symbolic.libraries).  SIGINT and SIGTERM end it through the ``finally`` (no partial entry, no lock
# left); only casadi is imported, so it starts quickly.
_CHILD = r"""
import json, os, shutil, signal, socket, sys, tempfile
def _stop(number, frame):
    raise SystemExit(128 + number)
signal.signal(signal.SIGTERM, _stop)
signal.signal(signal.SIGINT, _stop)
if sys.argv[5] == "low":
    os.nice(19)
    try:  # idle time only, where the kernel offers it
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except (AttributeError, OSError):
        pass
source, target, lock, options = sys.argv[1], sys.argv[2], sys.argv[3], json.loads(sys.argv[4])
with open(lock, "w") as handle:
    handle.write(f"{os.getpid()} {socket.gethostname()}\n")
scratch = tempfile.mkdtemp(prefix="servocon-jit-")
temporary = None
try:
    import casadi as ca
    function = ca.Function.load(source)
    inputs = function.sx_in() if function.is_a("SXFunction") else function.mx_in()
    options["jit_options"]["directory"] = scratch + os.sep
    with open(lock, "a") as handle:
        handle.write("compiling\n")
    compiled = ca.Function(function.name(), inputs, function.call(inputs), options)
    (library,) = [name for name in os.listdir(scratch) if name.endswith(".so")]
    descriptor, temporary = tempfile.mkstemp(dir=os.path.dirname(target), prefix=".jit-", suffix=".tmp")
    os.close(descriptor)
    shutil.copyfile(os.path.join(scratch, library), temporary)
    del compiled
    ca.external(function.name(), temporary)  # the library defines the function by its name
    os.replace(temporary, target)
finally:
    if temporary is not None and os.path.exists(temporary):
        os.unlink(temporary)
    shutil.rmtree(scratch, ignore_errors=True)
    for name in (source, lock):
        try:
            os.unlink(name)
        except OSError:
            pass
"""

# Why a compiled="auto" function runs in the virtual machine, by what start() returned (the provenance's line).
NOTES = {
    "first run": "the first run of this block: the virtual machine; a second run compiles it in the background",
    "started": "machine code is being compiled in the background; later runs switch to it",
    "running": "machine code is being compiled in the background (by this or another process)",
    "queued": "another background compile of this process is running; a later run starts this one",
    "unwritable": "the cache directory cannot be written: no background compile",
}
NO_COMPILER = "no C compiler found (set CC or install gcc): CasADi's virtual machine runs everything"

_RUNNING: dict[Path, subprocess.Popen] = {}  # target -> the child compiling it


def _lock_path(target: Path) -> Path:
    return target.with_name(target.name + ".lock")


def _reap() -> None:
    for target, child in list(_RUNNING.items()):
        if child.poll() is not None:
            del _RUNNING[target]


def running() -> dict[Path, subprocess.Popen]:
    """The background compiles this process started that are still running, by the entry they write."""
    _reap()
    return dict(_RUNNING)


def _lock_is_stale(lock: Path) -> bool:
    try:
        text = lock.read_text().split()
        age = time.time() - lock.stat().st_mtime
    except OSError:
        return False  # gone meanwhile: not ours to remove
    if age > STALE_LOCK_SECONDS:
        return True
    if len(text) >= 2 and text[1] == socket.gethostname():
        try:
            os.kill(int(text[0]), 0)
        except ProcessLookupError:
            return True  # its process has ended without removing it (killed by SIGKILL)
        except (PermissionError, ValueError):
            return False
    return False


def compile_in_progress(target: Path) -> bool:
    """Whether a compile of the entry ``target`` holds its lock (a live process, in this one or another)."""
    lock = _lock_path(Path(target))
    return lock.exists() and not _lock_is_stale(lock)


def _take_lock(lock: Path) -> int | None:
    for _ in range(2):
        try:
            return os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            if not _lock_is_stale(lock):
                return None
            lock.unlink(missing_ok=True)
    return None


def start(function: ca.Function, target: Path, options: dict) -> str:
    """Compile ``function`` with CasADi ``options`` to the cache entry ``target`` in a background process.

    Returns what happened, for the provenance: ``"started"``, ``"running"`` (this or another process compiles
    it), ``"queued"`` (``MAX_RUNNING`` compiles of this process are running: a later run starts it) or
    ``"unwritable"`` (the cache directory cannot be written: the virtual machine it is).
    """
    _reap()
    if target in _RUNNING:
        return "running"
    if len(_RUNNING) >= MAX_RUNNING:
        return "queued"
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        descriptor = _take_lock(_lock_path(target))
    except OSError:
        return "unwritable"
    if descriptor is None:
        return "running"
    source = None
    try:
        os.write(descriptor, f"{os.getpid()} {socket.gethostname()}\n".encode())  # the child writes its own
        os.close(descriptor)
        descriptor = None
        handle, name = tempfile.mkstemp(dir=target.parent, prefix=".vm-", suffix=".casadi")
        os.close(handle)
        source = Path(name)
        function.save(str(source))
        options = {**options, "jit_options": dict(options["jit_options"])}
        child = subprocess.Popen(
            [
                sys.executable,
                "-I",
                "-c",
                _CHILD,
                str(source),
                str(target),
                str(_lock_path(target)),
                json.dumps(options),
                "low" if LOW_PRIORITY else "normal",
            ],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            # A process group of its own: the terminal's Ctrl-C of this process does not stop it (it serves the
            # next run).  Not a session of its own: where the kernel groups scheduling by session (autogroup),
            # a new session would get a full share of the processor and its low priority would mean nothing.
            process_group=0,
        )
    except (OSError, RuntimeError):
        _lock_path(target).unlink(missing_ok=True)
        if source is not None:
            source.unlink(missing_ok=True)
        return "unwritable"
    finally:
        if descriptor is not None:
            os.close(descriptor)
    _RUNNING[target] = child
    return "started"


def start_on_second_run(function: ca.Function, target: Path, options: dict) -> str:
    """:func:`start` where ``function`` has run before (in this or another process sharing the cache), else
    ``"first run"``: a marker next to the entry remembers the first.  A block run once, as most blocks of a
    test suite or of one-off solves are, then costs no compile; the second run of the same block, in the same
    process or the next one (``servocon solve`` twice), starts it."""
    marker = target.with_name(target.name + ".seen")
    if marker.exists():
        return start(function, target, options)
    try:
        marker.parent.mkdir(parents=True, exist_ok=True)
        marker.touch()
    except OSError:
        return "unwritable"
    return "first run"


def stop(target: Path) -> None:
    """Stop this process's background compile of ``target`` (its child and compiler), which then leaves no
    entry: for a compile that is needed now, at normal priority, in this process."""
    child = running().get(target)
    if child is not None:
        try:
            os.killpg(child.pid, 15)  # SIGTERM
        except ProcessLookupError:
            pass
        child.wait()
        _reap()


def wait(timeout: float | None = None) -> bool:
    """Wait for this process's background compiles (benchmarks, tests, a sweep that compiles up front);
    True when all have finished within ``timeout`` seconds."""
    deadline = None if timeout is None else time.monotonic() + timeout
    for child in list(running().values()):
        remaining = None if deadline is None else max(deadline - time.monotonic(), 0.0)
        try:
            child.wait(remaining)
        except subprocess.TimeoutExpired:
            return False
    _reap()
    return True
