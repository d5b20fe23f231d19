"""`vfa-sim serve`: the simulator process, MAVLink server of the SITL (spec sitl.md, "Processes",
"MAVLink link"; process contract docs/sitl-processes.md; wire contract docs/sitl-contracts.md).

It flies the scenario's plant (``simulator.scenario_plant.build_plant``, float64 throughout), one
control period h at a time, in the order of the in-process loop (``sitl/run/inprocess.py``):

  1. the faults due at t are applied (``simulator.faults``) and the sensors sampled;
  2. the sample goes to the flight software (VFA_SENSORS, float32 on the wire) - or, while a
     ``link_drop`` is active, it is not sent;
  3. the flight software's HIL_ACTUATOR_CONTROLS is applied: lockstep waits for the one that
     answers this sample, real time takes the newest at the next period;
  4. the plant integrates over [t, t + h] with that command held.

Lockstep (default): the plant advances only when the answer to the last sample has arrived; over
UDP the sample is re-sent (flag RESEND, same seq) after ``--resend-timeout`` and answers for other
times are dropped as duplicates, so a lost datagram neither stalls nor changes the run. While a
``link_drop`` is active the simulator keeps the lockstep clock going with SYSTEM_TIME ticks (no
sensor data, ``time_boot_ms`` = simulation time), which the flight software answers like samples;
its watchdog then sees the missing samples period by period, as it would in real time.

Real time (``--realtime``): samples leave at t0 + k h / speedup of the wall clock whatever the
flight software does; the newest answer received before a period's deadline is held over it.

The run ends at the scenario duration: the last sample carries END_OF_RUN, then HEARTBEAT with
MAV_STATE_POWEROFF is sent (also on SIGTERM/SIGINT). Plant truth goes to ``vfa/sim/truth`` every
period, fault and run events to ``vfa/sim/event``, link counters to ``vfa/sim/link`` at 1 Hz.
Nothing is written to stdout; ``--summary-json FILE`` writes the end-of-run record.

Liveness and hostile answers (docs/sitl-processes.md, "Signing and liveness"): once the flight
software has been heard, nothing accepted from it for ``--peer-timeout`` ends the run, lockstep and
real time, with ``link.peer_lost``, summary ``peer_lost`` and exit ``EXIT_PEER_LOST`` (a flight
software whose last packet was its POWEROFF heartbeat ended the run itself: exit 0). A
HIL_ACTUATOR_CONTROLS with a non-finite value is refused (``non_finite_controls``, event
``link.non_finite_controls``): the plant holds the last good command, and in lockstep the pending
sample counts as answered with it, so the run neither stalls nor aborts.

This module is the process: the clock (lockstep and real-time loops), the wiring and the end-of-run
record. What the plant does each period is ``simulator.core.SimulatorCore``; the MAVLink side of the
lockstep protocol is ``simulator.link.SimulatorLink``; the Zenoh publishing is
``simulator.telemetry``. The command line is ``simulator.serve_cli``.
"""


from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Any

from proto.generated import vfa_mavlink as mavlink
from proto.generated import vfa_pb2
from proto.lockstep import MAX_POLL_S, ResendTimer, link_up
from proto.mavlink_endpoint import MavlinkEndpoint, link_stats
from proto.realtime import SLACK_MARGIN_S, GcControl, RealtimeRequest, RealtimeSetup, setup_realtime, sleep_until
from proto.scenario import Scenario
from simulator.core import (
    PendingSample,
    ServeConfigError,
    ServeOptions,
    SimulatorCore,
    SimulatorCounters,
    check_lockstep_faults,
    control_period_us,
    percentiles_us,
)
from simulator.link import SimulatorLink
from simulator.plant import Plant
from simulator.telemetry import PROCESS_NAME, SimulatorTelemetry, truth_message

# ``simulator.serve_cli`` imports the run's options and checks from here (the process's interface).
__all__ = ["FSW_ENDED", "PEER_LOST_PREFIX", "PROCESS_NAME", "ServeConfigError", "ServeOptions", "SimulatorProcess",
           "SimulatorTelemetry", "WallBreakdown", "check_lockstep_faults", "control_period_us"]

LINK_STATS_INTERVAL_S = 1.0
PEER_LOST_PREFIX = "peer lost"
FSW_ENDED = "the flight software ended the run"
NO_FSW_PREFIX = "no flight software"   # how the end reason starts when none was heard (``_wait_for_fsw``)


@dataclass
class WallBreakdown:
    """Lockstep: where the wall time of the run goes, seconds (``wall_breakdown_s`` of the summary)."""

    plant: float = 0.0                # Plant.advance
    sample_and_send: float = 0.0      # sampling the sensors and sending VFA_SENSORS
    truth: float = 0.0                # publishing the truth on Zenoh
    waiting_for_answer: float = 0.0   # until the flight software's answer arrived


