"""The flight software's Zenoh telemetry (docs/sitl-contracts.md; key expressions in
``proto/topics.py``): protobuf messages built from the core's typed cycle results, published with
congestion control DROP (a slow or absent subscriber never holds the loop; failures are counted), or
lossless in lockstep (``lossless``: a slow logger holds simulation time; the log stays complete).

Real time (``defer()``): the messages are built in the tick, as in lockstep, but their serialization
and Zenoh put wait in a queue that the loop drains in the tick's slack (``flush(until_s)``), so that
neither holds the GIL or the CPU at a deadline; a queue over ``DEFERRED_MAX`` drops its oldest
message (counted in ``failed``, i.e. ``Timing.telemetry_dropped``). Content and order per topic are
those of an immediate publish (``seq`` is numbered at the put). The alternative, a publisher thread,
would contend for the GIL with the control thread: a thread holding it when the control thread wakes
delays it by up to ``sys.getswitchinterval()`` (5 ms). Lockstep publishes at once, as before.

``FswTelemetry(None)`` publishes nothing (tests of the loop without Zenoh)."""

from __future__ import annotations

import json
import time
from collections import deque
from dataclasses import asdict
from importlib.metadata import PackageNotFoundError, version
from typing import Any

import zenoh

from fsw.command_server import CommandServer
from fsw.control.flight_controller import ControllerTelemetry
from fsw.core import CoreEvent, CycleResult, FlightSoftwareCore
from fsw.link import FswLinkCounters
from fsw.run_config import RunOptions
from fsw.scheduler import RateGroupSchedule, percentile
from proto.controller_modes import controller_mode
from proto.generated import vfa_pb2
from proto.mavlink_endpoint import MavlinkEndpoint
from proto.realtime import RealtimeSetup
from proto.topics import (
    ADAPTATION_KEY,
    CONTROL_KEY,
    FSW_CONFIG_KEY,
    FSW_EVENT_KEY,
    FSW_LINK_KEY,
    STATUS_KEY,
    TIMING_KEY,
    TOPIC_BY_KEY,
)
from proto.zenoh_session import TopicPublisher

PROCESS_NAME = "vfa-fsw"
_PUBLISHED = (("control", CONTROL_KEY), ("adaptation", ADAPTATION_KEY), ("timing", TIMING_KEY),
              ("event", FSW_EVENT_KEY), ("link", FSW_LINK_KEY), ("status", STATUS_KEY), ("config", FSW_CONFIG_KEY))
DEFERRED_MAX = 2000   # real time: messages waiting for the slack (20 s of control telemetry at 100 Hz)


