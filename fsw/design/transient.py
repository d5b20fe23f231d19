"""Transient measure of a design and the "min_transient" epsilon policy (control-design.md "L, S, R^-1").

The measure. For a design point (A, B2, Bz, C, K, L) and a candidate epsilon (which sets L by
(24)-(26)), build the t = 0 snapshot loop of seed Sec. V with the adaptive parameters at their
nominal values (Lambda = I, Psi1 = Psi2 = 0, Psi_m = 0), i.e. the baseline observer-based
controller (18) with the CRM (20) as observer:

    plant (uncertain, seed (8)-(10) with the seed's actuator form (9)):
        x_p' = (A_p + B_p Theta^T) x_p + B_p Lambda* u_p,    u_p' = -(1/tau) u_p + c u   (c = 1/tau_nominal)
        w'   = (C_pz + D_z Theta^T) x_p + D_z Lambda* u_p - z_cmd,    y = C x
    controller:  x_m' = A x_m + B2 u + Bz z_cmd + L (y - C x_m),   u = u_bl = -K x_m      (18), (20)

with Theta^T = transient_theta_scale x the seed's Theta_p*^T, Lambda* the seed's, and each true
actuator tau of `transient_tau_cases_s`. The loop is LTI; its response to a unit A_z command step
(z_cmd = [0, 1] ft/s^2) is computed exactly (eigen-decomposition, checked against the matrix
exponential at t = 1 s) at every `transient_sample_s` over `transient_horizon_s`. The measure is
the peak |u_p| (actuator-state deviation, deg) over time, both actuators and every tau case; the
peak |eta| deviation (deg) is reported with it. An unstable snapshot loop has no transient: its
measure is infinite.

The policy ("min_transient"). Candidates are transient_epsilon_factors x the largest per-point
minimal certifying epsilon (`spr.minimal_epsilon`, on `epsilon_basis`), one epsilon for the whole
table; each candidate's measure is the worst over the grid. The chosen epsilon is the candidate
with the smallest measure among those that certify (the nominal SPR certificate and Lemma 1 at
the uncertainty cases, `rd2.finalize_rd2`, at every point). Candidates are certified in the order
of their measure, so normally only the chosen one is. On the VFA model the measure grows (weakly)
with epsilon, so the choice is the smallest certifying candidate (docs/design.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
import scipy.linalg as sla

from fsw.design.design_model import XP_ETA_INDEX
from fsw.design.errors import DesignCheckError
from fsw.design.margins import uncertain_plant
from fsw.design.parameters import DesignParams
from fsw.design.spr import observer_gains

#: Relative disagreement allowed between the eigen-decomposition response and expm at the horizon.
RESPONSE_CHECK_RTOL = 1e-6
#: Unit A_z command step, z_cmd = [eta_cmd, A_z_cmd] (ft/s^2).
UNIT_AZ_STEP = (0.0, 1.0)


def seed_actuator_uncertain_plant(a: np.ndarray, b2: np.ndarray, n_p: int, theta_p_t: np.ndarray,
                                  lambda_star: np.ndarray, tau_true_s: np.ndarray,
                                  tau_nominal_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(A_t, B_t) of the uncertain plant in x = [x_p, u_p, w] with the seed's actuator form (9):
    u_p' = -(1/tau) u_p + c u, c = 1/tau_nominal (the pole moves, c (1 + theta_a) = 1/tau), from the
    design-model blocks of ``a`` (:func:`fsw.design.margins.uncertain_plant`, the one implementation)."""
    n, m = b2.shape
    blocks = SimpleNamespace(A=a, B2=b2, Bz=np.zeros((n, n - n_p - m)), C=np.zeros((1, n)),
                             tau_nominal_s=tau_nominal_s)
    plant = uncertain_plant(blocks, theta_p_t, lambda_star, tau_true_s, actuator_model="seed")
    return plant.a, plant.b


@dataclass(frozen=True)
class StepTransient:
    """Peaks of one t = 0 snapshot loop's unit A_z step response (deg; inf if the loop is unstable)."""

    tau_s: float
    peak_actuator_deg: float
    peak_eta_deg: float
    closed_loop_max_real: float


def baseline_snapshot_loop(a: np.ndarray, b2: np.ndarray, c: np.ndarray, k: np.ndarray, l_gain: np.ndarray,
                           n_p: int, theta_p_t: np.ndarray, lambda_star: np.ndarray, tau_s: float,
                           tau_nominal_s: float) -> np.ndarray:
    """A_cl of the t = 0 snapshot loop in [x, x_m]: the uncertain plant (seed actuator form (9), true tau
    ``tau_s`` on both surfaces) under the baseline observer-based controller u = -K x_m, seed (18), (20)."""
    m = b2.shape[1]
    a_t, b_t = seed_actuator_uncertain_plant(a, b2, n_p, theta_p_t, lambda_star, np.full(m, tau_s), tau_nominal_s)
    return np.block([[a_t, -b_t @ k], [l_gain @ c, a - b2 @ k - l_gain @ c]])       # (18), (20)


