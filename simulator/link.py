"""The simulator's side of the MAVLink link (spec sitl.md, "MAVLink link"; the lockstep rules are
``proto.lockstep``; docs/sitl-processes.md, "Lockstep protocol", "Signing and liveness"): what
leaves (VFA_SENSORS samples and their re-sends, lockstep SYSTEM_TIME ticks while a ``link_drop``
withholds the samples, HEARTBEAT and VFA_SIM_CONFIG), what arrives (the flight software's
HIL_ACTUATOR_CONTROLS answers and heartbeats) and the liveness of the peer. No plant: the samples
come from ``simulator.core``, and the answers it accepts become the command the core holds
(``PendingSample.controls`` in lockstep, ``newest_controls`` in real time).

The answer rules: lockstep applies only the pending sample's answer; real time takes the newest.
A HIL_ACTUATOR_CONTROLS with a non-finite value is refused (``non_finite_controls``, event
``link.non_finite_controls`` at most once per second): the plant holds the last good command, and
in lockstep the pending sample counts as answered with it, so the run neither stalls nor aborts.
"""

from __future__ import annotations

import math
import time

from proto import fast_mavlink, mavlink_link
from proto.generated import vfa_mavlink as mavlink
from proto.generated import vfa_pb2
from proto.lockstep import (
    POWEROFF_HEARTBEATS,
    AnswerVerdict,
    heartbeat_interval_s,
    lockstep_answer_verdict,
    peer_silent,
    realtime_answer_verdict,
    tick_time_ms,
)
from proto.mavlink_endpoint import MavlinkEndpoint
from simulator.core import EventSink, PendingSample, ServeOptions, SimulatorCore

NON_FINITE_EVENT_INTERVAL_S = 1.0   # at most one link.non_finite_controls event per second


