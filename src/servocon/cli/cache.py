"""The ``servocon cache`` command: what the disk cache holds, and room made in it
(:mod:`servocon.symbolic.cache_usage`)."""

from __future__ import annotations

from typing import Annotated

import typer

from servocon.cli.common import fail


def _megabytes(size: int) -> str:
    return f"{size / 1024**2:.1f} MB"


def cache_command(
    clear: Annotated[
        bool, typer.Option("--clear", help="Remove every entry (they are computed again on use).")
    ] = False,
    max_size: Annotated[
        str | None,
        typer.Option(
            "--max-size",
            help="Remove the entries used least recently until the cache holds at most this much, e.g. 500M or 2G.",
        ),
    ] = None,
) -> None:
    """Show what servocon's disk cache ($SERVOCON_CACHE, by default ~/.cache/servocon) holds; --clear or
    --max-size make room. Entries being compiled are kept, and every entry is computed again when needed."""
    from servocon.symbolic.cache import cache_directory
    from servocon.symbolic.cache_usage import cache_summary, clear_cache, parse_size, prune_cache

    if clear and max_size is not None:
        fail("--clear removes every entry and --max-size only the oldest: give one of them.")
    if max_size is not None:
        try:
            limit = parse_size(max_size)
        except ValueError as exc:
            fail(f"--max-size: {exc}.")
        removed = prune_cache(limit)
    else:
        removed = clear_cache() if clear else []
    if clear or max_size is not None:
        typer.echo(f"removed {len(removed)} entries, {_megabytes(sum(entry.size for entry in removed))}")
    summary = cache_summary()
    typer.echo(f"cache: {cache_directory()}")
    if not summary:
        typer.echo("(empty)")
        return
    width = max(len(kind) for kind in summary)
    for kind, (count, size) in summary.items():
        typer.echo(f"  {kind:<{width}}  {count:5d} entries  {_megabytes(size):>10}")
    entries, size = sum(c for c, _ in summary.values()), sum(s for _, s in summary.values())
    typer.echo(f"  {'total':<{width}}  {entries:5d} entries  {_megabytes(size):>10}")
