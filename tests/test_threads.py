"""One plan run from two threads at once (a sweep on a ``ThreadPoolExecutor`` does this): every run gives the bits
the same run gives alone.  The post-processing and the check evaluate their compiled functions through buffers
bound to arrays; shared by the threads, one thread's arrays were evaluated with the other's, and runs failed with
made-up control singularities and violated conditions, or the process died of a double free."""

from __future__ import annotations

import hashlib
import threading

import numpy as np

import servocon

RUNS = 8  # 4 per thread, each twice: with shared buffers this failed on every try (4 of 4)


def _digest(result) -> str:
    arrays = (result.q, result.v, result.u, result.y, result.velocity_residual)
    motion = hashlib.sha256(b"".join(np.ascontiguousarray(a).tobytes() for a in arrays)).hexdigest()
    return f"{motion} {result.verification.equation_defect!r} {result.verification.simulation_error!r}"


def test_two_threads_running_one_plan_give_each_run_its_own_bits():
    crane = servocon.load("crane2d")
    plan = crane.prepare(compiled=True)  # the loop in the virtual machine: no compile in the test
    loads = [{"mL": 100.0 + 5.0 * i} for i in range(RUNS)]
    alone = [_digest(plan.run(load)) for load in loads]
    seen: dict[int, set] = {i: set() for i in range(RUNS)}
    errors = []

    def work(first: int) -> None:
        try:
            for _ in range(2):
                for i in range(first, RUNS, 2):
                    seen[i].add(_digest(plan.run(loads[i])))
        except Exception as error:  # noqa: BLE001 - reported below, with the thread's run
            errors.append(error)

    threads = [threading.Thread(target=work, args=(first,)) for first in range(2)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert not errors, errors
    assert all(seen[i] == {alone[i]} for i in range(RUNS)), [i for i in range(RUNS) if seen[i] != {alone[i]}]
