"""Continuous-time reference of the closed loop (project issue #4, item 4; control-design.md,
"Discrete-time implementation": "show the discrete controller matches a continuous-time reference
solution of the same closed loop (tight-tolerance ODE solver)").

The plant (7 aircraft + 2 actuator states, :class:`simulator.plant.Plant` equations), the integral
states w, and the controller of :mod:`fsw.control.laws` (CRM, filters, adaptive parameters) are
integrated together by scipy's implicit Radau method (the CRM observer pole near -1000 rad/s makes
the system stiff) between command events. The control input is the continuous law itself: no
sampling, no hold. Gains are scheduled on the true eta and the trim on the eta command, as in the flight
controller (constant eta commands only: no rate limit). Surface
limits are not modelled here; compare only runs that do not saturate.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

from fsw.control.flight_controller import FlightController
from fsw.control.laws import (
    AdaptationConfig,
    Rd1Gains,
    Rd1State,
    Rd2Stacked,
    Rd2State,
    chi_selection,
    rd1_rates,
    rd2_gamma_rows,
    rd2_rates,
)
from proto.aircraft_state import INPUT_D_AO, INPUT_D_EC, STATE_ETA, STATE_Q
from proto.channels import CHANNEL_AZ, CHANNEL_ETA
from proto.controller_modes import LAW_RD1, controller_mode
from proto.scenario import Scenario
from simulator.scenario_plant import build_plant


def run_continuous(scenario: Scenario, fc: FlightController, controller: str, actuator_tau_s: float | None = None,
                   t_end_s: float | None = None, rtol: float = 1e-8, atol: float = 1e-10,
                   sample_step_s: float = 0.01, linear_plant: bool = False) -> dict[str, np.ndarray]:
    """Integrate the continuous closed loop; returns samples every ``sample_step_s``: time_s, az, az_cmd, eta
    (``linear_plant``: the linearized aircraft, :class:`simulator.plant.LinearPlant`)."""
    plant = build_plant(scenario, actuator_tau_s, linear=linear_plant, engine="python")   # the continuous reference
    sched = fc.schedule
    n, m, p, n1 = fc.n, fc.m, fc.p, fc.n1
    adapt_cfg: AdaptationConfig = fc.config.adaptation
    a11, a10 = fc.a1_1, fc.a1_0
    gamma_rows = rd2_gamma_rows(adapt_cfg, n, m)
    chi_select = chi_selection(n, m, p)
    entry = controller_mode(controller)     # proto.controller_modes: the law and whether it adapts
    adapt_on = entry.adapts
    rd1_law = entry.law == LAW_RD1
    t_end = scenario.duration_s if t_end_s is None else t_end_s
    n_plant = len(plant.state)     # the aircraft state (proto.aircraft_state) and the actuator states
    w_slice = slice(n_plant, n_plant + 2)   # the integral states w = [w_eta, w_Az]

    if rd1_law:
        sizes = [n_plant, 2, n1, (m + n1) * m]
    else:
        sizes = [n_plant, 2, 2 * n + m + p, (m + 2 * n) * m, p * m]
    offsets = np.cumsum([0, *sizes])
    x0 = np.zeros(offsets[-1])
    x0[:n_plant] = plant.state
    if rd1_law:
        x0[offsets[3]:offsets[4]] = Rd1State.nominal(n1, m).lambda_psi.ravel()
    else:
        x0[offsets[3]:offsets[4]] = Rd2State.nominal(n, m, p).psi_lambda.ravel()

    def rhs(t, x, az_cmd, eta_cmd):
        plant_state = list(x[:n_plant])
        w = x[w_slice]
        v = sched.at(plant_state[STATE_ETA]).values              # gains on eta
        trim = fc.trim_schedule.at(eta_cmd).values                # trim on the eta command
        trim_state = trim.trim_state
        plant.time_s = t
        az = _plant_az(plant, plant_state)
        y = v.y_scale * np.array([plant_state[STATE_Q] - trim_state[STATE_Q], w[0], w[1]])
        z_cmd = np.array([eta_cmd - trim_state[STATE_ETA], az_cmd])
        dx = np.zeros_like(x)
        if rd1_law:
            g1 = Rd1Gains(v.rd1_A, v.rd1_B, v.rd1_Bz, v.rd1_C, v.rd1_K, v.rd1_L, v.rd1_S_m)
            st = Rd1State(x[offsets[2]:offsets[3]], x[offsets[3]:offsets[4]].reshape(m + n1, m))
            r = rd1_rates(g1, st, y, z_cmd, adapt_on, adapt_cfg)
            u = r.u
            dx[offsets[2]:offsets[3]] = r.crm_rate
            dx[offsets[3]:offsets[4]] = r.lambda_psi_rate.ravel()
        else:
            g2 = Rd2Stacked(v.rd2_out_map, v.rd2_error_map, v.rd2_xi_matrix, v.rd2_xi_input, chi_select, a11, a10)
            st = Rd2State(x[offsets[2]:offsets[3]], x[offsets[3]:offsets[4]].reshape(m + 2 * n, m),
                          x[offsets[4]:offsets[5]].reshape(p, m), n, m)
            r = rd2_rates(g2, st, y, z_cmd, adapt_on, adapt_cfg, gamma_rows)
            u = r.u
            dx[offsets[2]:offsets[3]] = r.xi_rate
            if adapt_on:
                dx[offsets[3]:offsets[4]] = r.psi_lambda_rate.ravel()
                dx[offsets[4]:offsets[5]] = r.psi_m_rate.ravel()
        surfaces = trim.trim_input.copy()
        surfaces[INPUT_D_AO:INPUT_D_EC + 1] += u              # [d_ao, d_ec] are adjacent
        plant.set_command(surfaces)
        dx[:n_plant] = plant._rates(plant_state, t)
        dx[w_slice] = [plant_state[STATE_ETA] - eta_cmd, az - az_cmd]   # w_dot = z - z_cmd (seed eq. 9)
        return dx

    # Piecewise integration between command events (the commands are steps).
    times = sorted({0.0, t_end, *[e.time_s for e in scenario.commands if 0.0 < e.time_s < t_end]})
    out_t, out_az, out_azc, out_eta = [], [], [], []
    x = x0
    for t0, t1 in zip(times[:-1], times[1:], strict=True):
        az_cmd = float(scenario.command_value_at(CHANNEL_AZ, t0, 0.0))
        eta_cmd = float(scenario.command_value_at(CHANNEL_ETA, t0, np.radians(scenario.eta0_deg)))
        k0 = int(np.ceil(t0 / sample_step_s - 1e-9))
        k1 = int(np.floor(t1 / sample_step_s + 1e-9))
        t_eval = np.arange(k0, k1 + 1) * sample_step_s
        t_eval = t_eval[(t_eval >= t0) & (t_eval <= t1)]
        if t_eval.size == 0 or abs(t_eval[-1] - t1) > 1e-12:
            t_eval = np.append(t_eval, t1)   # the segment's end state starts the next segment
        on_grid = np.abs(t_eval / sample_step_s - np.round(t_eval / sample_step_s)) < 1e-6
        jac = _CachedJacobian(rhs, (az_cmd, eta_cmd))
        sol = solve_ivp(rhs, (t0, t1), x, method="Radau", rtol=rtol, atol=atol, t_eval=t_eval,
                        args=(az_cmd, eta_cmd), jac=jac)
        if not sol.success:
            raise RuntimeError(f"continuous reference failed at t = {t0}: {sol.message}")
        for j, tj in enumerate(sol.t):
            if not on_grid[j] or (out_t and abs(tj - out_t[-1]) < 1e-12):
                continue
            xs = sol.y[:, j]
            rhs(tj, xs, az_cmd, eta_cmd)   # sets plant.last_command for the A_z output
            out_t.append(tj)
            out_az.append(_plant_az(plant, list(xs[:n_plant])))
            out_azc.append(az_cmd)
            out_eta.append(xs[5])
        x = sol.y[:, -1]
    return {"time_s": np.array(out_t), "az": np.array(out_az), "az_cmd": np.array(out_azc), "eta": np.array(out_eta)}


class _CachedJacobian:
    """Finite-difference Jacobian of the closed loop, recomputed only when the solver asks at a time
    at least ``refresh_s`` after the last one (Radau needs a good, not an exact, Jacobian: it only
    shapes the Newton iteration; accuracy is set by rtol/atol)."""

    def __init__(self, rhs, args, refresh_s: float = 0.5):
        self.rhs, self.args, self.refresh_s = rhs, args, refresh_s
        self.t_last: float | None = None
        self.matrix: np.ndarray | None = None

    def __call__(self, t, x, *args):
        if self.matrix is None or self.t_last is None or abs(t - self.t_last) >= self.refresh_s:
            f0 = self.rhs(t, x, *self.args)
            jac = np.empty((x.size, x.size))
            for j in range(x.size):
                dx = 1e-7 * max(1.0, abs(x[j]))
                xp = x.copy()
                xp[j] += dx
                jac[:, j] = (self.rhs(t, xp, *self.args) - f0) / dx
            self.matrix, self.t_last = jac, t
        return self.matrix


def _plant_az(plant, plant_state) -> float:
    saved = plant.state
    plant.state = plant_state
    try:
        return plant.vertical_acceleration()
    finally:
        plant.state = saved
