"""Squaring-up of a tall system (seed Lemma 3), recursive for relative degree two.

Reference: Qu, Wiese, Annaswamy, Lavretsky, "Squaring-up method in the presence of transmission
zeros", IFAC 2014 (arXiv 1310.1439); procedure as made precise in control-design.md
"Squaring-up". Given {A, B, C} with p > m (more outputs than inputs), find B_s (p - m columns)
so that the square {A, [B, B_s], C} has every transmission zero in Re s < -zero_margin.

Work on the dual (A', B', C') = (A^T, C^T, B^T), which is wide (p' = p inputs, m' = m outputs),
and find extra output rows C_a; then B_s = C_a^T.

1. T = [pinv(B'); null(B'^T)^T] so T B' = [I; 0]; T A' T^-1 = [[A11, A12], [A21, A22]]
   (A11 is p' x p'), C' T^-1 = [C11, C12].
2. C11 = 0 (relative degree two): apply the procedure to (A22, A21, C12), whose input is the
   first block of states; C_a = [0, C_a,sub] T. The extra input then also has relative degree
   two (C B_s = 0).
3. C11 != 0 (relative degree one): C21 = orthonormal basis of null(C11)^T, C1 = [C11; C21],
   C2~ = [C12; 0], A22~ = A22 - A21 C1^-1 C2~, B_ps2 = last p' - m' columns of A21 C1^-1; the
   zeros are eig(A22~ - B_ps2 C22) with C22 from LQR on (A22~ + zero_margin I, B_ps2) (weights
   q22 I, r22 I); C_a = [C21, C22] T.
4. Uncontrollable modes of (A22~, B_ps2) are zeros of the non-square system; they must satisfy
   Re < -zero_margin, else `DesignCheckError`.

`square_up` on {A, B2, C} gives the filtered variant's B_s1 (C B_s1 = 0, via step 2).
`square_up_lemma3` gives the seed's Lemma 3 B_s1 (relative degree one, C B_s1 != 0): step 3 applied
to the relative-degree-one {A, B2^1, C}, B2^1 = a1^1 A B2 + a1^0 B2 (seed (14)); see its docstring.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from fsw.design.errors import DesignCheckError
from fsw.design.statespace import input_relative_degrees, transmission_zeros, uncontrollable_modes

#: ||C11|| / (||C'|| ||B'||) below this means relative degree > 1 at this recursion level.
RELATIVE_DEGREE_RTOL = 1e-10


@dataclass(frozen=True)
class SquaringUpResult:
    """B_s and what the squared-up system {A, [B, B_s], C} looks like."""

    b_s: np.ndarray                    # (n, p - m) fictitious input columns
    zeros: np.ndarray                  # transmission zeros of {A, [B, B_s], C} (Rosenbrock pencil)
    zeros_construction: np.ndarray     # eig(A22~ - B_ps2 C22) of the deepest level (same set)
    relative_degrees: tuple[int, ...]  # input relative degrees of [B, B_s]
    recursion_depth: int               # 1 + number of relative-degree-two reductions
    pre_existing_zeros: np.ndarray     # uncontrollable modes of (A22~, B_ps2)


def _dual_extra_rows(a: np.ndarray, b: np.ndarray, c: np.ndarray, zero_margin: float, q22: float,
                     r22: float, depth: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Extra output rows C_a of the wide system (A, B, C) (p inputs, m < p outputs).

    Returns (C_a, zeros of the construction, pre-existing zeros, recursion depth).
    """
    n, p = b.shape
    m = c.shape[0]
    if n <= p:
        raise DesignCheckError(
            f"squaring-up level {depth}: {n} states left for {p} inputs; the squared system would "
            "have no zero dynamics (Assumption 3 inequality violated)"
        )
    b_sv = np.linalg.svd(b, compute_uv=False)
    if b_sv[-1] <= 1e-10 * b_sv[0]:
        raise DesignCheckError(
            f"squaring-up level {depth}: input matrix B' has rank < {p} (singular values "
            f"{np.array2string(b_sv, precision=4)}); cannot build T = [pinv(B'); null(B'^T)^T]"
        )
    t = np.vstack([np.linalg.pinv(b), sla.null_space(b.T).T])     # step 1: T B' = [I; 0]
    t_inv = np.linalg.inv(t)
    a_t = t @ a @ t_inv
    c_t = c @ t_inv
    a21, a22 = a_t[p:, :p], a_t[p:, p:]
    c11, c12 = c_t[:, :p], c_t[:, p:]
    scale = np.linalg.norm(c, 2) * np.linalg.norm(b, 2)
    if np.linalg.norm(c11, 2) <= RELATIVE_DEGREE_RTOL * scale:        # step 2: relative degree two
        c_a_sub, zeros, pre, sub_depth = _dual_extra_rows(a22, a21, c12, zero_margin, q22, r22, depth + 1)
        c_a = np.hstack([np.zeros((p - m, p)), c_a_sub]) @ t
        return c_a, zeros, pre, sub_depth
    c11_sv = np.linalg.svd(c11, compute_uv=False)                     # step 3: relative degree one
    if c11_sv[-1] <= 1e-10 * c11_sv[0]:
        raise DesignCheckError(
            f"squaring-up level {depth}: C11 = C' B' has rank < m = {m} (singular values "
            f"{np.array2string(c11_sv, precision=4)}); the non-square system has no uniform relative degree"
        )
    c21 = sla.null_space(c11).T
    c1_inv = np.linalg.inv(np.vstack([c11, c21]))
    c2_tilde = np.vstack([c12, np.zeros((p - m, n - p))])
    a22_tilde = a22 - a21 @ c1_inv @ c2_tilde
    b_ps2 = (a21 @ c1_inv)[:, m:]
    pre = uncontrollable_modes(a22_tilde, b_ps2, rtol=1e-8)           # step 4
    if pre.size and not np.max(pre.real) < -zero_margin:
        raise DesignCheckError(
            f"squaring-up: the non-square system has a transmission zero at {pre[np.argmax(pre.real)]:.6g} "
            f"(uncontrollable mode of (A22~, B_ps2)) with Re >= -{zero_margin:g}; no B_s can move it"
        )
    shifted = a22_tilde + zero_margin * np.eye(n - p)
    q_w = q22 * np.eye(n - p)
    r_w = r22 * np.eye(p - m)
    x = sla.solve_continuous_are(shifted, b_ps2, q_w, r_w)
    c22 = np.linalg.solve(r_w, b_ps2.T @ x)
    zeros = np.linalg.eigvals(a22_tilde - b_ps2 @ c22)
    c_a = np.hstack([c21, c22]) @ t
    return c_a, zeros, pre, depth


