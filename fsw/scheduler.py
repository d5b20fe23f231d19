"""Fixed-step scheduler of the flight software: rate groups, wake-up jitter, execution time, overruns
(spec sitl.md, "Processes": "fixed-step scheduler with rate groups"; docs/sitl-processes.md).

One base tick per control period. A rate group runs every ``divisor`` base ticks (control: 1,
telemetry: rate / 20 Hz, health: rate / 1 Hz), in that order within the tick, like the rate
groups of an ArduPilot scheduler or PX4 work queue. In real time the ticks come from the wall
clock (absolute deadlines t0 + k T, so errors do not accumulate); in lockstep from the samples.

Per group the scheduler measures, for ``vfa.RateGroupTiming``:

- wake-up jitter: |actual start - scheduled start| of the group in the tick (real time only);
- execution time of the group;
- overruns: cycles whose execution exceeded the group's period, plus base ticks skipped because
  the loop was still busy at their deadline (counted on the control group).

Windows (reset by ``take_window``) give the percentiles published at 1 Hz; whole-run samples are
kept for the end-of-run summary (at most ``RUN_SAMPLES_MAX`` per series, then every other one).
"""

from __future__ import annotations

import math
import time
from array import array
from collections.abc import Sequence
from dataclasses import dataclass, field

from proto.realtime import sleep_until

RUN_SAMPLES_MAX = 1_000_000


def percentile(values: Sequence[float], fraction: float) -> float:
    """The ``fraction`` quantile (0..1) by nearest rank, 0 for no values."""
    if not values:
        return 0.0
    ordered = sorted(values)
    rank = min(len(ordered) - 1, max(0, math.ceil(fraction * len(ordered)) - 1))
    return float(ordered[rank])


class RunSamples:
    """A whole-run series, decimated by 2 whenever it reaches ``RUN_SAMPLES_MAX``."""

    def __init__(self) -> None:
        """An empty series."""
        self.values = array("d")
        self._stride = 1
        self._count = 0

    def add(self, value: float) -> None:
        """Add one sample (kept if it falls on the current stride)."""
        if self._count % self._stride == 0:
            self.values.append(value)
            if len(self.values) >= RUN_SAMPLES_MAX:
                self.values = self.values[::2]
                self._stride *= 2
        self._count += 1


@dataclass
class RateGroup:
    """A group of work that runs every ``divisor`` base ticks."""

    name: str
    divisor: int
    period_s: float                      # simulation seconds between two runs
    cycles: int = 0
    overruns: int = 0
    _window_jitter_us: list[float] = field(default_factory=list)
    _window_exec_us: list[float] = field(default_factory=list)
    _run_jitter_us: RunSamples = field(default_factory=RunSamples)
    _run_exec_us: RunSamples = field(default_factory=RunSamples)

    @property
    def rate_hz(self) -> float:
        """Runs per simulation second."""
        return 1.0 / self.period_s

    def due(self, tick: int) -> bool:
        """Whether the group runs in base tick ``tick``."""
        return tick % self.divisor == 0

    def record(self, exec_s: float, jitter_s: float | None, wall_period_s: float) -> None:
        """One cycle took ``exec_s``; it started ``jitter_s`` after its deadline (None: no deadline)."""
        self.cycles += 1
        exec_us = exec_s * 1e6
        self._window_exec_us.append(exec_us)
        self._run_exec_us.add(exec_us)
        if jitter_s is not None:
            jitter_us = abs(jitter_s) * 1e6
            self._window_jitter_us.append(jitter_us)
            self._run_jitter_us.add(jitter_us)
        if exec_s > wall_period_s:
            self.overruns += 1

    def take_window(self) -> dict[str, float | int | str]:
        """The ``vfa.RateGroupTiming`` fields over the window since the last call; starts a new window."""
        jitter, execution = self._window_jitter_us, self._window_exec_us
        window = {
            "name": self.name, "rate_hz": self.rate_hz, "cycles": self.cycles, "overruns": self.overruns,
            "jitter_p50_us": percentile(jitter, 0.50), "jitter_p95_us": percentile(jitter, 0.95),
            "jitter_p99_us": percentile(jitter, 0.99), "jitter_max_us": max(jitter, default=0.0),
            "exec_p50_us": percentile(execution, 0.50), "exec_p99_us": percentile(execution, 0.99),
            "exec_max_us": max(execution, default=0.0),
        }
        self._window_jitter_us, self._window_exec_us = [], []
        return window

    def run_summary(self) -> dict[str, object]:
        """Whole-run cycles, overruns and percentiles (the end-of-run summary)."""
        jitter, execution = self._run_jitter_us.values, self._run_exec_us.values
        return {
            "rate_hz": self.rate_hz, "cycles": self.cycles, "overruns": self.overruns,
            "jitter_us": {"p50": percentile(jitter, 0.50), "p99": percentile(jitter, 0.99),
                          "max": max(jitter, default=0.0)} if jitter else None,
            "exec_us": {"p50": percentile(execution, 0.50), "p99": percentile(execution, 0.99),
                        "max": max(execution, default=0.0)},
        }


