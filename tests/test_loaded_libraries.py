"""Machine code in the disk cache is the compiled shared library itself (servocon.symbolic.libraries): a load
maps it from the cache and writes nothing anywhere, a partial or foreign file is compiled again, and the scratch
directories of killed compiles go once stale."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import casadi as ca
import numpy as np
import pytest

from servocon.symbolic import jit
from servocon.symbolic.libraries import (
    SCRATCH_PREFIX,
    STALE_LIBRARY_SECONDS,
    compiled_library,
    load_compiled,
    remove_stale_libraries,
)

needs_compiler = pytest.mark.skipif(not jit.compiler_available(), reason="no C compiler")


def _tiny() -> ca.Function:
    x = ca.SX.sym("x", 3)
    return ca.Function("tiny_block", [x], [ca.sin(x) * x + ca.exp(-x)])


@needs_compiler
def test_an_entry_is_a_library_that_loads_in_a_new_process_writing_nothing(tmp_path):
    entry = tmp_path / "cache" / ("tiny_block-" + "e" * 24 + ".so")
    function = _tiny()
    compiled = jit.compile_to(function, entry)
    assert entry.read_bytes()[:4] == b"\x7fELF"  # the shared library, not a serialized function
    assert sorted(p.name for p in entry.parent.iterdir()) == [entry.name]  # no temporary file left
    x = np.linspace(-2.0, 2.0, 3)
    assert np.array_equal(np.array(compiled(x)), np.array(function(x)))
    # Another process loads it with its temporary folder empty: nothing is written there (nor to the cache).
    scratch = tmp_path / "temporary"
    scratch.mkdir()
    code = (
        "import json, sys, numpy as np; from pathlib import Path; from servocon.symbolic.libraries import "
        "load_compiled; f = load_compiled(Path(sys.argv[1]), 'tiny_block'); "
        "print(json.dumps(np.array(f([-2.0, 0.0, 2.0])).ravel().tolist()))"
    )
    done = subprocess.run(
        [sys.executable, "-c", code, str(entry)], env={**os.environ, "TMPDIR": str(scratch)},
        capture_output=True, text=True, check=True, timeout=120,
    )  # fmt: skip
    assert json.loads(done.stdout) == np.array(function(x)).ravel().tolist()  # JSON keeps every bit of a double
    assert list(scratch.iterdir()) == []
    assert sorted(p.name for p in entry.parent.iterdir()) == [entry.name]


@needs_compiler
def test_a_partial_or_foreign_entry_is_compiled_again(tmp_path, monkeypatch):
    monkeypatch.setenv("SERVOCON_CACHE", str(tmp_path))
    function = _tiny()
    entry = jit._path(function.name(), jit._key(function))
    entry.write_bytes(b"\x7fELF half a library")
    with pytest.raises(RuntimeError):
        load_compiled(entry, function.name())
    compiled = jit.machine_code(function, jit=True)  # the broken entry is removed and compiled again
    assert entry.read_bytes()[:4] == b"\x7fELF" and entry.stat().st_size > 1000
    x = np.array([0.5, 1.0, 1.5])
    assert np.array_equal(np.array(compiled(x)), np.array(function(x)))
    jit._MEMORY.clear()


def test_a_compile_leaves_exactly_one_library_or_says_so(tmp_path):
    with pytest.raises(RuntimeError, match="left 0 shared libraries"):
        compiled_library(tmp_path)
    (tmp_path / "a.so").write_bytes(b"\0")
    assert compiled_library(tmp_path) == tmp_path / "a.so"
    (tmp_path / "b.so").write_bytes(b"\0")
    with pytest.raises(RuntimeError, match="left 2 shared libraries"):
        compiled_library(tmp_path)


def test_directories_untouched_for_an_hour_go_and_the_others_stay(tmp_path):
    old = time.time() - STALE_LIBRARY_SECONDS - 60
    stale, fresh, other = (tmp_path / name for name in (SCRATCH_PREFIX + "old", SCRATCH_PREFIX + "new", "mine"))
    for directory in (stale, fresh, other):
        directory.mkdir()
        (directory / "library.so").write_bytes(b"\0")
    for path in (stale / "library.so", stale, other / "library.so", other):
        os.utime(path, (old, old))
    # A directory counts as used while any file in it is recent, not only the directory itself.
    half_stale = tmp_path / (SCRATCH_PREFIX + "half")
    half_stale.mkdir()
    (half_stale / "library.so").write_bytes(b"\0")
    os.utime(half_stale, (old, old))
    remove_stale_libraries(tmp_path)
    assert not stale.exists()
    assert fresh.exists() and other.exists() and half_stale.exists()