def check_zeros_match(zeros: np.ndarray, zeros_construction: np.ndarray, zero_margin: float, label: str) -> None:
    """The Rosenbrock-pencil zeros equal the construction's (relative 1e-5) and lie in Re s < -zero_margin."""
    mismatch = max((float(np.min(np.abs(zeros_construction - z))) / (1.0 + abs(z)) for z in zeros), default=0.0)
    if mismatch > 1e-5:
        raise DesignCheckError(
            f"{label}: Rosenbrock zeros {np.array2string(zeros, precision=5)} differ from the construction "
            f"{np.array2string(zeros_construction, precision=5)} (relative mismatch {mismatch:.2g})"
        )
    if zeros.size and not np.max(zeros.real) < -zero_margin:
        raise DesignCheckError(f"{label}: slowest zero {zeros[np.argmax(zeros.real)]:.6g} has Re >= -{zero_margin:g}")


def square_up(a: np.ndarray, b: np.ndarray, c: np.ndarray, zero_margin: float = 0.1, q22: float = 1.0,
              r22: float = 1.0) -> SquaringUpResult:
    """Lemma 3: B_s (n x (p - m)) with all zeros of {A, [B, B_s], C} in Re s < -zero_margin.

    The zeros are recomputed from the Rosenbrock pencil of the squared system and compared with
    the construction; any disagreement or a zero with Re >= -zero_margin raises.
    """
    a, b, c = (np.asarray(x, dtype=float) for x in (a, b, c))
    n, m = b.shape
    p = c.shape[0]
    if p <= m:
        raise DesignCheckError(f"squaring-up needs more outputs than inputs; p = {p}, m = {m}")
    c_a, zeros_construction, pre, depth = _dual_extra_rows(a.T, c.T, b.T, zero_margin, q22, r22, 1)
    b_s = c_a.T
    b_square = np.hstack([b, b_s])
    zeros = transmission_zeros(a, b_square, c)
    if zeros.size != zeros_construction.size:
        raise DesignCheckError(
            f"squaring-up: Rosenbrock pencil finds {zeros.size} zeros, construction {zeros_construction.size}: "
            f"{np.array2string(zeros, precision=4)} vs {np.array2string(zeros_construction, precision=4)}"
        )
    check_zeros_match(zeros, zeros_construction, zero_margin, "squaring-up: the squared system")
    rd = input_relative_degrees(a, b_square, c)
    if rd.rank != p:
        raise DesignCheckError(
            f"squaring-up: the squared system has no input relative degree: rank of "
            f"[C A^(r_j-1) b_j] = {rd.rank} < {p} (relative degrees {rd.degrees})"
        )
    return SquaringUpResult(b_s=b_s, zeros=zeros, zeros_construction=np.sort_complex(zeros_construction),
                            relative_degrees=rd.degrees, recursion_depth=depth, pre_existing_zeros=pre)


