"""The seed's Lemma 3 fictitious input (relative degree one, the default) against the filtered variant;
the min_transient epsilon policy and its transient measure (fsw.design.transient)."""

from __future__ import annotations

import copy
import functools
import inspect
import math
from types import SimpleNamespace

import numpy as np
import pytest
import scipy.linalg as sla

from fsw.design import margins
from fsw.design.errors import DesignCheckError
from fsw.design.gain_table import build_gain_table
from fsw.design.input_normal_form import check_uncertainty_structure, input_normal_form
from fsw.design.parameters import DesignParams
from fsw.design.spr import UncertaintyCase, uncertain_error_system
from fsw.design.squaring_up import square_up_lemma3
from fsw.design.statespace import input_relative_degrees, transmission_zeros
from fsw.design.transient import baseline_step_transient, seed_actuator_uncertain_plant
from fsw.design.uncertainty import seed_lemma_one_cases
from fsw.gain_table import GainTableError, content_hash, table_to_document, validate_document
from proto.scenario import SEED_LAMBDA, SEED_THETA_P_T
from tests.test_design_synthetic import synthetic_model

#: 8-14 deg every 1 deg (the default grid is every 0.5 deg; this halves the test time).
GRID = {"eta_min_deg": 8.0, "eta_max_deg": 14.0, "eta_step_deg": 1.0}


@functools.lru_cache(maxsize=1)
def _default_table():
    return build_gain_table(DesignParams(**GRID))


@functools.lru_cache(maxsize=1)
def _filtered_table():
    """The filtered variant with the policy it shipped with (1.5 x the largest minimal epsilon)."""
    return build_gain_table(DesignParams(**GRID, bs1_variant="filtered-relative-degree-two", epsilon_policy="uniform"))


def _measure(point, params: DesignParams | None = None) -> tuple[float, float]:
    """(peak actuator deg, peak eta deg) of the transient measure at a table point."""
    params = params or DesignParams()
    rd2 = point.rd2
    theta = params.transient_theta_scale * np.array(SEED_THETA_P_T)
    results = [baseline_step_transient(rd2.A, rd2.B2, rd2.Bz, rd2.C, rd2.K, rd2.L, 6, theta,
                                       np.array(SEED_LAMBDA), tau, rd2.tau_nominal_s, params.transient_horizon_s,
                                       params.transient_sample_s) for tau in params.transient_tau_cases_s]
    return max(r.peak_actuator_deg for r in results), max(r.peak_eta_deg for r in results)


# ---------------------------------------------------------------- the default (seed's Lemma 3) variant

@pytest.mark.slow
def test_default_is_the_seeds_lemma_3_variant() -> None:
    table = _default_table()
    assert table.params["bs1_variant"] == "relative-degree-one"
    assert table.provenance["design_params"]["bs1_variant"] == "relative-degree-one"
    for point in table.points:
        rd2 = point.rd2
        cb_s1 = rd2.C @ rd2.Bs1
        assert np.linalg.norm(cb_s1) > 1e-3 * np.linalg.norm(rd2.C, 2) * np.linalg.norm(rd2.Bs1)   # C B_s1 != 0
        assert np.linalg.matrix_rank(np.hstack([rd2.C @ rd2.A @ rd2.B2, cb_s1])) == 3         # Lemma 3
        assert input_relative_degrees(rd2.A, np.hstack([rd2.B2, rd2.Bs1]), rd2.C).degrees == (2, 2, 1)
        b2_1 = rd2.a1_1 * rd2.A @ rd2.B2 + rd2.a1_0 * rd2.B2
        np.testing.assert_allclose(rd2.Bbar, np.hstack([b2_1, rd2.Bs1]), rtol=1e-12, atol=1e-12)   # (14)


@pytest.mark.slow
def test_default_zeros_are_stable_and_are_the_rosenbrock_zeros() -> None:
    table = _default_table()
    for point in table.points:
        rd2 = point.rd2
        assert rd2.zeros.size == 10 - 5                                           # n - sum r_i
        assert np.max(rd2.zeros.real) < -DesignParams().zero_margin
        np.testing.assert_allclose(rd2.zeros, transmission_zeros(rd2.A, np.hstack([rd2.B2, rd2.Bs1]), rd2.C),
                                   rtol=1e-6, atol=1e-8)
        # {A, Bbar2^1, C}: the squared-up zeros plus one at -a1^0/a1^1 per real (filtered) input
        filter_zeros = rd2.zeros_Bbar[np.abs(rd2.zeros_Bbar + rd2.a1_0 / rd2.a1_1) < 1e-3]
        assert filter_zeros.size == 2 and rd2.zeros_Bbar.size == rd2.zeros.size + 2


