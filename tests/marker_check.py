"""The time side of "markers say the truth" (project issue 24, item 6): every fast-lane test, run alone
(serially, nothing else in the run), finishes its call within a budget; a test over it belongs in
``slow``. The process side (a test that starts a process is ``sitl``) is enforced in every run by
``tests/conftest.py``.

    python -m tests.marker_check [--budget-s 3] [--json]

Runs the fast lane serially with a JUnit XML report of call times (``junit_duration_report=call``: a
session fixture's one-off build, such as the small gain table's 4-5 s here, is set-up, not charged to
the test that happens to ask first), and prints the slowest tests with their times in seconds. Exit 1
if a test's call is over the budget. This is a benchmark-like check, not a timed test of the suite: run
it on a quiet machine.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

from tests.lanes import FAST, REPO

DEFAULT_BUDGET_S = 3.0


def fast_lane_times(report: Path) -> dict[str, float]:
    """Test id -> call time (s) from a JUnit XML report of a run with ``junit_duration_report=call``."""
    times: dict[str, float] = {}
    for case in ET.parse(report).getroot().iter("testcase"):
        if case.find("skipped") is not None:
            continue
        name = f"{case.get('classname', '')}::{case.get('name', '')}"
        times[name] = float(case.get("time", "0"))
    return times


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.marker_check", description=__doc__.split("\n\n")[0])
    parser.add_argument("--budget-s", type=float, default=DEFAULT_BUDGET_S,
                        help=f"a fast test's call time budget, s (default {DEFAULT_BUDGET_S:g})")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = parser.parse_args(argv)
    if not args.budget_s > 0:
        parser.error(f"--budget-s: a positive number of seconds, got {args.budget_s!r}")
    with tempfile.TemporaryDirectory(prefix="vfa-marker-check-") as tmp:
        report = Path(tmp) / "fast.xml"
        argv_lane = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-m", FAST,
                     "-o", "junit_duration_report=call", f"--junitxml={report}"]
        print(f"running the fast lane serially: {' '.join(argv_lane)}", file=sys.stderr, flush=True)
        rc = subprocess.call(argv_lane, cwd=REPO, stdout=subprocess.DEVNULL)
        if not report.exists():
            print(f"marker_check: the fast lane wrote no report (pytest exit {rc})", file=sys.stderr)
            return 2
        times = fast_lane_times(report)
    over = {name: t for name, t in times.items() if t > args.budget_s}
    slowest = sorted(times.items(), key=lambda item: -item[1])[:10]
    result = {"budget_s": args.budget_s, "tests": len(times), "total_call_s": round(sum(times.values()), 2),
              "over_budget": {k: round(v, 2) for k, v in over.items()},
              "slowest": {k: round(v, 2) for k, v in slowest}, "fast_lane_exit": rc}
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"{len(times)} fast-lane tests, {result['total_call_s']:.1f} s of calls in all; budget "
              f"{args.budget_s:g} s per call")
        for name, t in slowest:
            print(f"  {t:6.2f} s  {name}{'   OVER BUDGET: mark it slow' if name in over else ''}")
        if not over:
            print("every fast-lane test is within its budget")
    if rc != 0:
        print(f"marker_check: the fast lane itself failed (pytest exit {rc})", file=sys.stderr)
        return 1
    return 1 if over else 0


if __name__ == "__main__":
    sys.exit(main())
