"""The adaptive laws over one control period (control-design.md, "Discretizing the adaptive law").

The CRM's observer poles (hundreds to thousands of rad/s) are far faster than the control rate. One
explicit step of seed eq. (35) per period with e_y sampled at the instant overstates the period's
integral of chibar e_y^T by about h |lambda_max| and makes the adaptive loop diverge where the
continuous law tracks. Here the update over a period is the continuous law's integral over that
period with the measurement held:

1. with y, z_cmd held (the sample) and psi_term held (its value at the sample, as the ZOH of the
   linear part holds it), the controller's linear state xi = [x_m, ubar_bl, xbar_m, ebar_ys] is
   propagated exactly at the sub-step h_sub = h / N: xi_{j+1} = Phi_sub xi_j + d, d = Gamma_sub
   [y; z_cmd; psi_term] (Phi_sub^N = e^(F h), so xi_N is the full-step ZOH to rounding);
2. the rates of (35) are evaluated at the N + 1 sub-step points from the same xi_j and integrated
   with the trapezoidal rule, the parameters held at their sample value within the period (their
   change over one period is small against their value; this is the quadrature of the law, not a
   second controller):
       Delta Psi_Lambda = -Gamma int chibar (S2 e_y)^T dt,   Delta Psi_m = Gamma_m int ebar_ys (S2 e_y)^T dt;
3. the robustness modification (fsw.control.laws.AdaptationConfig): the leakage
   Psi' = -Gamma sigma_eff (Psi - Psi_0) is integrated exactly over the period (decay factor
   exp(-Gamma int sigma_eff dt), with int sigma_eff dt = sigma int ||e_y|| dt for the e-modification);
   the dead zone removes the sub-step points where ||e_y|| < dead_zone from the quadrature; then the
   estimates are kept on the projection set.

N comes from the fastest eigenvalue of the linear part: h_sub |lambda_max| <= 1 by default
(:func:`fsw.control.flight_controller.law_substep_counts`). The relative-degree-one law gets the
same treatment on its 8-state CRM.
"""

from __future__ import annotations

import math

import numpy as np

from fsw.control.laws import AdaptationConfig, clip_in_place, deviation_from_nominal


def trapezoid_weights(n_sub: int, step_s: float) -> np.ndarray:
    """Weights of the trapezoidal rule on n_sub + 1 equally spaced points over one period."""
    w = np.full(n_sub + 1, step_s / n_sub)
    w[0] *= 0.5
    w[-1] *= 0.5
    return w


def propagate(phi_sub: np.ndarray, drive: np.ndarray, start: np.ndarray, out: np.ndarray) -> None:
    """out[0] = start, out[j + 1] = Phi_sub out[j] + drive (exact ZOH at the sub-step, inputs held)."""
    out[0] = start
    for j in range(out.shape[0] - 1):
        np.dot(phi_sub, out[j], out=out[j + 1])
        out[j + 1] += drive


def _leak_and_mask(cfg: AdaptationConfig, e_y: np.ndarray, weights: np.ndarray) -> tuple[float, np.ndarray]:
    """(int sigma_eff dt, weights with the dead zone applied) over the sub-step points."""
    if cfg.modification == "none":
        return 0.0, weights
    norms = np.sqrt(np.einsum("ij,ij->i", e_y, e_y))
    if cfg.modification == "dead-zone":
        return 0.0, np.where(norms >= cfg.dead_zone, weights, 0.0)
    if cfg.modification == "sigma":
        return cfg.sigma * float(weights.sum()), weights
    return cfg.sigma * float(weights @ norms), weights            # e-modification


def rd2_period_update(xi_points: np.ndarray, y: np.ndarray, c_out: np.ndarray, s2: np.ndarray,
                      weights: np.ndarray, gamma_rows: np.ndarray, n: int, m: int,
                      psi_lambda: np.ndarray, psi_m: np.ndarray,
                      cfg: AdaptationConfig) -> tuple[np.ndarray, np.ndarray, list[float]]:
    """New (Psi_Lambda, Psi_m) and their squared block norms after one period of seed eq. (35).

    xi_points: (N + 1, 2n + m + p) sub-step states from :func:`propagate`; c_out = C (p x n); s2 = S2.
    chibar = [ubar_bl; -x_m; -xbar_m] (seed, after eq. 19), e_y = y - C x_m (21).
    """
    x_m = xi_points[:, :n]
    e_y = y - x_m @ c_out.T                                  # (21) at each sub-step point
    leak_integral, w = _leak_and_mask(cfg, e_y, weights)
    s2e_w = (e_y @ s2.T) * w[:, None]                        # (S2 e_y)^T dt, weighted
    # int chibar (S2 e_y)^T dt with chibar = [ubar_bl; -x_m; -xbar_m]
    integral = np.empty((m + 2 * n, m))
    integral[:m] = xi_points[:, n:n + m].T @ s2e_w
    integral[m:m + n] = -(x_m.T @ s2e_w)
    integral[m + n:] = -(xi_points[:, n + m:2 * n + m].T @ s2e_w)
    new_lambda = psi_lambda - gamma_rows[:, None] * integral             # (35)
    new_m = psi_m + cfg.gamma_m * (xi_points[:, 2 * n + m:].T @ s2e_w)  # (35), ebar_ys
    if leak_integral > 0.0:   # robustness modification: leakage towards Psi_0 = [I; 0; 0], 0
        # Psi' = -Gamma sigma_eff (Psi - Psi_0) integrated exactly over the period (the factor
        # exp(-Gamma int sigma_eff dt)): an explicit step would be unstable for Gamma sigma_eff h > 2.
        decay = -np.expm1(-leak_integral * cfg.leakage_gains(gamma_rows, m))
        new_lambda -= decay[:, None] * deviation_from_nominal(psi_lambda, m)
        new_m -= -math.expm1(-leak_integral * cfg.gamma_m) * psi_m
    norms2 = [clip_in_place(new_lambda[:m], cfg.lambda_max), clip_in_place(new_lambda[m:m + n], cfg.psi_max),
              clip_in_place(new_lambda[m + n:], cfg.psi_max), clip_in_place(new_m, cfg.psi_max)]
    return new_lambda, new_m, norms2


def rd1_period_update(crm_points: np.ndarray, y: np.ndarray, c_out: np.ndarray, k_gain: np.ndarray,
                      s_m: np.ndarray, weights: np.ndarray, gamma: np.ndarray, m: int,
                      lambda_psi: np.ndarray, cfg: AdaptationConfig) -> np.ndarray:
    """New [Lambda; Psi] of the relative-degree-one law after one period:
    [Lambda; Psi]_dot = -Gamma [u_bl; -x_m] (S_m e_y)^T, u_bl = -K x_m (control-design.md)."""
    e_y = y - crm_points @ c_out.T
    leak_integral, w = _leak_and_mask(cfg, e_y, weights)
    s_e_w = (e_y @ s_m.T) * w[:, None]
    integral = np.empty_like(lambda_psi)
    integral[:m] = -(crm_points @ k_gain.T).T @ s_e_w        # u_bl rows
    integral[m:] = -(crm_points.T @ s_e_w)                   # -x_m rows
    new = lambda_psi - gamma[:, None] * integral
    if leak_integral > 0.0:   # exact decay factor, as in rd2_period_update
        decay = -np.expm1(-leak_integral * cfg.leakage_gains(gamma, m))
        new -= decay[:, None] * deviation_from_nominal(lambda_psi, m)
    clip_in_place(new[:m], cfg.lambda_max)
    clip_in_place(new[m:], cfg.psi_max)
    return new
