"""fsw/control/laws.py: the adaptive laws as pure rate functions (seed eqs. 17-22, 35), projection."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fsw.control.laws import (
    AdaptationConfig,
    Rd2Stacked,
    Rd2State,
    clip_to_ball,
    project_rate,
    rd2_gamma_rows,
    rd2_rates,
)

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
