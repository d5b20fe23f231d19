"""Size the seed's uncertainty for this airframe by the loop margins it produces (vfa-model.md).

The seed's Theta_p* was identified on its own airframe; applied literally here it is far too large
(the open-loop plant goes unstable). What the seed does state is its effect on the loop: at t = 0
the snapshot margins (uncertain LTI plant, adaptive parameters frozen at nominal, i.e. the
baseline controller with the CRM as observer; `fsw.design.margins.snapshot_margins`) are
[-4.0, 4.6] dB and +-23.8 deg. This module finds the scale s >= 0 of the seed's Theta_p*^T
(direction kept, Lambda* the seed's) at which the t = 0 snapshot loop of a gain-table point has
those margins, for a given true actuator tau and actuator model ("seed" eq. (9) or "unity-dc").

One scalar cannot match three numbers, so two criteria are reported:

1. phase match (primary): the smallest s at which the phase margin falls to the target, found by
   scanning s on [0, scale_max] (doubling scale_max while no crossing is found, up to
   scale_limit) and bisecting the first bracket. A closed loop that is unstable counts as phase
   margin 0 (the singular-value margins certify nothing there), so if the phase margin is still
   above the target when the loop loses stability the crossing is the stability boundary; the
   result says so (`phase_match_at_stability_boundary`). Why the phase margin: it is the seed's
   headline number and the only one of the three that is a function of a single quantity,
   max(alpha, beta) (PM = 2 asin(max(alpha, beta)/2)), continuous and, on the scans done here,
   monotone in s; the gain-margin ends are each the wider of two intervals (alpha's and beta's)
   and switch between them. The seed's three numbers are one (alpha, beta) = (0.412, 0.369):
   +-23.8 deg and 4.6 dB (1/(1 - alpha)) both give alpha = 0.412, -4.0 dB (1 - beta) gives
   beta = 0.369. Matching the phase margin therefore also matches the upper gain margin whenever
   alpha > beta in this loop too, and what is left over (the lower gain margin) measures how far
   this loop's beta/alpha ratio is from the seed's, which no scale of Theta can set.
2. least mismatch (secondary check): the s minimizing the RMS relative error of the three margins,
   J(s) = sqrt(mean_i ((m_i(s) - t_i) / t_i)^2) over (GM low dB, GM high dB, PM deg) (relative, so
   each target weighs the same whatever its unit), on the scan and then refined by a bounded
   scalar minimization on the cells around the best scan point; J = inf for an unstable loop.

If at s = 0 (Theta = 0, only Lambda* and tau) a margin is already at or below its target, no
scale reaches that target (the margins shrink with s): the result lists it in `unreachable`, the
phase match is None when the phase margin is one of them, and the least-mismatch scale is None
when all three are. The scan is also checked for monotonicity (phase margin, upper gain margin and
the magnitude of the lower gain margin nonincreasing in s while the loop is stable, and no
stability regained after a loss); violations are listed in `non_monotonic`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fsw.design.errors import DesignCheckError
from fsw.design.margins import (
    DEFAULT_MARGIN_FREQUENCIES,
    Rd2LoopData,
    check_actuator_model,
    nominal_adaptive_parameters,
    snapshot_margins,
)
from fsw.gain_table import GainPoint, GainTable

#: The seed's t = 0 snapshot margins (seed Sec. V, Fig. 3).
SEED_T0_GAIN_MARGIN_DB = (-4.0, 4.6)
SEED_T0_PHASE_MARGIN_DEG = 23.8

#: Numerical slack of the margin computations (dB or deg) for the monotonicity check.
_MONOTONE_SLACK = 1e-3

MARGIN_NAMES = ("gain_margin_low_db", "gain_margin_high_db", "phase_margin_deg")


@dataclass(frozen=True)
class MarginTargets:
    """Targeted t = 0 snapshot margins: gain margin [low, high] dB (low < 0 < high), phase margin deg."""

    gain_margin_low_db: float = SEED_T0_GAIN_MARGIN_DB[0]
    gain_margin_high_db: float = SEED_T0_GAIN_MARGIN_DB[1]
    phase_margin_deg: float = SEED_T0_PHASE_MARGIN_DEG

    def validate(self) -> MarginTargets:
        lo, hi, pm = self.gain_margin_low_db, self.gain_margin_high_db, self.phase_margin_deg
        if not (math.isfinite(lo) and lo < 0):
            raise DesignCheckError(f"targets: gain_margin_low_db must be finite and < 0, got {lo!r}")
        if not (math.isfinite(hi) and hi > 0):
            raise DesignCheckError(f"targets: gain_margin_high_db must be finite and > 0, got {hi!r}")
        if not (math.isfinite(pm) and 0 < pm < 180):
            raise DesignCheckError(f"targets: phase_margin_deg must be in (0, 180), got {pm!r}")
        return self

    def values(self) -> tuple[float, float, float]:
        return (self.gain_margin_low_db, self.gain_margin_high_db, self.phase_margin_deg)


def _finite_or_none(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


@dataclass(frozen=True)
class ScaleMargins:
    """t = 0 snapshot margins at one scale of Theta_p*."""

    scale: float
    gain_margin_db: tuple[float, float]
    phase_margin_deg: float
    alpha: float
    beta: float
    closed_loop_stable: bool
    closed_loop_max_real: float
    mismatch: float  # J(s) of the module docstring (inf if the closed loop is unstable)

    @property
    def effective_phase_margin_deg(self) -> float:
        """Phase margin, 0 if the closed loop is unstable (criterion 1)."""
        return self.phase_margin_deg if self.closed_loop_stable else 0.0

    def to_json(self) -> dict[str, Any]:
        return {"scale": self.scale, "gain_margin_db": [_finite_or_none(v) for v in self.gain_margin_db],
                "phase_margin_deg": self.phase_margin_deg, "alpha": self.alpha, "beta": self.beta,
                "closed_loop_stable": bool(self.closed_loop_stable),
                "closed_loop_max_real": self.closed_loop_max_real, "mismatch": _finite_or_none(self.mismatch)}


@dataclass(frozen=True)
class CalibrationResult:
    """Outcome of `calibrate_point` (criteria in the module docstring)."""

    eta_deg: float
    tau_true_s: float
    actuator_model: str
    targets: MarginTargets
    at_zero: ScaleMargins
    phase_match: ScaleMargins | None
    phase_match_at_stability_boundary: bool
    least_mismatch: ScaleMargins | None
    unreachable: tuple[str, ...]
    non_monotonic: tuple[str, ...]
    scale_searched_max: float
    first_unstable_scale: float | None  # smallest scanned scale with an unstable t = 0 loop
    scan: tuple[ScaleMargins, ...] = field(repr=False)
    notes: tuple[str, ...] = ()

    @property
    def matched(self) -> bool:
        """A scale with the targeted phase margin exists (and is not just the stability boundary)."""
        return self.phase_match is not None and not self.phase_match_at_stability_boundary

    @property
    def monotonic(self) -> bool:
        return not self.non_monotonic

    def to_json(self, include_scan: bool = True) -> dict[str, Any]:
        t = self.targets
        document = {
            "eta_deg": self.eta_deg, "tau_true_s": self.tau_true_s, "actuator_model": self.actuator_model,
            "targets": {"gain_margin_db": [t.gain_margin_low_db, t.gain_margin_high_db],
                        "phase_margin_deg": t.phase_margin_deg},
            "matched": self.matched, "at_zero": self.at_zero.to_json(),
            "phase_match": None if self.phase_match is None else self.phase_match.to_json(),
            "phase_match_at_stability_boundary": self.phase_match_at_stability_boundary,
            "least_mismatch": None if self.least_mismatch is None else self.least_mismatch.to_json(),
            "unreachable": list(self.unreachable), "monotonic": self.monotonic,
            "non_monotonic": list(self.non_monotonic), "scale_searched_max": self.scale_searched_max,
            "first_unstable_scale": self.first_unstable_scale,
            "notes": list(self.notes),
        }
        if include_scan:
            document["scan"] = [s.to_json() for s in self.scan]
        return document


def mismatch(gain_margin_db: tuple[float, float], phase_margin_deg: float, stable: bool,
             targets: MarginTargets) -> float:
    """RMS relative error of (GM low, GM high, PM) against the targets; inf if unstable or a margin is infinite."""
    if not stable:
        return math.inf
    values = (gain_margin_db[0], gain_margin_db[1], phase_margin_deg)
    if not all(math.isfinite(v) for v in values):
        return math.inf
    errors = [(v - t) / t for v, t in zip(values, targets.values(), strict=True)]
    return math.sqrt(sum(e * e for e in errors) / 3.0)


def nearest_point(points: GainTable | Iterable[GainPoint], eta_deg: float) -> GainPoint:
    """The point whose eta_deg is nearest `eta_deg` (a GainTable or a sequence of points)."""
    candidates = list(getattr(points, "points", points))
    if not candidates:
        raise DesignCheckError("calibration: the gain table has no points")
    return min(candidates, key=lambda p: abs(float(p.eta_deg) - eta_deg))


class _Evaluator:
    """t = 0 snapshot margins as a function of the scale, cached."""

    def __init__(self, rd2: Rd2LoopData, theta_t: np.ndarray, lambda_star: np.ndarray, tau: np.ndarray,
                 actuator_model: str, targets: MarginTargets, frequencies: np.ndarray):
        self.rd2, self.theta_t, self.lambda_star, self.tau = rd2, theta_t, lambda_star, tau
        self.actuator_model, self.targets, self.frequencies = actuator_model, targets, frequencies
        n, m = rd2.B2.shape
        self.psi_lambda, self.psi_m = nominal_adaptive_parameters(n, m, rd2.C.shape[0])
        self._cache: dict[float, ScaleMargins] = {}

    def __call__(self, scale: float) -> ScaleMargins:
        scale = float(scale)
        if scale not in self._cache:
            m = snapshot_margins(self.rd2, scale * self.theta_t, self.lambda_star, self.tau, self.psi_lambda,
                                 self.psi_m, self.frequencies, actuator_model=self.actuator_model)
            f = m.formulas
            gm = (float(f.gain_margin_db[0]), float(f.gain_margin_db[1]))
            self._cache[scale] = ScaleMargins(
                scale=scale, gain_margin_db=gm, phase_margin_deg=float(f.phase_margin_deg), alpha=float(m.alpha),
                beta=float(m.beta), closed_loop_stable=bool(m.closed_loop_stable),
                closed_loop_max_real=float(m.closed_loop_max_real),
                mismatch=mismatch(gm, f.phase_margin_deg, m.closed_loop_stable, self.targets))
        return self._cache[scale]


def _unreachable(at_zero: ScaleMargins, targets: MarginTargets) -> tuple[str, ...]:
    if not at_zero.closed_loop_stable:
        return MARGIN_NAMES
    lo, hi = at_zero.gain_margin_db
    out = []
    if lo >= targets.gain_margin_low_db:
        out.append("gain_margin_low_db")
    if hi <= targets.gain_margin_high_db:
        out.append("gain_margin_high_db")
    if at_zero.phase_margin_deg <= targets.phase_margin_deg:
        out.append("phase_margin_deg")
    return tuple(out)


def _non_monotonic(scan: Sequence[ScaleMargins]) -> tuple[str, ...]:
    issues: list[str] = []
    lost_at = None
    for prev, cur in zip(scan, scan[1:], strict=False):
        if not prev.closed_loop_stable and cur.closed_loop_stable and lost_at is not None:
            issues.append(f"closed loop unstable at scale {lost_at:.4g} but stable again at {cur.scale:.4g}")
            break
        if prev.closed_loop_stable and not cur.closed_loop_stable and lost_at is None:
            lost_at = cur.scale
    stable = [s for s in scan if s.closed_loop_stable]
    checks = (("phase_margin_deg", lambda s: s.phase_margin_deg),
              ("gain_margin_high_db", lambda s: s.gain_margin_db[1]),
              ("gain_margin_low_db (magnitude)", lambda s: -s.gain_margin_db[0]))
    for name, value in checks:
        for prev, cur in zip(stable, stable[1:], strict=False):
            a, b = value(prev), value(cur)
            if math.isfinite(a) and math.isfinite(b) and b > a + _MONOTONE_SLACK:
                issues.append(f"{name} increases from {a:.4g} at scale {prev.scale:.4g} to {b:.4g} at "
                              f"{cur.scale:.4g}")
                break
    return tuple(issues)


def calibrate_point(point: GainPoint, *, tau_true_s: float = 1.5, actuator_model: str = "seed",
                    targets: MarginTargets | None = None, theta_p_star_t: np.ndarray | None = None,
                    lambda_star: np.ndarray | None = None, scale_max: float = 1.0, scan_points: int = 81,
                    scale_limit: float = 64.0, scale_tol: float = 1e-5,
                    frequencies: np.ndarray = DEFAULT_MARGIN_FREQUENCIES) -> CalibrationResult:
    """Scale of Theta_p*^T (default the seed's, rows [d_ao, d_ec]; Lambda* default the seed's) at
    which the t = 0 snapshot loop of `point` (its rd2 design) has the targeted margins (criteria: module
    docstring).

    tau_true_s: true actuator time constant of both surfaces, s; actuator_model: "seed" (eq. (9))
    or "unity-dc" (`fsw.design.margins.uncertain_plant`); scale_max, scan_points: first scan grid
    (doubled while no phase crossing is found, up to scale_limit); scale_tol: bisection width.
    """
    from proto.scenario import SEED_LAMBDA, SEED_THETA_P_T

    check_actuator_model(actuator_model)
    targets = (targets or MarginTargets()).validate()
    tau = float(tau_true_s)
    if not (math.isfinite(tau) and tau > 0):
        raise DesignCheckError(f"calibration: tau_true_s must be > 0, got {tau_true_s!r}")
    if not (math.isfinite(scale_max) and scale_max > 0 and math.isfinite(scale_limit) and scale_limit >= scale_max):
        raise DesignCheckError(f"calibration: need 0 < scale_max <= scale_limit, got {scale_max!r}, {scale_limit!r}")
    if scan_points < 3:
        raise DesignCheckError(f"calibration: scan_points must be >= 3, got {scan_points!r}")
    if not (math.isfinite(scale_tol) and scale_tol > 0):
        raise DesignCheckError(f"calibration: scale_tol must be > 0, got {scale_tol!r}")
    theta_t = np.array(SEED_THETA_P_T if theta_p_star_t is None else theta_p_star_t, dtype=float)
    lam = np.array(SEED_LAMBDA if lambda_star is None else lambda_star, dtype=float)
    m = point.rd2.B2.shape[1]
    evaluate = _Evaluator(point.rd2, theta_t, lam, np.full(m, tau), actuator_model, targets,
                          np.asarray(frequencies, dtype=float))

    at_zero = evaluate(0.0)
    unreachable = _unreachable(at_zero, targets)
    notes: list[str] = []
    if unreachable:
        lo0, hi0 = at_zero.gain_margin_db
        zero = (f"at scale 0 (Theta = 0, Lambda* and tau only) the loop is "
                f"{'stable' if at_zero.closed_loop_stable else 'UNSTABLE'} with [{lo0:.2f}, {hi0:.2f}] dB, "
                f"+-{at_zero.phase_margin_deg:.2f} deg")
        if len(unreachable) == len(MARGIN_NAMES):
            notes.append(f"no scale matches the targets: {zero}, already at or below every target")
        else:
            notes.append(f"{zero}: {', '.join(unreachable)} already at or below the target, no scale reaches it")

    # scan [0, scale_max], doubling while the phase margin has not reached the target
    target_pm = targets.phase_margin_deg
    scan: list[ScaleMargins] = list(map(evaluate, np.linspace(0.0, scale_max, scan_points)))
    upper = scale_max
    pm_reachable = "phase_margin_deg" not in unreachable

    def first_crossing() -> int | None:
        for k, s in enumerate(scan):
            if s.effective_phase_margin_deg <= target_pm:
                return k
        return None

    crossing = first_crossing() if pm_reachable else None
    while pm_reachable and crossing is None and 2.0 * upper <= scale_limit * (1 + 1e-12):
        scan.extend(map(evaluate, np.linspace(upper, 2.0 * upper, scan_points)[1:]))
        upper *= 2.0
        crossing = first_crossing()

    phase_match = None
    at_boundary = False
    if pm_reachable and crossing is None:
        notes.append(f"the phase margin stays above the target up to scale {upper:g}: no phase match found")
    elif crossing is not None:
        lo, hi = scan[crossing - 1].scale, scan[crossing].scale
        while hi - lo > scale_tol:
            mid = 0.5 * (lo + hi)
            if evaluate(mid).effective_phase_margin_deg > target_pm:
                lo = mid
            else:
                hi = mid
        candidates = [evaluate(s) for s in (lo, hi) if evaluate(s).closed_loop_stable]
        phase_match = min(candidates, key=lambda s: abs(s.phase_margin_deg - target_pm))
        at_boundary = not evaluate(hi).closed_loop_stable and abs(phase_match.phase_margin_deg - target_pm) > 0.05
        if at_boundary:
            notes.append(f"the closed loop loses stability at scale ~{hi:.4g} while the phase margin is still "
                         f"{phase_match.phase_margin_deg:.2f} deg > target: the phase crossing is the stability "
                         "boundary, not a phase-margin match")

    least = None
    if len(unreachable) < len(MARGIN_NAMES):
        k = int(np.argmin([s.mismatch for s in scan]))
        least = scan[k]
        if math.isfinite(least.mismatch):
            from scipy.optimize import minimize_scalar

            a, b = scan[max(k - 1, 0)].scale, scan[min(k + 1, len(scan) - 1)].scale
            if b > a:
                res = minimize_scalar(lambda s: evaluate(s).mismatch, bounds=(a, b), method="bounded",
                                      options={"xatol": scale_tol})
                if evaluate(res.x).mismatch < least.mismatch:
                    least = evaluate(res.x)
        else:
            least = None
            notes.append("every scanned scale has an unstable loop or an infinite margin: no least-mismatch scale")

    scan.sort(key=lambda s: s.scale)
    non_monotonic = _non_monotonic(scan)
    first_unstable = next((s.scale for s in scan if not s.closed_loop_stable), None)
    if non_monotonic:
        notes.append("the margins are not monotone in the scale on the scan: " + "; ".join(non_monotonic))
    return CalibrationResult(
        eta_deg=float(point.eta_deg), tau_true_s=tau, actuator_model=actuator_model, targets=targets,
        at_zero=at_zero, phase_match=phase_match, phase_match_at_stability_boundary=at_boundary,
        least_mismatch=least, unreachable=unreachable, non_monotonic=non_monotonic, scale_searched_max=upper,
        first_unstable_scale=first_unstable, scan=tuple(scan), notes=tuple(notes))


def calibrate_uncertainty_scale(points: GainTable | Iterable[GainPoint], eta_deg: float = 10.0,
                                **options: Any) -> CalibrationResult:
    """`calibrate_point` at the point of `points` (a GainTable or a sequence of points) nearest `eta_deg`."""
    if not math.isfinite(eta_deg):
        raise DesignCheckError(f"calibration: eta_deg must be finite, got {eta_deg!r}")
    return calibrate_point(nearest_point(points, eta_deg), **options)