def step_response(a_cl: np.ndarray, b_cl: np.ndarray, outputs: np.ndarray, times: np.ndarray) -> np.ndarray:
    """outputs @ x(t) for x' = A_cl x + b_cl (unit step, x(0) = 0), A_cl Hurwitz: x(t) =
    V diag((e^(lambda t) - 1)/lambda) V^-1 b_cl, checked against the matrix exponential at the
    sample nearest t = 1 s (the fast CRM poles make expm over the whole horizon needlessly costly)."""
    eigenvalues, vectors = np.linalg.eig(a_cl)
    coefficients = np.linalg.solve(vectors, b_cl.astype(complex))
    shape = ((np.exp(np.outer(eigenvalues, times)) - 1.0) / eigenvalues[:, None]) * coefficients[:, None]
    response = ((outputs @ vectors) @ shape).real
    n = a_cl.shape[0]
    check = int(np.argmin(np.abs(times - 1.0)))
    augmented = np.zeros((n + 1, n + 1))
    augmented[:n, :n] = a_cl * times[check]
    augmented[:n, n] = b_cl * times[check]
    reference = outputs @ sla.expm(augmented)[:n, n]
    error = float(np.linalg.norm(response[:, check] - reference))
    if error > RESPONSE_CHECK_RTOL * max(float(np.linalg.norm(reference)), float(np.max(np.abs(response))), 1e-300):
        raise DesignCheckError(f"transient: eigen-decomposition step response disagrees with expm by {error:.3g}")
    return response


def baseline_step_transient(a: np.ndarray, b2: np.ndarray, bz: np.ndarray, c: np.ndarray, k: np.ndarray,
                            l_gain: np.ndarray, n_p: int, theta_p_t: np.ndarray, lambda_star: np.ndarray,
                            tau_s: float, tau_nominal_s: float, horizon_s: float,
                            sample_s: float) -> StepTransient:
    """Peaks of the unit A_z step of the t = 0 snapshot loop (module docstring) for one true tau."""
    n, m = b2.shape
    a_cl = baseline_snapshot_loop(a, b2, c, k, l_gain, n_p, theta_p_t, lambda_star, tau_s, tau_nominal_s)
    b_cl = np.concatenate([bz, bz]) @ np.asarray(UNIT_AZ_STEP)
    max_real = float(np.max(np.linalg.eigvals(a_cl).real))
    if not max_real < 0:
        return StepTransient(tau_s=float(tau_s), peak_actuator_deg=math.inf, peak_eta_deg=math.inf,
                             closed_loop_max_real=max_real)
    outputs = np.zeros((m + 1, 2 * n))
    outputs[:m, n_p:n_p + m] = np.eye(m)          # u_p
    outputs[m, XP_ETA_INDEX] = 1.0                # eta (x_p = [V, alpha, theta, q, eta, eta_dot])
    times = np.arange(1, int(round(horizon_s / sample_s)) + 1) * sample_s
    response = step_response(a_cl, b_cl, outputs, times)
    return StepTransient(tau_s=float(tau_s), peak_actuator_deg=math.degrees(float(np.max(np.abs(response[:m])))),
                         peak_eta_deg=math.degrees(float(np.max(np.abs(response[m])))),
                         closed_loop_max_real=max_real)


def seed_transient_uncertainty(params: DesignParams) -> tuple[np.ndarray, np.ndarray]:
    """(transient_theta_scale x the seed's Theta_p*^T, the seed's Lambda*), rows [d_ao, d_ec]."""
    from proto.scenario import SEED_LAMBDA, SEED_THETA_P_T

    return params.transient_theta_scale * np.array(SEED_THETA_P_T, dtype=float), np.array(SEED_LAMBDA, dtype=float)


@dataclass(frozen=True)
class TransientMeasure:
    """The measure of one design point at one epsilon: the worst peaks over the tau cases."""

    epsilon: float
    cases: tuple[StepTransient, ...]

    @property
    def peak_actuator_deg(self) -> float:
        """The measure: max over tau cases of the peak actuator-state deviation (deg)."""
        return max(case.peak_actuator_deg for case in self.cases)

    @property
    def peak_eta_deg(self) -> float:
        """Max over tau cases of the peak eta deviation (deg)."""
        return max(case.peak_eta_deg for case in self.cases)

    def summary(self) -> dict:
        """JSON-safe summary (an infinite peak, i.e. an unstable loop, is written as null)."""
        def finite(value: float) -> float | None:
            return value if math.isfinite(value) else None

        return {"epsilon": self.epsilon, "peak_actuator_deg": finite(self.peak_actuator_deg),
                "peak_eta_deg": finite(self.peak_eta_deg),
                "cases": {f"tau {case.tau_s:g} s": {"peak_actuator_deg": finite(case.peak_actuator_deg),
                                                    "peak_eta_deg": finite(case.peak_eta_deg),
                                                    "closed_loop_max_real": case.closed_loop_max_real}
                          for case in self.cases}}


