import os
import signal
import warnings

# The suite solves small systems on every core at once (pytest-xdist): BLAS threads on top of that only wait
# for each other (a 601 x 49 QR took 0.55 s with OpenBLAS's threads on a loaded 2-core machine, 3 ms without).
# Set before anything imports numpy.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

from servocon.exceptions import ServoconWarning

# In CI the property suites run the same examples every time (derandomized): a failure is then a change in
# servocon, never a new draw.  Locally they draw new examples on every run and keep searching.
settings.register_profile("ci", derandomize=True)
if os.environ.get("CI"):
    settings.load_profile("ci")


@pytest.fixture(autouse=True)
def _quiet_physics_warnings():
    """Physics warnings are asserted where they matter; elsewhere they are noise."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ServoconWarning)
        yield


@pytest.fixture(autouse=True, scope="session")
def _session_compile_cache(tmp_path_factory):
    """Machine-code blocks go to a cache of this test session, not the user's ``~/.cache/servocon``:
    whether a solve finds a block cached (``compiled=None`` then runs machine code) must not depend on
    what ran on the machine before.  The session's workers (pytest-xdist) share it, as sweep and Dask workers
    share a cache (atomic writes, a lock per compile): a model derived or a block compiled on one worker is
    not derived or compiled again on the other.  Tests of the cache itself use caches of their own."""
    base = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):  # base is the worker's folder in the session's
        directory = base.parent / "servocon-cache"
        directory.mkdir(exist_ok=True)
    else:
        directory = tmp_path_factory.mktemp("servocon-cache")
    patch = pytest.MonkeyPatch()
    patch.setenv("SERVOCON_CACHE", str(directory))
    yield
    patch.undo()
    # A background compile (compiled="auto", a block's second run) still running now writes into this session's
    # cache, which no later session reads: it is stopped (SIGTERM to its process group, as background.stop does:
    # the child and its compiler; it leaves no entry and no lock), not left to take the machine's idle time for
    # minutes after the suite.  Not waited for: at idle priority on a busy machine its exit may take a while.
    from servocon.symbolic import background

    for child in background.running().values():
        try:
            os.killpg(child.pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
