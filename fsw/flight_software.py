"""`vfa-fsw run`: the flight-software process, MAVLink client of the SITL simulator (spec sitl.md,
"Processes", "MAVLink link", "Failure behaviour"; docs/sitl-processes.md, docs/sitl-contracts.md).

This module is the link, the clock and the rate groups; what the flight software decides each
period is ``fsw.core.FlightSoftwareCore`` (the same core the in-process loop drives), the lockstep
rules are ``proto.lockstep``, the telemetry messages ``fsw.telemetry``. Per control period: the
ground commands due (``fsw.command_queue``, ``fsw.command_server``) and the sample (or none) go
through the core, the surfaces go back in HIL_ACTUATOR_CONTROLS answering the sample's time, then
telemetry is published.

Clock: ``--lockstep`` steps once per new sample or lockstep tick; ``--realtime`` runs a fixed-step
ticker on the wall clock (``fsw.realtime_loop``, with the real-time setup) and uses the newest
sample; the default follows the simulator's VFA_SIM_CONFIG (a mismatched clock or period is
refused, exit 2). Rate groups: control at
``--rate``, telemetry at 20 Hz, health at 1 Hz. Ends at the simulator's END_OF_RUN or POWEROFF
(unsigned: POWEROFF followed by silence), at ``--duration``, on SIGTERM/SIGINT, or when the peer is
lost: once heard, nothing accepted from the simulator for ``--peer-timeout`` (docs/sitl-processes.md,
"Signing and liveness"): the failsafe is entered first (in lockstep by running control periods
without a sample until the watchdog starts it), then the run ends with ``link.peer_lost``, summary
``peer_lost`` and exit ``EXIT_PEER_LOST``.

With ``--gcs`` the process also serves a MAVLink ground station (``fsw.gcs``, docs/ground-station.md):
polled where the link waits and once per real-time tick, telemetry after each control step, every
event also a STATUSTEXT; its PARAM_SET commands go through the same ``CommandServer``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import zenoh

from fsw.command_server import CommandServer
from fsw.control.flight_controller import Measurement
from fsw.core import CoreEvent, CycleResult, core_from_run_options
from fsw.gain_table import GainPoint
from fsw.gcs import GcsLink
from fsw.link import END_SIM, FswLink
from fsw.realtime_loop import RealtimeLoop
from fsw.run_config import RunConfigError, RunOptions, control_period_us
from fsw.scheduler import RateGroupSchedule, RunSamples
from fsw.telemetry import VERSION, FswTelemetry, clock_mode, fsw_config, run_summary, status, timing_window
from proto.generated import vfa_mavlink as mavlink
from proto.generated import vfa_pb2
from proto.lockstep import END_LINGER_S, MAX_POLL_S
from proto.mavlink_endpoint import MavlinkEndpoint, link_stats
from proto.realtime import RealtimeRequest

TELEMETRY_RATE_HZ, HEALTH_RATE_HZ = 20.0, 1.0


class FlightSoftwareProcess:
    """The flight-software process: link, clock, rate groups and publishing around the core."""

    def __init__(self, points: Sequence[GainPoint], gain_table_id: str, options: RunOptions, endpoint: MavlinkEndpoint,
                 session: zenoh.Session | None, realtime: RealtimeRequest | None = None,
                 gcs: GcsLink | None = None) -> None:
        self.options, self.endpoint, self.gain_table_id, self.gcs = options, endpoint, gain_table_id, gcs
        self.period_us = control_period_us(options.rate_hz)
        self.period_s = self.period_us / 1e6
        try:   # the one construction replay uses too (fsw.replay): the adaptation override, issue 23
            self.core = core_from_run_options(points, options)
        except ValueError as error:
            raise RunConfigError(str(error)) from None
        self.schedule = RateGroupSchedule(options.rate_hz, TELEMETRY_RATE_HZ, HEALTH_RATE_HZ)
        self.link = FswLink(endpoint, options, self.period_us, self._control_cycle, self._event)
        self.next_step_time_us = 0
        self.config_published = False   # vfa/fsw/config goes out once, before the first control step
        self.end_reason, self.end_requested, self.stop_requested = "", False, False
        self.peer_lost = False
        self._compute_time_us, self._step_time_us = RunSamples(), RunSamples()
        self.started_s = time.monotonic()
        self.first_step_s: float | None = None
        self.last_step_s: float | None = None
        self._window_started = (time.monotonic(), 0)
        # --lockstep: lossless telemetry (a slow logger holds simulation time; the log stays complete).
        self.telemetry = FswTelemetry(session, lossless=options.clock == "lockstep")
        self.realtime_loop = RealtimeLoop(realtime or RealtimeRequest(), self.period_us, self.telemetry,
                                          self.schedule, self._event)
        self.command_server = None if session is None and gcs is None else CommandServer(
            session, next_step_sim_time_us=lambda: self.next_step_time_us, status=self.status_snapshot,
            limits=self.core.limits, lossless_acks=options.clock == "lockstep")   # replay reads every ack
        if gcs is not None:   # the ground station's PARAM_SET goes through the same server (fsw.gcs)
            gcs.attach(self.core, self.command_server, options.rate_hz)

    def run(self) -> dict[str, Any]:
        """Fly until the simulator ends the run (or --duration, a signal, a lost link); the summary."""
        if self._wait_for_simulator():
            self._event("INFO", "run.start", f"flying with the simulator on {self.endpoint.describe()}: "
                        f"{'lockstep' if self.link.lockstep else 'real time'}, {self.options.rate_hz:g} Hz, "
                        f"controller {self.core.controller.mode}")
            self._run_lockstep() if self.link.lockstep else self._run_realtime()
        if self.peer_lost:
            self._failsafe_for_lost_peer()
        self._finish()
        return self.summary()

    def request_stop(self) -> None:
        """Ask the loop to end at its next wait (signal handler)."""
        self.stop_requested = True

    def _wait_for_simulator(self) -> bool:
        timeout, link = self.options.connect_timeout_s, self.link
        while not self._should_end():
            self._pump(MAX_POLL_S)
            if link.sim_config is not None and (link.state.last_step_us is not None or link.newest_sample is not None):
                return True
            if timeout is not None and time.monotonic() > self.started_s + timeout and link.sim_config is None:
                self.end_reason = f"no simulator heard on {self.endpoint.describe()} within {timeout:g} s"
                return False
        return link.state.last_step_us is not None

    def _pump(self, wait_s: float, heartbeat: bool = True) -> None:
        if heartbeat:
            self._link_housekeeping()
        for message in self.endpoint.poll(wait_s):
            self.link.receive(message)

    def _link_housekeeping(self) -> None:
        """The simulator link's heartbeat when due; the ground station's poll (never blocks)."""
        self.link.heartbeat_if_due(self.core.failsafe)
        if self.gcs is not None:
            self.gcs.poll()

    def _run_lockstep(self) -> None:
        while not self._should_end():
            self._pump(MAX_POLL_S)
            if self.link.final_step_done:   # answer the final sample's re-sends until POWEROFF (or a while)
                until = time.monotonic() + END_LINGER_S
                while time.monotonic() < until and not self._poweroff() and not self.stop_requested:
                    self._pump(min(MAX_POLL_S, max(0.0, until - time.monotonic())), heartbeat=False)
                self.end_reason = self.end_reason or f"{END_SIM} (END_OF_RUN)"
                return

    def _run_realtime(self) -> None:
        """The wall-clock loop (``fsw.realtime_loop``) around this process's control cycle."""
        if self.realtime_loop.run(self.link, self._control_cycle, self._should_end,
                                  lambda: self._pump(0.0, heartbeat=False), self._link_housekeeping):
            self.end_reason = f"{END_SIM} (END_OF_RUN)"

    def _control_cycle(self, step_us: int, sample: Any, lockstep_flag: bool, lateness_s: float | None = None,
                       wall_period_s: float | None = None) -> None:
        """Rate groups of one base tick: control (core, answer, telemetry), telemetry, health."""
        if not self.config_published:   # what vfa-fsw replay rebuilds the core from (fsw.replay)
            self.config_published = True
            clock = clock_mode(self.link.lockstep)
            self.telemetry.config(fsw_config(self.core, self.options, self.gain_table_id, clock, step_us,
                                             TELEMETRY_RATE_HZ, HEALTH_RATE_HZ))
        started = time.monotonic()
        self.first_step_s = self.first_step_s or started
        tick, groups = self.core.counters.steps, self.schedule
        due = self.command_server.take_due(step_us, step_us + self.period_us) if self.command_server is not None else ()
        measurement = None if sample is None else Measurement(float(sample.q), float(sample.eta), float(sample.az))
        cycle = self.core.cycle(step_us, measurement, due, with_internals=groups.telemetry.due(tick))
        computed = time.monotonic()
        self.link.answer(step_us, sample, cycle.surfaces, lockstep_flag)
        self.last_step_s = answered = time.monotonic()
        self.link.state.stepped(step_us, None if sample is None else int(sample.seq))
        self.next_step_time_us = step_us + self.period_us
        self._compute_time_us.add((computed - started) * 1e6)
        self._step_time_us.add((answered - started) * 1e6)
        self._publish(cycle, tick, started, lateness_s, wall_period_s or self.period_s)
        if self.options.duration_s is not None and step_us >= self.options.duration_s * 1e6 - 0.5:
            self.end_requested = True
            self.end_reason = self.end_reason or f"--duration {self.options.duration_s:g} s reached"

    def _publish(self, cycle: CycleResult, tick: int, started: float, lateness_s: float | None,
                 wall_period: float) -> None:
        for event in cycle.events:
            self._publish_event(event)
        self.telemetry.control(cycle, self.core, self.link.state.last_seq or 0)
        if self.gcs is not None:
            self.gcs.on_cycle(cycle, tick)
        groups = self.schedule
        groups.control.record(time.monotonic() - started, lateness_s, wall_period)
        step_us = cycle.step_us
        for group, work in ((groups.telemetry, lambda: self.telemetry.adaptation(
                step_us, self.core, cycle.output.telemetry)), (groups.health, lambda: self._health(step_us))):
            if group.due(tick):
                group_started = time.monotonic()
                work()
                jitter = None if lateness_s is None else lateness_s + (group_started - started)
                group.record(time.monotonic() - group_started, jitter, group.divisor * wall_period)

    def _health(self, step_us: int) -> None:
        if self.telemetry.enabled:
            now = time.monotonic()
            window, self._window_started = self._window_started, (now, step_us)
            timing = timing_window(step_us, self.schedule, clock_mode(self.link.lockstep), self.telemetry.failed,
                                   window, now, self.realtime_loop.setup)
            self.telemetry.health(timing, self._link_stats(step_us), self.status_snapshot())

    def _link_stats(self, step_us: int) -> vfa_pb2.LinkStats:
        counters = self.link.counters
        return link_stats(self.endpoint, step_us, self.link.up(), counters.duplicates, counters.resent_answers,
                          self.core.counters.steps_without_sample)

    def _event(self, severity: str, code: str, text: str) -> None:
        self._publish_event(CoreEvent(severity, code, text, self.next_step_time_us))

    def _publish_event(self, event: CoreEvent) -> None:
        """On ``vfa/fsw/event`` and, with a ground station, as its STATUSTEXT."""
        self.telemetry.event(event)
        if self.gcs is not None:
            self.gcs.event(event)

    def status_snapshot(self) -> vfa_pb2.Status:
        """The ``vfa.Status`` answered on ``vfa/fsw/status`` (called on a Zenoh thread: reads only)."""
        state, setup = self.link.state, self.realtime_loop.setup
        snapshot = status(self.core, sim_time_us=state.last_step_us or 0, version=VERSION,
                          clock=clock_mode(self.link.lockstep), rate_hz=self.options.rate_hz, link_up=self.link.up(),
                          last_sensor_seq=state.last_seq or 0, gain_table_id=self.gain_table_id,
                          uptime_s=time.monotonic() - self.started_s, session=self.options.zenoh_namespace or "")
        if setup is not None:
            setup.fill(snapshot.realtime)
        return snapshot

    def _poweroff(self) -> bool:
        if self.link.poweroff_heard and not self.end_requested:
            self.end_requested = True
            self.end_reason = self.end_reason or f"{END_SIM} (HEARTBEAT POWEROFF)"
        return self.end_requested

    def _should_end(self) -> bool:
        if self.stop_requested:
            self.end_reason = self.end_reason or "stopped by signal"
            return True
        timeout_s = self.options.peer_timeout_s
        if not self._poweroff() and self.link.silent_for(timeout_s):
            if self.link.last_was_poweroff:   # unsigned: a POWEROFF that silence confirms
                self.end_reason = self.end_reason or f"{END_SIM} (HEARTBEAT POWEROFF, then silent for {timeout_s:g} s)"
            else:
                self.peer_lost = True
                self.end_reason = (f"peer lost: nothing accepted from the simulator on {self.endpoint.describe()} "
                                   f"for {timeout_s:g} s")
            return True
        return self.end_requested

    def _failsafe_for_lost_peer(self) -> None:
        """The simulator is gone: enter the failsafe before ending. In real time the watchdog has
        already seen the missed periods; in lockstep no sample or tick will come, so control periods
        without a sample run (each answered, as a missed period is) until the watchdog starts the
        failsafe (``--failsafe-periods``). Then the ``link.peer_lost`` event."""
        state = self.link.state
        if state.last_step_us is not None:
            for _ in range(self.options.failsafe_periods + 1):
                if self.core.failsafe:
                    break
                self._control_cycle(state.last_step_us + self.period_us, None, bool(self.link.lockstep))
        self._event("ERROR", "link.peer_lost",
                    f"{self.end_reason}; {'failsafe on' if self.core.failsafe else 'never flew'}, ending the run")

    def _finish(self) -> None:
        self.link.heartbeat_if_due(self.core.failsafe, mavlink.MAV_STATE_POWEROFF)
        self._event("INFO", "run.end", self.end_reason or "ended")
        if self.gcs is not None:
            self.gcs.finish()
        self.telemetry.link_and_status(self._link_stats(self.link.state.last_step_us or 0), self.status_snapshot())

    def close(self) -> None:
        """Undeclare the command server and the publishers, close the Zenoh session and the GCS socket."""
        if self.gcs is not None:
            self.gcs.close()
        if self.command_server is not None:
            self.command_server.close()
        self.telemetry.close()
        if self.telemetry.session is not None:
            self.telemetry.session.close()

    @property
    def never_heard(self) -> bool:
        """Whether the run ended because no simulator was heard within ``--connect-timeout`` (exit 1)."""
        return self.end_reason.startswith("no simulator")

    def summary(self) -> dict[str, Any]:
        """The end-of-run record (``--summary-json``)."""
        wall = (self.last_step_s - self.first_step_s) if self.first_step_s and self.last_step_s else 0.0
        lockstep, sim_config = self.link.lockstep, self.link.sim_config
        return {**run_summary(self.core, self.schedule, self.endpoint, self.command_server, self.telemetry, {
            "clock": None if lockstep is None else ("lockstep" if lockstep else "realtime"),
            "rate_hz": self.options.rate_hz, "controller": self.options.controller, "engine": self.options.engine,
            "gain_table_sha256": self.gain_table_id, "scenario": sim_config.scenario if sim_config else None,
            "end_reason": self.end_reason, "peer_lost": self.peer_lost,
            "sim_time_s": (self.link.state.last_step_us or 0) / 1e6,
            "wall_time_s": wall}, self.link.counters, self._compute_time_us.values, self._step_time_us.values),
            **self.realtime_loop.summary(), "gcs": self.gcs.summary() if self.gcs is not None else None}