class FswTelemetry:
    def __init__(self, session: zenoh.Session | None, lossless: bool = False) -> None:
        """``lossless``: a lockstep run (TopicPublisher: a slow logger holds the run, nothing is dropped)."""
        self.session = session
        self.publishers: dict[str, TopicPublisher] = {}
        if session is not None:
            self.publishers = {name: TopicPublisher(session, TOPIC_BY_KEY[key], lossless) for name, key in _PUBLISHED}
        self._deferred: deque[tuple[TopicPublisher, Any]] | None = None
        self.deferred_dropped = 0       # messages dropped because the queue was full
        self.deferred_max_queued = 0    # the longest the queue has been
        self.deferred_publish_max_us = 0.0   # the longest one deferred publish (serialize + put) took

    @property
    def enabled(self) -> bool:
        return bool(self.publishers)

    @property
    def failed(self) -> int:
        return sum(publisher.failed for publisher in self.publishers.values()) + self.deferred_dropped

    def defer(self) -> None:
        """From now on queue the messages for ``flush`` instead of publishing them at once (real time)."""
        if self._deferred is None:
            self._deferred = deque()

    def flush(self, until_s: float | None = None) -> int:
        """Publish the queued messages, oldest first, until none is left or the monotonic clock reaches
        ``until_s`` (None: all); how many are still queued."""
        queue = self._deferred
        if queue is None:
            return 0
        now = time.monotonic()
        while queue and (until_s is None or now < until_s):
            publisher, message = queue.popleft()
            publisher.publish(message)
            started, now = now, time.monotonic()
            self.deferred_publish_max_us = max(self.deferred_publish_max_us, (now - started) * 1e6)
        return len(queue)

    def _put(self, publisher: TopicPublisher, message: Any) -> None:
        queue = self._deferred
        if queue is None:
            publisher.publish(message)
            return
        if len(queue) >= DEFERRED_MAX:
            queue.popleft()
            self.deferred_dropped += 1
        queue.append((publisher, message))
        self.deferred_max_queued = max(self.deferred_max_queued, len(queue))

    def config(self, message: vfa_pb2.FswConfig) -> None:
        """``vfa/fsw/config``: the run configuration (:func:`fsw_config`), once before the first step."""
        publisher = self.publishers.get("config")
        if publisher is not None:
            self._put(publisher, message)

    def control(self, cycle: CycleResult, core: FlightSoftwareCore, sensor_seq: int) -> None:
        """``vfa/fsw/control``: every step. ``missed_samples`` is 0 exactly when the step used a sample
        received for it (the watchdog's rule): what ``vfa-fsw replay`` feeds the core (``fsw.replay``)."""
        publisher = self.publishers.get("control")
        if publisher is None:
            return
        output, tel = cycle.output, cycle.output.telemetry
        mode = core.controller.mode
        setpoints = core.setpoints
        message = vfa_pb2.ControlTelemetry(
            sim_time_us=cycle.step_us, az_cmd=setpoints.az_cmd, eta_cmd=setpoints.eta_cmd or 0.0,
            mode=controller_mode(mode).protobuf_value, failsafe=core.failsafe, failsafe_reason=core.failsafe_reason,
            adaptation_frozen=core.adaptation_frozen_for(tel),
            sensor_seq=sensor_seq, missed_samples=core.missed_samples, schedule_eta=float(tel.eta_sched))
        measurement = cycle.measurement
        if measurement is not None:
            message.az, message.eta, message.q = measurement.az, measurement.eta, measurement.q
        cmd = message.surface_cmd
        cmd.d_ac, cmd.d_ao, cmd.d_ec, cmd.d_eo, cmd.thrust = (float(value) for value in output.surfaces)
        message.u_cmd.extend(float(value) for value in output.u)
        internals = tel.internals
        if internals is not None:
            message.u_baseline.extend(float(value) for value in internals.u_bl)
            message.y.extend(float(value) for value in internals.y)
            message.e_y.extend(float(value) for value in internals.e_y)
            message.x_crm.extend(float(value) for value in internals.x_crm)
            message.y_crm.extend(float(y) - float(e) for y, e in zip(internals.y, internals.e_y, strict=True))
        self._put(publisher, message)

    def adaptation(self, step_us: int, core: FlightSoftwareCore, telemetry: ControllerTelemetry) -> None:
        """``vfa/fsw/adaptation``: the current estimates' norms, at the telemetry rate."""
        publisher = self.publishers.get("adaptation")
        if publisher is None:
            return
        norms = core.controller.adaptation_norms()
        self._put(publisher, vfa_pb2.Adaptation(
            sim_time_us=step_us, mode=controller_mode(core.controller.mode).protobuf_value,
            frozen=core.adaptation_frozen_for(telemetry), lambda_norm=norms.lambda_norm, psi1_norm=norms.psi1_norm,
            psi2_norm=norms.psi2_norm or 0.0, psi_m_norm=norms.psi_m_norm or 0.0))

    def event(self, event: CoreEvent) -> None:
        """``vfa/fsw/event``."""
        publisher = self.publishers.get("event")
        if publisher is not None:
            self._put(publisher, vfa_pb2.Event(sim_time_us=event.sim_time_us,
                                               severity=getattr(vfa_pb2, f"SEVERITY_{event.severity}"),
                                               source=PROCESS_NAME, code=event.code, text=event.text))

    def health(self, timing: vfa_pb2.Timing, link: vfa_pb2.LinkStats, status: vfa_pb2.Status) -> None:
        """``vfa/fsw/timing``, ``vfa/fsw/link``, ``vfa/fsw/status``: the 1 Hz health group."""
        if self.enabled:
            self._put(self.publishers["timing"], timing)
            self.link_and_status(link, status)

    def link_and_status(self, link: vfa_pb2.LinkStats, status: vfa_pb2.Status) -> None:
        if self.enabled:
            self._put(self.publishers["link"], link)
            self._put(self.publishers["status"], status)

    def close(self) -> None:
        self.flush()
        for publisher in self.publishers.values():
            publisher.close()


def status(core: FlightSoftwareCore, **fields: Any) -> vfa_pb2.Status:
    """``vfa.Status`` from the core's state plus the process's ``fields`` (clock, link, uptime...)."""
    setpoints = core.setpoints
    return vfa_pb2.Status(process=PROCESS_NAME, mode=controller_mode(core.controller.mode).protobuf_value,
                          failsafe=core.failsafe, adaptation_frozen=core.adaptation_frozen, az_cmd=setpoints.az_cmd,
                          eta_cmd=setpoints.eta_cmd or 0.0, **fields)


