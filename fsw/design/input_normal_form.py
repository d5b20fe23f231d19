"""Input normal form T_in (seed Sec. IV-B, eqs. (11)-(16)), for both B_s1 variants of Lemma 3.

The squared-up input B_sq = [B2, B_s1] (p = m + m_s columns) has input relative degree two in its
first p2 columns and one in the last p1 = p - p2 (`squaring_up`): the seed's Lemma 3 variant has
p2 = m, p1 = m_s (relative degrees (2, 2, 1) here); the filtered variant has p2 = p, p1 = 0.
Write B_r2 = B_sq[:, :p2], B_r1 = B_sq[:, p2:]. Outputs are split as in the seed ("we part
C^T = [C2^T C1^T]") by an invertible output change W = [W2; W1] with W2 C B_r1 = 0 (W2 an
orthonormal basis of the left null space of C B_r1, W1 = (C B_r1)^+; W = I when p1 = 0):
C2 = W2 C (p2 rows), C1 = W1 C (p1 rows). Then (seed Sec. IV-B, below (9))

    frak_B = [B_r2, A B_r2, B_r1],   frak_C = [C2; C2 A; C1]   (r_s = 2 p2 + p1 rows),
    frak_M = null(frak_C) (n x (n - r_s)),
    frak_N = (frak_M^T frak_M)^-1 frak_M^T (I - frak_B (frak_C frak_B)^-1 frak_C),
    T_in = [(frak_C frak_B)^-1 frak_C; frak_N],   T_in^-1 = [frak_B, frak_M],

so frak_N frak_B = 0, frak_C frak_M = 0, frak_N frak_M = I (frak_N is the seed's N-bar of
Sec. IV-E). In x_in = T_in x = [xi_1 (p2); xi_2 (p2); xi_3 (p1); zeta (n - r_s)]:

- B_sq,in = T_in B_sq: B_r2 -> [I; 0; 0; 0], B_r1 -> [0; 0; I; 0]
- the input Bbar2^1 (only the relative-degree-two columns filtered:
  (a1^1 A + a1^0 I) B_r2, and B_r1 unchanged) becomes
  Bbar_in = [[a1^0 I, 0]; [a1^1 I, 0]; [0, I]; [0, 0]]            (14)
  (for the seed's variant this is exactly (14): B2^1 = a1^1 A B2 + a1^0 B2, Bbar2^1 = [B2^1, B_s1];
  for the filtered variant the first block column is all of Bbar2^1 = (a1^1 A + a1^0 I) B_sq)
- C_in = [C B_r2 (= 0), C A B_r2, C B_r1, 0]; A_in's xi_1 columns are [0; I; 0; 0];
  Z = A_in[zeta, zeta] is the zero-dynamics matrix, eig(Z) = zeros of {A, B_sq, C}       (11)
- B1 = A B2 / c + B2 (Assumption 4), so B1,in vanishes outside the rows of B2 (in xi_1) and of
  A B2 (in xi_2): B1,in = [x, x, 0, 0]^T; Psi1*^T T_in^-1 vanishes on the B2 columns of xi_1
  (Psi1*^T B2 = 0, Assumption 4): Psi1,in*^T = [0, x, x, x]         (11)
- Psi_bar_max = Psi_max ||T_in^-1||                                   (12)
- for A* = A + B1 Psi1*^T + B2 Psi2*^T, Bbar^1* = [a1^1 A* B2 + a1^0 B2, Bbar2^1 fictitious
  columns]: C Bbar^1* = C Bbar^1 (13) and Bbar^1* = Bbar^1 + B2 a1^1 Psi_in,m*^T (15) with
  Psi_in,m*^T = [Psi2*^T B2, 0_(m x m_s)] (16). For the seed's variant the fictitious column is
  B_s1 itself, which the uncertainty does not touch (13); for the filtered variant it is
  (a1^1 A + a1^0 I) B_s1, kept at its nominal value (a design choice: B_s1 is fictitious, only its
  use in L, S, R^-1 matters).

This module is the seed's structure and the proof's; the gains of `spr` are computed in the
original coordinates (they are invariant, control-design.md "L, S, R^-1").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from fsw.design.errors import DesignCheckError
from fsw.design.statespace import input_relative_degrees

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
    relative_degrees: tuple[int, ...]   # of the columns of B_sq: p2 twos, then p1 ones
    output_change: np.ndarray       # W = [W2; W1], C2 = W2 C, C1 = W1 C

    @property
    def relative_degree_two_columns(self) -> int:
        """p2: the columns of B_sq with relative degree two (they come first)."""
        return sum(1 for r in self.relative_degrees if r == 2)


def _require_small(value: np.ndarray, reference: float, name: str) -> None:
    size = float(np.linalg.norm(value)) / max(reference, 1e-300)
    if not size <= STRUCTURE_RTOL:
        raise DesignCheckError(f"input normal form: {name} has relative size {size:.3g} > {STRUCTURE_RTOL:g}")


def filtered_input(a: np.ndarray, b_sq: np.ndarray, p2: int, a1_1: float, a1_0: float) -> np.ndarray:
    """Bbar2^1 = [(a1^1 A + a1^0 I) B_sq[:, :p2], B_sq[:, p2:]]: the relative-degree-two columns
    filtered, the relative-degree-one ones unchanged (seed (14); p2 = p gives the filtered variant)."""
    n = a.shape[0]
    return np.hstack([(a1_1 * a + a1_0 * np.eye(n)) @ b_sq[:, :p2], b_sq[:, p2:]])


def input_normal_form(a: np.ndarray, b_sq: np.ndarray, c: np.ndarray, a1_1: float, a1_0: float,
                      psi_max: float) -> InputNormalForm:
    """Build T_in for the squared system {A, B_sq, C} and check (11), (12), (14) (module docstring).

    B_sq's columns must have input relative degree two first, then one (the two Lemma 3 variants).
    """
    n, p = b_sq.shape
    if c.shape[0] != p:
        raise DesignCheckError(f"input normal form needs a square system; B_sq {b_sq.shape}, C {c.shape}")
    rd = input_relative_degrees(a, b_sq, c)
    p2 = sum(1 for r in rd.degrees if r == 2)
    p1 = p - p2
    if rd.degrees != (2,) * p2 + (1,) * p1 or rd.rank != p:
        raise DesignCheckError(
            f"input normal form: B_sq needs input relative degrees two then one with a full-rank high-frequency "
            f"gain (Lemma 3); got {rd.degrees}, rank {rd.rank}"
        )
    b_r2, b_r1 = b_sq[:, :p2], b_sq[:, p2:]
    if p1:
        c_b_r1 = c @ b_r1
        w2 = sla.null_space(c_b_r1.T).T
        w1 = np.linalg.pinv(c_b_r1)
        output_change = np.vstack([w2, w1])
    else:
        output_change = np.eye(p)
    c2, c1 = output_change[:p2] @ c, output_change[p2:] @ c
    frak_b = np.hstack([b_r2, a @ b_r2, b_r1])
    frak_c = np.vstack([c2, c2 @ a, c1])
    r_s = 2 * p2 + p1
    cb = frak_c @ frak_b
    cb_sv = np.linalg.svd(cb, compute_uv=False)
    if cb_sv[-1] <= 1e-12 * cb_sv[0]:
        raise DesignCheckError(
            f"input normal form: frak_C frak_B is singular (singular values {np.array2string(cb_sv, precision=3)})"
        )
    frak_m = sla.null_space(frak_c)
    if frak_m.shape[1] != n - r_s:
        raise DesignCheckError(f"input normal form: null(frak_C) has dimension {frak_m.shape[1]}, expected {n - r_s}")
    projector = np.eye(n) - frak_b @ np.linalg.solve(cb, frak_c)
    frak_n = np.linalg.solve(frak_m.T @ frak_m, frak_m.T @ projector)
    t_in = np.vstack([np.linalg.solve(cb, frak_c), frak_n])
    t_in_inv = np.hstack([frak_b, frak_m])
    _require_small(t_in @ t_in_inv - np.eye(n), 1.0, "T_in T_in^-1 - I")
    a_in = t_in @ a @ t_in_inv
    b_sq_in = t_in @ b_sq
    c_in = c @ t_in_inv
    norm_a = np.linalg.norm(a_in)
    eye = np.eye(n)
    expected_b_sq_in = np.hstack([eye[:, :p2], eye[:, 2 * p2:r_s]])
    _require_small(b_sq_in - expected_b_sq_in, 1.0, "B_sq,in - [[I, 0]; [0, 0]; [0, I]; [0, 0]]")
    _require_small(a_in[:, :p2] - eye[:, p2:2 * p2], max(norm_a, 1.0), "A_in[:, xi_1] - [0; I; 0; 0]  (11)")
    expected_c_in = np.hstack([np.zeros((p, p2)), c @ a @ b_r2, c @ b_r1, np.zeros((p, n - r_s))])
    _require_small(c_in - expected_c_in, np.linalg.norm(expected_c_in), "C_in - [0, C A B_r2, C B_r1, 0]  (11)")
    bbar_in = t_in @ filtered_input(a, b_sq, p2, a1_1, a1_0)
    expected = np.zeros((n, p))
    expected[:p2, :p2] = a1_0 * np.eye(p2)
    expected[p2:2 * p2, :p2] = a1_1 * np.eye(p2)
    expected[2 * p2:r_s, p2:] = np.eye(p1)
    _require_small(bbar_in - expected, max(a1_0, a1_1, 1.0),
                   "Bbar2,in^1 - [[a1^0 I, 0]; [a1^1 I, 0]; [0, I]; [0, 0]]  (14)")
    zero_dynamics = a_in[r_s:, r_s:]
    return InputNormalForm(t_in=t_in, t_in_inv=t_in_inv, a_in=a_in, b_sq_in=b_sq_in, bbar_in=bbar_in,
                           c_in=c_in, zero_dynamics=zero_dynamics,
                           psi_bar_max=float(psi_max * np.linalg.norm(t_in_inv, 2)),
                           condition_number=float(np.linalg.cond(t_in)), relative_degrees=rd.degrees,
                           output_change=output_change)


def check_uncertainty_structure(form: InputNormalForm, a: np.ndarray, b1: np.ndarray, b2: np.ndarray,
                                c: np.ndarray, bbar: np.ndarray, psi1_star_t: np.ndarray,
                                psi2_star_t: np.ndarray, a1_1: float) -> np.ndarray:
    """Check (11) for B1 and Psi1*, and (13), (15), (16) for given structured uncertainties.

    `psi1_star_t` = Psi1*^T = [Theta_p*^T, 0, 0] and `psi2_star_t` = Psi2*^T = [0, Theta_a*^T, 0]
    (m x n each, seed (10)); `bbar` = Bbar2^1 of the variant (its first m columns must be
    a1^1 A B2 + a1^0 B2). Returns Psi_in,m*^T of (16). Applies to both variants (module docstring).
    """
    n, m = b2.shape
    p = c.shape[0]
    p2 = form.relative_degree_two_columns
    b1_in = form.t_in @ b1
    # B1,in = [x, x, 0, 0]^T: nonzero only on the rows of B2 (xi_1[:m]) and of A B2 (xi_2[:m])  (11)
    outside = np.ones(n, dtype=bool)
    outside[:m] = False
    outside[p2:p2 + m] = False
    _require_small(b1_in[outside], np.linalg.norm(b1_in),
                   "B1,in outside the rows of B2 and A B2 (B1,in = [x, x, 0, 0]^T)  (11)")
    psi1_in_t = psi1_star_t @ form.t_in_inv
    _require_small(psi1_in_t[:, :m], max(np.linalg.norm(psi1_in_t), 1e-300),
                   "Psi1,in*^T on the B2 columns of xi_1 (Psi1*^T B2 = 0)  (11)")
    b2_1 = bbar[:, :m]
    _require_small(b2_1 - form.t_in_inv @ form.bbar_in[:, :m], np.linalg.norm(b2_1),
                   "Bbar2^1 real columns - T_in^-1 Bbar2,in^1 real columns (B2^1 = a1^1 A B2 + a1^0 B2)  (14)")
    a_star = a + b1 @ psi1_star_t + b2 @ psi2_star_t
    b2_1_star = a1_1 * a_star @ b2 + (b2_1 - a1_1 * a @ b2)                     # (13)
    bbar_star = np.hstack([b2_1_star, bbar[:, m:]])
    _require_small(c @ bbar_star - c @ bbar, np.linalg.norm(c @ bbar), "C Bbar^1* - C Bbar^1  (13)")
    psi_in_m_t = np.hstack([psi2_star_t @ b2, np.zeros((m, p - m))])
    _require_small(bbar_star - bbar - a1_1 * b2 @ psi_in_m_t, np.linalg.norm(bbar),
                   "Bbar^1* - Bbar^1 - B2 a1^1 Psi_in,m*^T  (15)-(16)")
    return psi_in_m_t
