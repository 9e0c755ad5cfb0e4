"""CasADi functions compiled to machine code once and cached in memory and on disk.

The same machinery as the compiled BDF blocks (:mod:`servocon.solvers.compiled`: its flags, its cache
directory ``$SERVOCON_CACHE`` or ``~/.cache/servocon`` and a key that holds the processor), for the smaller
pointwise functions evaluated after a solve (model terms along the motion, the plant simulation of the
check).  A function is compiled on request (``jit=True``) or taken from the cache when an earlier run
compiled it (``jit=None``); otherwise it runs in CasADi's virtual machine.
"""

from __future__ import annotations

import hashlib
import os
import platform
import shlex
import shutil
import sys
import tempfile
from pathlib import Path

import casadi as ca

from servocon.symbolic import background
from servocon.symbolic.cache import cache_directory
from servocon.symbolic.cache_usage import make_room
from servocon.symbolic.libraries import SUFFIX, load_compiled, store_library


def compiler_available() -> bool:
    return shutil.which(os.environ.get("CC", "gcc")) is not None


# Machine code for this processor: -march=native vectorizes the dense matrix-vector products (measured
# 15-20 % less time per step than -O2 on the paper's models, the same compile time at n = 20).  The
# disk cache key holds the processor, so a cache shared between machines never runs foreign code.
FLAGS = ["-O3", "-march=native"]
# Without contracting a * b + c into fused multiply-adds: the machine code then rounds exactly as CasADi's
# virtual machine does (every operation in double precision, in the same order), so a Result does not depend
# on whether it was computed in machine code, in the virtual machine, or by code compiled in the background.
EXACT_FLAGS = [*FLAGS, "-ffp-contract=off"]
# gcc's vectorizer may still fuse an add-subtract pair into one FMA instruction (vfmsubadd231pd, seen at -O3
# -march=native on a 500-statement piece of a Jacobian: rounding differed from the virtual machine in the last
# bit): on x86 no FMA instructions at all.
if platform.machine().lower() in ("x86_64", "amd64", "i386", "i686"):
    EXACT_FLAGS.append("-mno-fma")
# Larger functions are compiled at lower levels where split_compile (below) finds nothing to cut: gcc's time grows
# faster than the size of one large function.  (serialized bytes above which, level), measured on the URDF
# chains of benchmarks/urdf_compile.py before the cutting: a 6-joint chain's block (3 MB) was ready in 4.4 s at
# -O2 against 5.1 s at -O3; a 12-joint chain's (8.5 MB) in 19 s at -Og against 27 s at -O3.  The paper's models'
# blocks (0.8-1.2 MB) keep -O3's vectorized products.  Every level keeps -ffp-contract=off and no fast-math: the
# same rounding, so machine code of any level gives the virtual machine's bits.
FLAG_LEVELS = ((2_000_000, "-O2"), (6_000_000, "-Og"))
# At -O3 (the functions below the first level's size), calls within the generated file bind locally: CasADi's C
# defines its helpers (casadi_fabs, casadi_fmax, casadi_copy, casadi_norm_inf) and every called function with
# default visibility, so in a shared object each call went through the PLT and none was inlined; the helpers
# took ~40 % of a crane step's profile.  Measured in one process per model, the blocks compiled both ways and
# run alternately (load 5-7 on 2 cores): crane 1.32 -> 0.95 us/step, two-mass 0.54 -> 0.33, arm 0.92 -> 1.18
# (its larger step inlines worse), and the whole warm call 17-25 % shorter on crane and two-mass, 10-25 % on the
# arm; the compile takes 1.5-2x as long.  Inlining changes no operation: the bits are the same (a test).
LOCAL_CALLS = ["-fno-semantic-interposition"]
# The generated C is compiled by servocon.symbolic.split_compile, which cuts every straight-line function longer
# than SPLIT_LINES statements (the step's residual and Jacobian of a large model) into pieces of that size,
# compiled at SPLIT_LEVEL in SPLIT_JOBS parallel translation units beside the rest of the file (at SPLIT_REST):
# gcc's time then grows with the size of the file, not faster than the size of its largest function.  Measured
# on the 12-joint chain in one run (benchmarks/results-urdf-compile.md): ready in 8.4 s with the pieces at -Og,
# 13.5 s at -O1, 16.2 s at -O3, against 22.3 s uncut; the loop's step 19.2, 17.7, 18.5 against 37.3 us.  -Og:
# the Jacobian, most of the pieces, is evaluated on one step in ten; the residual's pieces cost little at -Og,
# and the rest of the file (Newton, the dense products, the LU) is compiled at -O2 (below).
SPLIT_LINES = 500
# Only functions of more statements are cut: a smaller one (the 6- and 12-joint chains' step residuals, 2,000 and
# 4,600 statements, evaluated at every Newton iteration) stays whole, where it runs fastest.
SPLIT_LONGER = 5000
SPLIT_LEVEL = "Og"
# The rest of a file that was cut, the step residual in it.  The 6-joint chain, fresh processes alternated (load
# 1): ready in 4.36-4.46 s at -O2 against 4.74-5.24 s at -O3, the loop's step 7.9-8.0 against 7.5-8.0 us (the
# rest compiles on one core while the pieces share the other, so its level sets when the block is ready).
SPLIT_REST = "O2"
# Compilers at once: the processors this process may use, at most 4 (the pieces of one file are few).
SPLIT_JOBS = max(1, min(len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1, 4))