class SimulatorLink:
    """The MAVLink server side of one run: ``endpoint`` to the flight software, the run's ``options``,
    the ``core`` whose samples it sends and whose counters it keeps; link events go to ``event``."""

    def __init__(self, endpoint: MavlinkEndpoint, options: ServeOptions, core: SimulatorCore,
                 event: EventSink) -> None:
        self.endpoint = endpoint
        self.options = options
        self.core = core
        self._event = event
        self.counters = core.counters
        self.state = mavlink.MAV_STATE_STANDBY
        self.fsw_connected = False
        self.fsw_last_was_poweroff = False   # the newest packet accepted was the fsw's POWEROFF heartbeat
        self.answered_sample_us = 0          # time_usec of the command the plant holds
        self.newest_controls = core.plant.last_command   # real time: the command held next period
        self.newest_answer_us = 0
        self._next_non_finite_event_s = 0.0
        self._next_heartbeat_s = 0.0
        self._heartbeat_interval_s = heartbeat_interval_s(options.peer_timeout_s)

    # -- what leaves -------------------------------------------------------------------------
    def send_pending(self, pending: PendingSample, resend: bool) -> None:
        """Send the sample (flag RESEND on a re-send), or, lockstep, the clock tick standing for a withheld one."""
        if pending.measurement is None:
            if not self.options.lockstep:
                return
            # Lockstep clock tick while the sensor samples are withheld (no sensor data).
            self.endpoint.link.system_time_send(int(time.time() * 1e6), tick_time_ms(pending.sim_time_us))
            if not resend:
                self.counters.clock_ticks_sent += 1
            return
        q, eta, az = pending.measurement
        flags = pending.flags | (mavlink.VFA_SENSOR_FLAGS_RESEND if resend else 0)
        fast_mavlink.send_vfa_sensors(self.endpoint.link, pending.sim_time_us, pending.seq, q, eta, az, flags)

    def heartbeat_if_due(self, now: float, run_started: bool) -> None:
        """HEARTBEAT and VFA_SIM_CONFIG on the heartbeat interval (and, real time once the run has
        started, a SYSTEM_TIME with the simulation time), when the flight software has been heard."""
        if now >= self._next_heartbeat_s:
            self._next_heartbeat_s = now + self._heartbeat_interval_s
            if self.endpoint.has_peer:
                self.send_heartbeat()
                self.send_config()
                if not self.options.lockstep and run_started:
                    self.endpoint.link.system_time_send(int(time.time() * 1e6), tick_time_ms(self.core.sim_time_us))

    def send_heartbeat(self) -> None:
        self.endpoint.link.heartbeat_send(mavlink_link.SIMULATOR_MAV_TYPE, mavlink_link.SIMULATOR_AUTOPILOT,
                                          mavlink.MAV_MODE_FLAG_HIL_ENABLED, 0, self.state)

    def send_config(self) -> None:
        pacing = self.options.wall_pacing
        self.endpoint.link.vfa_sim_config_send(self.core.period_us, float(pacing or 0.0), int(self.options.lockstep),
                                               self.core.scenario.name.encode("ascii", errors="replace")[:32])

    def send_poweroff(self) -> None:
        """The run is over: ``POWEROFF_HEARTBEATS`` HEARTBEATs with MAV_STATE_POWEROFF (when there is a peer)."""
        self.state = mavlink.MAV_STATE_POWEROFF
        if self.endpoint.has_peer:
            for _ in range(POWEROFF_HEARTBEATS):
                self.send_heartbeat()
                time.sleep(0.01)

    # -- what arrives ------------------------------------------------------------------------
    def handle(self, message: mavlink.MAVLink_message, pending: PendingSample | None) -> None:
        """One accepted packet from the flight software (``pending``: the sample waiting for its answer)."""
        kind = message.get_type()
        self.fsw_last_was_poweroff = kind == "HEARTBEAT" and message.system_status == mavlink.MAV_STATE_POWEROFF
        if kind == "HIL_ACTUATOR_CONTROLS":
            self.handle_answer(message, pending)
        elif kind == "HEARTBEAT":
            self.counters.fsw_heartbeats += 1
            if not self.fsw_connected:
                self.fsw_connected = True
                self._event(vfa_pb2.SEVERITY_INFO, "link.connected",
                            f"flight software heard on {self.endpoint.describe()}")
                self._next_heartbeat_s = 0.0  # answer the first heartbeat at once (readiness)

    def handle_answer(self, message: mavlink.MAVLink_message, pending: PendingSample | None) -> None:
        """The answer rules of proto.lockstep (lockstep: only the pending sample's answer is applied;
        real time: the newest answer wins). A non-finite command is never applied: the plant holds
        the last good one (``plant.last_command``), and in lockstep it answers the pending sample."""
        self.fsw_connected = True
        time_us = int(message.time_usec)
        controls = mavlink_link.plant_inputs(message.controls)
        finite = all(math.isfinite(value) for value in controls)
        if not finite:
            self._non_finite_controls(controls, time_us)
        if not self.options.lockstep:
            verdict = realtime_answer_verdict(time_us, self.core.sim_time_us, self.newest_answer_us)
            if verdict is AnswerVerdict.ANSWER:
                if finite:
                    self.newest_answer_us = time_us
                    self.newest_controls = controls
                    self.counters.answers += 1
                if pending is not None and time_us == pending.sim_time_us:
                    pending.answered = True
        else:
            verdict = lockstep_answer_verdict(time_us, None if pending is None else pending.sim_time_us,
                                              pending is not None and pending.measurement is None,
                                              pending is not None and pending.answered)
            if verdict is AnswerVerdict.ANSWER:
                pending.answered = True
                pending.controls = controls if finite else self.core.plant.last_command
                if finite:
                    self.answered_sample_us = pending.sim_time_us
                    self.counters.answers += 1
        if verdict is AnswerVerdict.DUPLICATE:
            self.counters.duplicates += 1
        elif verdict is AnswerVerdict.UNEXPECTED:
            self.counters.unexpected_answers += 1

    def _non_finite_controls(self, controls: tuple[float, ...], time_us: int) -> None:
        self.counters.non_finite_controls += 1
        now = time.monotonic()
        if now >= self._next_non_finite_event_s:
            self._next_non_finite_event_s = now + NON_FINITE_EVENT_INTERVAL_S
            self._event(vfa_pb2.SEVERITY_WARNING, "link.non_finite_controls",
                        f"HIL_ACTUATOR_CONTROLS time_usec {time_us}: non-finite controls {controls!r} refused, "
                        f"holding the last good command ({self.counters.non_finite_controls} so far)")

    # -- liveness ----------------------------------------------------------------------------
    def peer_silent(self, now: float) -> bool:
        """Once heard, nothing accepted from the flight software for ``--peer-timeout``."""
        return self.fsw_connected and peer_silent(self.endpoint.last_accepted_s, now, self.options.peer_timeout_s)
