"""Baseline LQR gain of seed eq. (18), u_bl = -K x_m (K stored m x n).

K = R^-1 B^T X with X the stabilizing solution of A^T X + X A - X B R^-1 B^T X + Q = 0
(control-design.md "Baseline (18)"). Starting weights for the VFA design model, states
[V, alpha, theta, q, eta, eta_dot, u_ao, u_ec, w_eta, w_Az]:
Q = diag(0.001, 2, 0.001, 2, 200, 50, 0.001, 0.001, 4, 0.01), R = 50 I.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from fsw.design.errors import DesignCheckError
from fsw.design.statespace import require_hurwitz

#: control-design.md "Baseline (18)": diagonal of Q for x = [x_p, u_p, w] (n = 10).
DEFAULT_RD2_Q_DIAG: tuple[float, ...] = (0.001, 2.0, 0.001, 2.0, 200.0, 50.0, 0.001, 0.001, 4.0, 0.01)
#: Same weights without the actuator states, for the 8-state relative-degree-one model.
DEFAULT_RD1_Q_DIAG: tuple[float, ...] = (0.001, 2.0, 0.001, 2.0, 200.0, 50.0, 4.0, 0.01)
#: R = 50 I.
DEFAULT_R_DIAG: tuple[float, ...] = (50.0, 50.0)


@dataclass(frozen=True)
class LqrResult:
    """K (m x n), the Riccati solution and the closed-loop poles eig(A - B K)."""

    k: np.ndarray
    riccati: np.ndarray
    closed_loop_poles: np.ndarray


def lqr(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray, name: str = "LQR") -> LqrResult:
    """Continuous-time LQR; raises unless Q >= 0, R > 0 and A - B K is Hurwitz."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    r = np.atleast_2d(np.asarray(r, dtype=float))
    n, m = b.shape
    if q.shape != (n, n) or r.shape != (m, m):
        raise DesignCheckError(f"{name}: Q must be {n}x{n} and R {m}x{m}; got {q.shape} and {r.shape}")
    q_min = float(np.min(np.linalg.eigvalsh(0.5 * (q + q.T))))
    r_min = float(np.min(np.linalg.eigvalsh(0.5 * (r + r.T))))
    if q_min < 0 or not r_min > 0:
        raise DesignCheckError(
            f"{name}: need Q >= 0 and R > 0; lambda_min(Q) = {q_min:.3g}, lambda_min(R) = {r_min:.3g}"
        )
    try:
        x = sla.solve_continuous_are(a, b, q, r)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DesignCheckError(f"{name}: Riccati equation has no stabilizing solution ({exc})") from exc
    k = np.linalg.solve(r, b.T @ x)
    poles = require_hurwitz(a - b @ k, f"{name}: A - B K")
    return LqrResult(k=k, riccati=x, closed_loop_poles=poles)
