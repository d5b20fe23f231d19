"""Uncertainty characterization (seed Sec. V; control-design.md "Uncertainty characterization").

The gain-scheduled controller assumes an equilibrium (eta_dot0 = 0). At an off-equilibrium
point with dihedral rate eta_dot0 (same state otherwise, trim inputs of the eta_dot0 = 0 point)
the linearization (A(eta_dot0), B(eta_dot0)) differs from the design one (A_p, B_p); the seed's
eq. (8) models the difference as matched uncertainty,

    A(eta_dot0) ~ A_p + B_p Theta^T,      B(eta_dot0) ~ B_p Lambda,

fitted here by least squares (Theta^T = B_p^+ (A(eta_dot0) - A_p), Lambda = B_p^+ B(eta_dot0)).
The residuals are reported relative to ||A_p||, ||B_p|| (spectral norm, and Frobenius); the
seed finds 2.6 % and 1.8 % on its airframe at eta = 9 deg, eta_dot0 = 0.2 deg/s.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from fsw.design.design_model import vfa_plant_matrices
from fsw.design.errors import DesignCheckError
from fsw.design.spr import UncertaintyCase

ETA_DOT_STATE_INDEX = 6


def seed_form_uncertainty(n_p: int, m: int, r: int, theta_p_star_t: np.ndarray, lambda_star: np.ndarray,
                          tau_true_s: np.ndarray, tau_nominal_s: float = 1.0,
                          name: str = "uncertainty") -> tuple[UncertaintyCase, np.ndarray]:
    """The simulator's truth uncertainty written in the seed's form (10); returns (case, Lambda*_(10)).

    Truth (vfa-model.md): x_p' = A_p x_p + B_p (Theta^T x_p + Lambda u_p), tau_i u_p,i' = u_i - u_p,i.
    With c = 1/tau_nominal, v = diag(c tau) u_p obeys the seed's actuator form
    v' = -c (I + Theta_a) v + c u, Theta_a = diag(1/(c tau)) - I, and B_p Lambda u_p = B_p Lambda_e v
    with Lambda_e = Lambda diag(1/(c tau)). In the coordinates w_u = Lambda_e v of the seed
    (x = [x_p, w_u, w]): x' = (A + B1 Psi1*^T + B2 Psi2*^T) x + B2 Lambda_e u with
    Psi1*^T = [Theta^T, 0, 0] and Psi2*^T = [0, -Lambda_e Theta_a Lambda_e^-1, 0].
    With the seed's actuator truth instead (u_p' = -(1/tau) u_p + c u, seed (9)), Lambda_e = Lambda and
    Psi2*^T is the same (diagonal tau: diag(1/(c tau)) commutes with Theta_a): the cases of Lemma 1, which
    use only Psi1*, Psi2*, are the seed's actuator form either way (pole at -1/tau, c (1 + theta_a) = 1/tau).
    """
    theta_t = np.asarray(theta_p_star_t, dtype=float)
    lam = np.asarray(lambda_star, dtype=float)
    tau = np.asarray(tau_true_s, dtype=float).ravel()
    if theta_t.shape != (m, n_p) or lam.shape != (m, m) or tau.shape != (m,) or not np.all(tau > 0):
        raise DesignCheckError(
            f"{name}: Theta_p*^T must be {m}x{n_p}, Lambda* {m}x{m}, tau {m} positive values; got {theta_t.shape}, "
            f"{lam.shape}, {tau}"
        )
    c_act = 1.0 / tau_nominal_s
    theta_a = np.diag(1.0 / (c_act * tau)) - np.eye(m)
    lambda_e = lam @ np.diag(1.0 / (c_act * tau))
    theta_a_bar = lambda_e @ theta_a @ np.linalg.inv(lambda_e)
    n = n_p + m + r
    psi1_t = np.zeros((m, n))
    psi1_t[:, :n_p] = theta_t
    psi2_t = np.zeros((m, n))
    psi2_t[:, n_p:n_p + m] = -theta_a_bar
    return UncertaintyCase(name=name, psi1_t=psi1_t, psi2_t=psi2_t), lambda_e


def seed_lemma_one_cases(n_p: int, m: int, r: int, taus_s: tuple[float, ...], theta_scale: float = 1.0,
                         tau_nominal_s: float = 1.0) -> tuple[UncertaintyCase, ...]:
    """The seed's Theta_p*, Lambda* (proto.scenario, rows [d_ao, d_ec]) with each true actuator tau."""
    from proto.scenario import SEED_LAMBDA, SEED_THETA_P_T

    return tuple(
        seed_form_uncertainty(n_p, m, r, theta_scale * np.array(SEED_THETA_P_T), np.array(SEED_LAMBDA),
                              np.full(m, tau), tau_nominal_s, name=f"seed Theta x{theta_scale:g}, tau {tau:g} s")[0]
        for tau in taus_s
    )