@pytest.mark.slow
def test_default_is_certified_with_lemma_one_at_the_seed_uncertainty() -> None:
    table = _default_table()
    assert table.params["lemma1_theta_scale"] == 1.0
    for point in table.points:
        rd2 = point.rd2
        assert np.max(rd2.crm_poles.real) < 0 and rd2.spr_margin > 0
        assert len(point.lemma1_seed_uncertainty) == 3
        assert all(case["spr"] for case in point.lemma1_seed_uncertainty.values())


@pytest.mark.slow
def test_default_gain_is_well_below_the_filtered_variants() -> None:
    new = max(np.max(np.abs(p.rd2.L)) for p in _default_table().points)
    old = max(np.max(np.abs(p.rd2.L)) for p in _filtered_table().points)
    assert new < 0.5 * old
    assert new < 5000 and old > 15000


@pytest.mark.slow
def test_default_transient_is_below_the_filtered_variants() -> None:
    for new_point, old_point in zip(_default_table().points, _filtered_table().points, strict=True):
        new_u, new_eta = _measure(new_point)
        old_u, old_eta = _measure(old_point)
        assert new_u < old_u and new_eta < old_eta


@pytest.mark.slow
def test_filtered_variant_still_builds() -> None:
    table = _filtered_table()
    assert table.params["bs1_variant"] == "filtered-relative-degree-two"
    for point in table.points:
        rd2 = point.rd2
        np.testing.assert_allclose(rd2.C @ rd2.Bs1, 0.0, atol=1e-10 * np.linalg.norm(rd2.Bs1))
        assert input_relative_degrees(rd2.A, np.hstack([rd2.B2, rd2.Bs1]), rd2.C).degrees == (2, 2, 2)
        assert rd2.zeros.size == 4 and rd2.spr_margin > 0


# ---------------------------------------------------------------- the min_transient policy

@pytest.mark.slow
def test_min_transient_is_the_smallest_certifying_candidate() -> None:
    """The transient measure grows with epsilon, so the choice is the first candidate that certifies
    with the required SPR decay margin; the smaller ones certify only at the edge (sigma < 0.1)."""
    table = _default_table()
    selection = table.params["epsilon_selection"]
    assert table.params["epsilon_policy"] == "min_transient"
    assert selection["measure_monotone_in_epsilon"]
    chosen = next(c for c in selection["candidates"] if c["certified"])
    before = selection["candidates"][:selection["candidates"].index(chosen)]
    assert before and all(c["certified"] is False and "SPR margin" in c["failure"] for c in before)
    assert selection["candidates"][0]["epsilon"] == pytest.approx(max(p.rd2.epsilon_min for p in table.points))
    assert all(p.rd2.epsilon == chosen["epsilon"] == selection["epsilon"] for p in table.points)
    assert min(p.rd2.spr_margin for p in table.points) >= DesignParams().min_spr_margin
    peaks = [c["peak_actuator_deg"] for c in selection["candidates"]]
    assert peaks == sorted(peaks)
    worst = max(_measure(p)[0] for p in table.points)
    assert chosen["peak_actuator_deg"] == pytest.approx(worst, rel=1e-9)


@pytest.mark.slow
def test_the_seeds_full_theta_has_no_t0_transient() -> None:
    """At the seed's full Theta_p* the t = 0 snapshot loop is unstable: the measure is infinite there,
    which is why the measure has its own scale (transient_theta_scale)."""
    point = _default_table().point_at(10.0)
    rd2 = point.rd2
    result = baseline_step_transient(rd2.A, rd2.B2, rd2.Bz, rd2.C, rd2.K, rd2.L, 6,
                                     np.array(SEED_THETA_P_T), np.array(SEED_LAMBDA), 1.5, 1.0, 60.0, 0.01)
    assert result.closed_loop_max_real > 0 and math.isinf(result.peak_actuator_deg)


