"""Getting the compiled parts ready before processes start (project issue 11).

- ``prepare_kernels(points)``: load the compiled kernels from the on-disk cache, or compile them
  once (``proto.cache_dirs``), in this process, before the SITL processes start: two processes that
  each compiled at start-up would do it twice at once, and a cold compile takes longer than their
  connect timeout on a slow machine. Returns the time it took and whether the cache held them.
- ``precompile_dialect()``: byte-compile the generated MAVLink dialect (1.8 MB of Python) once.
  Without its ``.pyc`` (``PYTHONDONTWRITEBYTECODE``, or a fresh checkout) every process that imports
  it compiles the source again, at a cost in peak memory and start-up time (docs/performance.md).
"""

from __future__ import annotations

import importlib.util
import py_compile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from proto.cache_dirs import jit_cache_dir

DIALECT = Path(__file__).resolve().parents[2] / "proto" / "generated" / "vfa_mavlink.py"
_prepared: dict[str, Any] = {}


def precompile_dialect() -> bool:
    """Write the dialect's ``.pyc`` if it is missing or older than the source; False if it cannot be
    written (a read-only install: the processes then compile it themselves, as before)."""
    cached = Path(importlib.util.cache_from_source(str(DIALECT)))
    if cached.exists() and cached.stat().st_mtime >= DIALECT.stat().st_mtime:
        return True
    try:
        py_compile.compile(str(DIALECT), cfile=str(cached), doraise=True)
    except (OSError, py_compile.PyCompileError):
        return False
    return True


def kernels_cached() -> bool:
    """Whether the on-disk cache holds compiled kernels (then :func:`prepare_kernels` only loads them)."""
    directory = jit_cache_dir()
    return directory.is_dir() and any(directory.rglob("*.nbi"))


def prepared_kernels() -> dict[str, Any] | None:
    """What :func:`prepare_kernels` returned in this process (None: it did not run, or found nothing to do)."""
    return _prepared.get("kernels")


def kernels_prepared() -> bool:
    """Whether :func:`prepare_kernels` already ran in this process."""
    return "kernels" in _prepared


def prepare_kernels(scenario, points, controller: str = "rd2") -> dict[str, Any]:
    """Load or compile every kernel, once per process (a two-period compiled in-process run of
    ``scenario``): {"jit_s", "jit_cache": "hit" | "miss", "jit_cache_dir", "engine", "engine_fallback"}."""
    if "kernels" in _prepared:
        return _prepared["kernels"]
    from sitl.run.inprocess import run_inprocess

    directory = jit_cache_dir()
    cached = kernels_cached()
    started = time.perf_counter()
    result = run_inprocess(replace(scenario, duration_s=2.0 / scenario.control_rate_hz, commands=(), faults=()),
                           points, controller=controller, engine="compiled")
    _prepared["kernels"] = {"jit_s": time.perf_counter() - started, "jit_cache": "hit" if cached else "miss",
                            "jit_cache_dir": str(directory), "engine": result.summary["engine"],
                            "engine_fallback": result.summary["engine_fallback"]}
    return _prepared["kernels"]
