"""The scenario's gust (spec vfa-model.md, "Symmetric gust"; proto.scenario ``[gust]``)."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class OneMinusCosineGust:
    """The scenario's 1 - cos vertical gust on all panels (inertial Z, positive down):
    w(t) = A/2 (1 - cos(2 pi (t - t0) / T)) for t0 <= t <= t0 + T, else 0; called with t it returns
    the panel winds [w2X, w2Z, w3X, w3Z] = [0, w, 0, w] (ft/s) that ``simulator.model`` expects
    (the compiled plant, ``simulator.kernels.gust_wind``, reads its fields and compiles
    :func:`one_minus_cosine_speed`)."""

    start_s: float
    duration_s: float
    amplitude_ft_s: float

    def __call__(self, t: float) -> tuple[float, float, float, float]:
        w = one_minus_cosine_speed(self.start_s, self.duration_s, self.amplitude_ft_s, t)
        return (0.0, w, 0.0, w)


def one_minus_cosine_speed(start_s, duration_s, amplitude_ft_s, t):
    """w(t) = A/2 (1 - cos(2 pi (t - t0) / T)) for t0 <= t <= t0 + T, else 0 (ft/s, positive down): the
    one definition of the gust, for :class:`OneMinusCosineGust` and the compiled plant (numba compiles it)."""
    if start_s <= t <= start_s + duration_s:
        return 0.5 * amplitude_ft_s * (1.0 - math.cos(2.0 * math.pi * (t - start_s) / duration_s))
    return 0.0
