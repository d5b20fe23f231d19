"""S, R_in^-1, L of seed eqs. (23)-(26), the epsilon policy, and the SPR certificate of Lemma 1.

For the square relative-degree-one system {A, Bbar, C} (Bbar = Bbar2^1, p x p high-frequency gain
C Bbar invertible):

    S     = (C Bbar)^T                                   (23), or its orthogonal polar factor
            U V^T where (C Bbar)^T = U Sigma V^T (control-design.md; keeps S C Bbar = U Sigma U^T
            symmetric positive definite)
    Cbar  = S C
    R^-1  = (Cbar Bbar)^-1 [Cbar A Bbar + (Cbar A Bbar)^T] (Cbar Bbar)^-1 + epsilon I     (24)
    L     = Bbar R^-1 S                                                                  (25)-(26)

(all invariant under T_in, so computed in the original coordinates). Lemma 1 asks that
{A - L C, Bbar, S C} be strictly positive real. The certificate (`certify_spr`) checks

1. A - L C Hurwitz;
2. the frequency test: lambda_min(G(jw) + G(jw)^H) > 0 on a dense grid (and w = 0), G = S C (jwI - A + LC)^-1 Bbar;
3. the high-frequency conditions for a strictly proper G: Cbar Bbar = (Cbar Bbar)^T > 0 and
   lim w^2 (G + G^H) = -(Cbar A_L Bbar + (Cbar A_L Bbar)^T) > 0;
4. the KYP/Lyapunov certificate: a P = P^T > 0 with P Bbar = Cbar^T and
   P A_L + A_L^T P < 0, checked by eigenvalues of the stored P.

Construction of P (`kyp_matrix`). Every P with P Bbar = Cbar^T is P = T^T diag(P11, X) T with
T = [Cbar; N], N = null(Bbar^T)^T, P11 = (Cbar Bbar)^-1 and X = X^T free. In those coordinates
Ahat = T (A_L + sigma I) T^-1 = [[A11, A12], [A21, A22]] (A22 = the zero dynamics), and
P Ahat + Ahat^T P < 0 holds iff Q1 = P11 A11 + A11^T P11 < 0 and, by a Schur complement with
W = -Q1^-1, X Atilde + Atilde^T X + X R X + Q0 < 0 with Atilde = A22 + A21 W P11 A12,
R = A21 W A21^T, Q0 = A12^T P11 W P11 A12. That strict Riccati inequality has a solution
X > 0 iff Atilde is Hurwitz and the Hamiltonian of X Atilde + Atilde^T X + X R X + Q0 + delta I = 0
has no imaginary-axis eigenvalues (bounded-real lemma); X is its stabilizing solution. The
decay sigma > 0 for which this holds certifies that G(s - sigma) is still positive real
(`spr_margin` below); P is stored at half the largest such sigma so P A_L + A_L^T P <= -sigma P.

Epsilon (`minimal_epsilon`): the smallest epsilon for which the KYP inequality is feasible
(bisection on log epsilon) for the nominal system and, optionally, for the uncertain error system
{A* - L* C, Bbar^1*, S C} of Lemma 1 at given structured uncertainties (`UncertaintyCase`,
`uncertain_error_system`); the gain table multiplies it by a margin. This replaces the seed's
epsilon_max of (27), whose formula (its ref. [16]) is not reproduced in the seed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.linalg as sla

from fsw.design.errors import DesignCheckError

SChoice = Literal["polar", "transpose"]

#: Default frequency grid for the Hermitian-part test, rad/s (plus w = 0).
DEFAULT_SPR_FREQUENCIES = np.logspace(-4, 6, 2001)
#: delta of the Riccati equation, relative to the size of its constant term (strictness).
RICCATI_DELTA_RTOL = 1e-6
#: |Re| of a Hamiltonian eigenvalue below this (relative to ||H||) counts as imaginary-axis.
HAMILTONIAN_AXIS_RTOL = 1e-9


def output_matrix_s(c: np.ndarray, bbar: np.ndarray, choice: SChoice = "polar") -> np.ndarray:
    """S of (23): (C Bbar)^T, or its orthogonal polar factor U V^T ((C Bbar)^T = U Sigma V^T)."""
    hfg_t = (c @ bbar).T
    if choice == "transpose":
        return hfg_t
    if choice == "polar":
        u, _, vt = np.linalg.svd(hfg_t)
        return u @ vt
    raise DesignCheckError(f"S choice must be 'polar' or 'transpose', got {choice!r}")


def observer_gains(a: np.ndarray, bbar: np.ndarray, c: np.ndarray, s: np.ndarray,
                   epsilon: float) -> tuple[np.ndarray, np.ndarray]:
    """(R^-1, L) of (24)-(26) for a given S and epsilon."""
    if not epsilon > 0:
        raise DesignCheckError(f"epsilon must be > 0 (seed (27)), got {epsilon}")
    cbar = s @ c
    g0 = cbar @ bbar
    g0_inv = np.linalg.inv(g0)
    cab = cbar @ a @ bbar
    rinv = g0_inv @ (cab + cab.T) @ g0_inv + epsilon * np.eye(g0.shape[0])     # (24)
    rinv = 0.5 * (rinv + rinv.T)
    l_gain = bbar @ rinv @ s                                                     # (25)-(26)
    return rinv, l_gain


@dataclass(frozen=True)
class KypSplit:
    """The coordinates T = [Cbar; N] of the KYP construction (independent of L and epsilon)."""

    t: np.ndarray
    t_inv: np.ndarray
    p11: np.ndarray


def _kyp_split(bbar: np.ndarray, cbar: np.ndarray) -> KypSplit:
    g0 = cbar @ bbar
    asym = np.linalg.norm(g0 - g0.T) / max(np.linalg.norm(g0), 1e-300)
    if asym > 1e-8:
        raise DesignCheckError(f"SPR: Cbar Bbar must be symmetric (P Bbar = Cbar^T), asymmetry {asym:.3g}")
    g0 = 0.5 * (g0 + g0.T)
    g0_eigs = np.linalg.eigvalsh(g0)
    if not g0_eigs[0] > 0:
        raise DesignCheckError(f"SPR: Cbar Bbar must be positive definite, eigenvalues {g0_eigs}")
    t = np.vstack([cbar, sla.null_space(bbar.T).T])
    return KypSplit(t=t, t_inv=np.linalg.inv(t), p11=np.linalg.inv(g0))


def _stabilizing_riccati(a_t: np.ndarray, r: np.ndarray, q: np.ndarray) -> np.ndarray | None:
    """Stabilizing X of X A + A^T X + X R X + Q = 0 (R, Q >= 0), or None when none exists."""
    k = a_t.shape[0]
    ham = np.block([[a_t, r], [-q, -a_t.T]])
    eigs = np.linalg.eigvals(ham)
    if np.min(np.abs(eigs.real)) <= HAMILTONIAN_AXIS_RTOL * np.linalg.norm(ham, 2):
        return None
    schur_t, z, sdim = sla.schur(ham, output="real", sort="lhp")
    if sdim != k:
        return None
    u11, u21 = z[:k, :k], z[k:, :k]
    if np.linalg.cond(u11) > 1e12:
        return None
    x = np.linalg.solve(u11.T, u21.T).T
    return 0.5 * (x + x.T)


def kyp_matrix(a_l: np.ndarray, bbar: np.ndarray, cbar: np.ndarray, decay: float = 0.0,
               split: KypSplit | None = None) -> np.ndarray | None:
    """P > 0 with P Bbar = Cbar^T and P (A_L + decay I) + (.)^T P < 0, or None if none exists."""
    split = split or _kyp_split(bbar, cbar)
    p = bbar.shape[1]
    n = a_l.shape[0]
    a_hat = split.t @ (a_l + decay * np.eye(n)) @ split.t_inv
    a11, a12, a21, a22 = a_hat[:p, :p], a_hat[:p, p:], a_hat[p:, :p], a_hat[p:, p:]
    q1 = split.p11 @ a11 + a11.T @ split.p11
    q1 = 0.5 * (q1 + q1.T)
    if not np.max(np.linalg.eigvalsh(q1)) < 0:
        return None
    w = -np.linalg.inv(q1)
    w = 0.5 * (w + w.T)
    a_tilde = a22 + a21 @ w @ split.p11 @ a12
    if not np.max(np.linalg.eigvals(a_tilde).real) < 0:
        return None
    r = a21 @ w @ a21.T
    q0 = a12.T @ split.p11 @ w @ split.p11 @ a12
    delta = RICCATI_DELTA_RTOL * (np.linalg.norm(q0, 2) + np.linalg.norm(a_tilde, 2))
    x = _stabilizing_riccati(a_tilde, 0.5 * (r + r.T), 0.5 * (q0 + q0.T) + delta * np.eye(n - p))
    if x is None or not np.min(np.linalg.eigvalsh(x)) > 0:
        return None
    p_hat = np.zeros((n, n))
    p_hat[:p, :p] = split.p11
    p_hat[p:, p:] = x
    p_mat = split.t.T @ p_hat @ split.t
    return 0.5 * (p_mat + p_mat.T)


@dataclass(frozen=True)
class UncertaintyCase:
    """A structured uncertainty of seed (10) in design coordinates: Psi1*^T = [Theta_p*^T, 0, 0],
    Psi2*^T = [0, Theta_a*^T-part, 0] (m x n each), with the data Lemma 1 needs (B1, B2, a1)."""

    name: str
    psi1_t: np.ndarray
    psi2_t: np.ndarray


def uncertain_error_system(a: np.ndarray, b1: np.ndarray, b2: np.ndarray, bbar: np.ndarray, c: np.ndarray,
                           s: np.ndarray, rinv: np.ndarray, l_gain: np.ndarray, a1_1: float, a1_0: float,
                           case: UncertaintyCase) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """{A* - L* C, Bbar^1*, S C} of Lemma 1 for one uncertainty (seed (13), (15), (28)-(29)).

    A* = A + B1 Psi1*^T + B2 Psi2*^T; Bbar^1* = [a1^1 A* B2 + a1^0 B2, fictitious columns of Bbar];
    L* = L + a1^1 B2 [Psi2*^T B2, 0] R^-1 S (29). Both B_s1 variants: for the seed's Lemma 3 variant
    the fictitious column is B_s1 itself, which the uncertainty does not touch (13), (14); for the
    filtered variant it is (a1^1 A + a1^0 I) B_s1, kept at its nominal value (the fictitious input
    is a design device, control-design.md "Squaring-up"). The real columns of `bbar` must be
    B2^1 = a1^1 A B2 + a1^0 B2 (14), else `DesignCheckError`.
    """
    m, p = b2.shape[1], c.shape[0]
    b2_1 = a1_1 * a @ b2 + a1_0 * b2
    if np.linalg.norm(bbar[:, :m] - b2_1) > 1e-10 * max(np.linalg.norm(b2_1), 1e-300):
        raise DesignCheckError("Lemma 1 uncertain system: the first m columns of Bbar are not B2^1 = "
                               "a1^1 A B2 + a1^0 B2 (14)")
    a_star = a + b1 @ case.psi1_t + b2 @ case.psi2_t
    bbar_star = np.hstack([a1_1 * a_star @ b2 + a1_0 * b2, bbar[:, m:]])
    psi_in_m_t = np.hstack([case.psi2_t @ b2, np.zeros((m, p - m))])
    l_star = l_gain + a1_1 * b2 @ psi_in_m_t @ rinv @ s
    return a_star - l_star @ c, bbar_star, s @ c


@dataclass(frozen=True)
class LemmaOneData:
    """What the uncertain form of Lemma 1 needs besides (A, Bbar, C, S)."""

    b1: np.ndarray
    b2: np.ndarray
    a1_1: float
    a1_0: float
    cases: tuple[UncertaintyCase, ...]


def kyp_feasible(a: np.ndarray, bbar: np.ndarray, c: np.ndarray, s: np.ndarray, epsilon: float,
                 split: KypSplit | None = None, lemma_one: LemmaOneData | None = None) -> bool:
    """True if the KYP inequality of Lemma 1 is feasible for the L of (26) at this epsilon: for the
    nominal system and, if `lemma_one` is given, for each of its uncertainty cases too."""
    rinv, l_gain = observer_gains(a, bbar, c, s, epsilon)
    a_l = a - l_gain @ c
    if not np.max(np.linalg.eigvals(a_l).real) < 0:
        return False
    if kyp_matrix(a_l, bbar, s @ c, 0.0, split) is None:
        return False
    for case in lemma_one.cases if lemma_one else ():
        a_ls, bbar_s, cbar = uncertain_error_system(a, lemma_one.b1, lemma_one.b2, bbar, c, s, rinv, l_gain,
                                                    lemma_one.a1_1, lemma_one.a1_0, case)
        if not np.max(np.linalg.eigvals(a_ls).real) < 0 or kyp_matrix(a_ls, bbar_s, cbar) is None:
            return False
    return True


def minimal_epsilon(a: np.ndarray, bbar: np.ndarray, c: np.ndarray, s: np.ndarray,
                    epsilon_floor: float = 1e-3, epsilon_ceiling: float = 1e7,
                    rel_tol: float = 1e-3, lemma_one: LemmaOneData | None = None) -> float:
    """Smallest epsilon (>= epsilon_floor) for which {A - LC, Bbar, SC} admits a KYP certificate
    (and, with `lemma_one`, so does {A* - L*C, Bbar^1*, SC} for every case).

    Doubling from epsilon_floor to the first feasible value, then bisection on log epsilon to
    relative tolerance rel_tol; returns the feasible end of the bracket. Raises if no epsilon up
    to epsilon_ceiling works.
    """
    split = _kyp_split(bbar, s @ c)

    def feasible(eps: float) -> bool:
        return kyp_feasible(a, bbar, c, s, eps, split, lemma_one)

    if feasible(epsilon_floor):
        return float(epsilon_floor)
    low, high = epsilon_floor, 2.0 * epsilon_floor
    while not feasible(high):
        low, high = high, 2.0 * high
        if high > epsilon_ceiling:
            raise DesignCheckError(
                f"SPR: no epsilon <= {epsilon_ceiling:g} makes {{A - LC, Bbar, SC}} strictly positive real"
                + (f" for the cases {[case.name for case in lemma_one.cases]}" if lemma_one else "")
            )
    while high / low > 1.0 + rel_tol:
        mid = np.sqrt(low * high)
        if feasible(mid):
            high = mid
        else:
            low = mid
    return float(high)


@dataclass(frozen=True)
class SprCertificate:
    """Verified SPR certificate of {A - L C, Bbar, S C} (Lemma 1)."""

    crm_poles: np.ndarray           # eig(A - L C)
    p_matrix: np.ndarray            # KYP/Lyapunov matrix
    spr_margin: float               # sigma: G(s - sigma) certified positive real with the stored P
    lyapunov_max_eig: float         # lambda_max(P A_L + A_L^T P) (< 0)
    p_min_eig: float                # lambda_min(P) (> 0)
    kyp_equality_residual: float    # ||P Bbar - (S C)^T|| / ||S C||
    hermitian_min: float            # min_w lambda_min(G(jw) + G(jw)^H) on the grid
    hermitian_min_frequency: float  # rad/s where attained
    high_frequency_min_eig: float   # lambda_min(-(Cbar A_L Bbar + (.)^T))


def hermitian_part_min(a_l: np.ndarray, bbar: np.ndarray, cbar: np.ndarray,
                       frequencies: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """lambda_min(G(jw) + G(jw)^H) at each w, G = Cbar (jwI - A_L)^-1 Bbar."""
    n = a_l.shape[0]
    jw = 1j * np.asarray(frequencies, dtype=float)
    resolvent_rhs = np.broadcast_to(bbar.astype(complex), (jw.size, *bbar.shape))
    pencil = jw[:, None, None] * np.eye(n)[None] - a_l[None]
    g = cbar[None] @ np.linalg.solve(pencil, resolvent_rhs)
    herm = g + np.conj(np.transpose(g, (0, 2, 1)))
    return np.linalg.eigvalsh(herm)[:, 0], np.asarray(frequencies, dtype=float)


def certify_spr(a: np.ndarray, bbar: np.ndarray, c: np.ndarray, s: np.ndarray, l_gain: np.ndarray,
                frequencies: np.ndarray = DEFAULT_SPR_FREQUENCIES, name: str = "design point") -> SprCertificate:
    """Verify Lemma 1 for {A - L C, Bbar, S C}; raise `DesignCheckError` naming the failed test."""
    return certify_spr_system(a - l_gain @ c, bbar, s @ c, frequencies, name)


def certify_spr_system(a_l: np.ndarray, bbar: np.ndarray, cbar: np.ndarray,
                       frequencies: np.ndarray = DEFAULT_SPR_FREQUENCIES, name: str = "design point") -> SprCertificate:
    """Verify that {A_L, Bbar, Cbar} is strictly positive real (tests 1-4 of the module docstring)."""
    crm_poles = np.linalg.eigvals(a_l)
    worst = float(np.max(crm_poles.real))
    if not worst < 0:
        raise DesignCheckError(f"{name}: A - L C is not Hurwitz, max Re(eig) = {worst:.6g}")
    if cbar.shape[0] != bbar.shape[1]:
        raise DesignCheckError(f"{name}: SPR needs a square system, Bbar {bbar.shape}, S C {cbar.shape}")
    g0 = cbar @ bbar
    asym = float(np.linalg.norm(g0 - g0.T) / np.linalg.norm(g0))
    g0_min = float(np.min(np.linalg.eigvalsh(0.5 * (g0 + g0.T))))
    if asym > 1e-8 or not g0_min > 0:
        raise DesignCheckError(
            f"{name}: high-frequency condition Cbar Bbar = (Cbar Bbar)^T > 0 fails "
            f"(asymmetry {asym:.3g}, min eigenvalue {g0_min:.6g})"
        )
    hf = -(cbar @ a_l @ bbar + (cbar @ a_l @ bbar).T)
    hf_min = float(np.min(np.linalg.eigvalsh(hf)))
    if not hf_min > 0:
        raise DesignCheckError(
            f"{name}: high-frequency condition lim w^2 (G + G^H) > 0 fails, min eigenvalue {hf_min:.6g}"
        )
    grid = np.concatenate([[0.0], np.asarray(frequencies, dtype=float)])
    herm_min, _ = hermitian_part_min(a_l, bbar, cbar, grid)
    k = int(np.argmin(herm_min))
    if not herm_min[k] > 0:
        raise DesignCheckError(
            f"{name}: frequency test fails, lambda_min(G + G^H) = {herm_min[k]:.6g} at w = {grid[k]:.6g} rad/s"
        )
    split = _kyp_split(bbar, cbar)
    if kyp_matrix(a_l, bbar, cbar, 0.0, split) is None:
        raise DesignCheckError(f"{name}: no KYP matrix P > 0 with P Bbar = (S C)^T and P A_L + A_L^T P < 0")
    zero_dyn = (split.t @ a_l @ split.t_inv)[bbar.shape[1]:, bbar.shape[1]:]
    decay_bound = min(-worst, -float(np.max(np.linalg.eigvals(zero_dyn).real)))
    low, high = 0.0, decay_bound
    for _ in range(40):
        mid = 0.5 * (low + high)
        if kyp_matrix(a_l, bbar, cbar, mid, split) is not None:
            low = mid
        else:
            high = mid
    spr_margin = 0.5 * low
    p_mat = kyp_matrix(a_l, bbar, cbar, spr_margin, split)
    if p_mat is None:
        raise DesignCheckError(f"{name}: KYP matrix at decay {spr_margin:.3g} not found")
    p_min = float(np.min(np.linalg.eigvalsh(p_mat)))
    lyap = p_mat @ a_l + a_l.T @ p_mat
    lyap_max = float(np.max(np.linalg.eigvalsh(0.5 * (lyap + lyap.T))))
    kyp_res = float(np.linalg.norm(p_mat @ bbar - cbar.T) / np.linalg.norm(cbar))
    if not p_min > 0 or not lyap_max < 0 or not kyp_res < 1e-8:
        raise DesignCheckError(
            f"{name}: KYP certificate fails verification: lambda_min(P) = {p_min:.3g}, "
            f"lambda_max(P A_L + A_L^T P) = {lyap_max:.3g}, ||P Bbar - (SC)^T||/||SC|| = {kyp_res:.3g}"
        )
    return SprCertificate(crm_poles=crm_poles, p_matrix=p_mat, spr_margin=float(spr_margin),
                          lyapunov_max_eig=lyap_max, p_min_eig=p_min, kyp_equality_residual=kyp_res,
                          hermitian_min=float(herm_min[k]), hermitian_min_frequency=float(grid[k]),
                          high_frequency_min_eig=hf_min)
