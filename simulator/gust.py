"""The scenario's gust (spec vfa-model.md, "Symmetric gust"; proto.scenario ``[gust]``)."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class OneMinusCosineGust:
    """The scenario's 1 - cos vertical gust on all panels (inertial Z, positive down):
    w(t) = A/2 (1 - cos(2 pi (t - t0) / T)) for t0 <= t <= t0 + T, else 0; called with t it returns
    the panel winds [w2X, w2Z, w3X, w3Z] = [0, w, 0, w] (ft/s) that ``simulator.model`` expects
    (the compiled plant, ``simulator.kernels.gust_wind``, reads its fields)."""

    start_s: float
    duration_s: float
    amplitude_ft_s: float

    def __call__(self, t: float) -> tuple[float, float, float, float]:
        if self.start_s <= t <= self.start_s + self.duration_s:
            w = 0.5 * self.amplitude_ft_s * (1.0 - math.cos(2.0 * math.pi * (t - self.start_s) / self.duration_s))
            return (0.0, w, 0.0, w)
        return (0.0, 0.0, 0.0, 0.0)
