"""fsw/control/discrete.py: the discretization of the controllers (exact zero-order hold)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm

from fsw.control.discrete import zoh
from fsw.control.laws import rd2_linear_part


def test_zoh_is_exact_for_a_scalar_system():
    phi, gamma = zoh(np.array([[-1000.0]]), np.array([[2.0]]), 0.01)
    assert phi[0, 0] == pytest.approx(math.exp(-10.0), rel=1e-12)
    assert gamma[0, 0] == pytest.approx(2.0 * (1 - math.exp(-10.0)) / 1000.0, rel=1e-12)


def test_discrete_crm_is_stable_where_forward_euler_is_not(small_points):
    """control-design.md: forward Euler on a CRM with a -1000 rad/s pole at 100 Hz is unstable."""
    F, G = rd2_linear_part(small_points[2].rd2)
    fastest = np.min(np.linalg.eigvals(F).real)
    assert fastest < -500.0
    phi, _ = zoh(F, G, 0.01)
    assert np.max(np.abs(np.linalg.eigvals(phi))) < 1.0
    assert np.max(np.abs(np.linalg.eigvals(np.eye(F.shape[0]) + 0.01 * F))) > 1.0
    np.testing.assert_allclose(phi, expm(F * 0.01), rtol=1e-10, atol=1e-12)
