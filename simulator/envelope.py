"""The flight envelope a run must stay in (project issue #4: the divergence rule of the summary).

A run has diverged when anything is non-finite, |eta - eta_trim| > 10 deg, |alpha| > 20 deg, or V
leaves [20, 150] ft/s. The simulator ends a run there (as the in-process loop does) and the
summaries use the same rule.
"""

from __future__ import annotations

import math

ETA_EXCURSION_LIMIT_RAD = math.radians(10.0)
ALPHA_LIMIT_RAD = math.radians(20.0)
SPEED_RANGE_FT_S = (20.0, 150.0)


def divergence_reason(state, eta_trim_rad: float) -> str | None:
    """Why a plant state [V, alpha, h, theta, q, eta, eta_dot, ...] counts as diverged, or None."""
    V, alpha, _, _, _, eta, _ = state[:7]
    if not all(math.isfinite(v) for v in state):
        return "non-finite plant state"
    if abs(eta - eta_trim_rad) > ETA_EXCURSION_LIMIT_RAD:
        return f"|eta - eta_trim| = {math.degrees(abs(eta - eta_trim_rad)):.2f} deg > 10 deg"
    if abs(alpha) > ALPHA_LIMIT_RAD:
        return f"|alpha| = {math.degrees(abs(alpha)):.2f} deg > 20 deg"
    if not SPEED_RANGE_FT_S[0] <= V <= SPEED_RANGE_FT_S[1]:
        return f"V = {V:.2f} ft/s outside [20, 150] ft/s"
    return None
