"""Input normal form T_in (seed Sec. IV-B, eqs. (11)-(16)) for the filtered squaring-up variant.

The squared-up input B_sq = [B2, B_s1] has uniform relative degree two (C B_sq = 0, G = C A B_sq
invertible; see `squaring_up`). With p = m + m_s,

    frak_B = [B_sq, A B_sq] (n x 2p),   frak_C = [C; C A] (2p x n),
    frak_M = null(frak_C) (n x (n - 2p)),
    frak_N = (frak_M^T frak_M)^-1 frak_M^T (I - frak_B (frak_C frak_B)^-1 frak_C),
    T_in = [(frak_C frak_B)^-1 frak_C; frak_N],   T_in^-1 = [frak_B, frak_M],

so frak_N frak_B = 0, frak_C frak_M = 0, frak_N frak_M = I (seed Sec. IV-B; frak_N is the seed's
N-bar of Sec. IV-E). In x_in = T_in x = [xi_1 (p); xi_2 (p); zeta (n - 2p)]:

- B_sq,in = [I; 0; 0] and the filtered input Bbar2^1 = (a1^1 A + a1^0 I) B_sq becomes
  Bbar_in = [a1^0 I; a1^1 I; 0]                                  (14)
- C_in = [0, G, 0]; A_in's xi_1 columns are [0; I; 0]; Z = A_in[zeta, zeta] is the zero-dynamics
  matrix whose eigenvalues are the squared-up zeros                (11)
- B1,in vanishes on the rows of the fictitious input and on zeta; Psi1*^T T_in^-1 vanishes on the
  B2 columns of xi_1 (Assumption 4)                                  (11)
- Psi_bar_max = Psi_max ||T_in^-1||                                   (12)
- for A* = A + B1 Psi1*^T + B2 Psi2*^T, Bbar^1* = [a1^1 A* B2 + a1^0 B2, Bbar2^1 fictitious
  columns]: C Bbar^1* = C Bbar^1 (13) and Bbar^1* = Bbar^1 + B2 a1^1 Psi_in,m*^T (15) with
  Psi_in,m*^T = [Psi2*^T B2, 0_(m x m_s)] (16).

This module is the seed's structure and the proof's; the gains of `spr` are computed in the
original coordinates (they are invariant, control-design.md "L, S, R^-1").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from fsw.design.errors import DesignCheckError

#: Relative residual allowed in the structural identities (11)-(16).
STRUCTURE_RTOL = 1e-8


@dataclass(frozen=True)
class InputNormalForm:
    """T_in, its inverse and the input-normal-form matrices of seed eq. (11)."""

    t_in: np.ndarray
    t_in_inv: np.ndarray
    a_in: np.ndarray
    b_sq_in: np.ndarray
    bbar_in: np.ndarray
    c_in: np.ndarray
    zero_dynamics: np.ndarray       # Z of (11)
    psi_bar_max: float              # (12)
    condition_number: float         # cond(T_in)


def _require_small(value: np.ndarray, reference: float, name: str) -> None:
    size = float(np.linalg.norm(value)) / max(reference, 1e-300)
    if not size <= STRUCTURE_RTOL:
        raise DesignCheckError(f"input normal form: {name} has relative size {size:.3g} > {STRUCTURE_RTOL:g}")


def input_normal_form(a: np.ndarray, b_sq: np.ndarray, c: np.ndarray, a1_1: float, a1_0: float,
                      psi_max: float) -> InputNormalForm:
    """Build T_in for the relative-degree-two squared system {A, B_sq, C} and check (11), (12), (14)."""
    n, p = b_sq.shape
    if c.shape[0] != p:
        raise DesignCheckError(f"input normal form needs a square system; B_sq {b_sq.shape}, C {c.shape}")
    frak_b = np.hstack([b_sq, a @ b_sq])
    frak_c = np.vstack([c, c @ a])
    cb = frak_c @ frak_b
    cb_sv = np.linalg.svd(cb, compute_uv=False)
    if cb_sv[-1] <= 1e-12 * cb_sv[0]:
        raise DesignCheckError(
            f"input normal form: frak_C frak_B is singular (singular values {np.array2string(cb_sv, precision=3)})"
        )
    frak_m = sla.null_space(frak_c)
    if frak_m.shape[1] != n - 2 * p:
        raise DesignCheckError(f"input normal form: null(frak_C) has dimension {frak_m.shape[1]}, expected {n - 2 * p}")
    projector = np.eye(n) - frak_b @ np.linalg.solve(cb, frak_c)
    frak_n = np.linalg.solve(frak_m.T @ frak_m, frak_m.T @ projector)
    t_in = np.vstack([np.linalg.solve(cb, frak_c), frak_n])
    t_in_inv = np.hstack([frak_b, frak_m])
    _require_small(t_in @ t_in_inv - np.eye(n), 1.0, "T_in T_in^-1 - I")
    a_in = t_in @ a @ t_in_inv
    b_sq_in = t_in @ b_sq
    c_in = c @ t_in_inv
    norm_a = np.linalg.norm(a_in)
    e_first = np.vstack([np.eye(p), np.zeros((n - p, p))])
    _require_small(b_sq_in - e_first, 1.0, "B_sq,in - [I; 0; 0]")
    chain = np.vstack([np.zeros((p, p)), np.eye(p), np.zeros((n - 2 * p, p))])
    _require_small(a_in[:, :p] - chain, max(norm_a, 1.0), "A_in[:, xi_1] - [0; I; 0]  (11)")
    g = c @ a @ b_sq
    _require_small(c_in - np.hstack([np.zeros((p, p)), g, np.zeros((p, n - 2 * p))]), np.linalg.norm(g),
                   "C_in - [0, C A B_sq, 0]  (11)")
    bbar = (a1_1 * a + a1_0 * np.eye(n)) @ b_sq
    bbar_in = t_in @ bbar
    expected = np.vstack([a1_0 * np.eye(p), a1_1 * np.eye(p), np.zeros((n - 2 * p, p))])
    _require_small(bbar_in - expected, max(a1_0, a1_1), "Bbar2,in^1 - [a1^0 I; a1^1 I; 0]  (14)")
    zero_dynamics = a_in[2 * p:, 2 * p:]
    return InputNormalForm(t_in=t_in, t_in_inv=t_in_inv, a_in=a_in, b_sq_in=b_sq_in, bbar_in=bbar_in,
                           c_in=c_in, zero_dynamics=zero_dynamics,
                           psi_bar_max=float(psi_max * np.linalg.norm(t_in_inv, 2)),
                           condition_number=float(np.linalg.cond(t_in)))


def check_uncertainty_structure(form: InputNormalForm, a: np.ndarray, b1: np.ndarray, b2: np.ndarray,
                                c: np.ndarray, bbar: np.ndarray, psi1_star_t: np.ndarray,
                                psi2_star_t: np.ndarray, a1_1: float) -> np.ndarray:
    """Check (11) for B1 and Psi1*, and (13), (15), (16) for given structured uncertainties.

    `psi1_star_t` = Psi1*^T = [Theta_p*^T, 0, 0] and `psi2_star_t` = Psi2*^T = [0, Theta_a*^T, 0]
    (m x n each, seed (10)). Returns Psi_in,m*^T of (16).
    """
    n, m = b2.shape
    p = c.shape[0]
    b1_in = form.t_in @ b1
    _require_small(b1_in[m:p], np.linalg.norm(b1_in), "B1,in on the fictitious-input rows of xi_1  (11)")
    _require_small(b1_in[p + m:], np.linalg.norm(b1_in), "B1,in on the fictitious rows of xi_2 and on zeta  (11)")
    psi1_in_t = psi1_star_t @ form.t_in_inv
    _require_small(psi1_in_t[:, :m], max(np.linalg.norm(psi1_in_t), 1e-300),
                   "Psi1,in*^T on the B2 columns of xi_1 (Psi1*^T B2 = 0)  (11)")
    a_star = a + b1 @ psi1_star_t + b2 @ psi2_star_t
    b2_1_star = a1_1 * a_star @ b2 + (bbar[:, :m] - a1_1 * a @ b2)
    bbar_star = np.hstack([b2_1_star, bbar[:, m:]])
    _require_small(c @ bbar_star - c @ bbar, np.linalg.norm(c @ bbar), "C Bbar^1* - C Bbar^1  (13)")
    psi_in_m_t = np.hstack([psi2_star_t @ b2, np.zeros((m, p - m))])
    _require_small(bbar_star - bbar - a1_1 * b2 @ psi_in_m_t, np.linalg.norm(bbar),
                   "Bbar^1* - Bbar^1 - B2 a1^1 Psi_in,m*^T  (15)-(16)")
    return psi_in_m_t
