"""Gain-table cache (issue 9, item 8): build a table once per set of inputs, not once per run.

`cached_gain_table` returns the table for the given design and airframe parameters from the cache,
or builds it (`fsw.design.gain_table.build_gain_table`), stores it and returns it. The entry
is named by a sha256 over everything the built file depends on (`cache_key`):

- the design parameters (`DesignParams.to_dict`) and the dihedral grid they give;
- the airframe parameters (`AirframeParams.to_dict`);
- the code: the source text of the `fsw.design` package, of `fsw/gain_table.py` and of every
  `simulator` module they import (found from their import statements, transitively), and the
  package version, so an edited builder rebuilds;
- the Python, numpy and scipy versions, which the table's provenance records (and hashes).

Where: ``$VFA_CACHE_DIR/gain-tables/`` if the environment variable `VFA_CACHE_DIR` is set, else
``<platform cache directory>/vfa-sitl/gain-tables/`` with the platform cache directory
``$XDG_CACHE_HOME`` or ``~/.cache`` (Linux and other POSIX), ``~/Library/Caches`` (macOS),
``%LOCALAPPDATA%`` (Windows).

An entry is used only after the full validation of `fsw.gain_table.load_gain_table` (JSON, content
hash, shapes, certificates) and a check that its provenance records the requested parameters; an
entry that fails is reported on stderr in one line and rebuilt. Entries are written atomically (a
temporary file in the cache directory, then `os.replace`), so a concurrent reader sees the old file
or the new one, never a partial one. The cache keeps the `MAX_ENTRIES` most recently used entries.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import importlib.metadata
import importlib.util
import os
import platform
import secrets
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from fsw.design.gain_table import build_gain_table, default_airframe
from fsw.design.parameters import DesignParams
from fsw.gain_table import FORMAT_VERSION, GainTable, GainTableError, canonical_json, load_gain_table, write_gain_table
from proto.cache_dirs import CACHE_DIR_ENV, cache_root, platform_cache_home  # noqa: F401  (re-exported)

#: Version of the key recipe below: bump it when `cache_key` changes meaning.
CACHE_KEY_VERSION = 1
#: Entries kept (most recently used first); older ones are removed after a build.
MAX_ENTRIES = 32
#: A temporary file older than this (s) is left over from an interrupted write and removed.
STALE_TEMPORARY_S = 3600.0
#: The package whose source text (with the simulator modules it imports) keys the cache.
_BUILDER_PACKAGE = "fsw.design"
_RUNTIME_CONTRACT = "fsw.gain_table"
_SIMULATOR_PACKAGE = "simulator"
_ENTRY_PREFIX = "gain-table-"
_TEMPORARY_PREFIX = ".gain-table-"


def gain_table_cache_dir() -> Path:
    """Where the cached gain tables are (created on the first store)."""
    return cache_root() / "gain-tables"


# ---------------------------------------------------------------- the key

def _package_dir(name: str) -> Path:
    spec = importlib.util.find_spec(name)
    if spec is None or not spec.submodule_search_locations:
        raise RuntimeError(f"gain-table cache: package {name!r} not found")
    return Path(next(iter(spec.submodule_search_locations)))


def _module_file(name: str) -> Path:
    spec = importlib.util.find_spec(name)
    if spec is None or spec.origin is None:
        raise RuntimeError(f"gain-table cache: module {name!r} not found")
    return Path(spec.origin)


def _imported_modules(source: Path, package: str) -> set[str]:
    """Names under `package` that `source` imports anywhere (module level or inside functions)."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(source.read_text(encoding="utf-8"), filename=str(source))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)   # `from pkg import module`
    return {n for n in names if n == package or n.startswith(package + ".")}


def _package_module_files(names: set[str], package: str, package_dir: Path) -> set[Path]:
    files = set()
    for name in names:
        parts = name.split(".")[1:]
        candidates = ([package_dir.joinpath(*parts).with_suffix(".py"), package_dir.joinpath(*parts, "__init__.py")]
                      if parts else [package_dir / "__init__.py"])
        files.update(c for c in candidates if c.is_file())
    return files


def builder_source_files() -> list[Path]:
    """The source files a built table depends on: the `fsw.design` package, `fsw/gain_table.py`, and
    the `simulator` modules they import, transitively."""
    design_dir = _package_dir(_BUILDER_PACKAGE)
    sources = set(design_dir.glob("*.py")) | {_module_file(_RUNTIME_CONTRACT)}
    simulator_dir = _package_dir(_SIMULATOR_PACKAGE)
    pending = sorted(sources)
    while pending:
        found = _package_module_files(_imported_modules(pending.pop(), _SIMULATOR_PACKAGE), _SIMULATOR_PACKAGE,
                                      simulator_dir)
        pending.extend(sorted(found - sources))
        sources |= found
    return sorted(sources)


def package_version() -> str:
    """The installed vfa-sitl version ("unknown" when run from a tree that is not installed)."""
    try:
        return importlib.metadata.version("vfa-sitl")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


@functools.cache
def code_version() -> str:
    """sha256 over the builder's source text (`builder_source_files`, by path relative to its package
    root) and the package version: any edit to the builder gives another key."""
    digest = hashlib.sha256()
    for path in builder_source_files():
        name = f"{path.parent.name}/{path.name}"
        digest.update(name.encode("utf-8") + b"\0")
        digest.update(hashlib.sha256(path.read_bytes()).digest())
    digest.update(package_version().encode("utf-8"))
    return digest.hexdigest()


