"""The test lanes (project issue 24): what `.ci/run` and the README's test command run, in order, each
stopping the sequence when it fails.

    python -m tests.lanes                 # ruff, fast, rest, regression, compose
    python -m tests.lanes --lane fast     # one lane (repeat --lane for several, in the order given)
    python -m tests.lanes --workers 1     # serially (default: pytest-xdist, one worker per CPU, +1 for rest)
    python -m tests.lanes --list          # the lanes and their commands

Lanes:

- ``ruff``: ``ruff check .``;
- ``fast``: every test that is neither ``slow`` nor ``sitl`` (unit tests, fuzzers, design checks; under a
  minute here), in parallel;
- ``rest``: the ``slow`` and ``sitl`` tests (behaviour runs, real processes over real sockets, Dask
  clusters), in parallel: every test has its own ports, namespace and files, which running them side by
  side proves;
- ``regression``: the shipped regression suite (``tests/test_regression_shipped_suite.py``, project issue 27:
  ``vfa-sitl regress scenarios/regression/suite.toml`` against its committed baseline, 11 lockstep runs on 2 Dask
  workers of its own), alone, after the rest: beside the rest's timing-sensitive SITL tests it was their load;
- ``compose``: ``docker compose up`` for real (``tests/test_compose_up.py``), serially; it skips, saying
  why, where Docker cannot run (not root and no engine).

When the rest lane is to run, the numba kernels are compiled beside the first lanes
(``python -m tests.warm_jit``; a load when the cache is warm). Each pytest lane prints its 25 slowest
tests (``--durations=25``); the end prints each lane's wall time in seconds. Exit status: 0 when every
lane passed, else the failing lane's.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FAST = "not slow and not sitl and not compose"
REST = "(slow or sitl) and not compose and not regression"
REGRESSION = "regression and not compose"


@dataclass(frozen=True)
class Lane:
    name: str
    what: str
    pytest_markers: str | None      # None: not a pytest lane
    parallel: bool = True
    #: Workers beyond one per CPU: the rest lane's SITL tests spend much of their time waiting on the wall
    #: clock (paced runs, timeouts), so one more worker than cores keeps both busy. Measured here on the
    #: rest lane, 2 cores, 2026-12-21: 2 workers 268 s, 3 workers 226 s, 4 workers 243 s (worksteal).
    extra_workers: int = 0


LANES = (
    Lane("ruff", "ruff check .", None),
    Lane("fast", "unit tests: neither slow nor sitl", FAST),
    Lane("rest", "slow and sitl tests: behaviour runs and real processes", REST, extra_workers=1),
    Lane("regression", "the shipped regression suite against its baseline (vfa-sitl regress, alone: it runs its "
         "own workers)", REGRESSION, parallel=False),
    Lane("compose", "docker compose up for real (skips where Docker cannot run)", "compose", parallel=False),
)
BY_NAME = {lane.name: lane for lane in LANES}


def command(lane: Lane, workers: str) -> list[str]:
    """The command line of one lane."""
    if lane.pytest_markers is None:
        return [sys.executable, "-m", "ruff", "check", "."]
    argv = [sys.executable, "-m", "pytest", "-q", "-m", lane.pytest_markers, "--durations=25"]
    if lane.name == "compose":
        argv.append("-rP")   # its passed test's output too: which comparison with the host flight it made
    count = (os.cpu_count() or 1) + lane.extra_workers if workers == "auto" else int(workers)
    if lane.parallel and count > 1:
        # --dist worksteal: an idle worker takes tests queued on a busy one (the long behaviour runs would
        # otherwise leave it waiting); the rest lane with 3 workers took 226 s so, 269 s with --dist loadfile.
        argv += ["-n", str(count), "--dist", "worksteal"]
    return argv


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.lanes", description=__doc__.split("\n\n")[0])
    parser.add_argument("--lane", action="append", choices=[lane.name for lane in LANES],
                        help="run only this lane (repeatable; default: all, in order)")
    parser.add_argument("--workers", default="auto",
                        help="pytest-xdist workers for the parallel lanes: a count, or 'auto' (one per CPU, "
                             "and one more for the rest lane); 1 runs serially (default: auto)")
    parser.add_argument("--list", action="store_true", help="print the lanes and their commands, run nothing")
    args = parser.parse_args(argv)
    if args.workers != "auto" and not (args.workers.isdigit() and int(args.workers) >= 1):
        parser.error(f"--workers: a count of at least 1 or 'auto', got {args.workers!r}")
    lanes = [BY_NAME[name] for name in args.lane] if args.lane else list(LANES)
    if args.list:
        for lane in lanes:
            print(f"{lane.name:8s} {lane.what}\n         {' '.join(command(lane, args.workers))}")
        return 0
    times: list[tuple[str, float, int]] = []
    status = 0
    warming = None
    if "rest" in {lane.name for lane in lanes}:
        # The kernels compile beside the fast lane, once, instead of in every rest-lane worker at once.
        print("== compiling the numba kernels beside the first lanes (python -m tests.warm_jit)", flush=True)
        warming = subprocess.Popen([sys.executable, "-m", "tests.warm_jit"], cwd=REPO, env=os.environ.copy())
    run_started = time.monotonic()
    for lane in lanes:
        start = time.monotonic()   # a lane's time includes waiting for the kernels it needs
        if lane.name == "rest" and warming is not None:
            if warming.wait() != 0:
                print(f"== tests.warm_jit failed (exit {warming.returncode}): the rest lane compiles the kernels "
                      "itself and reports what fails", flush=True)
            warming = None
        argv_lane = command(lane, args.workers)
        print(f"== lane {lane.name}: {lane.what}\n   {' '.join(argv_lane)}", flush=True)
        rc = subprocess.call(argv_lane, cwd=REPO, env=os.environ.copy())
        elapsed = time.monotonic() - start
        times.append((lane.name, elapsed, rc))
        print(f"== lane {lane.name}: {'passed' if rc == 0 else f'FAILED (exit {rc})'} in {elapsed:.1f} s", flush=True)
        if rc != 0:
            status = rc
            break
    if warming is not None:   # a lane failed before the rest lane
        warming.terminate()
        warming.wait()
    print("== lanes: " + ", ".join(f"{name} {elapsed:.1f} s{'' if rc == 0 else ' FAILED'}"
                                   for name, elapsed, rc in times)
          + f"; {time.monotonic() - run_started:.1f} s in all", flush=True)
    if status:
        skipped = [lane.name for lane in lanes[len(times):]]
        if skipped:
            print(f"== not run after the failure: {', '.join(skipped)}", flush=True)
    return status


if __name__ == "__main__":
    sys.exit(main())
