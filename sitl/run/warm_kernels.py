"""Compile the numba kernels of the plant and the controller once:
``python -m sitl.run.warm_kernels GAINS SCENARIO [--require-cached]``.

The container image runs this at build time (Dockerfile, project issue 14), so that the simulator
and the flight software load their machine code from ``$VFA_CACHE_DIR`` (``proto.cache_dirs``)
instead of compiling it at every container start. Both constructors already load or compile their
kernels on scratch copies (``simulator.plant.Plant``, ``fsw.control.flight_controller``); this only
builds them, in every controller mode, from the scenario's plant and the given gain table, and
reports numba's cache hits and misses. ``--require-cached`` exits 1 on a miss: the compose test runs it
in a container, so an image whose processes would compile at start-up fails.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from proto.channels import CONTROLLER_MODES
from proto.exit_codes import EXIT_FAILED, EXIT_OK, EXIT_USAGE

EXIT_CACHE_MISS = EXIT_FAILED  # --require-cached: a kernel was compiled, not loaded (the check failed)
#: The kernels of the two processes (vfa-sim's plant, vfa-fsw's controller), which this builds and
#: counts. Not ``proto.cache_dirs.KERNEL_MODULES``: that one (file paths) keys the cache and also holds
#: ``sitl/run/compiled_loop.py``, the in-process closed loop, which no process loads and this does not build.
PROCESS_KERNEL_MODULES = ("simulator.kernels", "fsw.control.kernels")


def cache_counts() -> tuple[int, int]:
    """(hits, misses) of numba's on-disk cache over the kernels of the plant and the controller."""
    import importlib

    from numba.core.registry import CPUDispatcher

    hits = misses = 0
    for name in PROCESS_KERNEL_MODULES:
        for value in vars(importlib.import_module(name)).values():
            if isinstance(value, CPUDispatcher):
                hits += sum(value.stats.cache_hits.values())
                misses += sum(value.stats.cache_misses.values())
    return hits, misses


def warm(gains: Path, scenario: Path) -> dict[str, float]:
    """Build the compiled plant and a compiled controller per mode; the seconds each took."""
    from fsw.control.flight_controller import ControllerConfig, FlightController
    from fsw.gain_table import load_gain_table
    from proto.cache_dirs import jit_cache_dir
    from proto.scenario import load_scenario
    from simulator.scenario_plant import build_plant

    seconds: dict[str, float] = {}
    start = time.perf_counter()
    build_plant(load_scenario(scenario), engine="compiled")
    seconds["plant"] = time.perf_counter() - start
    points = list(load_gain_table(gains).points)
    for mode in CONTROLLER_MODES:
        start = time.perf_counter()
        FlightController(points, ControllerConfig(rate_hz=100.0, mode=mode, engine="compiled"))
        seconds[f"controller {mode}"] = time.perf_counter() - start
    hits, misses = cache_counts()
    print(f"sitl.run.warm_kernels: kernels in {jit_cache_dir()}: "
          + ", ".join(f"{name} {value:.1f} s" for name, value in seconds.items())
          + f"; cache hits {hits}, misses {misses}", file=sys.stderr)
    return {**seconds, "cache_hits": hits, "cache_misses": misses}


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    require_cached = "--require-cached" in args
    paths = [arg for arg in args if arg != "--require-cached"]
    if len(paths) != 2:
        print("usage: python -m sitl.run.warm_kernels GAIN_TABLE.json SCENARIO.toml [--require-cached]",
              file=sys.stderr)
        return EXIT_USAGE
    result = warm(Path(paths[0]), Path(paths[1]))
    if require_cached and result["cache_misses"]:
        print(f"sitl.run.warm_kernels: {result['cache_misses']:g} kernels compiled, not loaded from the cache",
              file=sys.stderr)
        return EXIT_CACHE_MISS
    return EXIT_OK


if __name__ == "__main__":
    raise SystemExit(main())
