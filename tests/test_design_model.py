"""Design model (seed (8)-(10)), Assumptions 1-4, state-space tools, input normal form (11)-(16)."""

from __future__ import annotations

import numpy as np
import pytest

from fsw.design.design_model import (
    DesignModel,
    build_design_model,
    check_assumptions,
    vfa_design_model,
    vfa_plant_matrices,
)
from fsw.design.errors import DesignCheckError
from fsw.design.input_normal_form import check_uncertainty_structure, input_normal_form
from fsw.design.squaring_up import square_up
from fsw.design.statespace import input_relative_degrees, require_minimal, transmission_zeros
from tests.test_design_synthetic import Y_SCALE, model_with_zero, non_minimal_model, synthetic_model, synthetic_plant


def test_siso_zero_from_rosenbrock_pencil() -> None:
    # G(s) = (s + 2) / ((s + 1)(s + 3)) in controllable canonical form
    a = np.array([[0.0, 1.0], [-3.0, -4.0]])
    b = np.array([[0.0], [1.0]])
    c = np.array([[2.0, 1.0]])
    np.testing.assert_allclose(transmission_zeros(a, b, c), [-2.0], atol=1e-10)


def test_design_model_structure() -> None:
    model = synthetic_model(1)
    n_p, m = 6, 2
    np.testing.assert_allclose(model.b1, model.a @ model.b2 / model.actuator_bandwidth + model.b2, atol=1e-14)
    np.testing.assert_array_equal(model.b2[n_p:n_p + m], np.eye(m))
    np.testing.assert_array_equal(model.bz[n_p + m:], -np.eye(2))
    np.testing.assert_allclose(model.c[2, n_p + m + 1], Y_SCALE[2])
    np.testing.assert_allclose(model.cz[:, n_p:n_p + m], model.dz)


def test_vfa_extraction_indices() -> None:
    a_full = np.arange(49.0).reshape(7, 7)
    b_full = np.arange(35.0).reshape(7, 5)
    c_az = np.arange(7.0).reshape(1, 7)
    d_az = np.arange(5.0).reshape(1, 5) + 100
    a_p, b_p, c_pz, d_z = vfa_plant_matrices(a_full, b_full, c_az, d_az)
    keep = [0, 1, 3, 4, 5, 6]
    np.testing.assert_array_equal(a_p, a_full[np.ix_(keep, keep)])
    np.testing.assert_array_equal(b_p, b_full[np.ix_(keep, [1, 2])])
    np.testing.assert_array_equal(c_pz[0], np.eye(6)[4])          # eta
    np.testing.assert_array_equal(c_pz[1], c_az[0, keep])
    np.testing.assert_array_equal(d_z, [[0, 0], [101, 102]])
    model = vfa_design_model(a_full, b_full, c_az, d_az, trim_speed_ft_s=68.0)
    np.testing.assert_allclose(model.y_scale, [1, 1, 1 / 68.0])
    np.testing.assert_array_equal(model.c[0, :6], np.eye(6)[3])   # q


def test_assumptions_pass_on_generic_model() -> None:
    report = check_assumptions(synthetic_model(0))
    assert report.zeros.size == 0
    assert report.relative_cb2 == 0.0
    assert report.cab2_singular_values[-1] > 0


def test_assumption_1_rejects_non_minimal_model() -> None:
    with pytest.raises(DesignCheckError, match="Assumption 1.*not controllable"):
        check_assumptions(non_minimal_model())


def test_assumption_2_rejects_unstable_zero() -> None:
    with pytest.raises(DesignCheckError, match="Assumption 2.*transmission zero at 0.5"):
        check_assumptions(model_with_zero(0.5))
    check_assumptions(model_with_zero(-0.5))   # stable zero is fine


def test_assumption_3_rejects_relative_degree_one() -> None:
    model = synthetic_model(0)
    c = model.c.copy()
    c[0, 6] = 1.0  # y sees the actuator state directly: C B2 != 0
    bad = DesignModel(**{**model.__dict__, "c": c})
    with pytest.raises(DesignCheckError, match="Assumption 3: C B2 must be 0"):
        check_assumptions(bad)


def test_assumption_3_rejects_rank_deficient_cab2() -> None:
    a_p, b_p, c_pz, d_z, c_py = synthetic_plant(0)
    b_p[:, 1] = b_p[:, 0]          # both inputs act the same way
    d_z[:, 1] = d_z[:, 0]
    model = build_design_model(a_p, b_p, c_pz, d_z, c_py, Y_SCALE)
    with pytest.raises(DesignCheckError, match="Assumption"):
        check_assumptions(model)


def test_require_minimal_names_unobservable() -> None:
    a = np.diag([-1.0, -2.0])
    b = np.ones((2, 1))
    with pytest.raises(DesignCheckError, match="not observable"):
        require_minimal(a, b, np.array([[1.0, 0.0]]), "toy")


def test_relative_degrees() -> None:
    model = synthetic_model(2)
    rd = input_relative_degrees(model.a, model.b2, model.c)
    assert rd.degrees == (2, 2) and rd.rank == 2


def test_input_normal_form_structure_and_uncertainty_checks() -> None:
    model = synthetic_model(3)
    squaring = square_up(model.a, model.b2, model.c, zero_margin=0.1)
    b_sq = np.hstack([model.b2, squaring.b_s])
    a1_1, a1_0 = 0.2, 1.0
    form = input_normal_form(model.a, b_sq, model.c, a1_1, a1_0, psi_max=30.0)
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(form.zero_dynamics)), squaring.zeros, atol=1e-6)
    assert form.psi_bar_max == pytest.approx(30.0 * np.linalg.norm(form.t_in_inv, 2))
    bbar = (a1_1 * model.a + a1_0 * np.eye(model.n)) @ b_sq
    rng = np.random.default_rng(0)
    psi1_t = np.zeros((2, model.n))
    psi1_t[:, :6] = rng.standard_normal((2, 6))
    psi2_t = np.zeros((2, model.n))
    psi2_t[:, 6:8] = rng.standard_normal((2, 2))
    psi_in_m = check_uncertainty_structure(form, model.a, model.b1, model.b2, model.c, bbar, psi1_t, psi2_t, a1_1)
    np.testing.assert_allclose(psi_in_m[:, :2], psi2_t @ model.b2)
    # an uncertainty that acts on the actuator states through B1 breaks Assumption 4 / (11)
    bad_psi1 = psi1_t.copy()
    bad_psi1[:, 6] = 1.0
    with pytest.raises(DesignCheckError, match=r"Psi1,in\*\^T on the B2 columns"):
        check_uncertainty_structure(form, model.a, model.b1, model.b2, model.c, bbar, bad_psi1, psi2_t, a1_1)