@dataclass(frozen=True)
class Lemma3FictitiousInput:
    """B_s1 of the seed's Lemma 3 (relative degree one) and the systems built from it.

    `squared` describes {A, [B2, B_s1], C} (its zeros from the Rosenbrock pencil, relative degrees
    (2, ..., 2, 1, ..., 1)); `filtered_system` is the squaring-up of {A, B2^1, C} that produced B_s1,
    whose zeros are those of {A, Bbar2^1, C}.
    """

    b_s1: np.ndarray                     # (n, p - m)
    b2_1: np.ndarray                     # B2^1 = a1^1 A B2 + a1^0 B2 (14)
    bbar: np.ndarray                     # Bbar2^1 = [B2^1, B_s1] (14)
    squared: SquaringUpResult            # {A, [B2, B_s1], C}
    filtered_system: SquaringUpResult    # {A, [B2^1, B_s1], C} from the relative-degree-one step


def _remove_filter_zeros(zeros: np.ndarray, filter_zero: float, count: int, what: str) -> np.ndarray:
    """`zeros` without `count` zeros at `filter_zero` (each must be there, to 1e-4 relative)."""
    remaining = list(np.asarray(zeros, dtype=complex))
    for _ in range(count):
        distances = np.abs(np.array(remaining) - filter_zero) if remaining else np.array([np.inf])
        k = int(np.argmin(distances))
        if not distances[k] <= 1e-4 * (1.0 + abs(filter_zero)):
            raise DesignCheckError(
                f"squaring-up (Lemma 3): {what} {np.array2string(np.asarray(zeros), precision=5)} lack the {count} "
                f"zeros of the filter a1^1 s + a1^0 at {filter_zero:.4g}"
            )
        remaining.pop(k)
    return np.sort_complex(np.array(remaining, dtype=complex))


