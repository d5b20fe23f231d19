"""Adaptation rates sized for this design (project issue 23): the rule, and the record the gain table keeps.

The spec's starting Gammas (control-design.md "Relative-degree-two adaptive controller": 2000 on the
Lambda rows, 0.2 on the Psi rows, Gamma_m = 400; the same for the relative-degree-one law) come from a
reference design whose measured outputs are NOT scaled: y = [q, w_eta, w_Az]. This design scales them
before the design (control-design.md "L, S, R^-1": y = y_scale [q, w_eta, w_Az], y_scale = [1, 1, 1/V0]),
so for the same physical errors its gradient S2 e_y of seed eq. (35) is much smaller in the A_z channel
(by 1/V0 = 1/68 there, by 1 in the q channel). The same Gamma then adapts more slowly by a factor that
depends on how the errors split between q and w_Az.

The rule ("gradient-match"). Take the error trajectory e_y(t) of the t = 0 snapshot loop (the baseline
observer-based controller, seed (18) and (20), on the uncertain plant of fsw.design.transient: the
design's own transient case, transient_theta_scale x the seed's Theta_p*, its Lambda*, the seed's
actuator form (9) with each true tau of transient_tau_cases_s) after a unit A_z step, over
transient_horizon_s. For each law, the gradient in this design is S2 e_y (S_m e_y for the
relative-degree-one law) and in the unscaled reference S2_ref y_scale^-1 e_y, with S2_ref the first m
rows of the same choice of S (the polar factor, or the transpose, of (C_ref Bbar)^T, seed (23)) built on
C_ref = y_scale^-1 C. The factor at one table point and tau is the ratio of their RMS norms,

    k = rms ||S2_ref y_scale^-1 e_y(t)|| / rms ||S2 e_y(t)||,

the factor of the law is the geometric mean of k over every table point and tau case, rounded to
``adaptation_factor_digits`` significant figures, and every Gamma of that law is the reference's times
it. The adaptive law then moves its estimates, for the same physical errors, about as fast as the
reference design moves its own. The band this is confirmed over is docs/study/adaptation-sweep/.

"reference" keeps the reference's Gammas (the rates before issue 23).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from fsw.control.laws import REFERENCE_GAMMAS, AdaptationConfig
from fsw.design.errors import DesignCheckError
from fsw.design.parameters import DesignParams
from fsw.design.transient import UNIT_AZ_STEP, baseline_snapshot_loop, seed_transient_uncertainty, step_response
from fsw.gain_table import GainPoint

#: Number of airframe states in x_p (vfa-model.md: [V, alpha, theta, q, eta, eta_dot]).
N_AIRFRAME = 6


def s_matrix(c: np.ndarray, bbar: np.ndarray, s_choice: str) -> np.ndarray:
    """S of seed eq. (23) for the output map ``c``: (C Bbar)^T or its orthogonal polar factor."""
    transpose = (c @ bbar).T
    if s_choice == "transpose":
        return transpose
    u, _, vt = np.linalg.svd(transpose)
    return u @ vt


def _round_significant(value: float, digits: int) -> float:
    return float(f"{value:.{digits - 1}e}")


def snapshot_loop_matrix(point: GainPoint, theta_p_t: np.ndarray, lambda_star: np.ndarray,
                         tau_s: float) -> np.ndarray:
    """The t = 0 snapshot closed loop of a table point's rd2 design (fsw.design.transient.baseline_snapshot_loop)."""
    r = point.rd2
    return baseline_snapshot_loop(r.A, r.B2, r.C, r.K, r.L, N_AIRFRAME, theta_p_t, lambda_star, tau_s,
                                  r.tau_nominal_s)


def snapshot_errors(point: GainPoint, theta_p_t: np.ndarray, lambda_star: np.ndarray, tau_s: float,
                    horizon_s: float, sample_s: float) -> np.ndarray:
    """e_y(t) = C (x - x_m) (scaled units, p x samples) of the t = 0 snapshot loop's unit A_z step."""
    r = point.rd2
    a_cl = snapshot_loop_matrix(point, theta_p_t, lambda_star, tau_s)
    max_real = float(np.max(np.linalg.eigvals(a_cl).real))
    if not max_real < 0.0:
        raise DesignCheckError(f"adaptation rates: the t = 0 snapshot loop at eta = {point.eta_deg:g} deg, "
                               f"tau {tau_s:g} s is unstable (max Re {max_real:.3g} 1/s): no error trajectory "
                               "to size the rates on")
    b_cl = np.concatenate([r.Bz, r.Bz]) @ np.asarray(UNIT_AZ_STEP)
    times = np.arange(1, int(round(horizon_s / sample_s)) + 1) * sample_s
    return step_response(a_cl, b_cl, np.hstack([r.C, -r.C]), times)        # (21): e_y = y - C x_m


