"""Command-flood benchmark (project issue 10): the control-path cost of ``CommandServer.take_due``
with an empty command queue and under a flood of far-future commands, measured in one run.

The server is driven in-process (``CommandServer(None, ...)``, no Zenoh): each flood command goes
through ``handle_command_payload``, the function the ``vfa/fsw/cmd`` queryable calls (parse,
``validate_command``, horizon, pending bound, enqueue; docs/sitl-contracts.md section 3). The flood
arrives spread over the first control steps, as queries would between steps; the steps then run on
with the queue full; an empty server is stepped alternately in the same loop, so both see the same
machine. Figures: ``take_due`` per control step (median, p99, max, us) for the empty queue and
the flooded one, during the flood and with the queue full; ``handle_command_payload`` per command; the
accepted and rejected counts (by cause); and the worst step, all pending commands due at once.

    python -m sitl.bench.commands [--commands 20000] [--steps 20000] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from typing import Any

import numpy as np

from fsw.command_queue import DEFAULT_MAX_PENDING, DEFAULT_SCHEDULE_HORIZON_US
from fsw.command_server import CommandServer
from proto.channels import CHANNEL_AZ
from proto.exit_codes import EXIT_OK, EXIT_USAGE
from proto.generated import vfa_pb2

CONTROL_RATE_HZ = 100.0
CONTROL_PERIOD_US = int(round(1e6 / CONTROL_RATE_HZ))
#: The flood reaches the server over this many control steps (as queries between steps would).
FLOOD_STEPS = 1_000
#: Far future: the flood asks for times from here on (inside the default horizon)...
FAR_FUTURE_US = 1_000 * 1_000_000
#: ... except every BEYOND_HORIZON_EVERY-th command, which asks for a time past the horizon.
BEYOND_HORIZON_EVERY = 4
#: ... by this much past it (more than the flooded run's simulated time, so it stays past it).
BEYOND_HORIZON_US = 3_600 * 1_000_000
WARM_UP_STEPS = 2_000


class _StepClock:
    """The control loop's next-step time, as the flight software publishes it to the server."""

    def __init__(self) -> None:
        self.next_step_us = 0

    def __call__(self) -> int:
        return self.next_step_us


def flood_payloads(count: int, horizon_us: int) -> list[bytes]:
    """``count`` serialized far-future ``az`` commands; every ``BEYOND_HORIZON_EVERY``-th one past the horizon."""
    payloads = []
    for index in range(count):
        at_us = BEYOND_HORIZON_US + horizon_us + index if index % BEYOND_HORIZON_EVERY == BEYOND_HORIZON_EVERY - 1 \
            else FAR_FUTURE_US + index * 1_000
        command = vfa_pb2.Command(channel=CHANNEL_AZ, value=0.5 if index % 2 else -0.5, apply_at_sim_time_us=at_us,
                                  origin="sitl.bench.commands")
        payloads.append(command.SerializeToString())
    return payloads


def _figures_us(seconds: list[float] | np.ndarray) -> dict[str, float]:
    samples = np.asarray(seconds, dtype=float) * 1e6
    if samples.size == 0:
        return {"median": 0.0, "p99": 0.0, "max": 0.0, "samples": 0}
    return {"median": float(np.median(samples)), "p99": float(np.percentile(samples, 99)),
            "max": float(samples.max()), "samples": int(samples.size)}


def _time_take_due(server: CommandServer, clock: _StepClock, step_us: int) -> float:
    """One control step's ``take_due`` (seconds), the clock then moved to the next step."""
    clock.next_step_us = step_us
    started = time.perf_counter()
    server.take_due(step_us, step_us + CONTROL_PERIOD_US)
    elapsed = time.perf_counter() - started
    clock.next_step_us = step_us + CONTROL_PERIOD_US
    return elapsed


