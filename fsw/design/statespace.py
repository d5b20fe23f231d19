"""Generic state-space tools: transmission zeros, minimality, relative degree, Hurwitz tests.

Definitions follow the seed's Sec. II:

- Definition 1: the transmission zeros of {A, B, C} are the finite s where the Rosenbrock
  matrix R(s) = [[sI - A, B], [C, 0]] loses rank below its normal rank n + min(m, p).
- Definition 2: column j of B has input relative degree r_j if C A^k b_j = 0 for k < r_j - 1
  and the matrix [C A^(r_1 - 1) b_1, ..., C A^(r_m - 1) b_m] has full column rank.

All rank decisions use singular values relative to the norms of the data, never exact zeros.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from fsw.design.errors import DesignCheckError

#: Relative tolerance for rank decisions (singular value / norm of the tested matrix).
DEFAULT_RANK_RTOL = 1e-9
#: Relative tolerance for the rank of the high-frequency-gain matrix of Definition 2 ii).
HFG_RANK_RTOL = 1e-8


def max_real_part(eigenvalues: np.ndarray) -> float:
    """max Re(lambda) over `eigenvalues` (-inf for an empty set)."""
    eigenvalues = np.asarray(eigenvalues)
    return float(np.max(eigenvalues.real)) if eigenvalues.size else -np.inf


def require_hurwitz(matrix: np.ndarray, name: str, margin: float = 0.0) -> np.ndarray:
    """Return eig(matrix); raise unless every eigenvalue has Re < -margin."""
    eigenvalues = np.linalg.eigvals(matrix)
    worst = max_real_part(eigenvalues)
    if not worst < -margin:
        raise DesignCheckError(
            f"{name} is not Hurwitz with margin {margin:g}: max Re(eig) = {worst:.6g} "
            f"(eigenvalues {np.array2string(eigenvalues, precision=4)})"
        )
    return eigenvalues


def pbh_controllability_margin(a: np.ndarray, b: np.ndarray) -> tuple[float, complex]:
    """Smallest relative PBH singular value min_lambda sigma_min([A - lambda I, B]) / ||[A, B]||.

    (A, B) is controllable iff this is > 0 (Popov-Belevitch-Hautus test at each eigenvalue
    of A). Returns the margin and the eigenvalue where it is attained.
    """
    n = a.shape[0]
    scale = max(np.linalg.norm(np.hstack([a, b]), 2), 1e-300)
    worst, worst_eig = np.inf, 0j
    for eigenvalue in np.linalg.eigvals(a):
        pencil = np.hstack([a - eigenvalue * np.eye(n), b])
        sigma = np.linalg.svd(pencil, compute_uv=False)[n - 1] / scale
        if sigma < worst:
            worst, worst_eig = float(sigma), complex(eigenvalue)
    return worst, worst_eig


def uncontrollable_modes(a: np.ndarray, b: np.ndarray, rtol: float = DEFAULT_RANK_RTOL) -> np.ndarray:
    """Eigenvalues lambda of A where [A - lambda I, B] loses rank (PBH), relative tolerance rtol."""
    n = a.shape[0]
    if b.shape[1] == 0:
        return np.linalg.eigvals(a)
    scale = max(np.linalg.norm(np.hstack([a, b]), 2), 1e-300)
    modes = []
    for eigenvalue in np.linalg.eigvals(a):
        sigma = np.linalg.svd(np.hstack([a - eigenvalue * np.eye(n), b]), compute_uv=False)[n - 1]
        if sigma <= rtol * scale:
            modes.append(eigenvalue)
    return np.array(modes, dtype=complex)


def require_minimal(a: np.ndarray, b: np.ndarray, c: np.ndarray, name: str,
                    rtol: float = DEFAULT_RANK_RTOL) -> tuple[float, float]:
    """Raise unless (A, B, C) is controllable and observable (PBH); return both margins."""
    ctrb_margin, ctrb_eig = pbh_controllability_margin(a, b)
    obsv_margin, obsv_eig = pbh_controllability_margin(a.T, c.T)
    if not ctrb_margin > rtol:
        raise DesignCheckError(
            f"{name}: (A, B) is not controllable: PBH sigma_min/||[A, B]|| = {ctrb_margin:.3g} "
            f"<= {rtol:g} at eigenvalue {ctrb_eig:.6g}"
        )
    if not obsv_margin > rtol:
        raise DesignCheckError(
            f"{name}: (A, C) is not observable: PBH sigma_min/||[A; C]|| = {obsv_margin:.3g} "
            f"<= {rtol:g} at eigenvalue {obsv_eig:.6g}"
        )
    return ctrb_margin, obsv_margin


def _finite_generalized_eigenvalues(m: np.ndarray, n: np.ndarray, finite_bound: float) -> np.ndarray:
    alpha_beta = sla.eigvals(m, n, homogeneous_eigvals=True)
    alpha, beta = alpha_beta[0], alpha_beta[1]
    keep = np.abs(beta) * finite_bound > np.abs(alpha)
    return alpha[keep] / beta[keep]


def _square_zeros(a: np.ndarray, b: np.ndarray, c: np.ndarray, finite_bound: float) -> np.ndarray:
    n, m = a.shape[0], b.shape[1]
    big = np.block([[a, b], [c, np.zeros((c.shape[0], m))]])
    e = np.zeros_like(big)
    e[:n, :n] = np.eye(n)
    return _finite_generalized_eigenvalues(big, e, finite_bound)


def transmission_zeros(a: np.ndarray, b: np.ndarray, c: np.ndarray,
                       rtol: float = 1e-6, finite_bound: float = 1e8) -> np.ndarray:
    """Transmission zeros (Definition 1) from the Rosenbrock pencil.

    Square systems (p = m): the finite generalized eigenvalues of
    [[A, B], [C, 0]] - s [[I, 0], [0, 0]].
    Tall systems (p > m): s is a zero iff it is a zero of {A, B, W C} for every W (m x p), so the
    zeros are the common zeros of two squared-down systems {A, B, W1 C}, {A, B, W2 C} with fixed
    orthonormal W1, W2 (matched with relative tolerance rtol), each then confirmed by the rank
    drop of the full pencil R(s): sigma_(n+m)(R(s)) <= rtol (||[[A, B], [C, 0]]|| + |s|).
    Wide systems (p < m): the zeros of the dual {A^T, C^T, B^T}.
    Zeros are returned sorted by real part (the slowest, right-most, last).
    """
    a, b, c = (np.asarray(x, dtype=float) for x in (a, b, c))
    n = a.shape[0]
    m, p = b.shape[1], c.shape[0]
    if p < m:
        return transmission_zeros(a.T, c.T, b.T, rtol, finite_bound)
    if p == m:
        zeros = _square_zeros(a, b, c, finite_bound)
    else:
        rng = np.random.default_rng(20140101)  # fixed projections: deterministic, not a tuning knob
        w1 = np.linalg.qr(rng.standard_normal((p, m)))[0].T
        w2 = np.linalg.qr(rng.standard_normal((p, m)))[0].T
        zeros_1 = _square_zeros(a, b, w1 @ c, finite_bound)
        zeros_2 = _square_zeros(a, b, w2 @ c, finite_bound)
        big = np.block([[a, b], [c, np.zeros((p, m))]])
        e = np.zeros_like(big)
        e[:n, :n] = np.eye(n)
        scale = np.linalg.norm(big, 2)
        zeros_list = []
        for s in zeros_1:
            if zeros_2.size == 0 or np.min(np.abs(zeros_2 - s)) > rtol * (1.0 + abs(s)):
                continue
            sigma = np.linalg.svd(big - s * e, compute_uv=False)
            if sigma[n + m - 1] <= rtol * (scale + abs(s)):
                zeros_list.append(s)
        zeros = np.array(zeros_list, dtype=complex)
    zeros = np.asarray(zeros, dtype=complex)
    order = np.lexsort((zeros.imag, zeros.real))
    return zeros[order]


@dataclass(frozen=True)
class RelativeDegree:
    """Input relative degrees (Definition 2) and the matrix whose rank condition (2) decides them."""

    degrees: tuple[int, ...]
    high_frequency_gain: np.ndarray  # [C A^(r_1-1) b_1, ..., C A^(r_m-1) b_m]
    rank: int


def input_relative_degrees(a: np.ndarray, b: np.ndarray, c: np.ndarray, max_degree: int = 4,
                           rtol: float = DEFAULT_RANK_RTOL) -> RelativeDegree:
    """Input relative degree r_j of each column b_j (Definition 2 of the seed).

    r_j is the smallest r with ||C A^(r-1) b_j|| > rtol * ||C|| ||A||^(r-1) ||b_j||; the rank
    of [C A^(r_j - 1) b_j]_j is returned so the caller can check condition ii).
    """
    norm_a = max(np.linalg.norm(a, 2), 1e-300)
    norm_c = np.linalg.norm(c, 2)
    degrees, columns = [], []
    for j in range(b.shape[1]):
        column = b[:, j]
        norm_b = np.linalg.norm(column)
        power = column.copy()
        for r in range(1, max_degree + 1):
            markov = c @ power
            if np.linalg.norm(markov) > rtol * norm_c * norm_a ** (r - 1) * norm_b:
                degrees.append(r)
                columns.append(markov)
                break
            power = a @ power
        else:
            raise DesignCheckError(
                f"input {j}: C A^k b_{j} = 0 for every k < {max_degree}: no input relative degree"
            )
    hfg = np.column_stack(columns)
    sigma = np.linalg.svd(hfg, compute_uv=False)
    rank = int(np.sum(sigma > HFG_RANK_RTOL * max(sigma[0], 1e-300)))
    return RelativeDegree(tuple(degrees), hfg, rank)
