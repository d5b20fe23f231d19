"""Uncertainty characterization (seed Sec. V): exact recovery on synthetic data, VFA fit."""

from __future__ import annotations

import numpy as np
import pytest

from fsw.design.errors import DesignCheckError
from fsw.design.margins import uncertain_plant
from fsw.design.uncertainty import characterize, fit_matched_uncertainty, seed_form_uncertainty
from tests.test_design_synthetic import synthetic_model, synthetic_plant


def test_exact_recovery_of_matched_uncertainty() -> None:
    a_p, b_p, *_ = synthetic_plant(0)
    rng = np.random.default_rng(1)
    theta_t = rng.standard_normal((2, 6))
    lam = np.array([[0.9, 0.2], [0.1, 0.8]])
    fit_theta, fit_lambda, res_a, res_b = fit_matched_uncertainty(a_p, b_p, a_p + b_p @ theta_t, b_p @ lam)
    np.testing.assert_allclose(fit_theta, theta_t, atol=1e-10)
    np.testing.assert_allclose(fit_lambda, lam, atol=1e-12)
    assert np.linalg.norm(res_a) < 1e-10 and np.linalg.norm(res_b) < 1e-12


def test_unmatched_part_shows_in_the_residual() -> None:
    a_p, b_p, *_ = synthetic_plant(0)
    unmatched = np.linalg.svd(b_p)[0][:, 2:3] @ np.ones((1, 6))   # orthogonal to range(B_p)
    _, _, res_a, _ = fit_matched_uncertainty(a_p, b_p, a_p + unmatched, b_p)
    np.testing.assert_allclose(res_a, unmatched, atol=1e-12)


def test_rank_deficient_input_is_refused() -> None:
    a_p, b_p, *_ = synthetic_plant(0)
    b_p[:, 1] = 2 * b_p[:, 0]
    with pytest.raises(DesignCheckError, match="full column rank"):
        fit_matched_uncertainty(a_p, b_p, a_p, b_p)


def test_vfa_fit_at_zero_rate_is_trivial_and_grows_with_rate() -> None:
    zero = characterize(9.0, 0.0)
    np.testing.assert_allclose(zero.theta_t, 0.0, atol=1e-12)
    np.testing.assert_allclose(zero.lambda_fit, np.eye(2), atol=1e-12)
    small, large = characterize(9.0, 0.1), characterize(9.0, 0.2)
    assert 0 < small.change_a_relative < large.change_a_relative
    assert large.residual_a_relative < large.change_a_relative
    assert large.off_equilibrium_max_state_rate > 0


def test_seed_form_is_the_truth_plant_in_other_coordinates() -> None:
    """Psi1*, Psi2*, Lambda_e of (10) describe the same plant as the truth model of `margins`:
    with w_u = Lambda* u_p, A + B1 Psi1*^T + B2 Psi2*^T = T A_truth T^-1 and B2 Lambda_e = T B_truth."""
    model = synthetic_model(0)
    theta_t = 0.1 * np.arange(12.0).reshape(2, 6)
    lam = np.array([[0.79, 0.52], [0.53, 0.91]])
    tau = np.array([1.5, 4.0])
    point = type("P", (), {"A": model.a, "B2": model.b2, "Bz": model.bz, "C": model.c})()
    truth = uncertain_plant(point, theta_t, lam, tau, actuator_model="unity-dc")
    case, lambda_e = seed_form_uncertainty(6, 2, 2, theta_t, lam, tau)
    t = np.eye(10)
    t[6:8, 6:8] = lam
    a_star = model.a + model.b1 @ case.psi1_t + model.b2 @ case.psi2_t
    np.testing.assert_allclose(a_star, t @ truth.a @ np.linalg.inv(t), atol=1e-12)
    np.testing.assert_allclose(model.b2 @ lambda_e, t @ truth.b, atol=1e-12)
    np.testing.assert_allclose(model.c @ np.linalg.inv(t), truth.c, atol=1e-12)   # C does not see u_p
