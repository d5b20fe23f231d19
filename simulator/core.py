"""The simulator's core: the plant stepping and the scenario applied to it, one control period at a
time, with no I/O (spec sitl.md, "Processes"; docs/sitl-processes.md). The simulator process
(``simulator.serve``) drives it between its link (``simulator.link``, the lockstep protocol over
MAVLink) and its telemetry (``simulator.telemetry``, Zenoh), as the flight software's process drives
``fsw.core``.

It owns the scenario's plant (``simulator.scenario_plant.build_plant``, float64 throughout), the
fault injector (``simulator.faults``), the simulation-time grid (``control_period_us``), the
sample sequence numbers, the end-of-run counters, the trajectory hash and the plant's step times.
Per period, in the order of the in-process loop (``sitl/run/inprocess.py``): :meth:`SimulatorCore.sample`
applies the faults due at t and samples the sensors (what to send for it, or a lockstep clock tick
when a ``link_drop`` withholds the sample); :meth:`SimulatorCore.advance` integrates over [t, t + h]
with the command held and says why the run must end (a non-finite command or state, the flight
envelope of ``simulator.envelope``), or None.

Also here: the run's options (``ServeOptions``, the ``serve`` flags) and the checks of a scenario
for serving (``control_period_us``, ``check_lockstep_faults``), raising ``ServeConfigError``.
"""

from __future__ import annotations

import hashlib
import math
import struct
import time
from array import array
from collections.abc import Callable
from dataclasses import dataclass

from proto.engines import DEFAULT_ENGINE
from proto.fault_kinds import LINK_DROP
from proto.generated import vfa_mavlink as mavlink
from proto.generated import vfa_pb2
from proto.lockstep import DEFAULT_END_TIMEOUT_S, DEFAULT_PEER_TIMEOUT_S, DEFAULT_RESEND_TIMEOUT_S, ControlPeriodError
from proto.lockstep import control_period_us as _whole_period_us
from proto.mavlink_endpoint import LinkAddress
from proto.scenario import Scenario
from simulator.envelope import divergence_reason
from simulator.faults import FaultedSample, FaultInjector
from simulator.plant import Plant
from simulator.scenario_plant import build_plant

#: How the core reports a fault starting or ending: ``event(severity, code, text)`` (vfa_pb2 severities).
EventSink = Callable[[int, str, str], None]


class ServeConfigError(ValueError):
    """Bad input to ``vfa-sim serve``; the message names the option or field and the value."""


@dataclass(frozen=True)
class ServeOptions:
    """How one simulator run goes (the ``serve`` flags)."""

    link: LinkAddress
    lockstep: bool = True
    speedup: float | None = None           # real time: pacing factor (default 1); lockstep: cap (default none)
    actuator_tau_s: float | None = None
    resend_timeout_s: float = DEFAULT_RESEND_TIMEOUT_S
    connect_timeout_s: float | None = None  # None: wait for the flight software forever
    end_timeout_s: float = DEFAULT_END_TIMEOUT_S
    peer_timeout_s: float = DEFAULT_PEER_TIMEOUT_S   # once heard, the flight software silent this long: peer lost
    summary_json: str | None = None
    engine: str = DEFAULT_ENGINE           # the plant's integration: proto.engines

    @property
    def wall_pacing(self) -> float | None:
        """Simulation seconds per wall second to pace at, or None for as fast as lockstep allows."""
        if self.lockstep:
            return self.speedup
        return 1.0 if self.speedup is None else self.speedup


def check_lockstep_faults(scenario: Scenario, period_us: int) -> None:
    """A lockstep ``link_drop`` is clocked by SYSTEM_TIME ticks, which carry milliseconds: refuse
    it when two periods could fall in the same millisecond."""
    for index, fault in enumerate(scenario.faults):
        if fault.kind == LINK_DROP and period_us < 1000:
            raise ServeConfigError(
                f"faults[{index}]: a link_drop in lockstep needs a control period >= 1000 us, the scenario's is "
                f"{period_us} us (simulation.control_rate_hz = {scenario.control_rate_hz:g}); run it --realtime")


def control_period_us(scenario: Scenario) -> int:
    """The control period in whole microseconds (the simulation-time grid of samples and answers)."""
    try:
        return _whole_period_us(scenario.control_rate_hz, "simulation.control_rate_hz")
    except ControlPeriodError as error:
        raise ServeConfigError(str(error)) from None