class RateGroupSchedule:
    """The control, telemetry and health rate groups of one control rate."""

    def __init__(self, control_rate_hz: float, telemetry_rate_hz: float = 20.0, health_rate_hz: float = 1.0) -> None:
        if not (math.isfinite(control_rate_hz) and control_rate_hz > 0):
            raise ValueError(f"rate: expected a control rate > 0 Hz, got {control_rate_hz!r}")
        period_s = 1.0 / control_rate_hz
        telemetry_divisor = max(1, round(control_rate_hz / telemetry_rate_hz))
        health_divisor = max(1, round(control_rate_hz / health_rate_hz))
        self.control = RateGroup("control", 1, period_s)
        self.telemetry = RateGroup("telemetry", telemetry_divisor, telemetry_divisor * period_s)
        self.health = RateGroup("health", health_divisor, health_divisor * period_s)
        self.groups = (self.control, self.telemetry, self.health)
        self.skipped_ticks = 0
        self.missed_deadlines = 0   # real time: ticks whose deadline passed before the loop could start them


class WallClockTicker:
    """Base ticks on the wall clock: ``wait`` sleeps to tick k's deadline t0 + k T and says how late it woke.

    With ``spin_s`` > 0 it sleeps to ``spin_s`` before the deadline and spins from there
    (``proto.realtime.sleep_until``): the sleep's own wake-up latency is then absorbed by the spin.

    A loop still busy at later deadlines skips them (counted in ``skipped``), it does not run them
    in a burst: the control law assumes a fixed period, and a late sample is no better for it.
    A deadline is missed (``missed``) when a tick is skipped, or when the tick's work ended after
    the next tick's deadline (``advance`` sees it).
    """

    def __init__(self, start_s: float, period_s: float, spin_s: float = 0.0) -> None:
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period: expected > 0 s, got {period_s!r}")
        if not (math.isfinite(spin_s) and 0 <= spin_s < period_s):
            raise ValueError(f"spin: expected 0 <= spin < period {period_s!r} s, got {spin_s!r}")
        self.start_s = start_s
        self.period_s = period_s
        self.spin_s = spin_s
        self.tick = 0
        self.skipped = 0
        self.missed = 0

    @property
    def deadline_s(self) -> float:
        """Monotonic time at which the current tick is due."""
        return self.start_s + self.tick * self.period_s

    @property
    def next_deadline_s(self) -> float:
        """Monotonic time at which the tick after the current one is due."""
        return self.deadline_s + self.period_s

    def wait(self) -> float:
        """Sleep (then spin, with ``spin_s``) until the current tick's deadline; the wake-up lateness (s)."""
        return sleep_until(self.deadline_s, self.spin_s)

    def advance(self) -> int:
        """Move to the next tick not yet past; returns how many ticks were skipped."""
        self.tick += 1
        now = time.monotonic()
        if now > self.deadline_s:
            self.missed += 1
        late_ticks = int((now - self.deadline_s) / self.period_s)
        if late_ticks > 0:
            self.tick += late_ticks
            self.skipped += late_ticks
            self.missed += late_ticks
        return max(0, late_ticks)