def fsw_config(core: FlightSoftwareCore, options: RunOptions, gain_table_sha256: str, clock: int,
               step_us: int, telemetry_rate_hz: float, health_rate_hz: float) -> vfa_pb2.FswConfig:
    """``vfa.FswConfig``: what the flight software flies with, for ``vfa-fsw replay`` (``fsw.replay``
    rebuilds the core from it with ``fsw.core.core_from_run_options``). The controller mode, set-points
    and command limits are the core's before its first step; the adaptation is the one flown."""
    from proto.adaptation import override_to_args
    from proto.channels import CHANNEL_BY_NAME

    arguments = override_to_args(options.adaptation)   # ["--adaptation", "KEY=VALUE", ...]
    message = vfa_pb2.FswConfig(
        sim_time_us=step_us, version=VERSION, gain_table_sha256=gain_table_sha256, rate_hz=options.rate_hz,
        control_period_us=round(core.period_s * 1e6), mode=controller_mode(core.controller.mode).protobuf_value,
        engine=core.controller.config.engine, failsafe_periods=core.watchdog.failsafe_periods,
        az_cmd=core.setpoints.az_cmd, adaptation_override=arguments[1::2],
        adaptation_json=json.dumps(core.controller.config.adaptation.to_dict(), sort_keys=True),
        clock=clock, telemetry_rate_hz=telemetry_rate_hz, health_rate_hz=health_rate_hz,
        link=str(options.link), session=options.zenoh_namespace or "")
    if options.eta_cmd_rad is not None:
        message.eta_cmd = options.eta_cmd_rad
    for name, (minimum, maximum) in core.limits.bounds.items():
        message.command_limits.add(channel=name, minimum=minimum, maximum=maximum, unit=CHANNEL_BY_NAME[name].unit)
    return message


def clock_mode(lockstep: bool | None) -> int:
    """The ``vfa.ClockMode`` of a run (None: not known yet)."""
    if lockstep is None:
        return vfa_pb2.CLOCK_MODE_UNSPECIFIED
    return vfa_pb2.CLOCK_MODE_LOCKSTEP if lockstep else vfa_pb2.CLOCK_MODE_REALTIME


def timing_window(step_us: int, schedule: RateGroupSchedule, clock: int, telemetry_dropped: int,
                  window_start: tuple[float, int], now_s: float, realtime: RealtimeSetup | None = None
                  ) -> vfa_pb2.Timing:
    """``vfa.Timing`` of the rate groups since ``window_start`` = (monotonic s, simulation us); with the
    real-time setup's result when there is one (real time)."""
    window_start_s, window_start_us = window_start
    elapsed = now_s - window_start_s
    timing = vfa_pb2.Timing(sim_time_us=step_us, clock=clock, telemetry_dropped=telemetry_dropped,
                            realtime_factor=(step_us - window_start_us) / 1e6 / elapsed if elapsed > 0 else 0.0,
                            missed_deadlines=schedule.missed_deadlines)
    if realtime is not None:
        realtime.fill(timing.realtime)
    for group in schedule.groups:
        timing.rate_groups.add(**group.take_window())
    return timing


def percentiles(values: list[float]) -> dict[str, float]:
    return {"p50": percentile(values, 0.5), "p99": percentile(values, 0.99), "max": max(values, default=0.0)}


def run_summary(core: FlightSoftwareCore, schedule: RateGroupSchedule, endpoint: MavlinkEndpoint,
                server: CommandServer | None, telemetry: FswTelemetry, run: dict[str, Any],
                link_counters: FswLinkCounters, compute_time_us: list[float], step_time_us: list[float]
                ) -> dict[str, Any]:
    """The flight software's end-of-run record (``--summary-json``; docs/sitl-processes.md)."""
    wall, sim_time_s = run["wall_time_s"], run["sim_time_s"]
    last_output = core.last_output
    return {
        "process": PROCESS_NAME, **run, "final_mode": core.controller.mode,
        "link": endpoint.describe(), "signing": endpoint.signing,
        "speed_factor": sim_time_s / wall if wall > 0 else None,
        **asdict(core.counters), **asdict(link_counters),
        "overruns": schedule.control.overruns, "skipped_ticks": schedule.skipped_ticks,
        "missed_deadlines": schedule.missed_deadlines,
        "jitter_us": schedule.control.run_summary()["jitter_us"],
        "compute_time_us": percentiles(compute_time_us), "step_time_us": percentiles(step_time_us),
        "rate_groups": {group.name: group.run_summary() for group in schedule.groups},
        "dropped": {**endpoint.counters.dropped, "duplicate": link_counters.duplicates},
        "link_counters": endpoint.counters.to_dict(),
        "commands_accepted": server.accepted_count if server else 0,
        "commands_rejected": server.rejected_count if server else 0,
        "commands_cancelled": server.cancelled_count if server else 0,   # vfa-ground cancel (issue 25, item 4)
        "telemetry_failed": telemetry.failed,
        "telemetry_deferred_max": telemetry.deferred_max_queued,
        "telemetry_publish_max_us": telemetry.deferred_publish_max_us,
        "final_surfaces": [float(v) for v in last_output.surfaces] if last_output is not None else None,
        "failsafe_at_end": core.failsafe,
        # the adaptation parameters flown: the gain table's, with any --adaptation override (issue 23)
        "adaptation": core.controller.config.adaptation.to_dict(),
    }


def _package_version() -> str:
    try:
        return version("vfa-sitl")
    except PackageNotFoundError:
        return "unknown"


VERSION = _package_version()
