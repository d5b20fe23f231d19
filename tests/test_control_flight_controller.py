"""fsw/control/flight_controller.py: the controllers as pure step functions (trim, failsafe, freeze,
surface limit and anti-windup, mode switch, configuration)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from fsw.control.flight_controller import Commands, ControllerConfig, FlightController, Measurement
from fsw.control.laws import AdaptationConfig


def test_at_trim_with_zero_commands_the_controller_holds_trim(small_points, trim_sample):
    meas, pt = trim_sample
    fc = FlightController(small_points, ControllerConfig(engine="python", mode="rd2"))
    for _ in range(100):
        out = fc.step(meas, Commands(0.0, meas.eta, True))
    np.testing.assert_allclose(out.surfaces, pt.trim_input, atol=1e-12)


def test_failsafe_commands_trim_and_freezes_adaptation(small_points, trim_sample):
    meas, pt = trim_sample
    fc = FlightController(small_points, ControllerConfig(engine="python", mode="rd2"))
    for _ in range(50):
        fc.step(dataclasses.replace(meas, az=0.3), Commands(-1.0, meas.eta, True))
    psi_before = fc.rd2_state.psi_lambda.copy()
    w_before = (fc.w_eta, fc.w_az)
    out = fc.step(dataclasses.replace(meas, az=0.3), Commands(-1.0, meas.eta, True), failsafe=True)
    np.testing.assert_array_equal(out.surfaces, pt.trim_input)
    assert out.telemetry.failsafe is True
    np.testing.assert_array_equal(fc.rd2_state.psi_lambda, psi_before)
    assert (fc.w_eta, fc.w_az) == w_before


def test_adaptation_freeze_holds_the_estimates(small_points, trim_sample):
    meas, _ = trim_sample
    fc = FlightController(small_points, ControllerConfig(engine="python", mode="rd2"))
    for _ in range(20):
        fc.step(dataclasses.replace(meas, az=0.3), Commands(-1.0, meas.eta, True))
    frozen = fc.rd2_state.psi_lambda.copy()
    for _ in range(20):
        out = fc.step(dataclasses.replace(meas, az=0.3), Commands(-1.0, meas.eta, False))
    assert out.telemetry.adapting is False
    np.testing.assert_array_equal(fc.rd2_state.psi_lambda, frozen)
    fc.step(dataclasses.replace(meas, az=0.3), Commands(-1.0, meas.eta, True))
    assert not np.array_equal(fc.rd2_state.psi_lambda, frozen)


def test_surface_limit_and_anti_windup(small_points, trim_sample):
    meas, pt = trim_sample
    limit = math.radians(2.0)
    fc = FlightController(small_points, ControllerConfig(engine="python", mode="baseline", surface_limit_rad=limit))
    saturated_steps = 0
    for _ in range(3000):
        out = fc.step(dataclasses.replace(meas, az=5.0), Commands(-4.0, meas.eta, True))
        assert np.all(np.abs(out.surfaces[1:3]) <= limit + 1e-12)
        saturated_steps += out.telemetry.saturated
    assert saturated_steps > 0
    # Conditional integration: the A_z integrator stops growing once the command saturates.
    w_after = fc.w_az
    for _ in range(200):
        out = fc.step(dataclasses.replace(meas, az=5.0), Commands(-4.0, meas.eta, True))
    assert out.telemetry.saturated, "a 9 ft/s^2 error held for 32 s must saturate a 2 deg surface"
    assert fc.w_az == w_after


def test_mode_switch_keeps_the_crm_state(small_points, trim_sample):
    meas, _ = trim_sample
    fc = FlightController(small_points, ControllerConfig(engine="python", mode="rd2"))
    for _ in range(30):
        fc.step(dataclasses.replace(meas, az=0.2), Commands(-1.0, meas.eta, True))
    crm = fc.rd2_state.crm_state.copy()
    fc.set_mode("rd1")
    np.testing.assert_array_equal(fc.rd1_state.crm_state[:6], crm[:6])
    np.testing.assert_array_equal(fc.rd1_state.crm_state[6:], crm[8:10])
    fc.set_mode("baseline")
    np.testing.assert_array_equal(fc.rd2_state.psi_lambda[:2], np.eye(2))
    with pytest.raises(ValueError, match="mode must be one of"):
        fc.set_mode("pid")


def test_bad_controller_configuration_is_refused(small_points):
    with pytest.raises(ValueError, match="controller.rate_hz"):
        FlightController(small_points, ControllerConfig(engine="python", rate_hz=float("nan")))
    with pytest.raises(ValueError, match="adaptation.gamma_m"):
        FlightController(small_points, ControllerConfig(engine="python", adaptation=AdaptationConfig(gamma_m=-1.0)))
    with pytest.raises(ValueError, match="controller.mode"):
        FlightController(small_points, ControllerConfig(engine="python", mode="lqg"))


def test_anti_windup_holds_both_integrators_after_any_saturated_period(small_points) -> None:
    """The rule the module docstring states (fsw/control/flight_controller.py): after a period in which
    either surface command hit its limit, both integrators hold, whatever the direction of the error;
    after an unsaturated period both integrate. A per-channel, direction-aware rule fails this test."""
    import math as _math

    from fsw.control.flight_controller import Commands, ControllerConfig, FlightController

    middle = small_points[len(small_points) // 2]
    trim_deflection = max(abs(float(middle.trim_input[1])), abs(float(middle.trim_input[2])))
    limit = trim_deflection + _math.radians(1.0)
    fc = FlightController(small_points, ControllerConfig(engine="python", mode="baseline", surface_limit_rad=limit))
    eta0 = middle.eta_rad
    held = integrated = 0
    previous_saturated = False
    for k in range(400):
        # Small errors (unsaturated), then large ones of either sign (saturated): both directions.
        phase = k // 100
        size = 0.02 if phase % 2 == 0 else 20.0
        sign = 1.0 if phase < 2 else -1.0
        before = (fc.w_eta, fc.w_az)
        out = fc.step(Measurement(0.0, eta0 - sign * 0.001 * size, sign * size), Commands(0.0, eta0, True))
        after = (fc.w_eta, fc.w_az)
        if previous_saturated:
            assert after == before, f"step {k}: an integrator moved after a saturated period"
            held += 1
        elif k > 0:
            assert after[0] != before[0] and after[1] != before[1], f"step {k}: an integrator held while unsaturated"
            integrated += 1
        previous_saturated = out.telemetry.saturated
    assert held > 20 and integrated > 20, (held, integrated)