def _software_versions() -> dict[str, str]:
    import numpy as np
    import scipy

    return {"python": platform.python_version(), "numpy": np.__version__, "scipy": scipy.__version__}


def cache_key(params: DesignParams, airframe: Any) -> str:
    """sha256 of the canonical JSON of every input of the built file (module docstring)."""
    inputs = {
        "key_version": CACHE_KEY_VERSION,
        "format_version": FORMAT_VERSION,
        "design_params": params.to_dict(),
        "eta_grid_deg": params.eta_grid_deg(),
        "model_params": airframe.to_dict(),
        "code_sha256": code_version(),
        "software": _software_versions(),
    }
    return hashlib.sha256(canonical_json(inputs).encode("ascii")).hexdigest()


def cache_entry_path(params: DesignParams, airframe: Any) -> Path:
    """The cache file of the table for these inputs (it may not exist yet)."""
    return gain_table_cache_dir() / f"{_ENTRY_PREFIX}{cache_key(params, airframe)}.json"


# ---------------------------------------------------------------- lookup and store

def _one_line(error: BaseException) -> str:
    return " ".join(str(error).split())


def _check_records_inputs(table: GainTable, params: DesignParams, airframe: Any, path: Path) -> None:
    """The entry's provenance records the requested parameters (raises `GainTableError`)."""
    for key, expected in (("design_params", params.to_dict()), ("model_params", airframe.to_dict())):
        if canonical_json(table.provenance.get(key)) != canonical_json(expected):
            raise GainTableError(f"{path}.provenance.{key}: not the requested parameters")


def _load_entry(path: Path, params: DesignParams, airframe: Any) -> GainTable | None:
    """The validated entry at `path`, or None (missing, or unusable: reported on stderr)."""
    if not path.is_file():
        return None
    try:
        table = load_gain_table(path)
        _check_records_inputs(table, params, airframe, path)
    except (GainTableError, ValueError, TypeError) as exc:   # ValueError: e.g. a file that is not UTF-8
        reason = _one_line(exc)
        where = "" if str(path) in reason else f"{path}: "
        print(f"vfa-sitl: unusable gain-table cache entry, rebuilding it: {where}{reason}", file=sys.stderr,
              flush=True)
        return None
    try:
        os.utime(path)   # most recently used: kept by the pruning
    except OSError:
        pass
    return table


def _store_atomically(table: GainTable, path: Path) -> None:
    """Write the table to a temporary file next to `path` (a name of its own per process and call; the
    file mode follows the umask, like any table file), then rename it onto `path`."""
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.parent / f"{_TEMPORARY_PREFIX}{os.getpid()}-{secrets.token_hex(8)}.tmp"
    try:
        write_gain_table(table, temporary)
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise


def _prune(directory: Path, keep: Path) -> None:
    """Remove all but the MAX_ENTRIES most recently used entries, and stale temporary files
    (best effort: a file another process removed or holds is skipped)."""
    try:
        entries = sorted(directory.glob(f"{_ENTRY_PREFIX}*.json"), key=lambda p: p.stat().st_mtime, reverse=True)
        now = time.time()
        stale = [p for p in directory.glob(f"{_TEMPORARY_PREFIX}*.tmp") if now - p.stat().st_mtime > STALE_TEMPORARY_S]
    except OSError:
        return
    for path in [p for p in entries[MAX_ENTRIES:] if p != keep] + stale:
        try:
            path.unlink()
        except OSError:
            pass


def cached_gain_table(params: DesignParams | None = None, airframe: Any | None = None,
                      quiet: bool = False) -> tuple[Path, GainTable]:
    """(path of the validated table file, the table) for these design and airframe parameters (defaults:
    `DesignParams()`, the default airframe): from the cache, or built, stored and loaded back.

    `quiet` silences the "building" progress line, not the report of an unusable entry. If the cache
    directory cannot be written, the table goes to a new temporary directory (reported on stderr)."""
    params = params or DesignParams()
    airframe = airframe or default_airframe()
    path = cache_entry_path(params, airframe)
    table = _load_entry(path, params, airframe)
    if table is not None:
        return path, table
    points = len(params.eta_grid_deg())
    if not quiet:
        print(f"building the gain table (not in the cache {path.parent}): {points} design points ...",
              file=sys.stderr, flush=True)
    designed = [0]

    def design_progress(line: str) -> None:   # each point designed and verified (issue 25, item 6)
        designed[0] += 1
        print(f"  design point {designed[0]} of {points}: {line}", file=sys.stderr, flush=True)

    built = build_gain_table(params, airframe, progress=None if quiet else design_progress)
    try:
        _store_atomically(built, path)
    except OSError as exc:
        path = Path(tempfile.mkdtemp(prefix="vfa-gains-")) / "gain-table.json"
        print(f"vfa-sitl: cannot write the gain-table cache ({_one_line(exc)}); using {path}", file=sys.stderr,
              flush=True)
        write_gain_table(built, path)
    else:
        _prune(path.parent, keep=path)
    return path, load_gain_table(path)
