"""S, R^-1, L (23)-(26), minimal epsilon, SPR certificate (Lemma 1), LQR (18), rd1/rd2 designs."""

from __future__ import annotations

import numpy as np
import pytest

from fsw.design.errors import DesignCheckError
from fsw.design.lqr import lqr
from fsw.design.parameters import DesignParams
from fsw.design.rd1 import finalize_rd1, prepare_rd1
from fsw.design.rd2 import finalize_rd2, prepare_rd2
from fsw.design.spr import (
    certify_spr,
    hermitian_part_min,
    minimal_epsilon,
    observer_gains,
    output_matrix_s,
)
from fsw.design.squaring_up import square_up
from fsw.design.uncertainty import seed_form_uncertainty
from fsw.gain_table import GainTableError, verify_kyp_matrix
from tests.test_design_synthetic import synthetic_model


def _square_relative_degree_one(seed: int = 0):
    model = synthetic_model(seed)
    squaring = square_up(model.a, model.b2, model.c)
    bbar = (0.2 * model.a + np.eye(model.n)) @ np.hstack([model.b2, squaring.b_s])
    return model.a, bbar, model.c


@pytest.mark.parametrize("choice", ["polar", "transpose"])
def test_s_makes_cbar_bbar_symmetric_positive_definite(choice: str) -> None:
    a, bbar, c = _square_relative_degree_one()
    s = output_matrix_s(c, bbar, choice)
    g0 = s @ c @ bbar
    np.testing.assert_allclose(g0, g0.T, atol=1e-10 * np.linalg.norm(g0))
    assert np.min(np.linalg.eigvalsh(0.5 * (g0 + g0.T))) > 0
    if choice == "polar":
        np.testing.assert_allclose(s @ s.T, np.eye(3), atol=1e-12)


