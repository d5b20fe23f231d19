"""The arithmetic of a regression check (project issue 27, items 1 and 4; docs/regression.md, "Reading the
report" and "Results across machines").

A metric check holds when the value is within its absolute bounds (``max``, ``min``, ``equals``) and, if it
compares with the baseline, when ``|now - baseline| <= absolute + relative * |baseline|`` (NaN equals NaN:
a metric undefined in both runs has not moved). A trajectory check resamples the run's signal on the
baseline's simulation times (linear interpolation; the same times when the control rate is the same) over
its window and holds when the largest deviation is at most ``max_deviation``, or, without one, at most
``PLATFORM_RELATIVE`` times the baseline signal's largest magnitude over the window.

Every comparison with a baseline is also classified, so that a user knows what kind of difference was
seen: ``identical`` (bit for bit), ``platform`` (a difference no larger than floating point on another CPU
or BLAS build gives: at most ``PLATFORM_RELATIVE`` relative) and ``changed`` (larger: the code, the gain
table, the scenario or the law flew differently). The platform tolerance is sized from measurement: the
same flight on an AMD EPYC host whose environment sets ``OPENBLAS_CORETYPE=Haswell`` and in an image that
does not differs by up to 1.1e-13 ft/s^2 in A_z (a trim computed differently in its last bits, the whole
flight then apart by that much); 1e-9 relative is four orders of magnitude above it and still below what a
tiny change of a gain does (every adaptation rate scaled by 1.0000001 moved the surface commands by up to
1.8e-9 rad on commands of about 0.03 rad, 6e-8 relative: ``vfa-fsw replay``, docs/regression.md).

A flight that leaves the envelope amplifies any difference without bound near its end, so a trajectory
comparison of two runs that both diverged stops ``DIVERGENCE_MARGIN_S`` before the earlier divergence.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sitl.regress.suite import (
    BOOLEAN_METRICS,
    CHECK_METRICS,
    TRAJECTORY_UNITS,
    MetricCheck,
    Suite,
    TrajectoryCheck,
)

PLATFORM_RELATIVE = 1e-9
DIVERGENCE_MARGIN_S = 10.0
IDENTICAL, PLATFORM, CHANGED, NO_BASELINE = "identical", "platform", "changed", "no baseline"


@dataclass(frozen=True)
class Verdict:
    """One check of one run: what was compared and whether it held."""

    run_id: str
    check: str             # e.g. "az_rms_error <= 0.3", "az_rms_error vs baseline", "trajectory az"
    baseline: object       # the baseline's value (None: none)
    now: object
    passed: bool
    kind: str              # IDENTICAL / PLATFORM / CHANGED / NO_BASELINE, or "" for an absolute bound
    detail: str            # why, with units

    def as_dict(self) -> dict:
        return {"run": self.run_id, "check": self.check, "baseline": _plain(self.baseline), "now": _plain(self.now),
                "passed": self.passed, "kind": self.kind, "detail": self.detail}


def _plain(value: object) -> object:
    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else str(value)
    if isinstance(value, np.generic):
        return value.item()
    return value


def _number(value: object) -> float:
    return math.nan if value is None else float(value)


def difference_kind(baseline: float, now: float) -> str:
    """How two numbers differ: bit for bit, within the platform tolerance, or more."""
    if (math.isnan(baseline) and math.isnan(now)) or baseline == now:
        return IDENTICAL
    if math.isnan(baseline) or math.isnan(now):
        return CHANGED
    if abs(now - baseline) <= PLATFORM_RELATIVE * max(abs(baseline), abs(now)):
        return PLATFORM
    return CHANGED


def within(baseline: float, now: float, relative: float, absolute: float) -> bool:
    """``|now - baseline| <= absolute + relative * |baseline|``; NaN only equals NaN."""
    if math.isnan(baseline) or math.isnan(now):
        return math.isnan(baseline) and math.isnan(now)
    if math.isinf(baseline) or math.isinf(now):
        return baseline == now
    return abs(now - baseline) <= absolute + relative * abs(baseline)


def metric_verdicts(suite: Suite, run_id: str, now: dict, baseline: dict | None) -> list[Verdict]:
    """Every metric verdict of one run: its checks' bounds, then each metric against the baseline (a check
    of its own sets the tolerance; the suite's [tolerance] otherwise)."""
    verdicts: list[Verdict] = []
    own = [check for check in suite.checks if check.applies_to(run_id)]
    for check in own:
        verdicts += _bound_verdicts(run_id, check, now)
    if baseline is None:        # nothing blessed yet (--update): the bounds only
        return verdicts
    for metric in CHECK_METRICS:
        specific = [c for c in own if c.metric == metric]
        if specific and not any(c.baseline for c in specific):
            continue
        check = next((c for c in specific if c.baseline), None)
        relative = suite.relative if check is None or check.relative is None else check.relative
        absolute = suite.absolute if check is None or check.absolute is None else check.absolute
        verdicts.append(_baseline_verdict(run_id, metric, now.get(metric), None if baseline is None
                                          else baseline.get(metric), relative, absolute))
    return verdicts


