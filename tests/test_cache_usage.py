"""The disk cache made to fit: least recently used entries go first, entries being compiled stay, and what is
removed is computed again (servocon.symbolic.cache_usage, ``servocon cache``)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time

import casadi as ca
import pytest
from typer.testing import CliRunner

from servocon.cli.app import app
from servocon.exceptions import OptionError
from servocon.symbolic import jit
from servocon.symbolic.cache_usage import (
    cache_entries,
    cache_summary,
    clear_cache,
    make_room,
    parse_size,
    prune_cache,
)

DAY = 86400.0


def _entry(directory, name: str, size: int, age_days: float, companions=()):
    path = directory / name
    path.write_bytes(b"x" * size)
    when = time.time() - age_days * DAY
    os.utime(path, (when, when))
    for suffix in companions:
        (directory / (name + suffix)).write_text("")
    return path


def _live_lock(path):
    # What a running compile writes (servocon.symbolic.background): its pid and host, a fresh file.
    path.with_name(path.name + ".lock").write_text(f"{os.getpid()} {socket.gethostname()}")


@pytest.fixture
def cache(tmp_path):
    _entry(tmp_path, "bdf-" + "a" * 24 + ".casadi", 4000, age_days=30, companions=(".seen",))
    _entry(tmp_path, "analysis-" + "b" * 32 + ".json", 1000, age_days=20)
    _entry(tmp_path, "bdf-" + "c" * 24 + ".so", 3000, age_days=10)
    _entry(tmp_path, "motion_terms_block-" + "d" * 24 + ".casadi", 2000, age_days=1)
    return tmp_path


def test_entries_are_listed_oldest_first_with_their_kinds_and_companions(cache):
    entries = cache_entries(cache)
    assert [e.kind for e in entries] == ["bdf", "analysis", "bdf", "motion_terms_block"]
    assert entries[0].size == 4000  # the empty ".seen" marker counts its 0 bytes
    assert cache_summary(cache) == {"bdf": (2, 7000), "motion_terms_block": (1, 2000), "analysis": (1, 1000)}


def test_pruning_removes_the_least_recently_used_until_the_cache_fits(cache):
    removed = prune_cache(5500, cache)
    # 10,000 bytes: the two oldest (4000 + 1000) leave 5000 <= 5500; the newer two stay.
    assert [e.kind for e in removed] == ["bdf", "analysis"]
    assert sum(e.size for e in cache_entries(cache)) == 5000
    assert not list(cache.glob("*.seen"))  # a removed entry's companion goes with it
    assert prune_cache(5500, cache) == []  # it fits: nothing more


def test_an_entry_being_compiled_stays_and_a_dead_compile_lock_does_not_keep_it(cache):
    oldest = cache_entries(cache)[0].path
    _live_lock(oldest)
    kept = clear_cache(cache)
    assert [e.path for e in cache_entries(cache)] == [oldest] and len(kept) == 3
    # The compile has ended without removing its lock (SIGKILL): the lock is stale and the entry goes.
    child = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    oldest.with_name(oldest.name + ".lock").write_text(f"{child.stdout.strip()} {socket.gethostname()}")
    assert len(clear_cache(cache)) == 1 and cache_entries(cache) == []
    assert not list(cache.iterdir())


def test_a_dead_writers_temporary_file_is_removed_and_a_fresh_one_kept(cache):
    old, fresh = cache / "tmpold.tmp", cache / "tmpnew.tmp"
    for path in (old, fresh):
        path.write_text("partial")
    os.utime(old, (time.time() - 2 * 3600, time.time() - 2 * 3600))  # older than STALE_TEMPORARY_SECONDS
    prune_cache(10**9, cache)
    assert not old.exists() and fresh.exists()


def test_a_background_compiles_source_is_no_entry_and_goes_once_stale(cache):
    source = cache / ".vm-abc123.casadi"  # what servocon.symbolic.background saves for its child
    source.write_text("function")
    assert source not in [e.path for e in cache_entries(cache)]
    clear_cache(cache)
    assert source.exists()  # its compile may be running
    os.utime(source, (time.time() - 2 * 3600, time.time() - 2 * 3600))
    clear_cache(cache)
    assert not source.exists()


def test_the_size_kept_comes_from_the_environment_and_a_bad_one_is_refused(cache, monkeypatch):
    monkeypatch.setenv("SERVOCON_CACHE_MAX_SIZE", "5k")  # 5120 bytes of 10,000: the two oldest (5000) go
    assert [e.kind for e in make_room(cache)] == ["bdf", "analysis"]
    monkeypatch.setenv("SERVOCON_CACHE_MAX_SIZE", "lots")
    with pytest.raises(OptionError, match="SERVOCON_CACHE_MAX_SIZE: 'lots' is not a size.*unset it"):
        make_room(cache)


def test_a_compile_makes_room_for_its_entry(cache, monkeypatch):
    """Machine code written to a full cache first removes the oldest entries (servocon.symbolic.jit.compile_to;
    the step blocks and background compiles call the same make_room)."""
    monkeypatch.setenv("SERVOCON_CACHE_MAX_SIZE", "6k")  # 10,000 bytes before: the oldest (4000) must go
    x = ca.SX.sym("x")
    path = cache / "tiny-0123456789abcdef0123.so"
    compiled = jit.compile_to(ca.Function("tiny", [x], [2 * x]), path)
    assert float(compiled(3.0)) == 6.0 and path.exists()
    assert [e.kind for e in cache_entries(cache)] == ["analysis", "bdf", "motion_terms_block", "tiny"]


def test_a_missing_cache_directory_is_empty(tmp_path):
    assert cache_entries(tmp_path / "none") == [] and prune_cache(0, tmp_path / "none") == []


@pytest.mark.parametrize(("text", "size"), [("500M", 500 * 1024**2), ("2G", 2 * 1024**3), ("1.5kB", 1536), ("42", 42)])
def test_sizes_as_people_write_them(text, size):
    assert parse_size(text) == size


@pytest.mark.parametrize("text", ["", "5Q", "-1M", "M", "1e3"])
def test_a_size_that_is_none_is_refused_with_the_form(text):
    with pytest.raises(ValueError, match="not a size"):
        parse_size(text)


def test_the_command_shows_prunes_and_refuses(cache, monkeypatch):
    monkeypatch.setenv("SERVOCON_CACHE", str(cache))
    runner = CliRunner()
    shown = runner.invoke(app, ["cache"])
    assert shown.exit_code == 0 and "total" in shown.output and "4 entries" in shown.output
    pruned = runner.invoke(app, ["cache", "--max-size", "6k"])  # 6144 bytes: the oldest bdf entry goes
    assert pruned.exit_code == 0 and "removed 1 entries" in pruned.output
    bad = runner.invoke(app, ["cache", "--max-size", "lots"])
    assert bad.exit_code == 2 and "not a size" in bad.output
    both = runner.invoke(app, ["cache", "--clear", "--max-size", "1M"])
    assert both.exit_code == 2 and "give one of them" in both.output
    cleared = runner.invoke(app, ["cache", "--clear"])
    assert cleared.exit_code == 0 and "(empty)" in cleared.output


def test_a_cleared_cache_is_computed_again_to_the_same_bits(tmp_path):
    """Nothing is lost: a solve in a fresh process after ``servocon cache --clear`` rebuilds what it needs and
    gives the bits of the solve before (a self-consistency check of the cache, the values are not judged)."""
    code = (
        "import hashlib, servocon; r = servocon.load('two-mass').solve(t_end=1.0, verify=False); "
        "print(hashlib.sha256(r.q.tobytes() + r.u.tobytes()).hexdigest())"
    )
    environment = {**os.environ, "SERVOCON_CACHE": str(tmp_path)}

    def solve():
        done = subprocess.run([sys.executable, "-c", code], env=environment, capture_output=True, text=True)
        assert done.returncode == 0, done.stderr
        return done.stdout.strip().splitlines()[-1]

    first = solve()
    assert cache_entries(tmp_path)  # the solve wrote its derivations and analysis
    clear_cache(tmp_path)
    assert cache_entries(tmp_path) == []
    assert solve() == first
    assert cache_entries(tmp_path)  # written again
