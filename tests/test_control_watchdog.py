"""fsw/control/watchdog.py: the sensor watchdog (hold, failsafe, recovery)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from fsw.control.flight_controller import Commands, ControllerConfig, FlightController


def test_sensor_watchdog_holds_then_fails_safe_then_recovers(small_points, trim_sample):
    from fsw.control.watchdog import SensorWatchdog

    meas, pt = trim_sample
    fc = FlightController(small_points, ControllerConfig(mode="rd2"))
    dog = SensorWatchdog(fc, failsafe_periods=5)
    cmd = Commands(-1.0, meas.eta, True)
    first = dog.step(dataclasses.replace(meas, az=0.4), cmd)
    assert not first.entered_failsafe and not dog.failsafe
    for k in range(1, 5):   # periods 1-4 without a sample: the last command is held
        held = dog.step(None, cmd)
        assert held.output is first.output and not dog.failsafe, k
    entered = dog.step(None, cmd)   # the 5th: failsafe
    assert entered.entered_failsafe and dog.failsafe and entered.ran_failsafe_step
    np.testing.assert_array_equal(entered.output.surfaces, pt.trim_input)
    back = dog.step(meas, cmd)
    assert back.left_failsafe and not dog.failsafe and dog.missed_samples == 0
    with pytest.raises(ValueError, match="failsafe_periods"):
        SensorWatchdog(fc, 0)
