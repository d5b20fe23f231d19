"""Exact zero-order-hold discretization of the controllers' linear parts (control-design.md,
"Discrete-time implementation").

The CRM has an observer pole near -1000 rad/s: forward Euler at 100 Hz is unstable, so the linear
dynamics of the controller state xi are discretized exactly, xi[k+1] = Phi xi[k] + Gamma v[k],
Phi = e^(F h), Gamma = int_0^h e^(F s) ds G (one matrix exponential of [[F, G], [0, 0]] h), with
the inputs v held over the step. The adaptive parameters are integrated with the projected rate
of seed eq. (35) over the step (explicit), then kept on the projection set.

Relative degree two (seed eqs. (18), (20)-(22)), xi = [x_m, ubar_bl, xbar_m, ebar_ys], v = [y, z_cmd, psi_term]:
  x_m'     = (A - B2 K - L C) x_m + L y + Bz z_cmd + B2 psi_term
  ubar_bl' = (-K x_m - a1^0 ubar_bl) / a1^1
  xbar_m'  = (x_m - a1^0 xbar_m) / a1^1
  ebar_ys' = Rinv S (y - C x_m) - (a1^0 / a1^1) ebar_ys
Relative degree one: xi = x_m, v = [y, z_cmd]:  x_m' = (A - B K - L C) x_m + L y + Bz z_cmd.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from fsw.control.laws import Rd1Gains, rd2_linear_part  # noqa: F401  (re-exported)


def zoh(F: np.ndarray, G: np.ndarray, step_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Phi = e^(F h), Gamma = int_0^h e^(F s) ds G, exact for inputs held over the step."""
    n, k = F.shape[0], G.shape[1]
    block = np.zeros((n + k, n + k))
    block[:n, :n] = F
    block[:n, n:] = G
    e = expm(block * step_s)
    phi, gamma = e[:n, :n], e[:n, n:]
    if not (np.all(np.isfinite(phi)) and np.all(np.isfinite(gamma))):
        raise ValueError("zero-order-hold discretization produced non-finite matrices")
    return phi, gamma


def rd1_linear_part(g: Rd1Gains) -> tuple[np.ndarray, np.ndarray]:
    F = g.A - g.B @ g.K - g.L @ g.C
    G = np.hstack([g.L, g.Bz])
    return F, G