def processor() -> str:
    try:
        with open("/proc/cpuinfo") as handle:
            for line in handle:
                if line.startswith(("model name", "flags")):
                    return line
    except OSError:
        pass
    return platform.processor() or platform.machine()


def flag_rule() -> str:
    """The text of the rule that chooses the flags, for the cache keys (another rule compiles afresh)."""
    return f"{EXACT_FLAGS}|{FLAG_LEVELS}|{LOCAL_CALLS}|split {SPLIT_LINES} {SPLIT_LONGER} {SPLIT_LEVEL} {SPLIT_REST}"


def exact_flags(function: ca.Function | None = None) -> list[str]:
    """The compiler flags of ``function``: EXACT_FLAGS with the optimisation level of its serialized size
    (:data:`FLAG_LEVELS`)."""
    flags = list(EXACT_FLAGS)
    size = 0 if function is None else len(function.serialize())
    for threshold, level in FLAG_LEVELS:
        if size > threshold:
            flags[0] = level  # EXACT_FLAGS starts with its level
    return flags if flags[0] != EXACT_FLAGS[0] else [*flags, *LOCAL_CALLS]


def compiler_command() -> str:
    """The shell command CasADi compiles generated C with: the system compiler (``$CC`` or gcc) called through
    :mod:`servocon.symbolic.split_compile`, which compiles large functions in parallel pieces."""
    driver = Path(__file__).with_name("split_compile.py")
    words = [
        sys.executable,
        str(driver),
        f"--jobs={SPLIT_JOBS}",
        f"--lines={SPLIT_LINES}",
        f"--longer={SPLIT_LONGER}",
        f"--level={SPLIT_LEVEL}",
        f"--rest={SPLIT_REST}",
    ]
    return " ".join(shlex.quote(word) for word in [*words, "--", *shlex.split(os.environ.get("CC", "gcc"))])


def jit_options(scratch: str, function: ca.Function | None = None) -> dict:
    """CasADi's options that compile a function with the system C compiler in ``scratch``; ``function`` (the one
    to compile, or the one it is built from) chooses the flags (:func:`exact_flags`)."""
    return {
        "jit": True,
        "compiler": "shell",
        "jit_options": {
            "compiler": compiler_command(),
            "flags": exact_flags(function),
            "verbose": False,
            "directory": scratch + os.sep,
        },
        "jit_name": "bdf_block",  # the generated files' name (the library defines the function by its own name)
        "jit_temp_suffix": True,
        "jit_cleanup": False,  # the library is copied to the cache, then the scratch directory is removed
    }


_MEMORY: dict[str, ca.Function] = {}


_KEYS: dict[int, tuple[ca.Function, str]] = {}  # id -> (function, key): serializing a large function costs


def _key(function: ca.Function) -> str:
    kept = _KEYS.get(id(function))
    if kept is not None and kept[0] is function:
        return kept[1]
    text = f"{function.serialize()}|{flag_rule()}|{processor()}"
    key = hashlib.sha256(text.encode()).hexdigest()[:24]
    if len(_KEYS) >= 256:  # bounded: the functions asked about repeatedly are few (a solve's post-processing)
        _KEYS.clear()
    _KEYS[id(function)] = (function, key)  # the function is kept so that its id is not reused
    return key


def _path(name: str, key: str) -> Path:
    return cache_directory() / f"{name}-{key}{SUFFIX}"


def _load(path: Path, name: str) -> ca.Function | None:
    try:
        return load_compiled(path, name)
    except RuntimeError:
        path.unlink(missing_ok=True)  # a stale or partial file: rebuild it
        return None


def compile_to(function: ca.Function, path: Path) -> ca.Function:
    """``function`` in machine code: its shared library written to the cache entry ``path`` (atomically) and
    loaded from there (:mod:`servocon.symbolic.libraries`)."""
    make_room(path.parent)
    scratch = tempfile.mkdtemp(prefix="servocon-jit-")
    try:
        inputs = function.sx_in() if function.is_a("SXFunction") else function.mx_in()
        options = jit_options(scratch, function)
        options.update(jit_name=function.name())
        compiled = ca.Function(function.name(), inputs, function.call(inputs), options)
        store_library(scratch, path)
        del compiled  # before its scratch files go
        return load_compiled(path, function.name())
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def machine_code(function: ca.Function, jit: bool | str | None = None) -> ca.Function:
    """``function`` as machine code where it is cached or ``jit`` is True (and a C compiler is there), else
    ``function`` itself (CasADi's virtual machine); ``jit="auto"``: as None, and compiled in the background
    (:mod:`servocon.symbolic.background`) for later calls.  The cache key is a hash of the serialized function,
    so the same model with the same outputs finds its code again in the next run."""
    if jit is False or not compiler_available():
        return function
    key = _key(function)
    if key in _MEMORY:
        return _MEMORY[key]
    path = _path(function.name(), key)
    loaded = _load(path, function.name()) if path.exists() else None
    if loaded is None:
        if jit == "auto":
            options = jit_options("", function)
            options.update(jit_name=function.name())
            if background.start(function, path, options) == "started":
                make_room(path.parent)
            return function
        if not jit:
            return function
        loaded = compile_to(function, path)
    _MEMORY[key] = loaded
    return loaded
