"""The seed's Assumptions 5-6 checked numerically for a scenario's truth (seed Sec. IV-A; issue 8).

The scenario knows the true uncertainty, the flight software does not: this is a launcher-side
analysis that says whether the adaptive law's bounds can contain the ideal parameters of the plant
being flown. Nothing here changes a run; the result goes into the run summary, and a scenario
outside the bounds gets a warning (some are deliberately outside: the literal seed scenario).

Effective input matrix in the design model's sense (control-design.md "Design model", c = 1/tau_nominal):
- seed actuator form (seed eq. 9): u_p' = -(1/tau) u_p + c u, so the input coefficient is nominal and
  Lambda_eff = Lambda*; the actuator pole moves by Psi_2*^T = [0, Theta_a*^T, 0] with
  c (1 + theta_a) = 1/tau;
- unity-DC form: tau u_p' = -u_p + u is the seed form with the input scaled by 1/(c tau), so
  Lambda_eff = Lambda* / (c tau).

Assumption 6: Lambda_eff symmetric positive definite (here: its symmetric part; the seed's own
Lambda* is not exactly symmetric) and ||Lambda_eff||_2 < Lambda_max (the design parameter, 2).
The Lambda estimate of the law targets Lambda_eff^-1 (sitl/analysis/ideal.py), so its projection ball
(AdaptationConfig.lambda_max, Frobenius) must contain ||Lambda_eff^-1||_F.
Assumption 5: ||Psi_1*|| = ||Theta_p*|| and ||Psi_2*|| = ||Theta_a*|| below Psi_max.
"""

from __future__ import annotations

import numpy as np

from fsw.control.laws import AdaptationConfig
from proto.scenario import Scenario

#: Assumption 6's bound on ||Lambda*|| (the seed's Lambda_max = 2, Sec. V).
ASSUMPTION6_LAMBDA_MAX = 2.0


def effective_lambda(scenario: Scenario, tau_s: float, tau_nominal_s: float = 1.0) -> np.ndarray:
    """Lambda_eff of the module docstring for the scenario's actuator form and a true tau."""
    lam = np.asarray(scenario.uncertainty_lambda, dtype=float)
    if scenario.actuator_model == "seed":
        return lam
    return lam * (tau_nominal_s / tau_s)


def check_assumptions(scenario: Scenario, tau_s: float, adaptation: AdaptationConfig,
                      tau_nominal_s: float = 1.0) -> dict:
    """The checks of the module docstring; ``holds`` is True only if every one holds."""
    lam = effective_lambda(scenario, tau_s, tau_nominal_s)
    sym = 0.5 * (lam + lam.T)
    sym_min = float(np.min(np.linalg.eigvalsh(sym)))
    lam_norm = float(np.linalg.norm(lam, 2))
    ideal_estimate_norm = float(np.linalg.norm(np.linalg.inv(lam), "fro")) if sym_min > 0 else float("inf")
    theta_norm = float(np.linalg.norm(scenario.uncertainty_scale * np.asarray(scenario.uncertainty_theta_p_t), 2))
    theta_a = 1.0 - tau_nominal_s / tau_s if scenario.actuator_model == "seed" else 0.0
    checks = {
        "lambda_eff_positive_definite": sym_min > 0.0,
        "lambda_eff_below_lambda_max": lam_norm < ASSUMPTION6_LAMBDA_MAX,
        "ideal_lambda_estimate_inside_ball": ideal_estimate_norm < adaptation.lambda_max,
        "psi1_below_psi_max": theta_norm < adaptation.psi_max,
        "psi2_below_psi_max": abs(theta_a) < adaptation.psi_max,
    }
    return {
        "holds": all(checks.values()),
        "checks": checks,
        "lambda_eff": lam.tolist(),
        "lambda_eff_norm": lam_norm,
        "lambda_eff_sym_min_eig": sym_min,
        "assumption6_lambda_max": ASSUMPTION6_LAMBDA_MAX,
        "ideal_lambda_estimate_norm_fro": ideal_estimate_norm,
        "lambda_estimate_ball": adaptation.lambda_max,
        "theta_p_norm": theta_norm,
        "theta_a": theta_a,
    }
