"""Relative-degree-one comparison design (the seed's ref. [14]; control-design.md
"Relative-degree-one adaptive controller").

The same CRM architecture on the model without actuator states, x = [x_p, w] (n = n_p + r):

    A = [[A_p, 0], [C_pz, 0]]     B = [B_p; D_z]     B_z = [0; -I]
    y = C x = diag(y_scale) [C_py x_p; w]             z = C_z x + D_z u,  C_z = [C_pz, 0]

uniform relative degree one (C B full column rank), squared up to {A, Bbar = [B, B_s], C}
(Lemma 3 with C B_s != 0), S = polar factor of (C Bbar)^T (or (C Bbar)^T),
R^-1 = (Cbar Bbar)^-1 [Cbar A Bbar + (.)^T] (Cbar Bbar)^-1 + epsilon I (24 with Bbar),
L = Bbar R^-1 S, K by LQR on (A, B). The runtime law is u = Lambda^T u_bl - Psi^T x_m,
[Lambda; Psi]_dot = -Gamma [u_bl; -x_m] e_y^T S_m^T with S_m the first m rows of S. The
certificate is the same as for the relative-degree-two design (`spr.certify_spr`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fsw.design.design_model import DesignModel
from fsw.design.errors import DesignCheckError
from fsw.design.lqr import LqrResult, lqr
from fsw.design.parameters import DesignParams
from fsw.design.spr import SprCertificate, certify_spr, minimal_epsilon, observer_gains, output_matrix_s
from fsw.design.squaring_up import SquaringUpResult, square_up
from fsw.design.statespace import input_relative_degrees, require_minimal, transmission_zeros


@dataclass(frozen=True)
class Rd1Model:
    """The 8-state design model of the relative-degree-one controller."""

    a: np.ndarray
    b: np.ndarray
    bz: np.ndarray
    c: np.ndarray
    cz: np.ndarray
    dz: np.ndarray

    @property
    def n(self) -> int:
        return self.a.shape[0]

    @property
    def m(self) -> int:
        return self.b.shape[1]


def rd1_model(model: DesignModel) -> Rd1Model:
    """The model without actuator states, from the relative-degree-two design model's plant data."""
    n_p, m, r = model.n_p, model.m, model.c_pz.shape[0]
    a = np.zeros((n_p + r, n_p + r))
    a[:n_p, :n_p] = model.a_p
    a[n_p:, :n_p] = model.c_pz
    b = np.vstack([model.b_p, model.dz])
    bz = np.vstack([np.zeros((n_p, r)), -np.eye(r)])
    c_unscaled = np.zeros((model.p, n_p + r))
    c_unscaled[: model.c_py.shape[0], :n_p] = model.c_py
    c_unscaled[model.c_py.shape[0]:, n_p:] = np.eye(r)
    c = np.diag(model.y_scale) @ c_unscaled
    cz = np.hstack([model.c_pz, np.zeros((r, r))])
    if m != b.shape[1]:
        raise DesignCheckError(f"rd1 model: B has {b.shape[1]} columns, expected m = {m}")
    return Rd1Model(a=a, b=b, bz=bz, c=c, cz=cz, dz=model.dz.copy())


@dataclass(frozen=True)
class Rd1Structure:
    """The epsilon-independent part of the relative-degree-one design."""

    model: Rd1Model
    squaring: SquaringUpResult
    bbar: np.ndarray
    s: np.ndarray
    baseline: LqrResult
    epsilon_min: float
    nonsquare_zeros: np.ndarray


@dataclass(frozen=True)
class Rd1Design:
    """The relative-degree-one controller data at one trim, certified."""

    structure: Rd1Structure
    epsilon: float
    rinv: np.ndarray
    l_gain: np.ndarray
    certificate: SprCertificate

    @property
    def s_m(self) -> np.ndarray:
        """S_m = first m rows of S (the adaptive law's output mixing)."""
        return self.structure.s[: self.structure.model.m]


def prepare_rd1(model: DesignModel, params: DesignParams, name: str = "rd1") -> Rd1Structure:
    """Checks (minimal, stable zeros, uniform relative degree one), squaring-up, S, K, minimal epsilon."""
    m1 = rd1_model(model)
    require_minimal(m1.a, m1.b, m1.c, f"{name} model (A, B, C)")
    zeros = transmission_zeros(m1.a, m1.b, m1.c)
    if zeros.size and not np.max(zeros.real) < 0:
        raise DesignCheckError(f"{name}: {{A, B, C}} has an unstable transmission zero {zeros[-1]:.6g}")
    rd = input_relative_degrees(m1.a, m1.b, m1.c)
    if rd.degrees != (1,) * m1.m or rd.rank != m1.m:
        raise DesignCheckError(
            f"{name}: uniform relative degree one needs rank C B = {m1.m}; degrees {rd.degrees}, rank {rd.rank}"
        )
    squaring = square_up(m1.a, m1.b, m1.c, params.zero_margin, params.squaring_q22, params.squaring_r22)
    if squaring.relative_degrees != (1,) * m1.c.shape[0]:
        raise DesignCheckError(f"{name}: squared system must have relative degree one, got {squaring.relative_degrees}")
    bbar = np.hstack([m1.b, squaring.b_s])
    s = output_matrix_s(m1.c, bbar, params.s_choice)
    baseline = lqr(m1.a, m1.b, np.diag(params.rd1_q_diag), np.diag(params.rd1_r_diag), f"{name} baseline")
    epsilon_min = minimal_epsilon(m1.a, bbar, m1.c, s)
    return Rd1Structure(model=m1, squaring=squaring, bbar=bbar, s=s, baseline=baseline, epsilon_min=epsilon_min,
                        nonsquare_zeros=zeros)


def finalize_rd1(structure: Rd1Structure, epsilon: float, name: str = "rd1") -> Rd1Design:
    """R^-1, L at `epsilon` and the verified SPR certificate of {A - L C, Bbar, S C}."""
    m1 = structure.model
    rinv, l_gain = observer_gains(m1.a, structure.bbar, m1.c, structure.s, epsilon)
    certificate = certify_spr(m1.a, structure.bbar, m1.c, structure.s, l_gain, name=f"{name} (epsilon {epsilon:g})")
    return Rd1Design(structure=structure, epsilon=float(epsilon), rinv=rinv, l_gain=l_gain, certificate=certificate)