class SimulatorProcess:
    """One scenario run of the simulator process (``telemetry`` None: no Zenoh): the core, the link
    and the telemetry driven by the lockstep or the real-time clock."""

    def __init__(self, scenario: Scenario, options: ServeOptions, endpoint: MavlinkEndpoint,
                 telemetry: SimulatorTelemetry | None) -> None:
        self.scenario = scenario
        self.options = options
        self.endpoint = endpoint
        self.telemetry = telemetry
        self.stop_requested = False
        self.core = SimulatorCore(scenario, options.lockstep, self._event, options.actuator_tau_s,
                                  engine=options.engine)
        self.link = SimulatorLink(endpoint, options, self.core, self._event)
        self.end_reason = ""
        self.peer_lost = False
        self.final_answer_received = False
        self.run_started_s: float | None = None
        self.run_ended_s: float | None = None
        self._next_link_stats_s = 0.0
        self.realtime_request: RealtimeRequest | None = None   # real time: the setup to ask for (None: none)
        self.realtime: RealtimeSetup | None = None              # what it obtained
        self.gc_control = GcControl()
        # lockstep: where the wall time of the run goes (summary), seconds
        self.wall_breakdown_s = WallBreakdown()

    # -- the core's state, read where the process used to hold it ---------------------------
    @property
    def plant(self) -> Plant:
        return self.core.plant

    @property
    def counters(self) -> SimulatorCounters:
        return self.core.counters

    @property
    def sim_time_us(self) -> int:
        return self.core.sim_time_us

    @sim_time_us.setter
    def sim_time_us(self, value: int) -> None:
        self.core.sim_time_us = value

    @property
    def _newest_controls(self) -> tuple[float, float, float, float, float]:
        """Real time: the command the plant holds over the next period (the link's newest answer)."""
        return self.link.newest_controls

    # -- entry point -------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        """Wait for the flight software, fly the scenario, say the run is over; the summary."""
        if self._wait_for_fsw():
            self.link.state = mavlink.MAV_STATE_ACTIVE
            self.run_started_s = time.monotonic()
            self.link.send_heartbeat()
            self.link.send_config()
            self._event(vfa_pb2.SEVERITY_INFO, "run.start",
                        f"scenario {self.scenario.name}: {self.scenario.duration_s:g} s, "
                        f"{'lockstep' if self.options.lockstep else 'real time'}")
            if self.options.lockstep:
                self._run_lockstep()
            else:
                self._run_realtime()
        self.run_ended_s = time.monotonic()
        self._finish()
        return self.summary()

    def request_stop(self) -> None:
        """Ask the run to end at the next wait (signal handler)."""
        self.stop_requested = True

    # -- waiting for the flight software -----------------------------------------------------
    def _wait_for_fsw(self) -> bool:
        deadline = None if self.options.connect_timeout_s is None else time.monotonic() + self.options.connect_timeout_s
        while not self.stop_requested:
            self._periodic()
            for message in self.endpoint.poll(MAX_POLL_S):
                self.link.handle(message, None)
            if self.endpoint.has_peer and self.link.fsw_connected:
                return True
            if deadline is not None and time.monotonic() > deadline:
                self.end_reason = (f"no flight software on {self.endpoint.describe()} within "
                                   f"{self.options.connect_timeout_s:g} s")
                return False
        self.end_reason = "stopped by signal before the flight software connected"
        return False

    # -- lockstep ----------------------------------------------------------------------------
    def _run_lockstep(self) -> None:
        pacing = self.options.wall_pacing
        for k in range(self.core.n_steps + 1):
            if pacing is not None:
                self._pump_until(self.run_started_s + k * self.core.period_s / pacing, None)
                if self.peer_gone:
                    return
            started = time.monotonic()
            pending = self._sample(k)
            self.link.send_pending(pending, resend=False)
            sent = time.monotonic()
            self._publish_truth(pending)
            published = time.monotonic()
            answered = self._await_answer(pending)
            waited = time.monotonic()
            self.wall_breakdown_s.sample_and_send += sent - started
            self.wall_breakdown_s.truth += published - sent
            self.wall_breakdown_s.waiting_for_answer += waited - published
            if not answered:
                return
            if k == self.core.n_steps:
                self.end_reason = "scenario duration reached"
                return
            advanced = self._advance(pending.controls)
            self.wall_breakdown_s.plant += time.monotonic() - waited
            if not advanced:
                return
        self.end_reason = "scenario duration reached"

    def _await_answer(self, pending: PendingSample) -> bool:
        """Wait for the answer to ``pending``, re-sending it; False if the run must end without it."""
        timer = ResendTimer.start(time.monotonic(), self.options.resend_timeout_s, pending.final,
                                  self.options.end_timeout_s)
        while not self.stop_requested:
            self._periodic()
            for message in self.endpoint.poll(timer.wait_s(time.monotonic())):
                self.link.handle(message, pending)
            if pending.answered:
                if pending.final:
                    self.final_answer_received = True
                return True
            if self._peer_went_silent():
                return False
            now = time.monotonic()
            if timer.gave_up(now):
                self.end_reason = (f"scenario duration reached (no answer to the final sample within "
                                   f"{self.options.end_timeout_s:g} s)")
                return False
            if timer.resend_due(now):
                self.link.send_pending(pending, resend=True)
                self.counters.resends += 1
        self.end_reason = "stopped by signal"
        return False

    # -- real time ---------------------------------------------------------------------------
    def _run_realtime(self) -> None:
        """Samples on the wall clock; first the real-time setup (``proto.realtime``, fallbacks reported),
        then per period: receive until ``spin_us`` before the deadline, spin to it, sample and send, and
        collect garbage in the slack."""
        pacing = self.options.wall_pacing or 1.0
        period_wall_s = self.core.period_s / pacing
        pending: PendingSample | None = None
        spin_s = self._setup_realtime(period_wall_s)
        self.run_started_s = time.monotonic()   # the clock starts after the set-up: no burst of late first samples
        for k in range(self.core.n_steps + 1):
            deadline = self.run_started_s + k * period_wall_s
            self._pump_until(deadline - spin_s, pending)
            if spin_s > 0 and not self.stop_requested:
                sleep_until(deadline, spin_s)
            if self.stop_requested:
                self.end_reason = "stopped by signal"
                return
            if self.peer_gone:
                return
            if time.monotonic() - deadline > period_wall_s:
                self.counters.late_periods += 1
            if k > 0:
                self.link.answered_sample_us = self.link.newest_answer_us
                if not self._advance(self.link.newest_controls):
                    return
            pending = self._sample(k)
            if pending.measurement is not None:
                self.link.send_pending(pending, resend=False)
            self._publish_truth(pending)
            self.gc_control.collect_in_slack(deadline + period_wall_s - spin_s - time.monotonic() - SLACK_MARGIN_S)
        self.gc_control.stop()
        if pending is not None and pending.measurement is not None:
            self._pump_until(time.monotonic() + min(self.options.end_timeout_s, 10 * period_wall_s), pending,
                             until_answered=True, watch_peer=False)
            self.final_answer_received = pending.answered
        self.end_reason = "scenario duration reached"

    def _setup_realtime(self, period_wall_s: float) -> float:
        """The real-time setup asked for (stderr and ``realtime.fallback`` events for what fell back); the spin (s)."""
        if self.realtime_request is None:
            return 0.0
        import sys

        self.realtime = setup = setup_realtime(self.realtime_request, self.gc_control)
        self._event(vfa_pb2.SEVERITY_INFO, "realtime.setup", f"real time: {setup.describe()}")
        for reason in setup.fallback_reasons:
            print(f"vfa-sim serve: real time: fell back: {reason}", file=sys.stderr)
            self._event(vfa_pb2.SEVERITY_WARNING, "realtime.fallback", reason)
        return min(setup.spin_us / 1e6, 0.5 * period_wall_s)

    def _pump_until(self, deadline_s: float, pending: PendingSample | None, until_answered: bool = False,
                    watch_peer: bool = True) -> None:
        """Receive and handle packets until the wall-clock ``deadline_s`` (or the answer, if asked; or,
        with ``watch_peer``, until the flight software is gone: ``peer_gone``)."""
        while not self.stop_requested:
            self._periodic()
            remaining = deadline_s - time.monotonic()
            if remaining <= 0:
                return
            for message in self.endpoint.poll(min(MAX_POLL_S, remaining)):
                self.link.handle(message, pending)
            if until_answered and pending is not None and pending.answered:
                return
            if watch_peer and self._peer_went_silent():
                return

    @property
    def never_heard(self) -> bool:
        """Whether the run ended because no flight software was heard within ``--connect-timeout``
        (exit 1; ``proto.process_bootstrap``, project issue 26, item 8)."""
        return self.end_reason.startswith(NO_FSW_PREFIX)

    @property
    def peer_gone(self) -> bool:
        """Whether the run ends because the flight software is gone (lost, or ended by its POWEROFF)."""
        return self.peer_lost or self.end_reason.startswith(FSW_ENDED)

    def _peer_went_silent(self) -> bool:
        """Once heard, nothing accepted from the flight software for ``--peer-timeout``: the run ends,
        "peer lost" (``link.peer_lost``, exit 4), or, when its last packet was its POWEROFF heartbeat,
        ended by the flight software (exit 0). True if so (``end_reason`` set)."""
        if self.peer_gone:
            return True
        timeout_s = self.options.peer_timeout_s
        if not self.link.peer_silent(time.monotonic()):
            return False
        if self.link.fsw_last_was_poweroff:
            self.end_reason = f"{FSW_ENDED} (HEARTBEAT POWEROFF, then silent for {timeout_s:g} s)"
            return True
        self.peer_lost = True
        self.end_reason = (f"{PEER_LOST_PREFIX}: nothing accepted from the flight software on "
                           f"{self.endpoint.describe()} for {timeout_s:g} s at t = {self.sim_time_us / 1e6:g} s")
        self._event(vfa_pb2.SEVERITY_ERROR, "link.peer_lost", self.end_reason)
        return True

    # -- one period --------------------------------------------------------------------------
    def _sample(self, k: int) -> PendingSample:
        """Faults due at t_k, sensor sample, what to send for it (``SimulatorCore.sample``)."""
        return self.core.sample(k)

    def _advance(self, controls: tuple[float, float, float, float, float] | None) -> bool:
        """Integrate one period with ``controls`` held; False (run over, ``run.abort``) on a non-finite
        command or state or the plant out of the envelope (``SimulatorCore.advance``)."""
        reason = self.core.advance(controls)
        if reason is None:
            return True
        self.end_reason = reason
        self._event(vfa_pb2.SEVERITY_ERROR, "run.abort", self.end_reason)
        return False

    def _handle_answer(self, message: mavlink.MAVLink_message, pending: PendingSample | None) -> None:
        """One HIL_ACTUATOR_CONTROLS (``SimulatorLink.handle_answer``)."""
        self.link.handle_answer(message, pending)

    # -- periodic, on the wall clock ---------------------------------------------------------
    def _periodic(self) -> None:
        now = time.monotonic()
        self.link.heartbeat_if_due(now, self.run_started_s is not None)
        if now >= self._next_link_stats_s:
            self._next_link_stats_s = now + LINK_STATS_INTERVAL_S
            self._publish_link_stats()

    # -- telemetry ---------------------------------------------------------------------------
    def _publish_truth(self, pending: PendingSample) -> None:
        if self.telemetry is None:
            return
        self.telemetry.truth.publish(truth_message(self.core.plant, pending.sim_time_us, max(self.core.seq - 1, 0),
                                                   self.link.answered_sample_us, self.core.active_kinds))

    def _publish_link_stats(self) -> None:
        if self.telemetry is None:
            return
        connected = link_up(self.endpoint.last_accepted_s, time.monotonic())
        self.telemetry.link.publish(link_stats(self.endpoint, self.sim_time_us, connected, self.counters.duplicates,
                                               self.counters.resends, timeouts=self.counters.resends))

    def _event(self, severity: int, code: str, text: str) -> None:
        if self.telemetry is None:
            return
        self.telemetry.event(self.sim_time_us, severity, code, text)

    # -- the end -----------------------------------------------------------------------------
    def _finish(self) -> None:
        self.link.send_poweroff()
        self._event(vfa_pb2.SEVERITY_INFO, "run.end", self.end_reason)
        self._publish_link_stats()

    def summary(self) -> dict[str, Any]:
        """The end-of-run record (``--summary-json``)."""
        started, ended = self.run_started_s, self.run_ended_s
        wall = (ended - started) if started is not None and ended is not None else 0.0
        sim_time_s = self.sim_time_us / 1e6
        return {
            "process": PROCESS_NAME,
            "scenario": self.scenario.name,
            "clock": "lockstep" if self.options.lockstep else "realtime",
            "engine": self.plant.engine,
            "speedup": self.options.wall_pacing,
            "link": self.endpoint.describe(),
            "signing": self.endpoint.signing,
            "end_reason": self.end_reason,
            "peer_lost": self.peer_lost,
            "completed": self.end_reason.startswith("scenario duration reached"),
            "final_answer_received": self.final_answer_received,
            "control_period_us": self.core.period_us,
            "sim_time_s": sim_time_s,
            "plant_time_s": self.plant.time_s,
            "wall_time_s": wall,
            "speed_factor": sim_time_s / wall if wall > 0 else None,
            **{name: getattr(self.counters, name) for name in SimulatorCounters.__dataclass_fields__},
            "link_counters": self.endpoint.counters.to_dict(),
            "wall_breakdown_s": asdict(self.wall_breakdown_s) if self.options.lockstep else None,
            "plant_step_us": percentiles_us(self.core.plant_step_us),
            "final_state": list(self.plant.state),
            "trajectory_sha256": self.core.trajectory.hexdigest(),
        }