@dataclass(frozen=True)
class UncertaintyFit:
    """Least-squares Theta^T (m x n_p) and Lambda (m x m), rows [d_ao, d_ec], and the residuals."""

    eta_deg: float
    eta_dot_deg_s: float
    theta_t: np.ndarray
    lambda_fit: np.ndarray
    residual_a_relative: float        # ||A - A_p - B_p Theta^T||_2 / ||A_p||_2
    residual_b_relative: float        # ||B - B_p Lambda||_2 / ||B_p||_2
    residual_a_relative_fro: float
    residual_b_relative_fro: float
    change_a_relative: float          # ||A - A_p||_2 / ||A_p||_2 (size of what was fitted)
    change_b_relative: float
    off_equilibrium_max_state_rate: float  # max |X_dot| at the off-equilibrium point

    def to_json(self) -> dict:
        return {
            "eta_deg": self.eta_deg, "eta_dot_deg_s": self.eta_dot_deg_s,
            "rows": ["d_ao", "d_ec"], "columns": ["V", "alpha", "theta", "q", "eta", "eta_dot"],
            "Theta_T": self.theta_t.tolist(), "Lambda": self.lambda_fit.tolist(),
            "residual_A_relative": self.residual_a_relative, "residual_B_relative": self.residual_b_relative,
            "residual_A_relative_frobenius": self.residual_a_relative_fro,
            "residual_B_relative_frobenius": self.residual_b_relative_fro,
            "change_A_relative": self.change_a_relative, "change_B_relative": self.change_b_relative,
            "off_equilibrium_max_state_rate": self.off_equilibrium_max_state_rate,
        }


def fit_matched_uncertainty(a_p: np.ndarray, b_p: np.ndarray, a_off: np.ndarray,
                            b_off: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Theta^T, Lambda and the residual matrices of A_off ~ A_p + B_p Theta^T, B_off ~ B_p Lambda."""
    if b_p.shape[1] > b_p.shape[0] or np.linalg.matrix_rank(b_p) < b_p.shape[1]:
        raise DesignCheckError(f"uncertainty fit: B_p must have full column rank, shape {b_p.shape}")
    theta_t = np.linalg.lstsq(b_p, a_off - a_p, rcond=None)[0]
    lambda_fit = np.linalg.lstsq(b_p, b_off, rcond=None)[0]
    return theta_t, lambda_fit, a_off - a_p - b_p @ theta_t, b_off - b_p @ lambda_fit


def characterize(eta_deg: float, eta_dot_deg_s: float, speed_ft_s: float = 68.0, altitude_ft: float = 40_000.0,
                 alpha_deg: float = 2.8, params: object | None = None) -> UncertaintyFit:
    """Linearize at eta_dot0 (trim inputs of the eta_dot0 = 0 trim) and fit Theta, Lambda."""
    from simulator.model import ModelConstants, derivatives
    from simulator.trim import linearize, trim

    if not math.isfinite(eta_dot_deg_s):
        raise DesignCheckError(f"eta_dot must be finite, got {eta_dot_deg_s!r} deg/s")
    trim_point = trim(eta_deg, speed_ft_s=speed_ft_s, altitude_ft=altitude_ft, alpha_deg=alpha_deg, params=params)
    design_lin = linearize(trim_point)
    off_state = np.array(trim_point.state, dtype=float)
    off_state[ETA_DOT_STATE_INDEX] = math.radians(eta_dot_deg_s)
    off_point = dataclasses.replace(trim_point, state=off_state)
    off_lin = linearize(off_point)
    rates = derivatives(ModelConstants.from_params(trim_point.params), tuple(off_state), tuple(trim_point.input))
    a_p, b_p, _, _ = vfa_plant_matrices(design_lin.A, design_lin.B, design_lin.C_az, design_lin.D_az)
    a_off, b_off, _, _ = vfa_plant_matrices(off_lin.A, off_lin.B, off_lin.C_az, off_lin.D_az)
    theta_t, lambda_fit, res_a, res_b = fit_matched_uncertainty(a_p, b_p, a_off, b_off)
    norm_a, norm_b = np.linalg.norm(a_p, 2), np.linalg.norm(b_p, 2)
    return UncertaintyFit(
        eta_deg=float(eta_deg), eta_dot_deg_s=float(eta_dot_deg_s), theta_t=theta_t, lambda_fit=lambda_fit,
        residual_a_relative=float(np.linalg.norm(res_a, 2) / norm_a),
        residual_b_relative=float(np.linalg.norm(res_b, 2) / norm_b),
        residual_a_relative_fro=float(np.linalg.norm(res_a) / np.linalg.norm(a_p)),
        residual_b_relative_fro=float(np.linalg.norm(res_b) / np.linalg.norm(b_p)),
        change_a_relative=float(np.linalg.norm(a_off - a_p, 2) / norm_a),
        change_b_relative=float(np.linalg.norm(b_off - b_p, 2) / norm_b),
        off_equilibrium_max_state_rate=float(np.max(np.abs(rates))),
    )

