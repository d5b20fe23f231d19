"""Singular-value margins (seed Fig. 3) and the frozen ("snapshot") controller of (17)-(22)."""

from __future__ import annotations

import numpy as np
import pytest

from fsw.control.laws import Rd2Gains
from fsw.design.errors import DesignCheckError
from fsw.design.margins import (
    StateSpace,
    baseline_margins,
    frozen_rd2_controller,
    loop_margins,
    margins_from_alpha_beta,
    nominal_adaptive_parameters,
    snapshot_margins,
    uncertain_plant,
)
from fsw.design.parameters import DesignParams
from fsw.design.rd2 import finalize_rd2, prepare_rd2
from tests.test_design_synthetic import synthetic_model


def test_seed_margin_numbers() -> None:
    """alpha = 0.956, beta = 0.836 give the seed's [-15.7, 27.1] dB and +-57.1 deg."""
    f = margins_from_alpha_beta(0.956, 0.836)
    assert f.gain_margin_db[0] == pytest.approx(-15.7, abs=0.05)
    assert f.gain_margin_db[1] == pytest.approx(27.1, abs=0.05)
    assert f.phase_margin_deg == pytest.approx(57.1, abs=0.05)
    assert f.gain_margin_alpha_db[0] == pytest.approx(20 * np.log10(1 / 1.956))
    assert f.gain_margin_beta_db[1] == pytest.approx(20 * np.log10(1.836))


def test_alpha_at_least_one_means_unbounded_upper_gain_margin() -> None:
    assert margins_from_alpha_beta(1.2, 0.5).gain_margin_db[1] == np.inf


def test_scalar_loop_against_brute_force() -> None:
    # G(s) = 1/(s + 1)^2, u = -k y: L = k/(s + 1)^2
    k = 3.0
    plant = StateSpace(a=np.array([[-1.0, 1.0], [0.0, -1.0]]), b=np.array([[0.0], [1.0]]),
                       c=np.array([[1.0, 0.0]]), d=np.zeros((1, 1)))
    controller = StateSpace(a=np.zeros((0, 0)), b=np.zeros((0, 1)), c=np.zeros((1, 0)), d=np.array([[-k]]))
    margins = loop_margins(plant, controller, np.logspace(-2, 2, 401))
    w = np.logspace(-2, 2, 200001)
    loop = k / (1j * w + 1) ** 2
    assert margins.alpha == pytest.approx(np.min(np.abs(1 + loop)), rel=1e-6)
    assert margins.beta == pytest.approx(np.min(np.abs(1 + 1 / loop)), rel=1e-6)
    assert margins.closed_loop_stable


def _point(seed: int = 0) -> Rd2Gains:
    # filtered B_s1: on synthetic plant 1 (C A B2 nearly singular) both variants need epsilon ~ 3e5 and
    # ||L|| ~ 1e9; the filter-state check below is at its conditioning limit with the other variant's L
    params = DesignParams(rd2_q_diag=(1.0,) * 10, epsilon_basis="nominal", bs1_variant="filtered-relative-degree-two")
    model = synthetic_model(seed)
    structure = prepare_rd2(model, params)
    design = finalize_rd2(structure, 2.0 * structure.epsilon_min)
    return Rd2Gains(A=model.a, B2=model.b2, Bz=model.bz, C=model.c, K=structure.baseline.k, L=design.l_gain,
                    S=structure.s, S2=design.s2, Rinv=design.rinv, a1_1=params.a1_1, a1_0=params.a1_0,
                    tau_nominal_s=1.0)


def test_snapshot_with_nominal_parameters_is_the_baseline() -> None:
    point = _point()
    base = baseline_margins(point)
    psi_lambda, psi_m = nominal_adaptive_parameters(10, 2, 3)
    snap = snapshot_margins(point, np.zeros((2, 6)), np.eye(2), np.ones(2), psi_lambda, psi_m)
    assert snap.alpha == pytest.approx(base.alpha, rel=1e-9)
    assert snap.beta == pytest.approx(base.beta, rel=1e-9)