def _bound_verdicts(run_id: str, check: MetricCheck, now: dict) -> list[Verdict]:
    value = now.get(check.metric)
    out = []
    if check.equals is not None:
        out.append(Verdict(run_id, f"{check.metric} == {str(check.equals).lower()}", None, value,
                           value is not None and bool(value) == check.equals, "",
                           f"{check.metric} is {value}, must be {str(check.equals).lower()}"))
    number = _number(value) if check.metric not in BOOLEAN_METRICS else math.nan
    if check.maximum is not None:
        ok = not math.isnan(number) and number <= check.maximum
        out.append(Verdict(run_id, f"{check.metric} <= {check.maximum:g}", None, value, ok, "",
                           f"{check.metric} = {number:.6g}, bound {check.maximum:g}"
                           + ("" if not math.isnan(number) else " (undefined: the run did not reach the window)")))
    if check.minimum is not None:
        ok = not math.isnan(number) and number >= check.minimum
        out.append(Verdict(run_id, f"{check.metric} >= {check.minimum:g}", None, value, ok, "",
                           f"{check.metric} = {number:.6g}, bound {check.minimum:g}"))
    return out


def _baseline_verdict(run_id: str, metric: str, now: object, baseline: object, relative: float,
                      absolute: float) -> Verdict:
    name = f"{metric} vs baseline"
    if baseline is None and now is None:
        return Verdict(run_id, name, None, None, True, IDENTICAL, f"{metric}: absent in both")
    if metric in BOOLEAN_METRICS:
        same = bool(now) == bool(baseline)
        return Verdict(run_id, name, baseline, now, same, IDENTICAL if same else CHANGED,
                       f"{metric}: baseline {baseline}, now {now}")
    b, n = _number(baseline), _number(now)
    kind = difference_kind(b, n)
    ok = within(b, n, relative, absolute)
    return Verdict(run_id, name, baseline, now, ok, kind,
                   f"{metric}: baseline {b:.12g}, now {n:.12g}, difference {n - b:.3g} "
                   f"(tolerance {absolute:g} + {relative:g} x |baseline|)")


def trajectory_deviation(base_t: np.ndarray, base_x: np.ndarray, now_t: np.ndarray, now_x: np.ndarray,
                         window: tuple[float, float]) -> tuple[float, float, float]:
    """(largest |now - baseline| over the window, at which time, the baseline's largest magnitude there),
    ``now`` resampled on the baseline's times; NaN when the window holds no baseline sample both runs cover."""
    lo = max(window[0], float(now_t[0]) if now_t.size else math.inf)
    hi = min(window[1], float(now_t[-1]) if now_t.size else -math.inf)
    mask = (base_t >= lo - 1e-9) & (base_t <= hi + 1e-9)
    if not np.any(mask):
        return math.nan, math.nan, math.nan
    t = base_t[mask]
    b = base_x[mask]
    n = np.interp(t, now_t, now_x)
    deviation = np.abs(n - b)
    i = int(np.argmax(deviation))
    return float(deviation[i]), float(t[i]), float(np.max(np.abs(b)))


def trajectory_verdicts(suite: Suite, run_id: str, now: dict[str, np.ndarray], now_diverged_at: float | None,
                        baseline: dict[str, np.ndarray] | None, base_diverged_at: float | None) -> list[Verdict]:
    """Every trajectory verdict of one run: its [[trajectories]] checks, and each signal without one at the
    platform tolerance."""
    checks: list[TrajectoryCheck] = [c for c in suite.trajectories if c.applies_to(run_id)]
    covered = {c.signal for c in checks}
    checks += [TrajectoryCheck(signal, None) for signal in TRAJECTORY_UNITS if signal not in covered]
    verdicts = []
    for check in checks:
        unit = TRAJECTORY_UNITS[check.signal]
        name = f"trajectory {check.signal}" + (f" {check.window_s[0]:g}-{check.window_s[1]:g} s"
                                               if check.window_s else "")
        if baseline is None:
            verdicts.append(Verdict(run_id, name, None, None, False, NO_BASELINE, "no baseline trajectory"))
            continue
        window = check.window_s or (-math.inf, math.inf)
        ends = [t for t in (now_diverged_at, base_diverged_at) if t is not None]
        if now_diverged_at is not None and base_diverged_at is not None:
            window = (window[0], min(window[1], min(ends) - DIVERGENCE_MARGIN_S))
        deviation, at, peak = trajectory_deviation(baseline["time_s"], baseline[check.signal], now["time_s"],
                                                   now[check.signal], window)
        if math.isnan(deviation):
            verdicts.append(Verdict(run_id, name, None, None, False, CHANGED,
                                    "the window holds no sample both runs cover"))
            continue
        bound = check.max_deviation if check.max_deviation is not None else PLATFORM_RELATIVE * peak
        kind = IDENTICAL if deviation == 0.0 else (PLATFORM if deviation <= PLATFORM_RELATIVE * peak else CHANGED)
        verdicts.append(Verdict(run_id, name, f"peak {peak:.6g} {unit}", f"max deviation {deviation:.3g} {unit}",
                                deviation <= bound, kind,
                                f"largest deviation {deviation:.3g} {unit} at t = {at:.2f} s, bound {bound:.3g} {unit}"
                                + ("" if check.max_deviation is not None else " (platform tolerance)")))
    return verdicts
