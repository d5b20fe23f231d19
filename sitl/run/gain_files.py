"""The gain table a launcher command runs on: a given file, or the cached default (fsw/gain_cache.py)."""

from __future__ import annotations

import shutil
import sys
import time
from pathlib import Path

from fsw.gain_cache import cached_gain_table
from fsw.gain_table import GainTable, load_gain_table


def resolve_gain_table(gains: str | None, out_dir: Path | None, quiet: bool) -> tuple[str, GainTable]:
    """Load ``gains`` (validated), or take the default table from the gain-table cache (built on a miss,
    fsw/gain_cache.py) and copy it where the run's files go (the flight software always runs on a
    validated file). Returns the path the run uses and the table."""
    if gains is not None:
        return gains, load_gain_table(gains)
    started = time.perf_counter()
    cached_path, table = cached_gain_table(quiet=quiet)
    elapsed = time.perf_counter() - started
    if not quiet and elapsed > 1.0:   # it was designed now (a cache hit takes milliseconds): issue 25, item 6
        print(f"vfa-sitl: gain table ready in {elapsed:.1f} s: {len(table.points)} design points, each verified "
              f"({cached_path})", file=sys.stderr, flush=True)
    if out_dir is None:
        return str(cached_path), table
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / "gain-table.json"
    shutil.copyfile(cached_path, target)
    return str(target), table
