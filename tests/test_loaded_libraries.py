"""Loading machine code from the disk cache leaves nothing behind in the temporary folder but the library that
other processes may be opening, and that goes with its entry or once stale (servocon.symbolic.libraries)."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import casadi as ca
import pytest

from servocon.symbolic import jit
from servocon.symbolic.cache_usage import clear_cache
from servocon.symbolic.libraries import (
    SCRATCH_PREFIX,
    STALE_LIBRARY_SECONDS,
    embedded_library,
    remove_library,
    remove_stale_libraries,
)

needs_compiler = pytest.mark.skipif(not jit.compiler_available(), reason="no C compiler")


def _load_in_a_new_process(path, how: str) -> None:
    load = {
        "servocon": "from servocon.symbolic.libraries import load_compiled; f = load_compiled(path)",
        "casadi": "import casadi; f = casadi.Function.load(str(path))",
    }[how]
    code = f"from pathlib import Path; path = Path({str(path)!r}); {load}; assert float(f(2.0)) != 0"
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


@pytest.fixture
def entry(tmp_path):
    x = ca.SX.sym("x")
    path = tmp_path / "cache" / ("tiny_block-" + "e" * 24 + ".casadi")
    jit.compile_to(ca.Function("tiny_block", [x], [ca.sin(x) * x]), path)
    yield path
    remove_library(path)


@needs_compiler
def test_a_load_leaves_only_the_library_and_a_cleared_cache_takes_it_along(entry):
    library = embedded_library(entry)
    assert library is not None and library.parent.name.startswith(SCRATCH_PREFIX)
    # CasADi's own load leaves an empty placeholder source beside the library, at every load ...
    _load_in_a_new_process(entry, "casadi")
    assert [p.suffix for p in library.parent.iterdir()].count(".c") == 1
    # ... servocon's load removes every such placeholder and keeps the library.
    _load_in_a_new_process(entry, "servocon")
    _load_in_a_new_process(entry, "servocon")
    assert sorted(p.name for p in library.parent.iterdir()) == [library.name]
    assert clear_cache(entry.parent) and not entry.exists()
    assert not library.parent.exists()


@needs_compiler
def test_only_machine_code_has_a_library(entry, tmp_path):
    x = ca.SX.sym("x")
    virtual = tmp_path / "virtual.casadi"
    ca.Function("plain", [x], [2 * x]).save(str(virtual))
    garbage = tmp_path / "garbage.casadi"
    garbage.write_bytes(b"not a function")
    assert embedded_library(virtual) is None
    assert embedded_library(garbage) is None
    assert embedded_library(tmp_path / "missing.casadi") is None
    assert embedded_library(entry).name.endswith(".so")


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