def gradient_ratio(s_rows: np.ndarray, s_rows_ref: np.ndarray, y_scale: np.ndarray, e_y: np.ndarray) -> float:
    """k = rms ||S_ref y_scale^-1 e_y|| / rms ||S e_y|| (module docstring)."""
    ours = s_rows @ e_y
    reference = s_rows_ref @ (e_y / y_scale[:, None])
    return math.sqrt(float(np.mean(np.sum(reference ** 2, axis=0))) / float(np.mean(np.sum(ours ** 2, axis=0))))


def design_adaptation(points: Sequence[GainPoint], params: DesignParams) -> tuple[AdaptationConfig, dict]:
    """The table's adaptation parameters and the record of how they were derived (module docstring)."""
    m = points[0].rd2.B2.shape[1]
    rd2_factors, rd1_factors, per_point = [], [], []
    if params.adaptation_rate_rule == "gradient-match":
        theta_t, lambda_star = seed_transient_uncertainty(params)
        for point in points:
            ys = np.asarray(point.y_scale, dtype=float)
            s2_ref = s_matrix(point.rd2.C / ys[:, None], point.rd2.Bbar, params.s_choice)[:m]
            sm_ref = s_matrix(point.rd1.C / ys[:, None], point.rd1.Bbar, params.s_choice)[:m]
            for tau in params.transient_tau_cases_s:
                e_y = snapshot_errors(point, theta_t, lambda_star, tau, params.transient_horizon_s,
                                      params.transient_sample_s)
                k2 = gradient_ratio(np.asarray(point.rd2.S2), s2_ref, ys, e_y)
                k1 = gradient_ratio(np.asarray(point.rd1.S_m), sm_ref, ys, e_y)
                rd2_factors.append(k2)
                rd1_factors.append(k1)
                per_point.append({"eta_deg": point.eta_deg, "tau_s": tau, "rd2": k2, "rd1": k1})
        geo2 = math.exp(float(np.mean(np.log(rd2_factors))))
        geo1 = math.exp(float(np.mean(np.log(rd1_factors))))
        factor_rd2 = _round_significant(geo2, params.adaptation_factor_digits)
        factor_rd1 = _round_significant(geo1, params.adaptation_factor_digits)
    else:
        geo2 = geo1 = factor_rd2 = factor_rd1 = 1.0
    if not (math.isfinite(factor_rd2) and factor_rd2 > 0 and math.isfinite(factor_rd1) and factor_rd1 > 0):
        raise DesignCheckError(f"adaptation rates: factors {factor_rd2!r} (rd2), {factor_rd1!r} (rd1) are not "
                               "finite and positive")
    ref = REFERENCE_GAMMAS
    config = AdaptationConfig(
        gamma_lambda=ref["gamma_lambda"] * factor_rd2, gamma_psi=ref["gamma_psi"] * factor_rd2,
        gamma_m=ref["gamma_m"] * factor_rd2, rd1_gamma_lambda=ref["rd1_gamma_lambda"] * factor_rd1,
        rd1_gamma_psi=ref["rd1_gamma_psi"] * factor_rd1, modification=params.adaptation_modification,
        psi_max=params.psi_max,   # Assumption 5's Psi_max, the projection ball of the Psi rows
    ).validate("design adaptation")
    record = {
        "rule": params.adaptation_rate_rule,
        "reference_gammas": dict(ref),
        "factor_rd2": factor_rd2, "factor_rd1": factor_rd1,
        "factor_rd2_unrounded": geo2, "factor_rd1_unrounded": geo1,
        "significant_digits": params.adaptation_factor_digits,
        "error_trajectory": "t = 0 snapshot loop, unit A_z step, transient_theta_scale x seed Theta_p*, seed "
                            "Lambda*, seed actuator form, each transient_tau_cases_s",
        "per_point": per_point,
    }
    return config, record