def _full_closed_loop_matrix(point: Rd2Gains, plant: StateSpace, psi_lambda: np.ndarray,
                             psi_m: np.ndarray) -> np.ndarray:
    """Closed loop written straight from (17)-(22) with the filter states kept, Psi frozen."""
    n, m = point.B2.shape
    p = point.C.shape[0]
    a1, a0 = point.a1_1, point.a1_0
    sizes = [n, n, m, n, p]  # x, x_m, ubar_bl, xbar_m, ebar_ys
    total = sum(sizes)

    def rhs(state: np.ndarray) -> np.ndarray:
        x, x_m, ubar, xbar, ebar = np.split(state, np.cumsum(sizes)[:-1])
        y = plant.c @ x
        u_bl = -point.K @ x_m                                         # (18)
        e_y = y - point.C @ x_m
        e_ys = point.Rinv @ point.S @ e_y                              # (21)
        ebar_dot = (a1 * e_ys - a0 * ebar) / a1                       # (22)
        x_m_dot = (point.A @ x_m + point.B2 @ u_bl
                   + point.B2 @ (psi_m.T @ (a1 * ebar_dot + a0 * ebar)) + point.L @ e_y)   # (20)
        ubar_dot = (u_bl - a0 * ubar) / a1
        xbar_dot = (x_m - a0 * xbar) / a1
        chibar = np.concatenate([ubar, -x_m, -xbar])
        chibar_dot = np.concatenate([ubar_dot, -x_m_dot, -xbar_dot])
        u = psi_lambda.T @ (a1 * chibar_dot + a0 * chibar)            # (17), (19)
        return np.concatenate([plant.a @ x + plant.b @ u, x_m_dot, ubar_dot, xbar_dot, ebar_dot])

    return np.column_stack([rhs(e) for e in np.eye(total)])


def test_frozen_controller_matches_the_equations_with_filters() -> None:
    point = _point(1)
    rng = np.random.default_rng(5)
    psi_lambda = 0.05 * rng.standard_normal((22, 2))
    psi_lambda[:2] += np.eye(2)
    psi_m = 0.1 * rng.standard_normal((3, 2))
    plant = uncertain_plant(point, 0.05 * rng.standard_normal((2, 6)), np.array([[0.9, 0.1], [0.05, 1.1]]),
                            np.array([1.5, 2.0]))
    controller = frozen_rd2_controller(point, psi_lambda, psi_m)
    reduced = np.block([[plant.a + plant.b @ controller.d @ plant.c, plant.b @ controller.c],
                        [controller.b @ plant.c, controller.a]])
    full = _full_closed_loop_matrix(point, plant, psi_lambda, psi_m)
    # same closed-loop response from a plant-input disturbance to y
    def response(a_cl: np.ndarray, w: float) -> np.ndarray:
        size = a_cl.shape[0]
        b_d = np.vstack([plant.b, np.zeros((size - 10, 2))])
        c_y = np.hstack([plant.c, np.zeros((3, size - 10))])
        return c_y @ np.linalg.solve(1j * w * np.eye(size) - a_cl, b_d)

    for w in (0.01, 0.3, 1.0, 3.0, 30.0):
        reference = response(full, w)
        np.testing.assert_allclose(response(reduced, w), reference, rtol=0, atol=1e-7 * np.abs(reference).max())
    # and the extra poles of the full loop are the filter poles -a1^0/a1^1 (they cancel when Psi is frozen)
    remaining = list(np.linalg.eigvals(full))
    for z in np.linalg.eigvals(reduced):
        k = int(np.argmin(np.abs(np.array(remaining) - z)))
        assert abs(remaining[k] - z) < 1e-4 * (1 + abs(z))
        remaining.pop(k)
    np.testing.assert_allclose(remaining, -point.a1_0 / point.a1_1, atol=1e-5)


def test_uncertain_plant_blocks() -> None:
    point = _point()
    theta_t = np.arange(12.0).reshape(2, 6) * 1e-2
    lam = np.array([[0.8, 0.1], [0.2, 0.9]])
    plant = uncertain_plant(point, theta_t, lam, np.array([2.0, 4.0]), actuator_model="unity-dc")
    a_p, b_p = point.A[:6, :6], point.A[:6, 6:8]
    np.testing.assert_allclose(plant.a[:6, :6], a_p + b_p @ theta_t)
    np.testing.assert_allclose(plant.a[:6, 6:8], b_p @ lam)
    np.testing.assert_allclose(np.diag(plant.a[6:8, 6:8]), [-0.5, -0.25])
    np.testing.assert_allclose(np.diag(plant.b[6:8]), [0.5, 0.25])
    with pytest.raises(DesignCheckError, match="Theta_p"):
        uncertain_plant(point, theta_t.T, lam, np.ones(2))


def test_shapes_of_frozen_parameters_are_checked() -> None:
    with pytest.raises(DesignCheckError, match="Psi_Lambda must be 22x2"):
        frozen_rd2_controller(_point(), np.zeros((20, 2)), np.zeros((3, 2)))
