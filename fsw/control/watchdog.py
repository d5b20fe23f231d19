"""Sensor-loss watchdog of the flight software (spec sitl.md, "Failure behaviour": no sensor data
for a few periods -> failsafe, said on telemetry, recovery when data returns).

One rule, used by the flight-software process (`fsw/flight_software.py`) and by the in-process loop
(`sitl/run/inprocess.py`) so both fly the same thing: a control period without a new sample holds the
last surface command; from the ``failsafe_periods``-th missed period on, the controller runs its
failsafe step (trim surfaces, adaptation frozen, integrators held) until a sample returns. Before
the first output exists, a missed period runs the failsafe step at once (there is nothing to hold).
"""

from __future__ import annotations

from dataclasses import dataclass

from fsw.control.flight_controller import Commands, ControlOutput, FlightController, Measurement


@dataclass(frozen=True)
class WatchdogStep:
    output: ControlOutput
    entered_failsafe: bool = False
    left_failsafe: bool = False
    ran_failsafe_step: bool = False


class SensorWatchdog:
    def __init__(self, controller: FlightController, failsafe_periods: int):
        if isinstance(failsafe_periods, bool) or not isinstance(failsafe_periods, int) or failsafe_periods < 1:
            raise ValueError(f"failsafe_periods must be an integer >= 1, got {failsafe_periods!r}")
        self.controller = controller
        self.failsafe_periods = failsafe_periods
        self.missed_samples = 0
        self.failsafe = False
        self.last_measurement: Measurement | None = None
        self.last_output: ControlOutput | None = None

    def record_periods(self, last_measurement: Measurement, last_output: ControlOutput) -> None:
        """Periods flown elsewhere (a compiled stretch, ``fsw.core``), each with a sample: none missed,
        the last sample and output held."""
        self.missed_samples = 0
        self.last_measurement = last_measurement
        self.last_output = last_output

    def step(self, measurement: Measurement | None, commands: Commands, with_internals: bool = True) -> WatchdogStep:
        """One control period; ``measurement`` is None when no new sample arrived."""
        if measurement is not None:
            self.missed_samples = 0
            left = self.failsafe
            self.failsafe = False
            self.last_measurement = measurement
            output = self.controller.step(measurement, commands, failsafe=False, with_internals=with_internals)
            self.last_output = output
            return WatchdogStep(output, left_failsafe=left)
        self.missed_samples += 1
        if self.missed_samples >= self.failsafe_periods or self.last_output is None:
            entered = not self.failsafe and self.missed_samples >= self.failsafe_periods
            if entered:
                self.failsafe = True
            fallback = self.last_measurement or Measurement(0.0, commands.eta_cmd, 0.0)
            output = self.controller.step(fallback, commands, failsafe=True)
            self.last_output = output
            return WatchdogStep(output, entered_failsafe=entered, ran_failsafe_step=True)
        return WatchdogStep(self.last_output)   # hold the last command until the watchdog decides