def run_benchmark(commands: int = 20_000, steps: int = 20_000, max_pending: int = DEFAULT_MAX_PENDING,
                  horizon_us: int = DEFAULT_SCHEDULE_HORIZON_US) -> dict[str, Any]:
    """The figures of one run: an empty and a flooded server stepped alternately in the same loop
    (so both see the same machine), first while the flood arrives, then with the queue full."""
    empty_clock, clock = _StepClock(), _StepClock()
    empty = CommandServer(None, next_step_sim_time_us=empty_clock, max_pending=max_pending,
                          schedule_horizon_us=horizon_us)
    flooded = CommandServer(None, next_step_sim_time_us=clock, max_pending=max_pending,
                            schedule_horizon_us=horizon_us)
    payloads = flood_payloads(commands, horizon_us)
    flood_steps = min(FLOOD_STEPS, commands)
    per_step = math.ceil(commands / flood_steps)
    for step in range(-WARM_UP_STEPS, 0):   # warm both paths up; negative times, nothing is pending
        _time_take_due(empty, empty_clock, step * CONTROL_PERIOD_US)
        _time_take_due(flooded, clock, step * CONTROL_PERIOD_US)
    empty_during, flooded_during, handle_times = [], [], []
    started = time.perf_counter()
    for step in range(flood_steps):   # the flood arrives between steps, as queries would
        clock.next_step_us = step * CONTROL_PERIOD_US
        for payload in payloads[step * per_step:(step + 1) * per_step]:
            handled = time.perf_counter()
            flooded.handle_command_payload(payload)
            handle_times.append(time.perf_counter() - handled)
        empty_during.append(_time_take_due(empty, empty_clock, step * CONTROL_PERIOD_US))
        flooded_during.append(_time_take_due(flooded, clock, step * CONTROL_PERIOD_US))
    empty_steady, flooded_steady = np.empty(steps), np.empty(steps)
    for index in range(steps):
        step_us = (flood_steps + index) * CONTROL_PERIOD_US
        empty_steady[index] = _time_take_due(empty, empty_clock, step_us)
        flooded_steady[index] = _time_take_due(flooded, clock, step_us)
    wall_s = time.perf_counter() - started
    counters = flooded.counters()
    burst_started = time.perf_counter()
    burst = flooded.take_due(2**64 - 1)   # the worst step: everything pending falls due at once
    burst_us = (time.perf_counter() - burst_started) * 1e6
    return {
        "commands": commands, "steps": steps, "control_rate_hz": CONTROL_RATE_HZ,
        "max_pending": max_pending, "schedule_horizon_s": horizon_us / 1e6,
        "flood": {"over_steps": flood_steps, "per_step": per_step, "beyond_horizon_every": BEYOND_HORIZON_EVERY,
                  "far_future_from_s": FAR_FUTURE_US / 1e6},
        "take_due_us": {
            "empty_queue": _figures_us(empty_steady), "queue_full": _figures_us(flooded_steady),
            "empty_queue_during_flood": _figures_us(empty_during), "during_flood": _figures_us(flooded_during),
        },
        "handle_command_us": _figures_us(handle_times),
        "accepted": counters["accepted"], "rejected": counters["rejected"],
        "rejected_queue_full": counters["rejected_queue_full"],
        "rejected_beyond_horizon": counters["rejected_beyond_horizon"],
        "rejected_by_field": counters["rejected_by_field"],
        "pending_after_flood": counters["pending"], "peak_pending": counters["peak_pending"],
        "all_due_at_once": {"commands": len(burst), "take_due_us": burst_us},
        "wall_s": wall_s,
    }


def _line(name: str, figures: dict[str, float]) -> str:
    return (f"  {name:<22} median {figures['median']:7.2f} us, p99 {figures['p99']:7.2f} us, "
            f"max {figures['max']:8.1f} us ({figures['samples']} samples)")


def main(argv: list[str] | None = None) -> int:
    """``python -m sitl.bench.commands``: print the figures (text, or ``--json``)."""
    parser = argparse.ArgumentParser(prog="python -m sitl.bench.commands", description=__doc__.split("\n\n")[0])
    parser.add_argument("--commands", type=int, default=20_000, help="commands in the flood (default 20000)")
    parser.add_argument("--steps", type=int, default=20_000,
                        help="control steps timed per case (default 20000 = 200 s at 100 Hz)")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = parser.parse_args(argv)
    for name in ("commands", "steps"):
        value = getattr(args, name)
        if not 1 <= value <= 1_000_000:
            print(f"bench_commands: --{name}: expected 1 to 1000000, got {value}", file=sys.stderr)
            return EXIT_USAGE
    result = run_benchmark(args.commands, args.steps)
    if args.json:
        print(json.dumps(result, indent=2))
        return EXIT_OK
    take_due = result["take_due_us"]
    flood = result["flood"]
    print(f"take_due per control step, empty and flooded server stepped alternately ({CONTROL_RATE_HZ:g} Hz):")
    print(_line("empty queue", take_due["empty_queue"]))
    print(_line(f"queue full ({result['pending_after_flood']})", take_due["queue_full"]))
    print(f" while the flood arrives ({flood['per_step']} commands before each of {flood['over_steps']} steps):")
    print(_line("empty queue", take_due["empty_queue_during_flood"]))
    print(_line("flooded queue", take_due["during_flood"]))
    print(_line("handle_command_payload", result["handle_command_us"]) + " per command")
    print(f"flood of {result['commands']} far-future commands: {result['accepted']} accepted, "
          f"{result['rejected']} rejected ({result['rejected_queue_full']} queue full at {result['max_pending']}, "
          f"{result['rejected_beyond_horizon']} beyond the {result['schedule_horizon_s']:g} s horizon)")
    burst = result["all_due_at_once"]
    print(f"worst step, all {burst['commands']} pending due at once: take_due {burst['take_due_us']:.1f} us")
    return EXIT_OK


__all__ = ["flood_payloads", "main", "run_benchmark"]

if __name__ == "__main__":
    raise SystemExit(main())
