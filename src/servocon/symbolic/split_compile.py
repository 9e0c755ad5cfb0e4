"""A C compiler command for CasADi's ``shell`` JIT that compiles a large generated file in parallel pieces.

    python split_compile.py --jobs 2 --lines 500 --longer 5000 --level Og [--rest O3] -- gcc FLAGS... SOURCE.c -o OUT.o

CasADi writes a compiled loop as one C file.  The step's Jacobian is one straight-line function of tens of
thousands of statements (``a0123=(a0045*a0067);``), and gcc's register allocation takes time that grows faster
than the size of one function: a 39,000-statement Jacobian took 30 s at ``-O3`` and 18 s at ``-Og``, most of
it in the register allocator (``-ftime-report``).  This command cuts every such function (of more than
``--longer`` statements) into pieces of about
``--lines`` statements, each a function of its own (compiled at ``--level``) that loads the variables it reads
from an array in the caller's frame and stores those that later pieces read (a liveness pass over the
straight-line code).  The pieces go into ``--jobs`` translation units beside the rest of the file (compiled at
``--rest``, or as the flags say), all compiled at the same time, and the objects are joined (``-r``) into the
one object that CasADi links.

Every statement is compiled as CasADi wrote it, in the same order, and values cross pieces through memory as
doubles: with the caller's ``-ffp-contract=off`` the machine code rounds exactly as the uncut function does.  A
function with anything but plain statements (calls other than the math library's and CasADi's scalar helpers,
loops, branches beyond conditional expressions) is left whole, and a file with nothing to cut is compiled as it
is.  This file runs as a script in the compiler's place; it imports only the standard library.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile

HEADER = re.compile(
    r"^static int (casadi_f\d+)\(const casadi_real\*\* arg, casadi_real\*\* res, casadi_int\* iw, "
    r"casadi_real\* w, int mem\) \{$"
)
DECLARATION = re.compile(r"^  casadi_real a\d+(, a\d+)*;$")
VARIABLE = re.compile(r"\ba(\d+)\b")
ASSIGNMENT = re.compile(r"^  a(\d+)=(.*);$")
OUTPUT = re.compile(r"^  if \(res\[\d+\]!=0\) res\[\d+\]\[\d+\]=a\d+;$")
IDENTIFIER = re.compile(r"[A-Za-z_]\w*")
# CasADi's scalar helpers (casadi_sq, casadi_fmin, ...): defined in the file, copied (static) into the pieces.
HELPER = re.compile(r"^casadi_real (casadi_\w+)\(casadi_real x(, casadi_real y)?\) \{")
# What a statement may name besides its variables: the inputs and the math library (CasADi's scalar operations).
ALLOWED = set(
    "if arg res sin cos tan asin acos atan atan2 sinh cosh tanh asinh acosh atanh exp log log1p expm1 sqrt fabs "
    "pow floor ceil fmin fmax fmod erf copysign hypot e".split()
)


def _helpers(text: list[str]) -> dict[str, str]:
    """The scalar helper functions defined in the file, by name, as static definitions."""
    helpers = {}
    for i, line in enumerate(text):
        match = HELPER.match(line)
        if match:
            end = i if line.rstrip().endswith("}") else text.index("}", i)
            helpers[match.group(1)] = "static " + "\n".join(text[i : end + 1]) + "\n"
    return helpers


def _statements(body: list[str], names: set[str]) -> list[str] | None:
    """The statements of a generated SX function's body (after its declarations, before ``return 0;``), or
    None if it holds anything else (``names``: the functions a statement may call besides the math library)."""
    i = 0
    while i < len(body) and DECLARATION.match(body[i]):
        i += 1
    if i == 0 or not body or body[-1] != "  return 0;":
        return None
    statements = body[i:-1]
    for line in statements:
        if not (ASSIGNMENT.match(line) or OUTPUT.match(line)):
            return None
        code = re.sub(r"\d+\.\d*(e[+-]?\d+)?|\d+e[+-]?\d+", "0", line)  # numbers' exponents are no names
        words = IDENTIFIER.findall(code)
        if any(word not in ALLOWED and word not in names and not VARIABLE.fullmatch(word) for word in words):
            return None
    return statements


def _segments(statements: list[str], lines: int) -> list[tuple[list[str], set[int], set[int]]]:
    """``statements`` cut into pieces of about ``lines``: each with the variables it loads (live where it
    starts and read in it) and those it stores (written in it and live where it ends)."""
    count = -(-len(statements) // lines)
    size = -(-len(statements) // count)
    # The live sets are kept only where a piece ends (a copy at every statement cost more than the cutting).
    ends = {min(start + size, len(statements)) - 1 for start in range(0, len(statements), size)}
    live_after: dict[int, set[int]] = {}
    live: set[int] = set()
    for k in range(len(statements) - 1, -1, -1):
        if k in ends:
            live_after[k] = set(live)
        line = statements[k]
        assigned = ASSIGNMENT.match(line)
        right = assigned.group(2) if assigned else line
        if assigned:
            live.discard(int(assigned.group(1)))
        live.update(int(v) for v in VARIABLE.findall(right))
    pieces = []
    for start in range(0, len(statements), size):
        part = statements[start : start + size]
        read, written = set(), set()
        for line in part:
            assigned = ASSIGNMENT.match(line)
            right = assigned.group(2) if assigned else line
            read.update(int(v) for v in VARIABLE.findall(right) if int(v) not in written)
            if assigned:
                written.add(int(assigned.group(1)))
        stores = written & live_after[start + len(part) - 1]
        pieces.append((part, read, stores))
    return pieces


def _piece(name: str, part: list[str], loads: set[int], stores: set[int], width: int) -> str:
    used = sorted({int(v) for line in part for v in VARIABLE.findall(line)})
    names = [f"a{v:0{width}d}" for v in used]
    text = [
        f'__attribute__((visibility("hidden"))) void {name}(const casadi_real** arg, casadi_real** res, '
        "casadi_real* x) {",
        f"  casadi_real {', '.join(names)};",
    ]
    text += [f"  a{v:0{width}d}=x[{v}];" for v in sorted(loads)]
    text += part
    text += [f"  x[{v}]=a{v:0{width}d};" for v in sorted(stores)]
    return "\n".join([*text, "}", ""])


def split(source: str, lines: int, units: int, longer: int = 0) -> tuple[str, list[str]] | None:
    """``source`` with its straight-line functions of more than ``longer`` statements (and more than ``lines``)
    calling their pieces of about ``lines`` statements, and at most ``units`` translation units that define the
    pieces; None if there is nothing to cut."""
    text = source.split("\n")
    prelude = [line for line in text if line.startswith(("#define casadi_real ", "#define casadi_int "))]
    helpers = _helpers(text)
    out, pieces, i = [], [], 0
    while i < len(text):
        header = HEADER.match(text[i])
        end = text.index("}", i) if header else -1
        # A body of no more lines than the threshold has no more statements: left whole without reading it.
        long_enough = header is not None and end - i - 1 > max(lines, longer)
        statements = _statements(text[i + 1 : end], set(helpers)) if long_enough else None
        if statements is None or len(statements) <= max(lines, longer):
            out.append(text[i])
            i += 1
            continue
        function = header.group(1)
        width = len(VARIABLE.search(text[i + 1]).group(0)) - 1
        size = 1 + max(int(v) for line in statements for v in VARIABLE.findall(line))
        calls = []
        for k, (part, loads, stores) in enumerate(_segments(statements, lines)):
            name = f"servocon_{function}_part{k}"
            pieces.append(_piece(name, part, loads, stores, width))
            out.append(f"void {name}(const casadi_real** arg, casadi_real** res, casadi_real* x);")
            calls.append(f"  {name}(arg, res, x);")
        out += [text[i], f"  casadi_real x[{size}];", *calls, "  return 0;", "}"]
        i = end + 1
    if not pieces:
        return None
    head = "\n".join(["#include <math.h>", *prelude, *helpers.values(), ""])
    count = min(units, len(pieces))
    return "\n".join(out), [head + "".join(pieces[j::count]) for j in range(count)]


def _compile_all(commands: list[list[str]], jobs: int) -> bool:
    """Runs the compiler ``commands``, at most ``jobs`` at once, in order; True if all of them succeeded."""
    running, ok = [], True
    for command in commands:
        while len(running) >= jobs:
            finished = next((child for child in running if child.poll() is not None), None)
            if finished is None:
                running[0].wait()
                continue
            running.remove(finished)
            ok &= finished.returncode == 0
        running.append(subprocess.Popen(command))
    return all([child.wait() == 0 for child in running]) and ok


def compile_cut(command: list[str], lines: int, longer: int, level: str, rest_level: str, jobs: int) -> int | None:
    """Compiles the file of the compiler ``command`` (``... SOURCE.c -o OBJECT``) in pieces; its exit status,
    or None where there is nothing to cut (or the pieces failed: the caller then runs ``command`` itself)."""
    sources = [k for k, word in enumerate(command) if word.endswith((".c", ".cpp"))]
    if len(sources) != 1 or "-o" not in command[:-1]:
        return None
    output = command.index("-o")
    source, target = command[sources[0]], command[output + 1]
    with open(source) as handle:
        # Three units per compiler: the pool balances them against the rest of the file, which runs first.
        cut = split(handle.read(), lines, 3 * jobs, longer)
    if cut is None:
        return None
    flags = [word for k, word in enumerate(command) if k not in (sources[0], output, output + 1)]

    def at(optimisation):
        return [f"-{optimisation}" if re.fullmatch(r"-O\w*", w) else w for w in flags] if optimisation else flags

    main_unit, units = cut
    directory = tempfile.mkdtemp(prefix="split-", dir=os.path.dirname(os.path.abspath(target)))
    try:
        commands, objects = [], []
        for k, unit in enumerate([main_unit, *units]):
            path, obj = os.path.join(directory, f"unit{k}.c"), os.path.join(directory, f"unit{k}.o")
            with open(path, "w") as handle:
                handle.write(unit)
            commands.append([*at(rest_level if k == 0 else level), path, "-o", obj])
            objects.append(obj)
        if not _compile_all(commands, max(jobs, 1)):
            return None
        joined = subprocess.call([command[0], "-r", "-nostdlib", "-o", target, *objects])
        return joined if joined == 0 else None
    finally:
        for name in os.listdir(directory):
            os.unlink(os.path.join(directory, name))
        os.rmdir(directory)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    # servocon.symbolic.jit passes them all (its SPLIT_* settings).
    parser.add_argument("--jobs", type=int, required=True, help="compilers at once")
    parser.add_argument("--lines", type=int, required=True, help="statements per piece")
    parser.add_argument("--longer", type=int, required=True, help="cut functions of more statements only")
    parser.add_argument("--level", required=True, help="the optimisation level of the pieces (Og: -Og)")
    parser.add_argument("--rest", default="", help="the level of the rest of a file that was cut (default: as given)")
    parser.add_argument("command", nargs=argparse.REMAINDER)
    options = parser.parse_args(argv)
    command = options.command[1:] if options.command[:1] == ["--"] else options.command
    status = compile_cut(command, options.lines, options.longer, options.level, options.rest, options.jobs)
    return subprocess.call(command) if status is None else status  # uncut, as CasADi would have compiled it


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