def transient_measure(structure, epsilon: float, params: DesignParams) -> TransientMeasure:
    """The measure (module docstring) of an `rd2.Rd2Structure` at `epsilon` (L from (24)-(26))."""
    model = structure.model
    _, l_gain = observer_gains(model.a, structure.bbar, model.c, structure.s, epsilon)
    theta_t, lambda_star = seed_transient_uncertainty(params)
    cases = tuple(
        baseline_step_transient(model.a, model.b2, model.bz, model.c, structure.baseline.k, l_gain, model.n_p,
                                theta_t, lambda_star, tau, model.tau_nominal, params.transient_horizon_s,
                                params.transient_sample_s)
        for tau in params.transient_tau_cases_s
    )
    return TransientMeasure(epsilon=float(epsilon), cases=cases)


@dataclass(frozen=True)
class EpsilonCandidate:
    """One candidate epsilon: its worst measure over the grid and whether it certified (None: not tried)."""

    epsilon: float
    peak_actuator_deg: float
    peak_eta_deg: float
    certified: bool | None
    failure: str | None = None


@dataclass(frozen=True)
class EpsilonSelection:
    """The outcome of the min_transient policy."""

    epsilon: float
    candidates: tuple[EpsilonCandidate, ...]
    per_point: tuple[TransientMeasure, ...]   # the chosen epsilon's measure at each grid point
    designs: tuple                            # finalized `rd2.Rd2Design` per point at the chosen epsilon
    monotone: bool                            # measure non-decreasing in epsilon over the candidates

    def summary(self) -> dict:
        """JSON-safe record for the gain table's params."""
        def finite(value: float) -> float | None:
            return value if math.isfinite(value) else None

        return {
            "epsilon": self.epsilon,
            "measure": "max over grid points and tau cases of peak |u_p| (deg), unit A_z step, t = 0 snapshot "
                       "loop (baseline controller, CRM as observer), seed actuator form",
            "measure_monotone_in_epsilon": self.monotone,
            "candidates": [{"epsilon": c.epsilon, "peak_actuator_deg": finite(c.peak_actuator_deg),
                            "peak_eta_deg": finite(c.peak_eta_deg), "certified": c.certified,
                            "failure": c.failure} for c in self.candidates],
        }


def choose_min_transient_epsilon(structures: Sequence, params: DesignParams,
                                 finalize: Callable[[object, float, int], object]) -> EpsilonSelection:
    """The "min_transient" policy (module docstring). `finalize(structure, epsilon, index)` must
    return the certified design or raise `DesignCheckError` (e.g. `rd2.finalize_rd2`)."""
    floor = max(s.epsilon_min for s in structures)
    epsilons = [factor * floor for factor in params.transient_epsilon_factors]
    measures = [[transient_measure(s, eps, params) for s in structures] for eps in epsilons]
    worst_u = [max(m.peak_actuator_deg for m in row) for row in measures]
    worst_eta = [max(m.peak_eta_deg for m in row) for row in measures]
    certified: dict[int, tuple[bool, str | None]] = {}
    chosen, designs = None, None
    for index in sorted(range(len(epsilons)), key=lambda i: (worst_u[i], epsilons[i])):
        if not math.isfinite(worst_u[index]):
            break
        try:
            designs = tuple(finalize(s, epsilons[index], i) for i, s in enumerate(structures))
        except DesignCheckError as exc:
            certified[index] = (False, str(exc))
            continue
        # A certificate at the edge of feasibility is not robust: require the decay margin sigma
        # (G(s - sigma) positive real, fsw.design.spr) of params.min_spr_margin at every point.
        weakest = min(d.certificate.spr_margin for d in designs)
        if weakest < params.min_spr_margin:
            certified[index] = (False, f"SPR margin {weakest:.4g} < min_spr_margin {params.min_spr_margin:g}")
            continue
        certified[index] = (True, None)
        chosen = index
        break
    candidates = tuple(
        EpsilonCandidate(epsilon=eps, peak_actuator_deg=worst_u[i], peak_eta_deg=worst_eta[i],
                         certified=certified.get(i, (None, None))[0], failure=certified.get(i, (None, None))[1])
        for i, eps in enumerate(epsilons)
    )
    if chosen is None:
        raise DesignCheckError(
            "epsilon policy min_transient: no candidate both certifies and has a stable t = 0 snapshot loop; "
            + "; ".join(f"epsilon {c.epsilon:.4g}: peak u_p {c.peak_actuator_deg:.4g} deg, certified {c.certified}"
                        + (f" ({c.failure})" if c.failure else "") for c in candidates)
        )
    monotone = all(b >= a for a, b in zip(worst_u, worst_u[1:], strict=False))
    return EpsilonSelection(epsilon=float(epsilons[chosen]), candidates=candidates,
                            per_point=tuple(measures[chosen]), designs=designs, monotone=monotone)
