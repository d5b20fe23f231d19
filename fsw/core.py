"""The flight-software core: everything the flight software decides in one control period, with no
I/O and no clock (spec sitl.md, "Processes", "Failure behaviour").

It owns the set-points and their command application (``proto.channels``: one handler per channel),
the sensor watchdog and failsafe (``fsw.control.watchdog``), the controller step
(``fsw.control.flight_controller``) and their counters, and returns a typed :class:`CycleResult`
(surfaces, controller telemetry, events). The flight-software process (``fsw.flight_software``:
link, rate groups, publishing) and the in-process loop (``sitl.run.inprocess``) both drive this one
class, so the in-process run and the SITL fly the same thing by construction.

One cycle, in order: the commands due at the step apply (in their order); the sample, if any, goes
to the watchdog and the controller; with no sample the watchdog holds the last command or, from
the ``failsafe_periods``-th missed period, runs the failsafe step.

The in-process loop's compiled engine (``sitl.run.compiled_loop``) flies the stretches between discrete
events in machine code: it asks :meth:`FlightSoftwareCore.can_compile_next_period` first and hands
the periods flown back to :meth:`FlightSoftwareCore.record_compiled_periods`; every command, fault
and failsafe still goes through :meth:`FlightSoftwareCore.cycle`, and tests hold both engines equal.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from fsw.command_queue import AcceptedCommand
from fsw.control.flight_controller import (
    Commands,
    ControllerConfig,
    ControllerTelemetry,
    ControlOutput,
    FlightController,
    Measurement,
    resolve_adaptation,
)
from fsw.control.watchdog import SensorWatchdog
from proto.channels import (
    ADAPTATION_RESUME,
    CHANNEL_ADAPTATION,
    CHANNEL_AZ,
    CHANNEL_ETA,
    CHANNEL_ETA_RATE,
    CHANNEL_MODE,
    CHANNEL_SURFACE_LIMIT,
    CHANNELS,
    DEFAULT_COMMAND_LIMITS,
    CommandLimits,
)

if TYPE_CHECKING:
    from fsw.gain_table import GainPoint
    from fsw.run_config import RunOptions


class CoreConfigError(ValueError):
    """A gain table or set-point the core cannot fly with; names the field and the value."""


@dataclass(frozen=True)
class CoreEvent:
    """Something the flight software says on ``vfa/fsw/event`` (severity: a vfa.Severity name)."""

    severity: str
    code: str
    text: str
    sim_time_us: int


@dataclass
class CoreCounters:
    """What the core counts over a run (the process adds its link counters)."""

    steps: int = 0
    samples_used: int = 0
    steps_without_sample: int = 0
    failsafe_entries: int = 0
    failsafe_exits: int = 0
    failsafe_steps: int = 0
    commands_applied: int = 0


@dataclass(frozen=True)
class CycleResult:
    """One control period's decision."""

    step_us: int
    output: ControlOutput              # surfaces, u, controller telemetry
    measurement: Measurement | None    # the newest sample (this period's, or the last one held)
    events: tuple[CoreEvent, ...]

    @property
    def surfaces(self) -> np.ndarray:
        return self.output.surfaces


@dataclass
class SetPoints:
    """The ground-commanded state of the flight software."""

    az_cmd: float
    eta_cmd: float | None          # None until the first measured eta (or a command)
    adaptation_enabled: bool = True
    eta_fallback: float = 0.0      # flown while eta_cmd is None (the table's middle)


