"""``hil cache info|clear``: inspect or empty the design cache (:mod:`hil.linear.design_cache`)."""

from __future__ import annotations

import json

import click

__all__ = ["cache"]


@click.group(short_help="Inspect or empty the design cache (feedback and learning model).")
def cache() -> None:
    """The design cache: a campaign's PD + notch feedback and learning model S G_d, computed
    once with python-control and kept in $HIL_CACHE_DIR (default ~/.cache/sdff-hil/design;
    HIL_CACHE_DIR=off disables it). Entries are keyed by the machine, the design parameters
    and the versions of sdff-hil, python-control, numpy and scipy."""


@cache.command(short_help="Show the cache folder and its entries.")
@click.option("--json", "as_json", is_flag=True, help="Print exactly one JSON object on stdout.")
def info(as_json: bool) -> None:
    """Show the cache folder and each entry: size, creation time, state (ok / stale / corrupt).

    A stale entry was written by other versions or sources and is never matched again; a
    corrupt one would be recomputed. ``hil cache clear --stale`` removes both.
    """
    from hil.linear.design_cache import cache_dir, cache_entries

    folder = cache_dir()
    rows = cache_entries() if folder is not None else []
    if as_json:
        click.echo(json.dumps({"folder": None if folder is None else str(folder), "entries": rows}))
        return
    if folder is None:
        click.echo("design cache: off (HIL_CACHE_DIR=off)")
        return
    total = sum(r["bytes"] for r in rows)
    click.echo(f"design cache: {folder} ({len(rows)} entries, {total} bytes)")
    for r in rows:
        click.echo(f"  {r['state']:8s} {r['bytes']:7d} B  {r['created'] or '?'}  {r['path']}")


@cache.command(short_help="Remove the cache entries.")
@click.option("--stale", "stale_only", is_flag=True, help="Remove only the stale and corrupt entries.")
def clear(stale_only: bool) -> None:
    """Remove the cache entries (the next campaign designs afresh and stores its design again)."""
    from hil.linear.design_cache import cache_dir, clear_cache

    folder = cache_dir()
    if folder is None:
        click.echo("design cache: off (HIL_CACHE_DIR=off); nothing to clear")
        return
    n = clear_cache(stale_only=stale_only)
    click.echo(f"design cache: removed {n} entr{'y' if n == 1 else 'ies'} from {folder}")
