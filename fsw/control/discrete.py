"""Exact zero-order-hold discretization of the controllers' linear parts (control-design.md,
"Discrete-time implementation").

The CRM has an observer pole near -1000 rad/s: forward Euler at 100 Hz is unstable, so the linear
dynamics of the controller state xi are discretized exactly, xi[k+1] = Phi xi[k] + Gamma v[k],
Phi = e^(F h), Gamma = int_0^h e^(F s) ds G (one matrix exponential of [[F, G], [0, 0]] h), with
the inputs v held over the step. The adaptive laws are integrated over the period together with the
linear state at sub-steps of this ZOH (:mod:`fsw.control.adaptive_period`).

The linear parts F, G themselves are defined with the laws (:func:`fsw.control.laws.rd2_linear_part`,
:func:`fsw.control.laws.rd1_linear_part`), where the continuous-time right-hand sides use them too.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm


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