class FlightSoftwareCore:
    """Set-points, commands, watchdog, controller, failsafe: one :meth:`cycle` per control period."""

    def __init__(self, points: Sequence[GainPoint], controller_config: ControllerConfig, failsafe_periods: int,
                 az_cmd: float = 0.0, eta_cmd: float | None = None,
                 base_limits: CommandLimits = DEFAULT_COMMAND_LIMITS) -> None:
        if not points:
            raise CoreConfigError("--gains: the gain table has no points")
        self.controller = FlightController(points, controller_config)
        self.watchdog = SensorWatchdog(self.controller, failsafe_periods)
        self.period_s = self.controller.config.step_s
        self.limits = _table_limits(points, base_limits)
        self.setpoints = SetPoints(az_cmd, eta_cmd, True, 0.5 * (points[0].eta_rad + points[-1].eta_rad))
        self.counters = CoreCounters()
        self.failsafe_reason = ""
        self._events: list[CoreEvent] = []
        self._handlers: dict[str, Callable[[AcceptedCommand, int], None]] = {
            CHANNEL_AZ: self._set_az, CHANNEL_ETA: self._set_eta, CHANNEL_MODE: self._set_mode,
            CHANNEL_ADAPTATION: self._set_adaptation, CHANNEL_ETA_RATE: self._set_eta_rate,
            CHANNEL_SURFACE_LIMIT: self._set_surface_limit,
        }
        missing = [c.name for c in CHANNELS if c.name not in self._handlers]
        if missing:
            raise CoreConfigError(f"command channels without a handler in the core: {', '.join(missing)}")

    # -- the period --------------------------------------------------------------------------
    def cycle(self, step_us: int, measurement: Measurement | None, commands: Iterable[AcceptedCommand] = (),
              with_internals: bool = True) -> CycleResult:
        """One control period at simulation time ``step_us`` (``measurement`` None: no new sample)."""
        for command in commands:
            self.apply(command, step_us)
        if measurement is not None:
            if self.setpoints.eta_cmd is None:
                self.setpoints.eta_cmd = measurement.eta
            self.counters.samples_used += 1
        else:
            self.counters.steps_without_sample += 1
        decision = self.watchdog.step(measurement, self.commands(), with_internals=with_internals)
        if decision.left_failsafe:
            self.failsafe_reason = ""
            self.counters.failsafe_exits += 1
            self._event("NOTICE", "failsafe.exit", "sensor samples are back: control resumed", step_us)
        if decision.entered_failsafe:
            missed = self.watchdog.missed_samples
            self.failsafe_reason = (f"no sensor sample for {missed} control periods "
                                    f"({missed * self.period_s * 1e3:g} ms)")
            self.counters.failsafe_entries += 1
            self._event("WARNING", "failsafe.enter", f"{self.failsafe_reason}: trim surfaces, adaptation frozen",
                        step_us)
        if decision.ran_failsafe_step and self.failsafe:
            self.counters.failsafe_steps += 1
        self.counters.steps += 1
        events, self._events = tuple(self._events), []
        return CycleResult(step_us, decision.output, self.watchdog.last_measurement, events)

    def commands(self) -> Commands:
        """The set-points the controller flies this period."""
        sp = self.setpoints
        return Commands(sp.az_cmd, sp.eta_cmd if sp.eta_cmd is not None else sp.eta_fallback, sp.adaptation_enabled)

    # -- commands ----------------------------------------------------------------------------
    def apply(self, command: AcceptedCommand, step_us: int) -> None:
        """Apply one validated command (``fsw.command_queue.validate_command``) at ``step_us``."""
        self._handlers[command.channel](command, step_us)
        self.counters.commands_applied += 1
        self._event("INFO", "command.applied", f"command {command.command_id}: {command.describe()}", step_us)

    def _set_az(self, command: AcceptedCommand, step_us: int) -> None:
        self.setpoints.az_cmd = float(command.value)

    def _set_eta(self, command: AcceptedCommand, step_us: int) -> None:
        self.setpoints.eta_cmd = float(command.value)

    def _set_mode(self, command: AcceptedCommand, step_us: int) -> None:
        previous = self.controller.mode
        self.controller.set_mode(str(command.value))
        if previous != self.controller.mode:
            self._event("NOTICE", "mode.change", f"controller mode {previous} -> {command.value}", step_us)

    def _set_adaptation(self, command: AcceptedCommand, step_us: int) -> None:
        self.setpoints.adaptation_enabled = command.value == ADAPTATION_RESUME
        self._event("NOTICE", f"adaptation.{command.value}", f"adaptation {command.value}", step_us)

    def _set_eta_rate(self, command: AcceptedCommand, step_us: int) -> None:
        controller = self.controller
        controller.config = replace(controller.config, trim_reference_rate_rad_s=float(command.value)).validate()

    def _set_surface_limit(self, command: AcceptedCommand, step_us: int) -> None:
        controller = self.controller
        controller.config = replace(controller.config, surface_limit_rad=float(command.value)).validate()

    def _event(self, severity: str, code: str, text: str, step_us: int) -> None:
        self._events.append(CoreEvent(severity, code, text, step_us))

    # -- compiled stretches (the in-process engine "compiled", sitl.run.compiled_loop) ------------
    def can_compile_next_period(self) -> bool:
        """Whether the next periods may be flown by a compiled stretch: past the first sample (eta
        command known), no sample missed, not failed safe (every law is compiled: rd2, the baseline and,
        since project issue 26, rd1). A stretch holds no discrete event: commands and faults end it and
        run through :meth:`cycle`."""
        watchdog = self.watchdog
        return (self.setpoints.eta_cmd is not None and not self.failsafe and not watchdog.missed_samples
                and watchdog.last_output is not None)

    def record_compiled_periods(self, periods: int, last_measurement: Measurement,
                                last_output: ControlOutput) -> None:
        """Account for ``periods`` control periods a compiled stretch flew, each with a sample and
        no command or event (what :meth:`cycle` would have counted), and hold its last sample and
        output as the watchdog's."""
        self.counters.steps += periods
        self.counters.samples_used += periods
        self.watchdog.record_periods(last_measurement, last_output)

    # -- state -------------------------------------------------------------------------------
    def adaptation_frozen_for(self, telemetry: ControllerTelemetry) -> bool:
        """Whether the adaptive laws were frozen in the period of ``telemetry`` (``vfa/fsw/control``,
        ``vfa/fsw/adaptation``): :attr:`adaptation_frozen`, the baseline mode, or the law itself not
        adapting (frozen at saturation, a held output)."""
        return self.adaptation_frozen or not self.controller.mode_entry.adapts or not telemetry.adapting

    @property
    def failsafe(self) -> bool:
        return self.watchdog.failsafe

    @property
    def missed_samples(self) -> int:
        return self.watchdog.missed_samples

    @property
    def adaptation_frozen(self) -> bool:
        """Frozen by the failsafe or by a ground command (``vfa.Status``; per period:
        :meth:`adaptation_frozen_for`)."""
        return self.failsafe or not self.setpoints.adaptation_enabled

    @property
    def last_output(self) -> ControlOutput | None:
        return self.watchdog.last_output