def test_l_is_bbar_rinv_s_and_rinv_formula() -> None:
    a, bbar, c = _square_relative_degree_one()
    s = output_matrix_s(c, bbar)
    rinv, l_gain = observer_gains(a, bbar, c, s, 7.0)
    cbar = s @ c
    g0_inv = np.linalg.inv(cbar @ bbar)
    cab = cbar @ a @ bbar
    np.testing.assert_allclose(rinv, g0_inv @ (cab + cab.T) @ g0_inv + 7.0 * np.eye(3), rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(l_gain, bbar @ rinv @ s, rtol=1e-12)


@pytest.mark.parametrize("seed", [3, 6])
def test_certificate_above_minimal_epsilon(seed: int) -> None:
    a, bbar, c = _square_relative_degree_one(seed)
    s = output_matrix_s(c, bbar)
    eps_min = minimal_epsilon(a, bbar, c, s)
    _, l_gain = observer_gains(a, bbar, c, s, 1.5 * eps_min)
    cert = certify_spr(a, bbar, c, s, l_gain)
    assert np.max(cert.crm_poles.real) < 0
    assert cert.p_min_eig > 0 and cert.lyapunov_max_eig < 0 and cert.kyp_equality_residual < 1e-8
    assert cert.spr_margin > 0 and cert.high_frequency_min_eig > 0 and cert.hermitian_min > 0
    # P certifies G(s - sigma) positive real: P (A_L + sigma I) + (.)^T P <= 0
    a_l = a - l_gain @ c
    shifted = cert.p_matrix @ (a_l + cert.spr_margin * np.eye(a.shape[0]))
    assert np.max(np.linalg.eigvalsh(shifted + shifted.T)) < 0


@pytest.mark.parametrize("seed", [3, 6])
def test_epsilon_too_small_is_rejected(seed: int) -> None:
    a, bbar, c = _square_relative_degree_one(seed)
    s = output_matrix_s(c, bbar)
    eps_min = minimal_epsilon(a, bbar, c, s)
    _, l_gain = observer_gains(a, bbar, c, s, 0.9 * eps_min)
    with pytest.raises(DesignCheckError, match="not Hurwitz|frequency test|KYP|high-frequency"):
        certify_spr(a, bbar, c, s, l_gain)


def test_minimal_epsilon_returns_the_floor_for_an_spr_plant() -> None:
    a, bbar, c = _square_relative_degree_one(0)   # this one is SPR with any epsilon > 0
    assert minimal_epsilon(a, bbar, c, output_matrix_s(c, bbar), epsilon_floor=1e-3) == 1e-3


def test_minimal_epsilon_agrees_with_the_frequency_test() -> None:
    # just below the minimal epsilon the Hermitian part goes indefinite somewhere (or A - LC is unstable)
    a, bbar, c = _square_relative_degree_one(6)
    s = output_matrix_s(c, bbar)
    eps_min = minimal_epsilon(a, bbar, c, s, rel_tol=1e-4)
    assert eps_min > 1.0
    _, l_low = observer_gains(a, bbar, c, s, 0.98 * eps_min)
    a_l = a - l_low @ c
    herm_min, _ = hermitian_part_min(a_l, bbar, s @ c, np.logspace(-3, 4, 4001))
    assert np.max(np.linalg.eigvals(a_l).real) >= 0 or np.min(herm_min) < 0


def test_stored_certificate_is_rechecked() -> None:
    a, bbar, c = _square_relative_degree_one(3)
    s = output_matrix_s(c, bbar)
    _, l_gain = observer_gains(a, bbar, c, s, 2 * minimal_epsilon(a, bbar, c, s))
    cert = certify_spr(a, bbar, c, s, l_gain)
    verify_kyp_matrix(a, bbar, c, s, l_gain, cert.p_matrix, "ok")
    bad = cert.p_matrix.copy()
    bad[0, 0] *= 1.01
    with pytest.raises(GainTableError, match="P Bbar = \\(S C\\)\\^T|P A_L"):
        verify_kyp_matrix(a, bbar, c, s, l_gain, bad, "corrupted")


def test_lqr_gain_and_rejections() -> None:
    model = synthetic_model(0)
    q, r = np.eye(model.n), np.eye(model.m)
    result = lqr(model.a, model.b2, q, r)
    residual = model.a.T @ result.riccati + result.riccati @ model.a - result.riccati @ model.b2 @ np.linalg.solve(
        r, model.b2.T @ result.riccati) + q
    assert np.linalg.norm(residual) < 1e-8 * np.linalg.norm(result.riccati)
    assert np.max(np.linalg.eigvals(model.a - model.b2 @ result.k).real) < 0
    with pytest.raises(DesignCheckError, match="R > 0"):
        lqr(model.a, model.b2, q, -r)


def test_rd2_and_rd1_designs_on_synthetic_model() -> None:
    params = DesignParams(rd2_q_diag=(1.0,) * 10, rd1_q_diag=(1.0,) * 8, epsilon_basis="nominal")
    model = synthetic_model(0)
    rd2_structure = prepare_rd2(model, params)
    rd2 = finalize_rd2(rd2_structure, 1.5 * rd2_structure.epsilon_min)
    np.testing.assert_allclose(rd2.s2, rd2.structure.s[:2])
    rd1_structure = prepare_rd1(model, params)
    rd1 = finalize_rd1(rd1_structure, 1.5 * rd1_structure.epsilon_min)
    assert rd1.certificate.spr_margin > 0
    with pytest.raises(DesignCheckError):
        finalize_rd1(rd1_structure, 0.5 * rd1_structure.epsilon_min)


def test_lemma_one_cases_raise_the_minimal_epsilon_and_are_enforced() -> None:
    model = synthetic_model(3)
    rng = np.random.default_rng(2)
    cases = tuple(seed_form_uncertainty(6, 2, 2, 1.0 * rng.standard_normal((2, 6)), np.eye(2), np.full(2, tau),
                                        name=f"tau {tau}")[0] for tau in (1.5, 4.0))
    with pytest.raises(DesignCheckError, match="needs uncertainty cases"):
        prepare_rd2(model, DesignParams(rd2_q_diag=(1.0,) * 10))
    structure = prepare_rd2(model, DesignParams(rd2_q_diag=(1.0,) * 10), cases)
    assert structure.epsilon_min == structure.epsilon_min_uncertain >= structure.epsilon_min_nominal
    design = finalize_rd2(structure, 1.5 * structure.epsilon_min)
    assert all(result["spr"] for result in design.lemma_one_results.values())
    assert structure.epsilon_min_uncertain > 1.5 * structure.epsilon_min_nominal
    # between the two minima the nominal certificate passes but a case fails: the build refuses
    with pytest.raises(DesignCheckError, match="tau"):
        finalize_rd2(structure, 1.2 * structure.epsilon_min_nominal)
