"""`vfa-fsw run`: the flight-software process, MAVLink client of the SITL simulator (spec sitl.md,
"Processes", "MAVLink link", "Failure behaviour"; process contract docs/sitl-processes.md; wire
contract docs/sitl-contracts.md).

Per control period (the order of the in-process loop, ``sitl/inprocess.py``):

  1. ground commands due at the step's simulation time are applied (``fsw.commands``: a Zenoh
     queryable validates them and queues them; the acknowledgement says the simulation time of the
     first step that applies them);
  2. the sample's (q, eta, A_z) goes through the controller (``fsw.control.flight_controller``, a
     pure step function), or, without a new sample, the watchdog counts a missed period;
  3. the five surface commands go back in HIL_ACTUATOR_CONTROLS answering the sample's time;
  4. telemetry is published after the answer has left (Zenoh put with congestion control DROP:
     a slow or absent subscriber never holds the loop; failures are counted).

Clock: ``--lockstep`` steps once per received sample (or lockstep clock tick, see
``simulator.serve``); ``--realtime`` runs a fixed-step scheduler on the wall clock
(``fsw.scheduler``) and uses the newest sample; the default follows the simulator's
VFA_SIM_CONFIG. A mismatched clock or control period is refused (exit 2).

Watchdog and failsafe: after ``--failsafe-periods`` (default 5) control periods without a new
sample, the failsafe holds trim surfaces with adaptation frozen (``FlightController.step(...,
failsafe=True)``), says so on ``vfa/fsw/control`` and ``vfa/fsw/event``; the first new sample ends
it. Before that the last surface command is held.

Rate groups: control at ``--rate`` Hz, telemetry at 20 Hz (adaptation norms, controller
internals), health at 1 Hz (timing, link counters, status). Ends when the simulator says the run
is over (END_OF_RUN sample or HEARTBEAT MAV_STATE_POWEROFF), at ``--duration``, or on SIGTERM/SIGINT.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from typing import Any

import zenoh

from fsw.commands import AcceptedCommand, CommandServer
from fsw.control.flight_controller import (
    Commands,
    ControllerConfig,
    ControlOutput,
    DesignPointGains,
    FlightController,
    Measurement,
)
from fsw.control.watchdog import SensorWatchdog
from fsw.process import DEFAULT_FAILSAFE_PERIODS, DEFAULT_RATE_HZ
from fsw.scheduler import RateGroupSchedule, RunSamples, WallClockTicker, percentile
from proto import mavlink_link
from proto.generated import vfa_mavlink as mavlink
from proto.generated import vfa_pb2
from proto.mavlink_endpoint import LinkAddress, MavlinkEndpoint
from proto.topics import (
    ADAPTATION_KEY,
    CONTROL_KEY,
    CONTROLLER_MODE_BY_NAME,
    DEFAULT_COMMAND_LIMITS,
    FSW_EVENT_KEY,
    FSW_LINK_KEY,
    STATUS_KEY,
    TIMING_KEY,
    TOPIC_BY_KEY,
    CommandLimits,
)
from proto.zenoh_session import TopicPublisher

PROCESS_NAME = "vfa-fsw"
TELEMETRY_RATE_HZ = 20.0
HEALTH_RATE_HZ = 1.0
HEARTBEAT_INTERVAL_S = 1.0
MAX_POLL_S = 0.05          # longest a wait blocks before looking at the stop flag and the timers
END_LINGER_S = 0.5         # after the final sample: answer re-sends until the simulator's POWEROFF
FLAG_LOCKSTEP = mavlink.VFA_SENSOR_FLAGS_LOCKSTEP
FLAG_END_OF_RUN = mavlink.VFA_SENSOR_FLAGS_END_OF_RUN


class RunConfigError(ValueError):
    """Bad input to ``vfa-fsw run`` or a simulator it cannot fly with; names the option or field."""


@dataclass(frozen=True)
class RunOptions:
    """How the flight-software process runs (the ``run`` flags)."""

    link: LinkAddress
    bind: tuple[str, int] | None = None
    rate_hz: float = DEFAULT_RATE_HZ
    controller: str = "rd2"
    clock: str = "auto"
    duration_s: float | None = None
    failsafe_periods: int = DEFAULT_FAILSAFE_PERIODS
    az_cmd_ft_s2: float = 0.0
    eta_cmd_rad: float | None = None           # None: the first measured eta
    connect_timeout_s: float | None = None
    link_timeout_s: float | None = None
    summary_json: str | None = None


def control_period_us(rate_hz: float) -> int:
    """The control period of ``rate_hz`` in whole microseconds; ``RunConfigError`` if it is not whole."""
    period_us = 1e6 / rate_hz
    if abs(period_us - round(period_us)) > 1e-6:
        raise RunConfigError(f"--rate: {rate_hz:g} Hz gives a control period of {period_us:.4f} us, "
                             "not a whole number of microseconds")
    return int(round(period_us))


@dataclass(frozen=True)
class SimulatorConfig:
    """What the simulator said in VFA_SIM_CONFIG."""

    sample_period_us: int
    speedup: float
    lockstep: bool
    scenario: str


class FlightSoftwareProcess:
    """The flight-software process: link, controller, watchdog, rate groups, telemetry, commands."""

    def __init__(self, points: list[DesignPointGains], gain_table_id: str, options: RunOptions,
                 endpoint: MavlinkEndpoint, session: zenoh.Session | None) -> None:
        self.options = options
        self.endpoint = endpoint
        self.gain_table_id = gain_table_id
        self.period_us = control_period_us(options.rate_hz)
        self.period_s = self.period_us / 1e6
        self.controller = FlightController(points, ControllerConfig(rate_hz=options.rate_hz, mode=options.controller))
        self.schedule = RateGroupSchedule(options.rate_hz, TELEMETRY_RATE_HZ, HEALTH_RATE_HZ)
        table_etas_deg = [math.degrees(point.eta_rad) for point in points]
        self._table_mid_eta_rad = 0.5 * (points[0].eta_rad + points[-1].eta_rad)
        eta_min = max(DEFAULT_COMMAND_LIMITS.eta_min_deg, min(table_etas_deg))
        eta_max = min(DEFAULT_COMMAND_LIMITS.eta_max_deg, max(table_etas_deg))
        if eta_min > eta_max:
            raise RunConfigError(f"--gains: the table's dihedral range {min(table_etas_deg):g}.."
                                 f"{max(table_etas_deg):g} deg is outside the command limits")
        self.limits = CommandLimits(az_min_ft_s2=DEFAULT_COMMAND_LIMITS.az_min_ft_s2,
                                    az_max_ft_s2=DEFAULT_COMMAND_LIMITS.az_max_ft_s2,
                                    eta_min_deg=eta_min, eta_max_deg=eta_max)
        # set-points and modes (changed by ground commands at step boundaries)
        self.az_cmd = options.az_cmd_ft_s2
        self.eta_cmd: float | None = options.eta_cmd_rad
        self.adaptation_enabled = True
        # link and clock
        self.sim_config: SimulatorConfig | None = None
        self.lockstep: bool | None = None if options.clock == "auto" else options.clock == "lockstep"
        self.last_seq: int | None = None
        self.last_step_us: int | None = None
        self.last_sample_time_us = 0
        self.next_step_time_us = 0
        self.last_answer: mavlink.MAVLink_hil_actuator_controls_message | None = None
        self.last_answer_time_us: int | None = None
        self._newest_sample: mavlink.MAVLink_vfa_sensors_message | None = None  # real time: not yet used
        self.end_reason = ""
        self.end_requested = False
        self.final_step_done = False
        self.stop_requested = False
        # watchdog (fsw/control/watchdog.py: the rule shared with the in-process loop)
        self.watchdog = SensorWatchdog(self.controller, options.failsafe_periods)
        self.failsafe_reason = ""
        # counters
        self.counters: dict[str, int] = {
            "steps": 0, "samples_used": 0, "steps_without_sample": 0, "duplicates": 0, "resent_answers": 0,
            "samples_superseded": 0, "samples_before_config": 0, "failsafe_entries": 0, "failsafe_exits": 0,
            "failsafe_steps": 0, "commands_applied": 0, "ignored_messages": 0,
        }
        self._compute_time_us = RunSamples()   # commands + controller step: what the fsw itself costs
        self._step_time_us = RunSamples()      # ... + handing the answer to the transport
        self.started_s = time.monotonic()
        self.first_step_s: float | None = None
        self.last_step_s: float | None = None
        self._next_heartbeat_s = 0.0
        self._window_started = (time.monotonic(), 0)
        self._last_internals: dict = {}
        # Zenoh: telemetry publishers and the command server (None: no Zenoh, for tests of the loop)
        self.session = session
        self.telemetry: dict[str, TopicPublisher] = {}
        self.command_server: CommandServer | None = None
        if session is not None:
            for name, key in (("control", CONTROL_KEY), ("adaptation", ADAPTATION_KEY), ("timing", TIMING_KEY),
                              ("event", FSW_EVENT_KEY), ("link", FSW_LINK_KEY), ("status", STATUS_KEY)):
                self.telemetry[name] = TopicPublisher(session, TOPIC_BY_KEY[key])
            self.command_server = CommandServer(session, next_step_sim_time_us=lambda: self.next_step_time_us,
                                                status=self.status_snapshot, limits=self.limits)

    # -- entry point -------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        """Fly until the simulator ends the run (or --duration, a signal, a lost link); the summary."""
        if self._wait_for_simulator():
            self._event("INFO", "run.start", f"flying with the simulator on {self.endpoint.describe()}: "
                        f"{'lockstep' if self.lockstep else 'real time'}, {self.options.rate_hz:g} Hz, "
                        f"controller {self.controller.mode}")
            if self.lockstep:
                self._run_lockstep()
            else:
                self._run_realtime()
        self._finish()
        return self.summary()

    def request_stop(self) -> None:
        """Ask the loop to end at its next wait (signal handler)."""
        self.stop_requested = True

    # -- before the first step ---------------------------------------------------------------
    def _wait_for_simulator(self) -> bool:
        connect_deadline = (None if self.options.connect_timeout_s is None
                            else self.started_s + self.options.connect_timeout_s)
        while not self._should_end():
            self._heartbeat_if_due()
            for message in self.endpoint.poll(MAX_POLL_S):
                self._receive(message)
            if self.sim_config is not None and (self.last_step_us is not None or self._newest_sample is not None):
                return True
            if connect_deadline is not None and time.monotonic() > connect_deadline and self.sim_config is None:
                self.end_reason = (f"no simulator heard on {self.endpoint.describe()} within "
                                   f"{self.options.connect_timeout_s:g} s")
                return False
        return self.last_step_us is not None

    # -- lockstep ----------------------------------------------------------------------------
    def _run_lockstep(self) -> None:
        while not self._should_end():
            self._heartbeat_if_due()
            for message in self.endpoint.poll(MAX_POLL_S):
                self._receive(message)
            if self.final_step_done:
                self._linger()
                return

    def _linger(self) -> None:
        """After the final sample: re-answer its re-sends until the simulator's POWEROFF (or a short while)."""
        until = time.monotonic() + END_LINGER_S
        while time.monotonic() < until and not self.end_requested and not self.stop_requested:
            for message in self.endpoint.poll(min(MAX_POLL_S, max(0.0, until - time.monotonic()))):
                self._receive(message)
        if not self.end_reason:
            self.end_reason = "the simulator ended the run (END_OF_RUN)"

    # -- real time ---------------------------------------------------------------------------
    def _run_realtime(self) -> None:
        speedup = self.sim_config.speedup if self.sim_config and self.sim_config.speedup > 0 else 1.0
        period_wall_s = self.period_s / speedup
        # Tick half a period after the first sample arrived: samples then land mid-period.
        ticker = WallClockTicker(time.monotonic() + 0.5 * period_wall_s, period_wall_s)
        while not self._should_end():
            lateness_s = ticker.wait()
            for message in self.endpoint.poll(0.0):
                self._receive(message)
            sample, self._newest_sample = self._newest_sample, None
            if sample is not None:
                step_us = int(sample.sim_time_us)
            elif self.last_step_us is not None:
                step_us = self.last_step_us + self.period_us
            else:
                step_us = 0
            self._control_cycle(step_us, sample, lockstep_flag=False, lateness_s=lateness_s,
                                wall_period_s=period_wall_s)
            if sample is not None and sample.flags & FLAG_END_OF_RUN:
                self.end_reason = "the simulator ended the run (END_OF_RUN)"
                return
            self._heartbeat_if_due()
            skipped = ticker.advance()
            if skipped:
                self.schedule.control.overruns += skipped
                self.schedule.skipped_ticks += skipped

    # -- incoming packets --------------------------------------------------------------------
    def _receive(self, message: mavlink.MAVLink_message) -> None:
        kind = message.get_type()
        if kind == "VFA_SENSORS":
            if self.sim_config is None:
                self.counters["samples_before_config"] += 1
            elif self.lockstep:
                self._on_lockstep_sample(message)
            else:
                self._on_realtime_sample(message)
        elif kind == "SYSTEM_TIME":
            if self.sim_config is not None and self.lockstep:
                self._on_lockstep_tick(message)
        elif kind == "HEARTBEAT":
            if message.system_status == mavlink.MAV_STATE_POWEROFF and self.sim_config is not None:
                self.end_requested = True
                if not self.end_reason:
                    self.end_reason = "the simulator ended the run (HEARTBEAT POWEROFF)"
        elif kind == "VFA_SIM_CONFIG":
            self._adopt_config(message)
        else:
            self.counters["ignored_messages"] += 1

    def _adopt_config(self, message: mavlink.MAVLink_vfa_sim_config_message) -> None:
        config = SimulatorConfig(int(message.sample_period_us), float(message.speedup), bool(message.lockstep),
                                 str(message.scenario))
        if config == self.sim_config:
            return
        if config.sample_period_us != self.period_us:
            raise RunConfigError(
                f"--rate: the simulator samples every {config.sample_period_us} us "
                f"({1e6 / max(config.sample_period_us, 1):g} Hz), this flight software runs at "
                f"{self.options.rate_hz:g} Hz ({self.period_us} us); start both with the same rate")
        if self.options.clock != "auto" and config.lockstep != (self.options.clock == "lockstep"):
            simulator_clock = "lockstep" if config.lockstep else "real time"
            raise RunConfigError(f"--{self.options.clock}: the simulator runs in {simulator_clock}; "
                                 "start both with the same clock (or leave the flight software's clock to auto)")
        if self.sim_config is None:
            self._event("INFO", "link.connected",
                        f"simulator scenario {config.scenario!r}: {config.sample_period_us} us, "
                        f"{'lockstep' if config.lockstep else f'real time x{config.speedup:g}'}")
        self.sim_config = config
        self.lockstep = config.lockstep

    def _on_lockstep_sample(self, message: mavlink.MAVLink_vfa_sensors_message) -> None:
        seq, time_us = int(message.seq), int(message.sim_time_us)
        if self.last_seq is not None and seq <= self.last_seq:
            if seq == self.last_seq and time_us == self.last_answer_time_us:
                self._resend_answer()
            else:
                self.counters["duplicates"] += 1
            return
        if self.last_step_us is not None and time_us <= self.last_step_us:
            self.counters["duplicates"] += 1
            return
        self._control_cycle(time_us, message, lockstep_flag=bool(message.flags & FLAG_LOCKSTEP))
        if message.flags & FLAG_END_OF_RUN:
            self.final_step_done = True

    def _on_lockstep_tick(self, message: mavlink.MAVLink_system_time_message) -> None:
        """A SYSTEM_TIME in lockstep: the simulator advanced one period without a sensor sample."""
        tick_us = int(message.time_boot_ms) * 1000
        if self.last_step_us is None:
            step_us = tick_us
        elif tick_us <= self.last_step_us:
            if self.last_answer_time_us == self.last_step_us:
                self._resend_answer()
            return
        else:
            step_us = self.last_step_us + self.period_us
        self._control_cycle(step_us, None, lockstep_flag=True)

    def _on_realtime_sample(self, message: mavlink.MAVLink_vfa_sensors_message) -> None:
        newest = self._newest_sample
        reference = newest.seq if newest is not None else self.last_seq
        if reference is not None and int(message.seq) <= reference:
            self.counters["duplicates"] += 1
            return
        if newest is not None:
            self.counters["samples_superseded"] += 1
        self._newest_sample = message

    @property
    def failsafe(self) -> bool:
        return self.watchdog.failsafe

    @property
    def missed_samples(self) -> int:
        return self.watchdog.missed_samples

    @property
    def last_measurement(self) -> Measurement | None:
        return self.watchdog.last_measurement

    @property
    def last_output(self) -> ControlOutput | None:
        return self.watchdog.last_output

    # -- the control cycle -------------------------------------------------------------------
    def _control_cycle(self, step_us: int, sample: mavlink.MAVLink_vfa_sensors_message | None, lockstep_flag: bool,
                       lateness_s: float | None = None, wall_period_s: float | None = None) -> None:
        """Rate groups of one base tick: control (commands, controller, answer, telemetry), telemetry, health."""
        started = time.monotonic()
        if self.first_step_s is None:
            self.first_step_s = started
        tick = self.counters["steps"]
        groups = self.schedule
        want_internals = groups.telemetry.due(tick)
        if self.command_server is not None:
            for command in self.command_server.take_due(step_us):
                self._apply_command(command, step_us)
        measurement = None
        if sample is not None:
            measurement = Measurement(float(sample.q), float(sample.eta), float(sample.az))
            if self.eta_cmd is None:
                self.eta_cmd = measurement.eta
            self.last_seq = int(sample.seq)
            self.last_sample_time_us = int(sample.sim_time_us)
            self.counters["samples_used"] += 1
        else:
            self.counters["steps_without_sample"] += 1
        decision = self.watchdog.step(measurement, self._commands(), with_internals=want_internals)
        if decision.left_failsafe:
            self._leave_failsafe(step_us)
        if decision.entered_failsafe:
            self._enter_failsafe(step_us)
        if decision.ran_failsafe_step and self.failsafe:
            self.counters["failsafe_steps"] += 1
        output = decision.output
        # The answer names what it answers: in lockstep the sample or clock tick of this step; in real
        # time a period without a new sample still answers the last sample (the simulator keeps the newest).
        answered_us = step_us if self.lockstep or sample is not None else self.last_sample_time_us
        computed = time.monotonic()
        self._send_answer(answered_us, output.surfaces, lockstep_flag)
        answered = time.monotonic()
        self.last_step_us = step_us
        self.next_step_time_us = step_us + self.period_us
        self.counters["steps"] += 1
        self.last_step_s = answered
        self._compute_time_us.add((computed - started) * 1e6)
        self._step_time_us.add((answered - started) * 1e6)
        if want_internals:
            self._last_internals = output.telemetry
        self._publish_control(step_us, output)
        finished = time.monotonic()
        wall_period = wall_period_s if wall_period_s is not None else self.period_s
        groups.control.record(finished - started, lateness_s, wall_period)
        for group, work in ((groups.telemetry, self._telemetry_group), (groups.health, self._health_group)):
            if group.due(tick):
                group_started = time.monotonic()
                work(step_us)
                jitter = None if lateness_s is None else lateness_s + (group_started - started)
                group.record(time.monotonic() - group_started, jitter, group.divisor * wall_period)
        if self.options.duration_s is not None and step_us >= self.options.duration_s * 1e6 - 0.5:
            self.end_requested = True
            self.end_reason = self.end_reason or f"--duration {self.options.duration_s:g} s reached"

    def _commands(self) -> Commands:
        eta_cmd = self.eta_cmd if self.eta_cmd is not None else self._table_mid_eta_rad
        return Commands(self.az_cmd, eta_cmd, self.adaptation_enabled)

    def _send_answer(self, step_us: int, surfaces: Any, lockstep_flag: bool) -> None:
        controls = mavlink_link.actuator_controls(*(float(value) for value in surfaces))
        flags = mavlink.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP if lockstep_flag else 0
        answer = self.endpoint.link.hil_actuator_controls_encode(step_us, controls, mavlink.MAV_MODE_FLAG_HIL_ENABLED,
                                                                 flags)
        self.endpoint.link.send(answer)
        self.last_answer = answer
        self.last_answer_time_us = step_us

    def _resend_answer(self) -> None:
        if self.last_answer is not None:
            self.endpoint.link.send(self.last_answer)  # packed again: new sequence number and signature
            self.counters["resent_answers"] += 1

    # -- commands, watchdog ------------------------------------------------------------------
    def _apply_command(self, command: AcceptedCommand, step_us: int) -> None:
        if command.channel == "az":
            self.az_cmd = float(command.value)
        elif command.channel == "eta":
            self.eta_cmd = float(command.value)
        elif command.channel == "mode":
            previous = self.controller.mode
            self.controller.set_mode(command.mode)
            if previous != self.controller.mode:
                self._event("NOTICE", "mode.change", f"controller mode {previous} -> {command.mode}", step_us)
        elif command.channel == "adaptation":
            self.adaptation_enabled = command.adaptation == "resume"
            self._event("NOTICE", f"adaptation.{command.adaptation}", f"adaptation {command.adaptation}", step_us)
        self.counters["commands_applied"] += 1
        self._event("INFO", "command.applied", f"command {command.command_id}: {command.describe()}", step_us)

    def _enter_failsafe(self, step_us: int) -> None:
        self.failsafe_reason = (f"no sensor sample for {self.missed_samples} control periods "
                                f"({self.missed_samples * self.period_s * 1e3:g} ms)")
        self.counters["failsafe_entries"] += 1
        self._event("WARNING", "failsafe.enter", f"{self.failsafe_reason}: trim surfaces, adaptation frozen", step_us)

    def _leave_failsafe(self, step_us: int) -> None:
        self.failsafe_reason = ""
        self.counters["failsafe_exits"] += 1
        self._event("NOTICE", "failsafe.exit", "sensor samples are back: control resumed", step_us)

    # -- telemetry ---------------------------------------------------------------------------
    def _publish_control(self, step_us: int, output: ControlOutput) -> None:
        publisher = self.telemetry.get("control")
        if publisher is None:
            return

        measurement = self.last_measurement
        tel = output.telemetry
        message = vfa_pb2.ControlTelemetry(
            sim_time_us=step_us, az_cmd=self.az_cmd, eta_cmd=self.eta_cmd or 0.0,
            mode=CONTROLLER_MODE_BY_NAME.get(self.controller.mode, 0), failsafe=self.failsafe,
            failsafe_reason=self.failsafe_reason, adaptation_frozen=self.failsafe or not self.adaptation_enabled
            or self.controller.mode == "baseline" or not tel.get("adapting", True),
            sensor_seq=self.last_seq or 0, missed_samples=self.missed_samples,
            schedule_eta=float(tel.get("eta_sched", 0.0)))
        if measurement is not None:
            message.az, message.eta, message.q = measurement.az, measurement.eta, measurement.q
        surfaces = output.surfaces
        cmd = message.surface_cmd
        cmd.d_ac, cmd.d_ao, cmd.d_ec, cmd.d_eo, cmd.thrust = (float(value) for value in surfaces)
        message.u_cmd.extend(float(value) for value in output.u)
        for field_name, key in (("u_baseline", "u_bl"), ("y", "y"), ("e_y", "e_y"), ("x_crm", "x_crm")):
            values = tel.get(key)
            if values is not None:
                getattr(message, field_name).extend(float(value) for value in values)
        if "y" in tel and "e_y" in tel:
            message.y_crm.extend(float(y) - float(e) for y, e in zip(tel["y"], tel["e_y"], strict=True))
        publisher.publish(message)

    def _telemetry_group(self, step_us: int) -> None:
        publisher = self.telemetry.get("adaptation")
        if publisher is None:
            return

        tel = self._last_internals
        norms = self.controller.adaptation_norms()   # always the current estimates, whatever step this is
        publisher.publish(vfa_pb2.Adaptation(
            sim_time_us=step_us, mode=CONTROLLER_MODE_BY_NAME.get(self.controller.mode, 0),
            frozen=self.failsafe or not self.adaptation_enabled or not tel.get("adapting", True),
            lambda_norm=norms["lambda_norm"], psi1_norm=norms.get("psi1_norm", norms.get("psi_norm", 0.0)),
            psi2_norm=norms.get("psi2_norm", 0.0), psi_m_norm=norms.get("psi_m_norm", 0.0)))

    def _health_group(self, step_us: int) -> None:
        if not self.telemetry:
            return

        now = time.monotonic()
        window_start_s, window_start_us = self._window_started
        elapsed = now - window_start_s
        realtime_factor = (step_us - window_start_us) / 1e6 / elapsed if elapsed > 0 else 0.0
        self._window_started = (now, step_us)
        timing = vfa_pb2.Timing(sim_time_us=step_us, clock=self._clock_mode(),
                                telemetry_dropped=self._telemetry_failed(), realtime_factor=realtime_factor)
        for group in self.schedule.groups:
            timing.rate_groups.add(**group.take_window())
        self.telemetry["timing"].publish(timing)
        self.telemetry["link"].publish(self._link_stats(step_us))
        self.telemetry["status"].publish(self.status_snapshot())

    def _link_stats(self, step_us: int) -> vfa_pb2.LinkStats:
        counters = self.endpoint.counters
        dropped = counters.dropped
        return vfa_pb2.LinkStats(
            sim_time_us=step_us, endpoint=self.endpoint.describe(), connected=self._link_up(),
            signing=self.endpoint.signing, rx_packets=counters.rx_packets, tx_packets=counters.tx_packets,
            dropped_malformed=dropped["malformed"], dropped_unsigned=dropped["unsigned"],
            dropped_bad_signature=dropped["bad_signature"], dropped_replayed=dropped["replayed"],
            dropped_foreign=dropped["foreign"], dropped_duplicate=self.counters["duplicates"],
            resends=self.counters["resent_answers"], timeouts=self.counters["steps_without_sample"])

    def _event(self, severity: str, code: str, text: str, step_us: int | None = None) -> None:
        publisher = self.telemetry.get("event")
        if publisher is None:
            return

        publisher.publish(vfa_pb2.Event(
            sim_time_us=self.next_step_time_us if step_us is None else step_us,
            severity=getattr(vfa_pb2, f"SEVERITY_{severity}"), source=PROCESS_NAME, code=code, text=text))

    def _telemetry_failed(self) -> int:
        return sum(publisher.failed for publisher in self.telemetry.values())

    def _clock_mode(self) -> int:
        if self.lockstep is None:
            return vfa_pb2.CLOCK_MODE_UNSPECIFIED
        return vfa_pb2.CLOCK_MODE_LOCKSTEP if self.lockstep else vfa_pb2.CLOCK_MODE_REALTIME

    def _link_up(self) -> bool:
        last = self.endpoint.last_accepted_s
        return last is not None and time.monotonic() - last < 2 * HEARTBEAT_INTERVAL_S

    def status_snapshot(self) -> vfa_pb2.Status:
        """The ``vfa.Status`` answered on ``vfa/fsw/status`` (called on a Zenoh thread: reads only)."""
        return vfa_pb2.Status(
            sim_time_us=self.last_step_us or 0, process=PROCESS_NAME, version=VERSION,
            mode=CONTROLLER_MODE_BY_NAME.get(self.controller.mode, 0), failsafe=self.failsafe,
            adaptation_frozen=self.failsafe or not self.adaptation_enabled, az_cmd=self.az_cmd,
            eta_cmd=self.eta_cmd or 0.0, clock=self._clock_mode(), rate_hz=self.options.rate_hz,
            link_up=self._link_up(), last_sensor_seq=self.last_seq or 0, gain_table_id=self.gain_table_id,
            uptime_s=time.monotonic() - self.started_s)

    # -- heartbeat, end ----------------------------------------------------------------------
    def _heartbeat_if_due(self) -> None:
        now = time.monotonic()
        if now < self._next_heartbeat_s or not self.endpoint.has_peer:  # TCP: say hello as soon as connected
            return
        self._next_heartbeat_s = now + HEARTBEAT_INTERVAL_S
        self._send_heartbeat()

    def _send_heartbeat(self, system_state: int | None = None) -> None:
        if system_state is None:
            system_state = mavlink.MAV_STATE_CRITICAL if self.failsafe else mavlink.MAV_STATE_ACTIVE
        self.endpoint.link.heartbeat_send(mavlink_link.FSW_MAV_TYPE, mavlink_link.FSW_AUTOPILOT,
                                          mavlink.MAV_MODE_FLAG_HIL_ENABLED, 0, system_state)

    def _should_end(self) -> bool:
        if self.stop_requested:
            self.end_reason = self.end_reason or "stopped by signal"
            return True
        if self.end_requested:
            return True
        timeout = self.options.link_timeout_s
        last = self.endpoint.last_accepted_s
        if timeout is not None and last is not None and time.monotonic() - last > timeout:
            self.end_reason = f"link lost: nothing heard from the simulator for {timeout:g} s"
            return True
        return False

    def _finish(self) -> None:
        self._send_heartbeat(mavlink.MAV_STATE_POWEROFF)
        self._event("INFO", "run.end", self.end_reason or "ended")
        if self.telemetry:
            self.telemetry["link"].publish(self._link_stats(self.last_step_us or 0))
            self.telemetry["status"].publish(self.status_snapshot())

    def close(self) -> None:
        """Undeclare the command server and the publishers, close the Zenoh session."""
        if self.command_server is not None:
            self.command_server.close()
        for publisher in self.telemetry.values():
            publisher.close()
        if self.session is not None:
            self.session.close()

    @property
    def lost_link(self) -> bool:
        """Whether the run ended because the simulator went silent (exit 1)."""
        return self.end_reason.startswith(("link lost", "no simulator"))

    def summary(self) -> dict[str, Any]:
        """The end-of-run record (``--summary-json``)."""
        control = self.schedule.control.run_summary()
        wall = (self.last_step_s - self.first_step_s) if self.first_step_s and self.last_step_s else 0.0
        sim_time_s = (self.last_step_us or 0) / 1e6
        return {
            "process": PROCESS_NAME,
            "clock": None if self.lockstep is None else ("lockstep" if self.lockstep else "realtime"),
            "rate_hz": self.options.rate_hz,
            "controller": self.options.controller,
            "final_mode": self.controller.mode,
            "gain_table_sha256": self.gain_table_id,
            "link": self.endpoint.describe(),
            "signing": self.endpoint.signing,
            "scenario": self.sim_config.scenario if self.sim_config else None,
            "end_reason": self.end_reason,
            "sim_time_s": sim_time_s,
            "wall_time_s": wall,
            "speed_factor": sim_time_s / wall if wall > 0 else None,
            **self.counters,
            "overruns": self.schedule.control.overruns,
            "skipped_ticks": self.schedule.skipped_ticks,
            "jitter_us": control["jitter_us"],
            "compute_time_us": _percentiles(self._compute_time_us.values),
            "step_time_us": _percentiles(self._step_time_us.values),
            "rate_groups": {group.name: group.run_summary() for group in self.schedule.groups},
            "dropped": {**self.endpoint.counters.dropped, "duplicate": self.counters["duplicates"]},
            "link_counters": self.endpoint.counters.to_dict(),
            "commands_accepted": self.command_server.accepted_count if self.command_server else 0,
            "commands_rejected": self.command_server.rejected_count if self.command_server else 0,
            "telemetry_failed": self._telemetry_failed(),
            "final_surfaces": [float(v) for v in self.last_output.surfaces] if self.last_output is not None else None,
            "failsafe_at_end": self.failsafe,
        }


def _percentiles(values: Sequence[float]) -> dict[str, float]:
    return {"p50": percentile(values, 0.5), "p99": percentile(values, 0.99), "max": max(values, default=0.0)}


def _package_version() -> str:
    try:
        return version("vfa-sitl")
    except PackageNotFoundError:
        return "unknown"


VERSION = _package_version()