@pytest.mark.slow
def test_step_response_matches_a_fine_matrix_exponential_march() -> None:
    point = _default_table().point_at(11.0)
    rd2 = point.rd2
    theta = 0.3 * np.array(SEED_THETA_P_T)
    result = baseline_step_transient(rd2.A, rd2.B2, rd2.Bz, rd2.C, rd2.K, rd2.L, 6, theta,
                                     np.array(SEED_LAMBDA), 4.0, 1.0, 20.0, 0.01)
    a_t, b_t = seed_actuator_uncertain_plant(rd2.A, rd2.B2, 6, theta, np.array(SEED_LAMBDA), np.full(2, 4.0), 1.0)
    a_cl = np.block([[a_t, -b_t @ rd2.K], [rd2.L @ rd2.C, rd2.A - rd2.B2 @ rd2.K
                                             - rd2.L @ rd2.C]])
    b_cl = np.concatenate([rd2.Bz, rd2.Bz]) @ np.array([0.0, 1.0])
    aug = np.zeros((21, 21))
    aug[:20, :20], aug[:20, 20] = a_cl * 0.01, b_cl * 0.01
    step = sla.expm(aug)
    x, peak_u, peak_eta = np.zeros(20), 0.0, 0.0
    for _ in range(2000):
        x = step[:20, :20] @ x + step[:20, 20]
        peak_u, peak_eta = max(peak_u, np.max(np.abs(x[6:8]))), max(peak_eta, abs(x[4]))
    assert result.peak_actuator_deg == pytest.approx(np.degrees(peak_u), rel=1e-6)
    assert result.peak_eta_deg == pytest.approx(np.degrees(peak_eta), rel=1e-6)


def test_transient_plant_is_the_seed_actuator_form() -> None:
    model = synthetic_model(0)
    theta = 0.1 * np.arange(12.0).reshape(2, 6)
    lam = np.array([[0.9, 0.1], [0.05, 1.1]])
    tau = np.array([1.5, 4.0])
    a_t, b_t = seed_actuator_uncertain_plant(model.a, model.b2, 6, theta, lam, tau, 1.0)
    np.testing.assert_allclose(a_t[6:8, 6:8], -np.diag(1 / tau))          # pole moved to -1/tau
    np.testing.assert_allclose(b_t[6:8], np.eye(2))                        # input gain c = 1/tau_nominal
    if "actuator_model" in inspect.signature(margins.uncertain_plant).parameters:
        point = SimpleNamespace(A=model.a, B2=model.b2, Bz=model.bz, C=model.c, tau_nominal_s=1.0)
        other = margins.uncertain_plant(point, theta, lam, tau, actuator_model="seed")
        np.testing.assert_allclose(other.a, a_t)
        np.testing.assert_allclose(other.b, b_t)


def test_lemma_one_actuator_cases_are_the_seeds_form() -> None:
    """Psi2*^T = [0, -Theta_a-bar*, 0] with c (1 + theta_a) = 1/tau: the actuator block of A* has its
    poles at -1/tau (seed (9)-(10)), Psi1*^T = [Theta_p*^T, 0, 0]."""
    model = synthetic_model(0)
    for tau, case in zip((1.0, 1.5, 4.0), seed_lemma_one_cases(6, 2, 2, (1.0, 1.5, 4.0), 1.0, 1.0), strict=True):
        a_star = model.a + model.b1 @ case.psi1_t + model.b2 @ case.psi2_t
        np.testing.assert_allclose(np.sort(np.linalg.eigvals(a_star[6:8, 6:8]).real), [-1 / tau, -1 / tau], atol=1e-12)
        np.testing.assert_allclose(case.psi1_t[:, :6], np.array(SEED_THETA_P_T))
        assert np.linalg.norm(case.psi1_t[:, 6:]) == 0 and np.linalg.norm(case.psi2_t[:, :6]) == 0


# ---------------------------------------------------------------- construction on synthetic models

@pytest.mark.parametrize("seed", [0, 1, 3])
def test_lemma3_construction_on_synthetic_models(seed: int) -> None:
    model = synthetic_model(seed)
    result = square_up_lemma3(model.a, model.b2, model.c, 0.2, 1.0, zero_margin=0.1)
    assert result.squared.relative_degrees == (2, 2, 1)
    assert np.linalg.norm(model.c @ result.b_s1) > 1e-6
    np.testing.assert_allclose(result.squared.zeros,
                               transmission_zeros(model.a, np.hstack([model.b2, result.b_s1]), model.c))
    assert result.squared.zeros.size == model.n - 5 and np.max(result.squared.zeros.real) < -0.1
    # the filter's zeros are pre-existing zeros of {A, B2^1, C}, kept by the squaring-up
    assert np.sum(np.abs(result.filtered_system.pre_existing_zeros + 5.0) < 1e-5) == 2
    assert result.filtered_system.relative_degrees == (1, 1, 1)


