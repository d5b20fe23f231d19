"""The uncertainty scale of the paper's Figure 1 scenario (project issue 23), by a stated criterion.

The seed's Fig. 1 shows the fixed-gain baseline failing with slow actuators where the
relative-degree-two adaptive controller keeps tracking. So the scale of the seed's Theta_p* (direction
kept, Lambda* the seed's) that ``scenarios/seed-fig1.toml`` flies is set by where the baseline fails,
not by a margin match (that is ``seed-fig1-calibrated.toml``, fsw.design.calibration):

1. for each true actuator tau of the study (1.5 s and 4 s, the seed's), the stability boundary s_tau:
   the smallest scale at which the t = 0 snapshot loop (baseline observer-based controller on the
   uncertain plant, seed actuator form (9); fsw.design.adaptation_rates.snapshot_loop_matrix) has an
   eigenvalue with Re >= 0, by a scan of ``scan_step`` and bisection to ``tolerance``;
2. s_both = max over tau of s_tau: beyond it the t = 0 loop is unstable at every tau;
3. the scenario's scale = ``factor`` x s_both rounded to the nearest ``grid`` (default 1.1 and 0.05):
   ten per cent beyond the last boundary, so that the baseline's failure is not marginal at any tau.

The baseline failing is then a property of the linear t = 0 loop; the flights (vfa-sitl run ...) show it
on the nonlinear aircraft, and whether rd2 tracks there is the result, not an input.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fsw.design.adaptation_rates import snapshot_loop_matrix
from fsw.design.errors import DesignCheckError
from fsw.gain_table import GainPoint

DEFAULT_TAUS_S = (1.5, 4.0)
DEFAULT_FACTOR = 1.1
DEFAULT_GRID = 0.05


@dataclass(frozen=True)
class Fig1Scale:
    """The criterion's result: the boundaries per tau, the chosen scale and the loop there."""

    eta_deg: float
    taus_s: tuple[float, ...]
    boundaries: tuple[float, ...]          # s_tau, per tau
    max_real_at_scale: tuple[float, ...]   # max Re eig of the t = 0 loop at the chosen scale, 1/s, per tau
    factor: float
    grid: float
    boundary_all_taus: float               # s_both
    scale: float                           # the scenario's

    def to_json(self) -> dict:
        return {"eta_deg": self.eta_deg, "criterion": f"round({self.factor:g} x max_tau s_tau, {self.grid:g})",
                "per_tau": [{"tau_s": t, "stability_boundary_scale": b, "max_real_at_scale_1_s": r}
                            for t, b, r in zip(self.taus_s, self.boundaries, self.max_real_at_scale, strict=True)],
                "boundary_all_taus": self.boundary_all_taus, "factor": self.factor, "grid": self.grid,
                "scale": self.scale}


def max_real(point: GainPoint, scale: float, tau_s: float) -> float:
    """max Re eig of the t = 0 snapshot loop at ``scale`` x the seed's Theta_p*, 1/s."""
    from proto.scenario import SEED_LAMBDA, SEED_THETA_P_T

    theta = scale * np.array(SEED_THETA_P_T, dtype=float)
    a_cl = snapshot_loop_matrix(point, theta, np.array(SEED_LAMBDA, dtype=float), tau_s)
    return float(np.max(np.linalg.eigvals(a_cl).real))


def stability_boundary(point: GainPoint, tau_s: float, scan_step: float = 0.01, scale_limit: float = 10.0,
                       tolerance: float = 1e-4) -> float:
    """The smallest scale with max Re >= 0 (scan, then bisection); DesignCheckError if none up to the limit."""
    if max_real(point, 0.0, tau_s) >= 0.0:
        raise DesignCheckError(f"fig1 scale: the t = 0 loop at tau {tau_s:g} s is unstable without Theta_p*")
    low = 0.0
    while low < scale_limit:
        high = low + scan_step
        if max_real(point, high, tau_s) >= 0.0:
            while high - low > tolerance:
                mid = 0.5 * (low + high)
                low, high = (low, mid) if max_real(point, mid, tau_s) >= 0.0 else (mid, high)
            return high
        low = high
    raise DesignCheckError(f"fig1 scale: the t = 0 loop at tau {tau_s:g} s stays stable up to scale {scale_limit:g}")


def fig1_scale(points: Sequence[GainPoint], eta_deg: float = 10.0, taus_s: Sequence[float] = DEFAULT_TAUS_S,
               factor: float = DEFAULT_FACTOR, grid: float = DEFAULT_GRID) -> Fig1Scale:
    """The criterion of the module docstring at the table point nearest ``eta_deg``."""
    if not (math.isfinite(factor) and factor >= 1.0):
        raise DesignCheckError(f"fig1 scale: factor must be >= 1, got {factor!r}")
    if not (math.isfinite(grid) and grid > 0.0):
        raise DesignCheckError(f"fig1 scale: grid must be > 0, got {grid!r}")
    point = min(points, key=lambda p: abs(p.eta_deg - eta_deg))
    taus = tuple(float(t) for t in taus_s)
    boundaries = tuple(stability_boundary(point, tau) for tau in taus)
    both = max(boundaries)
    scale = round(round(factor * both / grid) * grid, 10)
    at_scale = tuple(max_real(point, scale, tau) for tau in taus)
    if not all(r > 0.0 for r in at_scale):
        raise DesignCheckError(f"fig1 scale: at the rounded scale {scale:g} the t = 0 loop is not unstable at "
                               f"every tau (max Re {at_scale} 1/s): use a larger factor")
    return Fig1Scale(point.eta_deg, taus, boundaries, at_scale, factor, grid, both, scale)