def core_from_run_options(points: Sequence[GainPoint], options: RunOptions) -> FlightSoftwareCore:
    """The core a ``vfa-fsw run`` with ``options`` flies: the one construction shared by the process
    (``fsw.flight_software``) and the log replay (``fsw.replay``), so that a replay cannot drift from the
    process. The adaptation parameters are the table's with ``options.adaptation`` applied (issue 23).
    ValueError (``CoreConfigError``, the controller's or the override's) names the field and the value."""
    adaptation = resolve_adaptation(points, None, options.adaptation, "--adaptation")
    config = ControllerConfig(rate_hz=options.rate_hz, mode=options.controller, engine=options.engine,
                              adaptation=adaptation)
    return FlightSoftwareCore(points, config, options.failsafe_periods, options.az_cmd_ft_s2, options.eta_cmd_rad)


def _table_limits(points: Sequence[GainPoint], base: CommandLimits) -> CommandLimits:
    """The command limits with eta narrowed to the table's dihedral range (the gains are not
    extrapolated); ``CoreConfigError`` if nothing is left."""
    etas_deg = [math.degrees(point.eta_rad) for point in points]
    low, high = base.of(CHANNEL_ETA)
    if max(low, min(etas_deg)) > min(high, max(etas_deg)):
        raise CoreConfigError(f"--gains: the table's dihedral range {min(etas_deg):g}..{max(etas_deg):g} deg is "
                              f"outside the command limits [{low:g}, {high:g}] deg")
    return base.narrowed(CHANNEL_ETA, min(etas_deg), max(etas_deg))

