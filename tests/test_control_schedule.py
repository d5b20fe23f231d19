"""fsw/control/schedule.py: gain scheduling on the measured dihedral."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from fsw.control.schedule import GainSchedule


@dataclass(frozen=True)
class _Point:
    k: np.ndarray


def test_schedule_interpolates_bumplessly_and_flags_the_envelope():
    sched = GainSchedule(np.array([0.1, 0.2]), [_Point(np.array([1.0, 2.0])), _Point(np.array([3.0, 6.0]))])
    np.testing.assert_allclose(sched.at(0.1).values.k, [1.0, 2.0])
    np.testing.assert_allclose(sched.at(0.15).values.k, [2.0, 4.0])
    a = sched.at(0.15 - 1e-9).values.k.copy()
    b = sched.at(0.15 + 1e-9).values.k.copy()
    assert np.max(np.abs(a - b)) < 1e-7
    out = sched.at(0.3)
    assert not out.in_envelope and out.eta_rad == pytest.approx(0.2)
    np.testing.assert_allclose(out.values.k, [3.0, 6.0])
    with pytest.raises(ValueError, match="strictly increasing"):
        GainSchedule(np.array([0.2, 0.1]), [_Point(np.zeros(1)), _Point(np.zeros(1))])
    with pytest.raises(TypeError, match="dataclass"):
        GainSchedule(np.array([0.1, 0.2]), [{"k": np.zeros(1)}, {"k": np.zeros(1)}])
