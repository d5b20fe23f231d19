"""Real-time benchmark of the SITL processes (project issue 11, items 3-5; docs/sitl-processes.md, "Real time").

Runs ``vfa-sim serve --realtime`` and ``vfa-fsw run --realtime`` as separate OS processes (the
seed scenario cut to ``--duration``, default 60 s, at ``--rate``, default 100 Hz) while a CPU-bound
process competes for the cores, and reports the flight software's wake-up jitter, missed
deadlines, overruns, the scheduler policy it obtained (and any fallback), its CPU use and the
peak RSS of both processes. In the same invocation, under the same competitor, two bare loops at
the same rate are measured for ``min(duration, 10 s)`` each, as references: ``sleep`` (plain
``time.sleep`` to each deadline) and ``fifo_spin`` (SCHED_FIFO, sleep to ``--spin-us`` before the
deadline, then spin). On a shared machine the absolute numbers move from run to run; the ratios
to the bare loops of the same run are what is comparable::

    python -m sitl.bench.realtime [--duration 60] [--rate 100] [--json] [--no-compete] [--gains FILE]

Targets (issue 11; a benchmark, not a test): p99 wake-up jitter <= 250 us, 0 missed deadlines,
max <= 2 ms, each process's peak RSS <= 200 MB.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from proto.exit_codes import EXIT_FAILED, EXIT_OK
from proto.realtime import DEFAULT_RT_PRIORITY, DEFAULT_SPIN_US, sleep_until
from sitl.bench.processes import SEED_SCENARIO, ProcessPair, gain_table_file, run_pair, short_scenario

TARGET_P99_US = 250.0
TARGET_MAX_US = 2000.0
TARGET_MISSED_DEADLINES = 0
TARGET_RSS_MB = 200.0
BASELINE_SECONDS_MAX = 10.0
STARTUP_ALLOWANCE_S = 120.0   # the pair's start-up and shutdown, on top of the run's duration


def percentiles_us(values: list[float]) -> dict[str, float]:
    """p50 / p99 / max by nearest rank (0 for no values)."""
    if not values:
        return {"p50": 0.0, "p99": 0.0, "max": 0.0}
    ordered = sorted(values)

    def rank(fraction: float) -> float:
        return float(ordered[min(len(ordered) - 1, max(0, math.ceil(fraction * len(ordered)) - 1))])

    return {"p50": rank(0.50), "p99": rank(0.99), "max": float(ordered[-1])}


def baseline_loop(kind: str, seconds: float, rate_hz: float, spin_us: float = DEFAULT_SPIN_US,
                  priority: int = DEFAULT_RT_PRIORITY) -> dict[str, Any]:
    """A bare loop at ``rate_hz`` for ``seconds``, in this process: ``sleep`` sleeps to each deadline,
    ``fifo_spin`` first asks for SCHED_FIFO ``priority`` (reported if refused) and sleeps to
    ``spin_us`` before each deadline, then spins. Wake-up lateness percentiles (us), deadlines missed
    (woke more than a period late), the policy obtained."""
    if kind not in ("sleep", "fifo_spin"):
        raise ValueError(f"kind: expected 'sleep' or 'fifo_spin', got {kind!r}")
    fallback = None
    spin_s = 0.0
    if kind == "fifo_spin":
        spin_s = spin_us / 1e6
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except OSError as error:
            fallback = f"SCHED_FIFO priority {priority} refused ({type(error).__name__}: {error})"
    policy = {os.SCHED_FIFO: "SCHED_FIFO", os.SCHED_OTHER: "SCHED_OTHER"}.get(os.sched_getscheduler(0), "other")
    period_s = 1.0 / rate_hz
    ticks = max(1, int(seconds * rate_hz))
    start_s = time.monotonic() + period_s
    lateness_us, missed = [], 0
    cpu_started = time.process_time()
    for tick in range(ticks):
        late_s = sleep_until(start_s + tick * period_s, spin_s)
        lateness_us.append(late_s * 1e6)
        missed += int(late_s > period_s)
    cpu_s = time.process_time() - cpu_started
    return {"kind": kind, "ticks": ticks, "jitter_us": percentiles_us(lateness_us), "missed_deadlines": missed,
            "scheduler": policy, "fallback": fallback, "spin_us": spin_s * 1e6,
            "cpu_percent": 100.0 * cpu_s / (ticks * period_s)}


def _run_baseline(kind: str, seconds: float, rate_hz: float) -> dict[str, Any]:
    """``baseline_loop`` in a fresh Python process (its SCHED_FIFO must not leak into the benchmark)."""
    code = ("import json, sys; from sitl.bench.realtime import baseline_loop; "
            f"print(json.dumps(baseline_loop({kind!r}, {seconds!r}, {rate_hz!r})))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=seconds + 60.0,
                          cwd=Path(__file__).resolve().parents[2])
    if done.returncode != 0:
        raise RuntimeError(f"baseline {kind}: exit {done.returncode}\n{done.stderr}")
    return json.loads(done.stdout)


def start_competitor(seconds: float) -> subprocess.Popen:
    """A CPU-bound Python process (a busy loop, normal priority) that ends by itself after ``seconds``."""
    code = f"import time\nend = time.monotonic() + {seconds!r}\nwhile time.monotonic() < end:\n    pass\n"
    return subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)


def _ratio(numerator: float, denominator: float) -> float | None:
    return numerator / denominator if denominator > 0 else None


def benchmark(duration_s: float = 60.0, rate_hz: float = 100.0, compete: bool = True, gains: str | None = None,
              workdir: Path | None = None, baseline_seconds: float | None = None,
              scenario: Path = SEED_SCENARIO) -> dict[str, Any]:
    """Run the benchmark (module docstring); the measured numbers."""
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"--duration: expected > 0 s, got {duration_s!r}")
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"--rate: expected > 0 Hz, got {rate_hz!r}")
    baseline_s = min(duration_s, BASELINE_SECONDS_MAX) if baseline_seconds is None else baseline_seconds
    with tempfile.TemporaryDirectory(prefix="vfa-bench-rt-") as temporary:
        root = Path(workdir or temporary)
        root.mkdir(parents=True, exist_ok=True)
        table = gain_table_file(gains, root)
        short = short_scenario(Path(scenario), duration_s, root, rate_hz)
        budget_s = 2 * baseline_s + duration_s + STARTUP_ALLOWANCE_S + 60.0
        competitor = start_competitor(budget_s) if compete else None
        try:
            baselines = {kind: _run_baseline(kind, baseline_s, rate_hz) for kind in ("sleep", "fifo_spin")}
            pair = ProcessPair(short, table, root / "realtime", lockstep=False,
                               fsw_args=["--rate", f"{rate_hz:g}"])
            sim, fsw = run_pair(pair, duration_s + STARTUP_ALLOWANCE_S)
        finally:
            if competitor is not None:
                competitor.kill()
                competitor.wait(timeout=10)
    realtime = fsw.get("realtime") or {}
    jitter = fsw.get("jitter_us") or {"p50": 0.0, "p99": 0.0, "max": 0.0}
    peak_rss = {"fsw": fsw.get("peak_rss_mb"), "sim": sim.get("peak_rss_mb")}
    result: dict[str, Any] = {
        "duration_s": duration_s, "rate_hz": rate_hz, "competitor": compete, "cpus": os.cpu_count(),
        "jitter_us": jitter,
        "missed_deadlines": fsw.get("missed_deadlines"),
        "overruns": fsw.get("overruns"),
        "skipped_ticks": fsw.get("skipped_ticks"),
        "scheduler": realtime.get("scheduler_policy"),
        "scheduler_priority": realtime.get("scheduler_priority"),
        "memory_locked": realtime.get("memory_locked"),
        "cpu_affinity": realtime.get("cpu_affinity"),
        "gc": fsw.get("gc"),
        "fallback_reasons": realtime.get("fallback_reasons"),
        "sim_scheduler": (sim.get("realtime") or {}).get("scheduler_policy"),
        "sim_fallback_reasons": (sim.get("realtime") or {}).get("fallback_reasons"),
        "cpu_percent": fsw.get("cpu_percent"),
        "peak_rss_mb": peak_rss,
        "steps": fsw.get("steps"), "steps_without_sample": fsw.get("steps_without_sample"),
        "samples_superseded": fsw.get("samples_superseded"), "sim_late_periods": sim.get("late_periods"),
        "telemetry_dropped": fsw.get("telemetry_failed"),
        "control_step_us": fsw.get("step_time_us"),
        "baselines": baselines,
        "ratios": {
            "p99_vs_fifo_spin": _ratio(jitter["p99"], baselines["fifo_spin"]["jitter_us"]["p99"]),
            "p99_vs_sleep": _ratio(jitter["p99"], baselines["sleep"]["jitter_us"]["p99"]),
            "max_vs_fifo_spin": _ratio(jitter["max"], baselines["fifo_spin"]["jitter_us"]["max"]),
            "max_vs_sleep": _ratio(jitter["max"], baselines["sleep"]["jitter_us"]["max"]),
        },
    }
    rss_values = [value for value in peak_rss.values() if value is not None]
    result["targets"] = {
        "p99_us": {"target": TARGET_P99_US, "met": jitter["p99"] <= TARGET_P99_US},
        "max_us": {"target": TARGET_MAX_US, "met": jitter["max"] <= TARGET_MAX_US},
        "missed_deadlines": {"target": TARGET_MISSED_DEADLINES,
                             "met": fsw.get("missed_deadlines") == TARGET_MISSED_DEADLINES},
        "peak_rss_mb": {"target": TARGET_RSS_MB,
                        "met": len(rss_values) == 2 and max(rss_values) <= TARGET_RSS_MB},
    }
    return result


def _optional(value: Any, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def format_table(result: dict[str, Any]) -> str:
    """The human table of ``benchmark``'s result."""
    rows = [("SITL vfa-fsw (real time)", result["jitter_us"], result["missed_deadlines"], result["scheduler"],
             result["cpu_percent"])]
    for kind, label in (("fifo_spin", "bare SCHED_FIFO + spin loop"), ("sleep", "bare time.sleep loop")):
        baseline = result["baselines"][kind]
        rows.append((label, baseline["jitter_us"], baseline["missed_deadlines"], baseline["scheduler"],
                     baseline["cpu_percent"]))
    lines = [f"real time at {result['rate_hz']:g} Hz, {result['duration_s']:g} s, "
             f"{'with' if result['competitor'] else 'without'} a CPU-bound competitor, {result['cpus']} CPUs",
             f"{'wake-up jitter':<30} {'p50 us':>9} {'p99 us':>9} {'max us':>9} {'missed':>7} {'CPU %':>6}  scheduler",
             "-" * 92]
    for label, jitter, missed, scheduler, cpu in rows:
        lines.append(f"{label:<30} {jitter['p50']:>9.1f} {jitter['p99']:>9.1f} {jitter['max']:>9.1f} "
                     f"{_optional(missed, 'd'):>7} {_optional(cpu, '.1f'):>6}  {scheduler}")
    ratios = result["ratios"]
    lines.append(f"ratios: p99 / bare FIFO+spin {_optional(ratios['p99_vs_fifo_spin'], '.2f')}, "
                 f"p99 / bare sleep {_optional(ratios['p99_vs_sleep'], '.3f')}, "
                 f"max / bare FIFO+spin {_optional(ratios['max_vs_fifo_spin'], '.2f')}, "
                 f"max / bare sleep {_optional(ratios['max_vs_sleep'], '.3f')}")
    rss = result["peak_rss_mb"]
    lines.append(f"overruns {result['overruns']}, skipped ticks {result['skipped_ticks']}, periods without a new "
                 f"sample {result['steps_without_sample']}, telemetry dropped {result['telemetry_dropped']}; "
                 f"peak RSS vfa-fsw {_optional(rss['fsw'], '.1f')} MB, vfa-sim {_optional(rss['sim'], '.1f')} MB")
    lines.append(f"vfa-fsw: {result['scheduler']} priority {result['scheduler_priority']}, memory "
                 f"{'locked' if result['memory_locked'] else 'not locked'}, CPUs {result['cpu_affinity']}; "
                 f"vfa-sim: {result['sim_scheduler']}")
    for who, reasons in (("vfa-fsw", result["fallback_reasons"]), ("vfa-sim", result["sim_fallback_reasons"])):
        for reason in reasons or ():
            lines.append(f"{who} fell back: {reason}")
    lines.append("targets: " + ", ".join(f"{name} <= {spec['target']:g}: {'met' if spec['met'] else 'NOT met'}"
                                          for name, spec in result["targets"].items()))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """``python -m sitl.bench.realtime`` (``vfa-sitl bench --realtime``): print the benchmark (table, or ``--json``)."""
    parser = argparse.ArgumentParser(prog="python -m sitl.bench.realtime", description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=60.0, metavar="S",
                        help="length of the SITL real-time run (s, default 60)")
    parser.add_argument("--rate", type=float, default=100.0, metavar="HZ", help="control rate (Hz, default 100)")
    parser.add_argument("--json", action="store_true", help="print the numbers as JSON")
    parser.add_argument("--no-compete", dest="compete", action="store_false",
                        help="no CPU-bound competing process (default: one runs throughout)")
    parser.add_argument("--gains", default=None, metavar="FILE", help="gain table (default: the cached default table)")
    parser.add_argument("--baseline-seconds", type=float, default=None, metavar="S",
                        help=f"length of each bare loop (default min(duration, {BASELINE_SECONDS_MAX:g}))")
    parser.add_argument("--workdir", default=None, metavar="DIR", help="keep the processes' files here")
    args = parser.parse_args(argv)
    try:
        result = benchmark(args.duration, args.rate, args.compete, args.gains,
                           Path(args.workdir) if args.workdir else None, args.baseline_seconds)
    except (RuntimeError, ValueError, subprocess.TimeoutExpired) as error:
        print(f"bench_realtime: {error}", file=sys.stderr)
        return EXIT_FAILED
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(format_table(result))
    return EXIT_OK


__all__ = ["baseline_loop", "benchmark", "format_table", "main", "start_competitor"]

if __name__ == "__main__":
    raise SystemExit(main())