def square_up_lemma3(a: np.ndarray, b2: np.ndarray, c: np.ndarray, a1_1: float, a1_0: float,
                     zero_margin: float = 0.1, q22: float = 1.0, r22: float = 1.0) -> Lemma3FictitiousInput:
    """Lemma 3 with a fictitious input of relative degree one (seed Sec. IV-A, (14)).

    Construction: the real inputs are filtered, B2^1 = a1^1 A B2 + a1^0 B2 (14), which has relative
    degree one (C B2^1 = a1^1 C A B2, full rank by Assumption 3). The non-square relative-degree-one
    system {A, B2^1, C} is squared up by the relative-degree-one step (control-design.md
    "Squaring-up" step 4, `square_up`), and its B_s is B_s1 directly: Bbar2^1 = [B2^1, B_s1].
    {A, B2^1, C} has m pre-existing zeros at -a1^0/a1^1 (the filter: [a1^1 B2 v; v] spans the kernel
    of the Rosenbrock matrix there, since C B2 = 0), which step 5 keeps; every other zero is placed.
    Since C(sI - A)^-1 B2^1 = (a1^1 s + a1^0) C(sI - A)^-1 B2, the zeros of {A, [B2, B_s1], C} are those
    of {A, Bbar2^1, C} without the m filter zeros.

    Checked (each failure raises `DesignCheckError`): the zeros of {A, Bbar2^1, C} from the Rosenbrock
    pencil equal the construction's (in `square_up`); {A, Bbar2^1, C} has relative degree one in every
    column; {A, [B2, B_s1], C} has input relative degrees (2 x m, 1 x (p - m)) with
    [C A B2, C B_s1] of rank p (Lemma 3), so C B_s1 != 0; its Rosenbrock zeros are the construction's
    without the filter zeros, all in Re s < -zero_margin.
    """
    a, b2, c = (np.asarray(x, dtype=float) for x in (a, b2, c))
    n, m = b2.shape
    p = c.shape[0]
    b2_1 = a1_1 * a @ b2 + a1_0 * b2                                    # (14)
    filtered = square_up(a, b2_1, c, zero_margin, q22, r22)
    if filtered.relative_degrees != (1,) * p:
        raise DesignCheckError(
            f"squaring-up (Lemma 3): {{A, [B2^1, B_s1], C}} must have relative degree one in every column, got "
            f"{filtered.relative_degrees}"
        )
    b_s1 = filtered.b_s
    b_square = np.hstack([b2, b_s1])
    rd = input_relative_degrees(a, b_square, c)
    expected_rd = (2,) * m + (1,) * (p - m)
    if rd.degrees != expected_rd or rd.rank != p:
        raise DesignCheckError(
            f"squaring-up (Lemma 3): {{A, [B2, B_s1], C}} must have input relative degrees {expected_rd} with "
            f"[C A B2, C B_s1] of rank {p}; got {rd.degrees}, rank {rd.rank}"
        )
    filter_zero = -a1_0 / a1_1
    zeros = transmission_zeros(a, b_square, c)
    zeros_construction = _remove_filter_zeros(filtered.zeros_construction, filter_zero, m,
                                              "the construction's zeros of {A, Bbar2^1, C}")
    expected_from_bbar = _remove_filter_zeros(filtered.zeros, filter_zero, m,
                                              "the Rosenbrock zeros of {A, Bbar2^1, C}")
    if zeros.size != n - 2 * m - (p - m) or zeros.size != expected_from_bbar.size:
        raise DesignCheckError(
            f"squaring-up (Lemma 3): {{A, [B2, B_s1], C}} has {zeros.size} zeros, expected n - sum r_i = "
            f"{n - 2 * m - (p - m)} = the {expected_from_bbar.size} of {{A, Bbar2^1, C}} minus the filter's"
        )
    check_zeros_match(zeros, zeros_construction, zero_margin, "squaring-up (Lemma 3): {A, [B2, B_s1], C}")
    squared = SquaringUpResult(b_s=b_s1, zeros=zeros, zeros_construction=zeros_construction,
                               relative_degrees=rd.degrees, recursion_depth=filtered.recursion_depth,
                               pre_existing_zeros=filtered.pre_existing_zeros)
    return Lemma3FictitiousInput(b_s1=b_s1, b2_1=b2_1, bbar=np.hstack([b2_1, b_s1]), squared=squared,
                                 filtered_system=filtered)
