"""The flight software's side of the MAVLink link (spec sitl.md, "MAVLink link"; the lockstep rules
are ``proto.lockstep``): what arrives (samples, clock ticks, the simulator's config and heartbeats),
what leaves (answers, re-sends, heartbeats), and the link counters. No control logic: a new sample
or tick becomes a call of ``on_step(step_us, sample, lockstep_flag)``."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from fsw.run_config import RunOptions, SimulatorConfig, check_simulator_config
from proto import mavlink_link
from proto.generated import vfa_mavlink as mavlink
from proto.lockstep import HEARTBEAT_INTERVAL_S, FswLockstep, FswVerdict
from proto.mavlink_endpoint import MavlinkEndpoint

FLAG_LOCKSTEP, FLAG_END_OF_RUN = mavlink.VFA_SENSOR_FLAGS_LOCKSTEP, mavlink.VFA_SENSOR_FLAGS_END_OF_RUN
END_SIM = "the simulator ended the run"


@dataclass
class LinkCounters:
    """What the flight software's link counts over a run (the end-of-run record)."""

    duplicates: int = 0             # samples or ticks older than the last step, answers not re-sent
    resent_answers: int = 0         # re-sends of the last answer (the simulator re-sent its sample)
    samples_superseded: int = 0     # real time: samples replaced by a newer one before they were used
    samples_before_config: int = 0  # samples before the simulator's VFA_SIM_CONFIG (dropped)
    ignored_messages: int = 0       # other message types


class FswLink:
    def __init__(self, endpoint: MavlinkEndpoint, options: RunOptions, period_us: int,
                 on_step: Callable[[int, Any, bool], None], on_event: Callable[[str, str, str], None]) -> None:
        self.endpoint, self.options, self.period_us = endpoint, options, period_us
        self.on_step, self.on_event = on_step, on_event
        self.state = FswLockstep(period_us)
        self.sim_config: SimulatorConfig | None = None
        self.lockstep: bool | None = None if options.clock == "auto" else options.clock == "lockstep"
        self.counters = LinkCounters()
        self.newest_sample: mavlink.MAVLink_vfa_sensors_message | None = None  # real time: not yet used
        self.last_answer: mavlink.MAVLink_hil_actuator_controls_message | None = None
        self.last_sample_time_us = 0
        self.final_step_done = False
        self.poweroff_heard = False
        self._next_heartbeat_s = 0.0

    def receive(self, message: mavlink.MAVLink_message) -> None:
        kind = message.get_type()
        if kind == "VFA_SENSORS" and self.sim_config is None:
            self.counters.samples_before_config += 1
        elif kind == "VFA_SENSORS" and self.lockstep:
            verdict = self.state.on_sample(int(message.seq), int(message.sim_time_us))
            self._lockstep_verdict(verdict, int(message.sim_time_us), message)
            if verdict is FswVerdict.STEP and message.flags & FLAG_END_OF_RUN:
                self.final_step_done = True
        elif kind == "VFA_SENSORS":
            newest = self.newest_sample
            if not self.state.is_newer_sample(int(message.seq), None if newest is None else int(newest.seq)):
                self.counters.duplicates += 1
            else:
                self.counters.samples_superseded += int(newest is not None)
                self.newest_sample = message
        elif kind == "SYSTEM_TIME":
            if self.sim_config is not None and self.lockstep:
                verdict, step_us = self.state.on_tick(int(message.time_boot_ms))
                self._lockstep_verdict(verdict, step_us, None)
        elif kind == "HEARTBEAT":
            if message.system_status == mavlink.MAV_STATE_POWEROFF and self.sim_config is not None:
                self.poweroff_heard = True
        elif kind == "VFA_SIM_CONFIG":
            self._adopt_config(message)
        else:
            self.counters.ignored_messages += 1

    def _lockstep_verdict(self, verdict: FswVerdict, step_us: int, sample: Any) -> None:
        if verdict is FswVerdict.STEP:
            self.on_step(step_us, sample, sample is None or bool(sample.flags & FLAG_LOCKSTEP))
        elif verdict is FswVerdict.RESEND and self.last_answer is not None:
            self.endpoint.link.send(self.last_answer)  # packed again: new sequence number and signature
            self.counters.resent_answers += 1
        elif verdict is FswVerdict.DUPLICATE:
            self.counters.duplicates += 1

    def _adopt_config(self, message: mavlink.MAVLink_vfa_sim_config_message) -> None:
        config = SimulatorConfig(int(message.sample_period_us), float(message.speedup), bool(message.lockstep),
                                 str(message.scenario))
        if config == self.sim_config:
            return
        check_simulator_config(config, self.options, self.period_us)
        if self.sim_config is None:
            self.on_event("INFO", "link.connected", f"simulator scenario {config.scenario!r}: {config.describe()}")
        self.sim_config, self.lockstep = config, config.lockstep

    def answer(self, step_us: int, sample: Any, surfaces: Any, lockstep_flag: bool) -> None:
        """HIL_ACTUATOR_CONTROLS for the step: lockstep answers the sample or tick of this step; real
        time without a new sample answers the last sample (the simulator keeps the newest)."""
        if sample is not None:
            self.last_sample_time_us = int(sample.sim_time_us)
        answered_us = step_us if self.lockstep or sample is not None else self.last_sample_time_us
        controls = mavlink_link.actuator_controls(*(float(value) for value in surfaces))
        self.last_answer = self.endpoint.link.hil_actuator_controls_encode(
            answered_us, controls, mavlink.MAV_MODE_FLAG_HIL_ENABLED,
            mavlink.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP if lockstep_flag else 0)
        self.endpoint.link.send(self.last_answer)
        self.state.answered(answered_us)

    def take_newest_sample(self) -> Any:
        sample, self.newest_sample = self.newest_sample, None
        return sample

    def heartbeat_if_due(self, failsafe: bool, system_state: int | None = None) -> None:
        """HEARTBEAT at 1 Hz once a peer is there (TCP: as soon as connected); ``system_state`` given:
        now (POWEROFF at the end)."""
        now = time.monotonic()
        if system_state is None and (now < self._next_heartbeat_s or not self.endpoint.has_peer):
            return
        self._next_heartbeat_s = now + HEARTBEAT_INTERVAL_S
        if system_state is None:
            system_state = mavlink.MAV_STATE_CRITICAL if failsafe else mavlink.MAV_STATE_ACTIVE
        self.endpoint.link.heartbeat_send(mavlink_link.FSW_MAV_TYPE, mavlink_link.FSW_AUTOPILOT,
                                          mavlink.MAV_MODE_FLAG_HIL_ENABLED, 0, system_state)

    def up(self) -> bool:
        last = self.endpoint.last_accepted_s
        return last is not None and time.monotonic() - last < 2 * HEARTBEAT_INTERVAL_S

    def silent_for(self, timeout_s: float | None) -> bool:
        last = self.endpoint.last_accepted_s
        return timeout_s is not None and last is not None and time.monotonic() - last > timeout_s
