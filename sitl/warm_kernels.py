"""Compile the numba kernels of the plant and the controller once: ``python -m sitl.warm_kernels GAINS``.

The container image runs this at build time (Dockerfile, project issue 14), so that the simulator
and the flight software load their machine code from ``$VFA_CACHE_DIR`` (``proto.cache_dirs``)
instead of compiling it at every container start. Both constructors already load or compile their
kernels on scratch copies (``simulator.plant.Plant``, ``fsw.control.flight_controller``); this only
builds them, in every controller mode, from the scenario's plant and the given gain table.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

DEFAULT_SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "seed-fig1.toml"


def warm(gains: Path, scenario: Path = DEFAULT_SCENARIO) -> dict[str, float]:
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
    for mode in ("baseline", "rd1", "rd2"):
        start = time.perf_counter()
        FlightController(points, ControllerConfig(rate_hz=100.0, mode=mode, engine="compiled"))
        seconds[f"controller {mode}"] = time.perf_counter() - start
    print(f"sitl.warm_kernels: kernels in {jit_cache_dir()}: "
          + ", ".join(f"{name} {value:.1f} s" for name, value in seconds.items()), file=sys.stderr)
    return seconds


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) not in (1, 2):
        print("usage: python -m sitl.warm_kernels GAIN_TABLE.json [SCENARIO.toml]", file=sys.stderr)
        return 2
    warm(Path(args[0]), Path(args[1]) if len(args) == 2 else DEFAULT_SCENARIO)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
