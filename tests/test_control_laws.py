"""Issue 4: the controllers as pure step functions (seed eqs. 17-22, 35) and their discretization."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from fsw.control.discrete import zoh
from fsw.control.flight_controller import Commands, ControllerConfig, FlightController, Measurement
from fsw.control.laws import (
    AdaptationConfig,
    Rd2Stacked,
    Rd2State,
    clip_to_ball,
    project_rate,
    rd2_gamma_rows,
    rd2_linear_part,
    rd2_rates,
)
from fsw.control.schedule import GainSchedule

CFG = AdaptationConfig(modification="none")   # the seed's (35), without the robustness modification


def _random_state(rng, n=10, m=2, p=3, scale=0.05) -> Rd2State:
    st = Rd2State.nominal(n, m, p)
    st.xi[:] = rng.normal(size=st.xi.shape) * scale
    st.psi_lambda = st.psi_lambda + rng.normal(size=st.psi_lambda.shape) * 0.1
    st.psi_m = rng.normal(size=st.psi_m.shape) * 0.1
    return st


def test_baseline_is_rd2_with_nominal_estimates_and_adaptation_off(small_points):
    """control-design.md 'Baseline (18)': nominal estimates and no adaptation give u = u_bl = -K x_m."""
    g = small_points[2].rd2
    stacked = Rd2Stacked.from_gains(g)
    rng = np.random.default_rng(1)
    st = Rd2State.nominal(10, 2, 3)
    st.xi[:] = rng.normal(size=st.xi.shape) * 0.05
    r = rd2_rates(stacked, st, rng.normal(size=3) * 0.01, rng.normal(size=2) * 0.1, False, CFG,
                  rd2_gamma_rows(CFG, 10, 2))
    np.testing.assert_allclose(r.u, -g.K @ st.crm_state, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(r.u, r.u_bl, rtol=1e-12, atol=1e-14)


def test_product_rule_equals_the_derivative_of_the_filtered_signal(small_points):
    """u = (a1^1 s + a1^0)(Psi^T chibar): integrate the law's own ODE for a short time with a tight
    solver and differentiate Psi^T chibar numerically there (test only): it must equal
    (u - a1^0 Psi^T chibar) / a1^1 computed by the product rule."""
    g = small_points[2].rd2
    stacked = Rd2Stacked.from_gains(g)
    gamma = rd2_gamma_rows(CFG, 10, 2)
    rng = np.random.default_rng(2)
    st0 = _random_state(rng)
    y, z_cmd = rng.normal(size=3) * 0.01, np.array([0.0, -1.0])
    sizes = (st0.xi.size, st0.psi_lambda.size, st0.psi_m.size)

    def unpack(vec):
        a, b = sizes[0], sizes[0] + sizes[1]
        return Rd2State(vec[:a].copy(), vec[a:b].reshape(22, 2).copy(), vec[b:].reshape(3, 2).copy(), 10, 2)

    def rhs(_, vec):
        r = rd2_rates(stacked, unpack(vec), y, z_cmd, True, CFG, gamma)
        return np.concatenate([r.xi_rate, r.psi_lambda_rate.ravel(), r.psi_m_rate.ravel()])

    def filtered(vec):
        st = unpack(vec)
        n, m = 10, 2
        chibar = np.concatenate([st.xi[n:n + m], -st.xi[:n], -st.xi[n + m:2 * n + m]])
        return st.psi_lambda.T @ chibar

    vec0 = np.concatenate([st0.xi, st0.psi_lambda.ravel(), st0.psi_m.ravel()])
    dt = 1e-6
    sol = solve_ivp(rhs, (0.0, 2 * dt), vec0, method="Radau", rtol=1e-12, atol=1e-15, t_eval=[0.0, dt, 2 * dt],
                    dense_output=True)
    f = [filtered(sol.sol(t)) for t in (-0.0, dt, 2 * dt)]
    derivative = (-3 * f[0] + 4 * f[1] - f[2]) / (2 * dt)
    r = rd2_rates(stacked, st0, y, z_cmd, True, CFG, gamma)
    expected = (r.u - g.a1_0 * filtered(vec0)) / g.a1_1
    np.testing.assert_allclose(derivative, expected, rtol=1e-4, atol=1e-7)


def test_zoh_is_exact_for_a_scalar_system():
    phi, gamma = zoh(np.array([[-1000.0]]), np.array([[2.0]]), 0.01)
    assert phi[0, 0] == pytest.approx(math.exp(-10.0), rel=1e-12)
    assert gamma[0, 0] == pytest.approx(2.0 * (1 - math.exp(-10.0)) / 1000.0, rel=1e-12)


def test_discrete_crm_is_stable_where_forward_euler_is_not(small_points):
    """control-design.md: forward Euler on a CRM with a -1000 rad/s pole at 100 Hz is unstable."""
    F, G = rd2_linear_part(small_points[2].rd2)
    fastest = np.min(np.linalg.eigvals(F).real)
    assert fastest < -500.0
    phi, _ = zoh(F, G, 0.01)
    assert np.max(np.abs(np.linalg.eigvals(phi))) < 1.0
    assert np.max(np.abs(np.linalg.eigvals(np.eye(F.shape[0]) + 0.01 * F))) > 1.0
    np.testing.assert_allclose(phi, expm(F * 0.01), rtol=1e-10, atol=1e-12)


def test_projection_never_pushes_outward():
    rng = np.random.default_rng(3)
    for _ in range(50):
        param = rng.normal(size=(10, 2))
        param *= 3.0 / np.linalg.norm(param)
        rate = rng.normal(size=(10, 2))
        projected = project_rate(param, rate, 3.0)
        assert np.vdot(param, projected) <= 1e-12
        inside = param * 0.5
        np.testing.assert_array_equal(project_rate(inside, rate, 3.0), rate)
    big = np.ones((2, 2)) * 10
    clipped, norm2 = clip_to_ball(big, 2.0)
    assert np.linalg.norm(clipped) == pytest.approx(2.0) and norm2 == pytest.approx(4.0)


def test_schedule_interpolates_bumplessly_and_flags_the_envelope():
    sched = GainSchedule(np.array([0.1, 0.2]), [{"k": np.array([1.0, 2.0])}, {"k": np.array([3.0, 6.0])}])
    np.testing.assert_allclose(sched.at(0.1)["k"], [1.0, 2.0])
    np.testing.assert_allclose(sched.at(0.15)["k"], [2.0, 4.0])
    a = sched.at(0.15 - 1e-9)["k"].copy()
    b = sched.at(0.15 + 1e-9)["k"].copy()
    assert np.max(np.abs(a - b)) < 1e-7
    out = sched.at(0.3)
    assert not out.in_envelope and out.eta_rad == pytest.approx(0.2)
    np.testing.assert_allclose(out["k"], [3.0, 6.0])
    with pytest.raises(ValueError, match="strictly increasing"):
        GainSchedule(np.array([0.2, 0.1]), [{"k": np.zeros(1)}, {"k": np.zeros(1)}])


def _trim_measurement(points):
    pt = points[2]
    return Measurement(0.0, float(pt.trim_state[5]), 0.0), pt


def test_at_trim_with_zero_commands_the_controller_holds_trim(small_points):
    meas, pt = _trim_measurement(small_points)
    fc = FlightController(small_points, ControllerConfig(mode="rd2"))
    for _ in range(100):
        out = fc.step(meas, Commands(0.0, meas.eta, True))
    np.testing.assert_allclose(out.surfaces, pt.trim_input, atol=1e-12)


def test_failsafe_commands_trim_and_freezes_adaptation(small_points):
    meas, pt = _trim_measurement(small_points)
    fc = FlightController(small_points, ControllerConfig(mode="rd2"))
    for _ in range(50):
        fc.step(dataclasses.replace(meas, az=0.3), Commands(-1.0, meas.eta, True))
    psi_before = fc.rd2_state.psi_lambda.copy()
    w_before = (fc.w_eta, fc.w_az)
    out = fc.step(dataclasses.replace(meas, az=0.3), Commands(-1.0, meas.eta, True), failsafe=True)
    np.testing.assert_array_equal(out.surfaces, pt.trim_input)
    assert out.telemetry["failsafe"] is True
    np.testing.assert_array_equal(fc.rd2_state.psi_lambda, psi_before)
    assert (fc.w_eta, fc.w_az) == w_before


def test_adaptation_freeze_holds_the_estimates(small_points):
    meas, _ = _trim_measurement(small_points)
    fc = FlightController(small_points, ControllerConfig(mode="rd2"))
    for _ in range(20):
        fc.step(dataclasses.replace(meas, az=0.3), Commands(-1.0, meas.eta, True))
    frozen = fc.rd2_state.psi_lambda.copy()
    for _ in range(20):
        out = fc.step(dataclasses.replace(meas, az=0.3), Commands(-1.0, meas.eta, False))
    assert out.telemetry["adapting"] is False
    np.testing.assert_array_equal(fc.rd2_state.psi_lambda, frozen)
    fc.step(dataclasses.replace(meas, az=0.3), Commands(-1.0, meas.eta, True))
    assert not np.array_equal(fc.rd2_state.psi_lambda, frozen)


def test_surface_limit_and_anti_windup(small_points):
    meas, pt = _trim_measurement(small_points)
    limit = math.radians(2.0)
    fc = FlightController(small_points, ControllerConfig(mode="baseline", surface_limit_rad=limit))
    saturated_steps = 0
    for _ in range(3000):
        out = fc.step(dataclasses.replace(meas, az=5.0), Commands(-4.0, meas.eta, True))
        assert np.all(np.abs(out.surfaces[1:3]) <= limit + 1e-12)
        saturated_steps += out.telemetry["saturated"]
    assert saturated_steps > 0
    # Conditional integration: the A_z integrator stops growing once the command saturates.
    w_after = fc.w_az
    for _ in range(200):
        out = fc.step(dataclasses.replace(meas, az=5.0), Commands(-4.0, meas.eta, True))
    assert out.telemetry["saturated"], "a 9 ft/s^2 error held for 32 s must saturate a 2 deg surface"
    assert fc.w_az == w_after


def test_mode_switch_keeps_the_crm_state(small_points):
    meas, _ = _trim_measurement(small_points)
    fc = FlightController(small_points, ControllerConfig(mode="rd2"))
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
        FlightController(small_points, ControllerConfig(rate_hz=float("nan")))
    with pytest.raises(ValueError, match="adaptation.gamma_m"):
        FlightController(small_points, ControllerConfig(adaptation=AdaptationConfig(gamma_m=-1.0)))
    with pytest.raises(ValueError, match="controller.mode"):
        FlightController(small_points, ControllerConfig(mode="lqg"))


def test_stacked_rates_equal_the_seed_equations_written_out(small_points):
    """rd2_rates uses stacked matrices for speed; here seed eqs. (18), (20)-(22), (17)/(19) one by one."""
    g = small_points[2].rd2
    stacked = Rd2Stacked.from_gains(g)
    rng = np.random.default_rng(5)
    st = _random_state(rng)
    y, z_cmd = rng.normal(size=3) * 0.01, rng.normal(size=2) * 0.1
    r = rd2_rates(stacked, st, y, z_cmd, True, CFG, rd2_gamma_rows(CFG, 10, 2))
    n, m, a11, a10 = 10, 2, g.a1_1, g.a1_0
    x_m, ubar, xbar, ebar = st.xi[:n], st.xi[n:n + m], st.xi[n + m:2 * n + m], st.xi[2 * n + m:]
    u_bl = -g.K @ x_m                                                    # (18)
    e_y = y - g.C @ x_m                                                  # (21)
    e_ys = g.Rinv @ g.S @ e_y                                            # (21)
    chibar = np.concatenate([ubar, -x_m, -xbar])
    gamma = np.r_[np.full(m, CFG.gamma_lambda), np.full(2 * n, CFG.gamma_psi)]
    psi_l_rate = -np.outer(gamma * chibar, g.S2 @ e_y)                   # (35)
    psi_m_rate = CFG.gamma_m * np.outer(ebar, g.S2 @ e_y)                # (35)
    ebar_rate = (a11 * e_ys - a10 * ebar) / a11                          # (22)
    psi_term = a11 * (psi_m_rate.T @ ebar + st.psi_m.T @ ebar_rate) + a10 * (st.psi_m.T @ ebar)
    x_m_rate = g.A @ x_m + g.B2 @ u_bl + g.B2 @ psi_term + g.Bz @ z_cmd + g.L @ e_y      # (20)
    ubar_rate = (u_bl - a10 * ubar) / a11                                # (22)
    xbar_rate = (x_m - a10 * xbar) / a11                                 # (22)
    chibar_rate = np.concatenate([ubar_rate, -x_m_rate, -xbar_rate])
    u = a11 * (psi_l_rate.T @ chibar + st.psi_lambda.T @ chibar_rate) + a10 * (st.psi_lambda.T @ chibar)  # (17), (19)
    np.testing.assert_allclose(r.xi_rate, np.concatenate([x_m_rate, ubar_rate, xbar_rate, ebar_rate]),
                               rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(r.psi_term, psi_term, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(r.u, u, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(r.psi_lambda_rate, psi_l_rate, rtol=1e-12, atol=1e-15)


def test_sensor_watchdog_holds_then_fails_safe_then_recovers(small_points):
    from fsw.control.watchdog import SensorWatchdog

    meas, pt = _trim_measurement(small_points)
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
