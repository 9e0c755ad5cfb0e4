"""Section 3: memory of a 10^6-step two-mass run (machine code, dt = 1e-5), in a fresh process.

The growth of ``ru_maxrss``, tracemalloc's peak and retained bytes, the bytes the Result arrays hold and the base
buffers they keep alive.
"""

from __future__ import annotations

import gc

import numpy as np
from common import log, run_child, table

MEMORY_STEPS = 1_000_000
MEMORY_DT = 1e-5
RESULT_ARRAYS = (
    "t",
    "q",
    "v",
    "u",
    "y",
    "y_ref",
    "position_residual",
    "velocity_residual",
    "acceleration_residual",
)


def child(problem, spec, timer, build) -> dict:
    """In a fresh process: the long run once for time and peak RSS, once under tracemalloc."""
    import resource
    import tracemalloc

    kwargs = dict(spec["solve"])
    # Compile (or load) the block first with a short run on the same dt, so that only the
    # long run is measured.
    warm = dict(kwargs, t_end=kwargs["dt"] * 2048)
    problem.solve(**warm)
    gc.collect()
    # Run A: time and peak RSS, without tracemalloc (it slows the loop: CasADi's DM -> numpy
    # conversion allocates one Python float per number).
    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    result, total, loop = timer.solve(problem, **kwargs)
    rss_after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    del result
    gc.collect()
    # Run B: Python/numpy allocations with tracemalloc.
    tracemalloc.start()
    base_current, _ = tracemalloc.get_traced_memory()
    result, total_traced, _ = timer.solve(problem, **kwargs)
    timer.residuals = None  # the benchmark's own copy of the per-step residuals: not servocon's
    current, peak = tracemalloc.get_traced_memory()
    arrays = {name: getattr(result, name).nbytes for name in RESULT_ARRAYS}
    # The buffers the arrays keep alive (a view keeps its whole base array).
    bases, views = {}, []
    for name in RESULT_ARRAYS:
        array = getattr(result, name)
        root = array
        while isinstance(root.base, np.ndarray):
            root = root.base
        bases[id(root)] = root.nbytes
        if root is not array and root.nbytes > array.nbytes:
            views.append(f"{name} {array.shape} is a view of a {root.shape} array")
    steps = len(result.t) - 1
    loop_kind = result.provenance.get("loop")
    f, m = problem.n_coordinates, problem.n_inputs
    del result, root, array
    gc.collect()
    after_delete, _ = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return {
        "steps": steps,
        "f": f,
        "m": m,
        "total": total,
        "loop": loop,
        "total_traced": total_traced,
        "loop_kind": loop_kind,
        "traced_retained": current - base_current,
        "traced_peak": peak - base_current,
        "traced_after_delete": after_delete - base_current,
        "rss_before": rss_before,
        "rss_after": rss_after,
        "arrays": arrays,
        "bases": sum(bases.values()),
        "views": views,
    }


def measure(bench):
    """The child's measurements (a dict), or the reason it failed (a string)."""
    log("memory: 10^6-step run in a fresh process")
    try:
        memory = run_child(
            {
                "kind": "memory",
                "model": "two-mass",
                "solve": {
                    "formulation": "projection",
                    "method": "euler",
                    "dt": MEMORY_DT,
                    "t_end": MEMORY_STEPS * MEMORY_DT,
                    "compiled": "jit",
                },
            },
            bench.work,
        )
        if memory["loop_kind"] != "machine code":
            bench.flags.append(f"memory run ran the {memory['loop_kind']} loop")
    except Exception as exc:  # noqa: BLE001
        memory = f"{type(exc).__name__}: {exc}"
    return memory


def render(memory, bench) -> list[str]:
    lines = ["", f"## 3. Memory of a {MEMORY_STEPS:,}-step run (two-mass, machine code, dt = {MEMORY_DT:g} s)", ""]
    if not isinstance(memory, dict):
        return lines + [f"Memory run failed: {memory}"]
    steps = memory["steps"]
    f, m = memory["f"], memory["m"]
    arrays = sum(memory["arrays"].values())
    rss = memory["rss_after"] - memory["rss_before"]
    lines += table(
        ["quantity", "bytes", "bytes/step"],
        [
            [
                f"(1 + 2f + m + m) · 8: t, q, v, u, y (f = {f}, m = {m})",
                f"{(1 + 2 * f + 2 * m) * 8 * (steps + 1):,}",
                f"{(1 + 2 * f + 2 * m) * 8}",
            ],
            [
                "(1 + 2f + 6m) · 8: what Result exposes (also y_ref and 3 residual levels), `nbytes`",
                f"{arrays:,}",
                f"{arrays / steps:.0f}",
            ],
            [
                "buffers those arrays keep alive (views keep their base arrays)",
                f"{memory['bases']:,}",
                f"{memory['bases'] / steps:.0f}",
            ],
            [
                "retained after solve() with the Result alive (tracemalloc)",
                f"{memory['traced_retained']:,}",
                f"{memory['traced_retained'] / steps:.0f}",
            ],
            [
                "retained after `del result` (tracemalloc)",
                f"{memory['traced_after_delete']:,}",
                f"{memory['traced_after_delete'] / steps:.2f}",
            ],
            [
                "peak during solve() (tracemalloc: Python and numpy allocations)",
                f"{memory['traced_peak']:,}",
                f"{memory['traced_peak'] / steps:.0f}",
            ],
            [
                "peak RSS growth (ru_maxrss after − before; also CasADi's C++ buffers)",
                f"{rss:,}",
                f"{rss / steps:.0f}",
            ],
        ],
    )
    extra = memory["traced_retained"] - arrays
    lines += [
        "",
        f"Beyond the exposed arrays the Result keeps {extra:,} bytes ({extra / steps:.0f} B/step): "
        + ("; ".join(memory["views"]) if memory["views"] else "no views")
        + ". Nothing else survives `del result`.",
        "",
        f"Run: {steps:,} steps, loop `{memory['loop_kind']}`, solve() {memory['total']:.1f} s of which loop "
        f"{memory['loop']:.1f} s ({memory['loop'] / steps * 1e6:.2f} µs/step loop, "
        f"{memory['total'] / steps * 1e6:.2f} µs/step call; one run in a fresh process, without tracemalloc; "
        f"the tracemalloc run took {memory['total_traced']:.1f} s).",
    ]
    return lines
