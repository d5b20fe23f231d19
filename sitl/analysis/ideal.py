"""Ideal (matching) parameters of the rd2 controller for a known plant uncertainty: an analysis
oracle, not flight code. If the adaptive estimates sat at these values, the uncertain plant would
follow the nominal design (docs/controllers.md uses it to separate "the controller structure
cannot do it" from "the adaptive law does not get there in time").

Frozen rd2 (seed eqs. 17-19 with constant estimates): u = Lambda^T (a1^1 s + a1^0) ubar_bl
- Psi_1^T (a1^1 s + a1^0) x_m - Psi_2^T x_m, i.e. u = Lambda^T u_bl - Psi_1^T(...) - Psi_2^T x_m.
Truth (vfa-model.md, seed eq. 8): x_p' = A_p x_p + B_p (Theta^T x_p + Lambda* u_p) with the actuator
  unity DC:  tau u_p' = u - u_p,            seed eq. (9):  u_p' = -(1/tau) u_p + u   (c = 1).
Matching the nominal actuator state u_pn (u_pn' = u_bl - u_pn, c = 1) needs
  unity DC:  u = Lambda*^-1 [tau u_bl + (1 - tau) u_pn - Theta^T (tau x_p' + x_p)],
  seed form: u = Lambda*^-1 [u_bl + (1/tau - 1) u_pn - Theta^T (x_p' + x_p / tau)]  (the same / tau);
the static form replaces x_p' by A_p x_p + B_p u_pn, so Psi_1 = 0 and everything sits in Psi_2.
"""

from __future__ import annotations

import numpy as np

from fsw.gain_table import GainPoint


def ideal_static_estimates(point: GainPoint, theta_p_t: np.ndarray, lambda_star: np.ndarray,
                           tau_s: float, actuator_model: str = "seed") -> tuple[np.ndarray, np.ndarray]:
    """(Psi_Lambda, Psi_m) of the static matching form at a gain-table point (its rd2 design)."""
    if actuator_model not in ("seed", "unity-dc"):
        raise ValueError(f"actuator_model must be 'seed' or 'unity-dc', got {actuator_model!r}")
    rd2 = point.rd2
    n, m = rd2.B2.shape
    p = rd2.C.shape[0]
    n_p = n - 4
    lam_inv = np.linalg.inv(np.asarray(lambda_star, dtype=float))
    select_xp = np.zeros((n_p, n))
    select_xp[:, :n_p] = np.eye(n_p)
    select_up = np.zeros((m, n))
    select_up[:, n_p:n_p + m] = np.eye(m)
    a_p, b_p = rd2.A[:n_p, :n_p], rd2.A[:n_p, n_p:n_p + m]
    theta = np.asarray(theta_p_t, dtype=float)
    psi2_t = lam_inv @ (theta @ ((tau_s * a_p + np.eye(n_p)) @ select_xp + tau_s * b_p @ select_up)
                        - (1.0 - tau_s) * select_up)
    psi_lambda = np.zeros((m + 2 * n, m))
    psi_lambda[:m] = (tau_s * lam_inv).T
    psi_lambda[m + n:] = psi2_t.T
    if actuator_model == "seed":     # the seed form's matching law is the unity-DC one divided by tau
        psi_lambda /= tau_s
    return psi_lambda, np.zeros((p, m))
