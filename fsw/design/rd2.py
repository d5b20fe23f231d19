"""Relative-degree-two design at one trim: seed Sec. IV (Lemma 3, (11)-(16), (18), (23)-(26), Lemma 1).

Two phases, because the epsilon policy may need every point's minimal epsilon first:

1. `prepare_rd2`: Assumptions 1-4 (`design_model.check_assumptions`), the fictitious input B_s1
   of Lemma 3 by `params.bs1_variant` (control-design.md "Squaring-up"):
   - "relative-degree-one" (default, the seed's Lemma 3): `squaring_up.square_up_lemma3`,
     [B2, B_s1] of input relative degrees (2, 2, 1), C B_s1 != 0, Bbar2^1 = [B2^1, B_s1] with
     B2^1 = a1^1 A B2 + a1^0 B2 (14);
   - "filtered-relative-degree-two": `squaring_up.square_up` through its relative-degree-two step,
     C B_s1 = 0, Bbar2^1 = (a1^1 A + a1^0 I)[B2, B_s1];
   then the zeros of {A, Bbar2^1, C} (= squared-up zeros plus one at -a1^0/a1^1 per filtered
   column), the input normal form and its structure checks (11)-(16), S of (23), the baseline K
   of (18) and the minimal epsilon (nominal, and for the given uncertainty cases of Lemma 1).
2. `finalize_rd2`: R_in^-1 and L of (24)-(26) at the chosen epsilon and the verified SPR
   certificate of Lemma 1 for the nominal system; any failure raises `DesignCheckError` and
   stops the build. Each uncertainty case {A* - L*C, Bbar^1*, SC} is certified too: reported
   always, required when `epsilon_basis` is "seed_uncertainty".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fsw.design.design_model import AssumptionReport, DesignModel, check_assumptions
from fsw.design.errors import DesignCheckError
from fsw.design.input_normal_form import (
    InputNormalForm,
    check_uncertainty_structure,
    filtered_input,
    input_normal_form,
)
from fsw.design.lqr import LqrResult, lqr
from fsw.design.parameters import DesignParams
from fsw.design.spr import (
    LemmaOneData,
    SprCertificate,
    UncertaintyCase,
    certify_spr,
    certify_spr_system,
    minimal_epsilon,
    observer_gains,
    output_matrix_s,
    uncertain_error_system,
)
from fsw.design.squaring_up import SquaringUpResult, square_up, square_up_lemma3
from fsw.design.statespace import transmission_zeros


@dataclass(frozen=True)
class Rd2Structure:
    """Everything of the relative-degree-two design that does not depend on epsilon."""

    model: DesignModel
    assumptions: AssumptionReport
    squaring: SquaringUpResult   # describes {A, [B2, B_s1], C} (zeros, relative degrees) for both variants
    b_sq: np.ndarray        # [B2, B_s1]
    bbar: np.ndarray        # Bbar2^1: [B2^1, B_s1] (relative-degree-one) or (a1^1 A + a1^0 I)[B2, B_s1]
    zeros_bbar: np.ndarray  # zeros of {A, Bbar2^1, C}
    normal_form: InputNormalForm
    s: np.ndarray           # (23)
    baseline: LqrResult     # (18)
    epsilon_min: float      # on the basis of params.epsilon_basis
    epsilon_min_nominal: float
    epsilon_min_uncertain: float | None   # with every case of lemma_one (None without cases)
    lemma_one: LemmaOneData | None
    params: DesignParams


@dataclass(frozen=True)
class Rd2Design:
    """The relative-degree-two controller data at one trim, certified."""

    structure: Rd2Structure
    epsilon: float
    rinv: np.ndarray        # R_in^-1 (24)
    l_gain: np.ndarray      # L (26)
    certificate: SprCertificate
    lemma_one_results: dict[str, dict]   # per uncertainty case: {"spr": bool, "spr_margin", "failure"}

    @property
    def s2(self) -> np.ndarray:
        """S2 = first m rows of S, used in the adaptive laws (35)."""
        return self.structure.s[: self.structure.model.m]


def _check_filter_zeros(zeros_bbar: np.ndarray, squared_zeros: np.ndarray, a1_1: float, a1_0: float,
                        filtered_columns: int) -> None:
    """Zeros of {A, Bbar2^1, C} = zeros of {A, [B2, B_s1], C} plus one zero at -a1^0/a1^1 per
    filtered column (control-design.md "Squaring-up": m columns for the seed's Lemma 3 variant,
    whose B_s1 is not filtered; all p for the filtered variant). C (sI - A)^-1 (a1^1 A + a1^0 I) b =
    (a1^1 s + a1^0) C (sI - A)^-1 b for every column with C b = 0."""
    expected = np.concatenate([squared_zeros, np.full(filtered_columns, -a1_0 / a1_1, dtype=complex)])
    if zeros_bbar.size != expected.size:
        raise DesignCheckError(
            f"zeros of {{A, Bbar2^1, C}}: found {zeros_bbar.size}, expected {expected.size} "
            f"({np.array2string(zeros_bbar, precision=4)})"
        )
    remaining = list(zeros_bbar)
    for z in expected:
        distances = np.abs(np.array(remaining) - z)
        k = int(np.argmin(distances))
        # repeated zeros at -a1^0/a1^1 are sensitive (multiple root): tolerance grows like eps^(1/k)
        if distances[k] > 1e-4 * (1.0 + abs(z)):
            raise DesignCheckError(
                f"zeros of {{A, Bbar2^1, C}} {np.array2string(zeros_bbar, precision=5)} are not the squared-up "
                f"zeros plus {filtered_columns} at {-a1_0 / a1_1:.4g}: no match for {z:.5g}"
            )
        remaining.pop(k)


def fictitious_input(model: DesignModel, params: DesignParams,
                     name: str = "rd2") -> tuple[SquaringUpResult, np.ndarray, np.ndarray, int]:
    """B_s1 of Lemma 3 by `params.bs1_variant`: (squaring result of {A, [B2, B_s1], C}, [B2, B_s1],
    Bbar2^1, number of filtered columns). Relative degrees are checked for each variant."""
    if params.bs1_variant == "relative-degree-one":
        lemma3 = square_up_lemma3(model.a, model.b2, model.c, params.a1_1, params.a1_0, params.zero_margin,
                                  params.squaring_q22, params.squaring_r22)
        return lemma3.squared, np.hstack([model.b2, lemma3.b_s1]), lemma3.bbar, model.m
    squaring = square_up(model.a, model.b2, model.c, params.zero_margin, params.squaring_q22, params.squaring_r22)
    if squaring.relative_degrees != (2,) * model.p:
        raise DesignCheckError(
            f"{name}: the filtered variant needs [B2, B_s1] of relative degree two everywhere, got "
            f"{squaring.relative_degrees}"
        )
    b_sq = np.hstack([model.b2, squaring.b_s])
    return squaring, b_sq, filtered_input(model.a, b_sq, model.p, params.a1_1, params.a1_0), model.p


def prepare_rd2(model: DesignModel, params: DesignParams, lemma_one_cases: tuple[UncertaintyCase, ...] = (),
                name: str = "rd2") -> Rd2Structure:
    """Phase 1 of the relative-degree-two design (see module docstring)."""
    assumptions = check_assumptions(model)
    squaring, b_sq, bbar, filtered_columns = fictitious_input(model, params, name)
    zeros_bbar = transmission_zeros(model.a, bbar, model.c)
    _check_filter_zeros(zeros_bbar, squaring.zeros, params.a1_1, params.a1_0, filtered_columns)
    form = input_normal_form(model.a, b_sq, model.c, params.a1_1, params.a1_0, params.psi_max)
    form_zeros = np.sort_complex(np.linalg.eigvals(form.zero_dynamics))
    if form_zeros.size != squaring.zeros.size:
        raise DesignCheckError(
            f"{name}: Z of the input normal form has {form_zeros.size} eigenvalues, {{A, [B2, B_s1], C}} has "
            f"{squaring.zeros.size} zeros (n - sum r_i)  (11)"
        )
    mismatch = max(float(np.min(np.abs(form_zeros - z))) / (1 + abs(z)) for z in squaring.zeros)
    if mismatch > 1e-6:
        raise DesignCheckError(
            f"{name}: eig(Z) of the input normal form {np.array2string(form_zeros, precision=5)} differ from the "
            f"squared-up zeros {np.array2string(squaring.zeros, precision=5)} (mismatch {mismatch:.2g})  (11)"
        )
    # (11), (13), (15), (16) with a structured test uncertainty of the seed's form (10).
    rng = np.random.default_rng(10)
    psi1_t = np.zeros((model.m, model.n))
    psi1_t[:, : model.n_p] = rng.standard_normal((model.m, model.n_p))
    psi2_t = np.zeros((model.m, model.n))
    psi2_t[:, model.n_p: model.n_p + model.m] = rng.standard_normal((model.m, model.m))
    check_uncertainty_structure(form, model.a, model.b1, model.b2, model.c, bbar, psi1_t, psi2_t, params.a1_1)
    s = output_matrix_s(model.c, bbar, params.s_choice)
    baseline = lqr(model.a, model.b2, np.diag(params.rd2_q_diag), np.diag(params.rd2_r_diag), f"{name} baseline")
    epsilon_min_nominal = minimal_epsilon(model.a, bbar, model.c, s)
    lemma_one = (LemmaOneData(b1=model.b1, b2=model.b2, a1_1=params.a1_1, a1_0=params.a1_0, cases=lemma_one_cases)
                 if lemma_one_cases else None)
    epsilon_min_uncertain = (minimal_epsilon(model.a, bbar, model.c, s, lemma_one=lemma_one)
                             if lemma_one else None)
    if params.epsilon_basis == "seed_uncertainty":
        if epsilon_min_uncertain is None:
            raise DesignCheckError(f"{name}: epsilon_basis 'seed_uncertainty' needs uncertainty cases")
        epsilon_min = epsilon_min_uncertain
    else:
        epsilon_min = epsilon_min_nominal
    return Rd2Structure(model=model, assumptions=assumptions, squaring=squaring, b_sq=b_sq, bbar=bbar,
                        zeros_bbar=zeros_bbar, normal_form=form, s=s, baseline=baseline, epsilon_min=epsilon_min,
                        epsilon_min_nominal=epsilon_min_nominal, epsilon_min_uncertain=epsilon_min_uncertain,
                        lemma_one=lemma_one, params=params)


def finalize_rd2(structure: Rd2Structure, epsilon: float, name: str = "rd2") -> Rd2Design:
    """Phase 2: R_in^-1, L at `epsilon` and the verified SPR certificate (raises on failure)."""
    model = structure.model
    rinv, l_gain = observer_gains(model.a, structure.bbar, model.c, structure.s, epsilon)
    certificate = certify_spr(model.a, structure.bbar, model.c, structure.s, l_gain,
                              name=f"{name} (epsilon {epsilon:g})")
    results: dict[str, dict] = {}
    lemma_one = structure.lemma_one
    for case in lemma_one.cases if lemma_one else ():
        a_ls, bbar_s, cbar = uncertain_error_system(model.a, lemma_one.b1, lemma_one.b2, structure.bbar, model.c,
                                                    structure.s, rinv, l_gain, lemma_one.a1_1, lemma_one.a1_0, case)
        try:
            case_cert = certify_spr_system(a_ls, bbar_s, cbar, name=f"{name} (epsilon {epsilon:g}, {case.name})")
            results[case.name] = {"spr": True, "spr_margin": case_cert.spr_margin, "failure": None}
        except DesignCheckError as exc:
            if structure.params.epsilon_basis == "seed_uncertainty":
                raise
            results[case.name] = {"spr": False, "spr_margin": None, "failure": str(exc)}
    return Rd2Design(structure=structure, epsilon=float(epsilon), rinv=rinv, l_gain=l_gain, certificate=certificate,
                     lemma_one_results=results)
