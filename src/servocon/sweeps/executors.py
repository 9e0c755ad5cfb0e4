"""Where the chunks of a sweep run, and their rows streamed back as each chunk finishes.

* ``"serial"``: in this process, chunk after chunk.
* ``"processes"`` (the default): a :class:`~concurrent.futures.ProcessPoolExecutor` of ``workers``
  processes, each preparing its plan once (its initializer).  On Linux the processes are forked, so they
  inherit this process's problem and its compiled code (nothing is pickled, a problem object works);
  elsewhere they are spawned and the job must be picklable (a model name or file, or a module-level
  function returning the problem).
* any :class:`concurrent.futures.Executor`: the chunks are submitted to it.
* a ``dask.distributed.Client``, or a scheduler address (``"tcp://host:8786"``): the job is scattered to
  the workers once, the chunks are tasks, ``distributed.as_completed`` streams them back.
"""

from __future__ import annotations

import asyncio
import multiprocessing
import os
import sys
from collections.abc import Iterator
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed

from servocon.exceptions import OptionError
from servocon.sweeps import worker

# Seconds to wait for a scheduler address to answer the handshake: a scheduler on a cluster answers within a
# few seconds, and a wrong address should not hold the command for distributed's default of 30.
CONNECT_TIMEOUT = 10

START_ONE = "Start one (dask scheduler, or dask-jobqueue's cluster.scheduler_address) and pass its address."
NOT_PICKLABLE = (
    "cannot be sent to other processes (a problem holds compiled CasADi functions that do not pickle). Pass "
    "the model's name or file, e.g. sweep('crane2d', ...), or a module-level function that returns the problem."
)


def run_chunks(job, chunks: list, executor, workers: int | None) -> Iterator[list[dict]]:
    """The rows of each chunk, in the order the chunks finish."""
    if executor == "serial":
        for chunk in chunks:
            yield worker.evaluate_chunk(job, chunk)
        return
    if executor is None or executor == "processes":
        yield from _processes(job, chunks, workers)
        return
    if isinstance(executor, str):
        yield from _dask(job, chunks, _client(executor), owned=True)
        return
    if _is_dask_client(executor):
        yield from _dask(job, chunks, executor, owned=False)
        return
    if isinstance(executor, Executor):
        futures = [executor.submit(worker.evaluate_chunk, job, chunk) for chunk in chunks]
        yield from _finished(futures, as_completed)
        return
    raise OptionError(
        f"executor must be None, 'processes', 'serial', a concurrent.futures.Executor, a dask.distributed.Client "
        f"or a scheduler address, got {executor!r}."
    )


def _processes(job, chunks: list, workers: int | None) -> Iterator[list[dict]]:
    count = workers or os.cpu_count() or 1
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise OptionError(f"workers must be a positive number of processes, got {workers!r}.")
    count = min(count, len(chunks)) or 1
    fork = sys.platform.startswith("linux")
    context = multiprocessing.get_context("fork" if fork else "spawn")
    if not fork:
        _check_picklable(job)
    with ProcessPoolExecutor(count, mp_context=context, initializer=_initialize, initargs=(job,)) as pool:
        futures = [pool.submit(_evaluate_inherited, chunk) for chunk in chunks]
        try:
            yield from _finished(futures, as_completed)
        except BaseException:
            for future in futures:
                future.cancel()
            raise


_JOB = None  # the job of this worker process (set by its initializer)


def _initialize(job) -> None:
    """Prepare the plan when the process starts: every chunk after that only runs it."""
    global _JOB
    _JOB = job
    worker.prepared(job)


def _evaluate_inherited(chunk):
    return worker.evaluate_chunk(_JOB, chunk)


def _finished(futures, completed) -> Iterator[list[dict]]:
    for future in completed(futures):
        try:
            yield future.result()
        except Exception as error:
            if _is_pickling_error(error):
                raise OptionError(f"The sweep's problem {NOT_PICKLABLE}") from error
            raise