def test_input_normal_form_of_the_lemma3_variant() -> None:
    model = synthetic_model(3)
    a1_1, a1_0 = 0.2, 1.0
    result = square_up_lemma3(model.a, model.b2, model.c, a1_1, a1_0)
    form = input_normal_form(model.a, np.hstack([model.b2, result.b_s1]), model.c, a1_1, a1_0, psi_max=30.0)
    assert form.relative_degrees == (2, 2, 1)
    expected = np.zeros((10, 3))
    expected[:2, :2], expected[2:4, :2], expected[4, 2] = a1_0 * np.eye(2), a1_1 * np.eye(2), 1.0     # (14)
    np.testing.assert_allclose(form.bbar_in, expected, atol=1e-8)
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(form.zero_dynamics)), result.squared.zeros, atol=1e-6)
    rng = np.random.default_rng(0)
    psi1_t, psi2_t = np.zeros((2, 10)), np.zeros((2, 10))
    psi1_t[:, :6] = rng.standard_normal((2, 6))
    psi2_t[:, 6:8] = rng.standard_normal((2, 2))
    check_uncertainty_structure(form, model.a, model.b1, model.b2, model.c, result.bbar, psi1_t, psi2_t, a1_1)
    bad_psi1 = psi1_t.copy()
    bad_psi1[:, 6] = 1.0
    with pytest.raises(DesignCheckError, match=r"Psi1,in\*\^T on the B2 columns"):
        check_uncertainty_structure(form, model.a, model.b1, model.b2, model.c, result.bbar, bad_psi1, psi2_t, a1_1)
    wrong_bbar = np.hstack([model.b2, result.b_s1])     # real columns not filtered
    with pytest.raises(DesignCheckError, match=r"\(14\)"):
        check_uncertainty_structure(form, model.a, model.b1, model.b2, model.c, wrong_bbar, psi1_t, psi2_t, a1_1)


def test_lemma_one_uncertain_system_refuses_unfiltered_real_columns() -> None:
    model = synthetic_model(0)
    result = square_up_lemma3(model.a, model.b2, model.c, 0.2, 1.0)
    case = UncertaintyCase("none", np.zeros((2, 10)), np.zeros((2, 10)))
    eye3 = np.eye(3)
    a_ls, bbar_s, _ = uncertain_error_system(model.a, model.b1, model.b2, result.bbar, model.c, eye3, eye3,
                                             np.zeros((10, 3)), 0.2, 1.0, case)
    np.testing.assert_allclose(bbar_s, result.bbar)
    with pytest.raises(DesignCheckError, match="B2\\^1"):
        uncertain_error_system(model.a, model.b1, model.b2, np.hstack([model.b2, result.b_s1]), model.c, eye3, eye3,
                               np.zeros((10, 3)), 0.2, 1.0, case)


# ---------------------------------------------------------------- parameters and the loader

def test_variant_parameter_is_validated_and_legacy_tables_are_filtered() -> None:
    with pytest.raises(DesignCheckError, match="bs1_variant"):
        DesignParams(bs1_variant="relative-degree-three")  # type: ignore[arg-type]
    data = DesignParams().to_dict()
    assert data["bs1_variant"] == "relative-degree-one"
    del data["bs1_variant"]
    assert DesignParams.from_dict(data).bs1_variant == "filtered-relative-degree-two"


@pytest.mark.slow
def test_loader_validates_the_recorded_variant() -> None:
    document = copy.deepcopy(table_to_document(_default_table()))
    validate_document(document)
    for variant, match in (("filtered-relative-degree-two", "provenance.design_params.bs1_variant"),
                           ("relative-degree-three", "params.bs1_variant: expected one of")):
        bad = copy.deepcopy(document)
        bad["params"]["bs1_variant"] = variant
        bad["provenance"]["content_sha256"] = content_hash(bad)
        with pytest.raises(GainTableError, match=match):
            validate_document(bad)
    # a consistent label on the wrong data is refused by the structure check
    bad = copy.deepcopy(document)
    bad["params"]["bs1_variant"] = "filtered-relative-degree-two"
    bad["provenance"]["design_params"]["bs1_variant"] = "filtered-relative-degree-two"
    bad["provenance"]["content_sha256"] = content_hash(bad)
    with pytest.raises(GainTableError, match=r"points\[0\]\.Bs1: .* input relative degrees \(2, 2, 1\)"):
        validate_document(bad)