@dataclass
class SimulatorCounters:
    """End-of-run counters (``--summary-json``)."""

    samples_sent: int = 0           # distinct VFA_SENSORS samples (seq values)
    clock_ticks_sent: int = 0       # lockstep SYSTEM_TIME ticks sent while the samples were dropped
    samples_withheld: int = 0       # periods whose sample a link_drop fault withheld
    resends: int = 0                # samples or ticks sent again after the resend timeout
    answers: int = 0                # HIL_ACTUATOR_CONTROLS applied
    duplicates: int = 0             # answers for an earlier sample (already applied, or superseded)
    unexpected_answers: int = 0     # answers for a time not sampled yet
    late_periods: int = 0           # real time: periods started more than one period late
    non_finite_controls: int = 0    # answers with a NaN or infinite control (refused, command held)
    fsw_heartbeats: int = 0


@dataclass
class PendingSample:
    """The sample (or lockstep tick) whose answer the simulator waits for."""

    sim_time_us: int
    seq: int
    measurement: tuple[float, float, float] | None   # None: a clock tick (samples withheld)
    flags: int
    final: bool
    answered: bool = False
    controls: tuple[float, float, float, float, float] | None = None


class SimulatorCore:
    """The plant and the scenario's faults on the control-period grid (no I/O, no wall clock but the
    step timing of ``plant_step_us``); fault transitions go to ``event``."""

    def __init__(self, scenario: Scenario, lockstep: bool, event: EventSink, actuator_tau_s: float | None = None,
                 engine: str = DEFAULT_ENGINE) -> None:
        self.scenario = scenario
        self.lockstep = lockstep
        self._event = event
        self.plant: Plant = build_plant(scenario, actuator_tau_s, engine=engine)
        self.faults = FaultInjector(scenario.faults)
        self.period_us = control_period_us(scenario)
        self.period_s = 1.0 / scenario.control_rate_hz
        self.n_steps = int(round(scenario.duration_s / self.period_s))
        self.counters = SimulatorCounters()
        self.trajectory = hashlib.sha256()
        self.sim_time_us = 0
        self.seq = 0                         # seq of the next new sample
        self.active_kinds: tuple[str, ...] = ()
        self.plant_step_us = array("d")   # wall time of each Plant.advance (the simulator's own step), us

    def sample(self, k: int) -> PendingSample:
        """Faults due at t_k, sensor sample, what to send for it."""
        t_s = k * self.period_s
        self.sim_time_us = k * self.period_us
        faulted: FaultedSample = self.faults.sample(self.plant, t_s)
        self._fault_events(faulted.active_kinds)
        final = k == self.n_steps
        flags = mavlink.VFA_SENSOR_FLAGS_LOCKSTEP if self.lockstep else 0
        if final:
            flags |= mavlink.VFA_SENSOR_FLAGS_END_OF_RUN
        if faulted.sensors_lost:
            self.counters.samples_withheld += 1
            return PendingSample(self.sim_time_us, self.seq, None, flags, final)
        pending = PendingSample(self.sim_time_us, self.seq, faulted.measurement, flags, final)
        self.seq += 1
        self.counters.samples_sent += 1
        return pending

    def advance(self, controls: tuple[float, float, float, float, float] | None) -> str | None:
        """Integrate one period with ``controls`` held; the reason the run must end (a non-finite
        command or state, the plant out of the flight envelope), or None."""
        if controls is None or not all(math.isfinite(value) for value in controls):
            return (f"non-finite actuator command {controls!r} from the flight software at "
                    f"t = {self.sim_time_us / 1e6:.6f} s")
        step_started = time.perf_counter()
        self.plant.advance(controls, self.period_s)
        self.plant_step_us.append((time.perf_counter() - step_started) * 1e6)
        state = self.plant.state
        self.trajectory.update(struct.pack("<9d5d", *state, *controls))
        if not all(math.isfinite(value) for value in state):
            return f"non-finite plant state at t = {self.plant.time_s:.6f} s"
        reason = divergence_reason(state, self.plant.trim.eta_rad)
        if reason is not None:   # the envelope of the summary (simulator/envelope.py), as in-process
            return f"plant left the flight envelope at t = {self.plant.time_s:.6f} s: {reason}"
        return None

    def _fault_events(self, kinds: tuple[str, ...]) -> None:
        if kinds == self.active_kinds:
            return
        for kind in kinds:
            if kind not in self.active_kinds:
                self._event(vfa_pb2.SEVERITY_WARNING, f"fault.{kind}.start",
                            f"{kind} begins at t = {self.sim_time_us / 1e6:g} s")
        for kind in self.active_kinds:
            if kind not in kinds:
                self._event(vfa_pb2.SEVERITY_INFO, f"fault.{kind}.end",
                            f"{kind} ends at t = {self.sim_time_us / 1e6:g} s")
        self.active_kinds = kinds


def percentiles_us(values: array) -> dict[str, float] | None:
    """{p50, p99, max} of a series (None when empty)."""
    if not values:
        return None
    ordered = sorted(values)
    last = len(ordered) - 1
    return {"p50": ordered[round(0.50 * last)], "p99": ordered[round(0.99 * last)], "max": ordered[last]}
