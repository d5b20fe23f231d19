"""Compile the numba kernels into the tests' JIT cache before the lanes that need them:
``python -m tests.warm_jit``.

``python -m tests.lanes`` starts this beside the fast lane (which compiles nothing), so that on a cold
numba cache the kernels are compiled once, while the fast lane runs, instead of once in each xdist
worker of the rest lane at the same time (about a minute of both cores). It compiles what the tests
fly: the in-process compiled loop (``sitl.run.jit.prepare_kernels``, rd2 and baseline) and the processes'
plant and controller kernels in every mode (``sitl.run.warm_kernels``), on a one-point gain table (10 deg;
the kernels' types do not depend on the table's size). The cache is content-addressed by the kernels'
source (``proto.cache_dirs``), so a warm cache makes this a load (2.0 s here; 59.7 s to compile on an
empty cache, 2026-12-21).
"""

from __future__ import annotations

import dataclasses
import sys
import tempfile
import time
from pathlib import Path

from tests.lanes import REPO

SCENARIO = REPO / "scenarios" / "seed-fig1-calibrated.toml"


def main() -> int:
    from fsw.design.gain_table import build_gain_table
    from fsw.design.parameters import DesignParams
    from fsw.gain_table import load_gain_table, write_gain_table
    from proto.scenario import load_scenario
    from sitl.run.inprocess import run_inprocess
    from sitl.run.warm_kernels import warm

    started = time.monotonic()
    params = dataclasses.replace(DesignParams(), eta_min_deg=10.0, eta_max_deg=10.0)
    with tempfile.TemporaryDirectory(prefix="vfa-warm-jit-") as tmp:
        table = Path(tmp) / "gain-table-10.json"
        write_gain_table(build_gain_table(params), table)
        points = list(load_gain_table(table).points)
        scenario = load_scenario(SCENARIO)
        short = dataclasses.replace(scenario, duration_s=0.05, commands=(), faults=())
        for controller in ("rd2", "baseline"):
            summary = run_inprocess(short, points, controller=controller, engine="compiled").summary
            if summary["engine"] != "compiled":
                print(f"tests.warm_jit: {controller} did not fly compiled: {summary.get('engine_fallback')}",
                      file=sys.stderr)
                return 1
        warm(table, SCENARIO)
    print(f"tests.warm_jit: kernels ready in {time.monotonic() - started:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