def _check_picklable(job) -> None:
    import pickle

    try:
        pickle.dumps(job)
    except Exception as error:
        raise OptionError(f"The sweep's problem {NOT_PICKLABLE}") from error


def _is_pickling_error(error: Exception) -> bool:
    import pickle

    return isinstance(error, pickle.PicklingError) or "pickle" in str(error).lower()


def _is_dask_client(executor) -> bool:
    module = type(executor).__module__ or ""
    return module.startswith("distributed") and hasattr(executor, "scatter")


def check_executor(executor) -> None:
    """Refuse an executor that cannot run chunks, before any work; a scheduler address must answer Dask's
    handshake (:func:`check_scheduler`)."""
    if isinstance(executor, str):
        if executor not in ("serial", "processes"):
            check_scheduler(executor)
    elif not (executor is None or _is_dask_client(executor) or isinstance(executor, Executor)):
        raise OptionError(
            f"executor must be None, 'processes', 'serial', a concurrent.futures.Executor, a dask.distributed."
            f"Client or a scheduler address, got {executor!r}."
        )


def check_scheduler(address: str) -> None:
    """Connect to ``address`` through distributed's own comm layer and ask for its identity, as a Client
    does first, each step bounded by :data:`CONNECT_TIMEOUT`; refuse the address unless a Dask scheduler
    answers.  Whatever else listens there (any TCP server) makes distributed raise what it met, from a
    closed stream to a reply whose first bytes read as a length of 3 EiB: each is refused naming the address,
    and no Client is left behind to time out when the process ends."""
    try:
        from distributed.comm import connect
    except ImportError as error:
        raise OptionError("A scheduler address needs Dask distributed: pip install 'servocon[dask]'.") from error

    async def identity():
        comm = await connect(address, timeout=CONNECT_TIMEOUT)
        try:
            await asyncio.wait_for(comm.write({"op": "identity", "reply": True}), CONNECT_TIMEOUT)
            return await asyncio.wait_for(comm.read(), CONNECT_TIMEOUT)
        finally:
            comm.abort()

    try:
        answer = asyncio.run(identity())
    except (OSError, TimeoutError) as error:  # refused, closed, timed out, no such host
        raise OptionError(
            f"No Dask scheduler answers at '{address}' ({type(error).__name__}: {error}). {START_ONE}"
        ) from error
    except Exception as error:  # a peer that speaks another protocol: its bytes made distributed fail
        raise OptionError(
            f"No Dask scheduler answers at '{address}': something else listens there (its reply is not Dask's "
            f"protocol; reading it raised {type(error).__name__}). {START_ONE}"
        ) from error
    if not isinstance(answer, dict) or answer.get("type") != "Scheduler":
        kind = answer.get("type") if isinstance(answer, dict) else type(answer).__name__
        raise OptionError(f"No Dask scheduler answers at '{address}': a {kind!r} answered instead. {START_ONE}")


def _client(address: str):
    """A Client of the scheduler at ``address`` (checked by :func:`check_scheduler` first)."""
    from distributed import Client

    check_scheduler(address)
    try:
        return Client(address, timeout=CONNECT_TIMEOUT)
    except Exception as error:  # it answered the handshake a moment ago and no longer does
        raise OptionError(f"The Dask scheduler at '{address}' stopped answering ({error}). {START_ONE}") from error


def _dask(job, chunks: list, client, owned: bool) -> Iterator[list[dict]]:
    from distributed import as_completed as dask_completed

    _check_picklable(job)
    try:
        shared = client.scatter(job, broadcast=True, hash=False)  # a key of its own: a finished sweep releases it
        futures = [client.submit(worker.evaluate_chunk, shared, chunk, pure=False) for chunk in chunks]
        try:
            yield from _finished(futures, dask_completed)
        except BaseException:
            client.cancel(futures)
            raise
    finally:
        if owned:
            client.close()
