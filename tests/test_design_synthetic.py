"""Synthetic plants for the design tests (the design modules are generic over state-space data).

`synthetic_model` is a random 6-state, 2-input plant in the VFA layout; `model_with_zero` puts a
transmission zero at a chosen place (a lead-lag on input 1 drops the rank of G(s) there);
`non_minimal_model` adds a decoupled state. The tests in this file check the helpers themselves.
"""

from __future__ import annotations

import numpy as np

from fsw.design.design_model import DesignModel, build_design_model
from fsw.design.statespace import transmission_zeros

Y_SCALE = np.array([1.0, 1.0, 0.1])


def synthetic_plant(seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(A_p, B_p, C_pz, D_z, C_py) with q at index 3 and eta at index 4 of x_p, like the VFA."""
    rng = np.random.default_rng(seed)
    a_p = rng.standard_normal((6, 6)) - 2.0 * np.eye(6)
    b_p = rng.standard_normal((6, 2))
    c_pz = rng.standard_normal((2, 6))
    c_pz[0] = np.eye(6)[4]
    d_z = np.vstack([np.zeros((1, 2)), rng.standard_normal((1, 2))])
    c_py = np.eye(6)[[3]]
    return a_p, b_p, c_pz, d_z, c_py


def synthetic_model(seed: int = 0) -> DesignModel:
    return build_design_model(*synthetic_plant(seed), Y_SCALE)


def model_with_zero(zero: float, seed: int = 0) -> DesignModel:
    """Design model whose plant has a transmission zero at `zero` (real).

    Input 1 passes a lead-lag (s - zero)/(s + 1) = 1 + k/(s + 1), k = -(1 + zero), realized by a
    state x_f' = -x_f + u_1 with v_1 = u_1 + k x_f; then G(s) = G0(s) diag((s - zero)/(s + 1), 1)
    loses rank at s = zero whatever G0 is.
    """
    a0, b0, c0z, d0z, c0y = synthetic_plant(seed)
    gain = -(1.0 + zero)
    a_p = np.zeros((7, 7))
    a_p[:6, :6] = a0
    a_p[:6, 6] = gain * b0[:, 0]
    a_p[6, 6] = -1.0
    b_p = np.vstack([b0, [1.0, 0.0]])
    c_pz = np.hstack([c0z, gain * d0z[:, [0]]])
    c_py = np.hstack([c0y, np.zeros((1, 1))])
    return build_design_model(a_p, b_p, c_pz, d0z, c_py, Y_SCALE)


def non_minimal_model(seed: int = 0) -> DesignModel:
    """Design model with an extra plant state that no input drives and no output sees."""
    a0, b0, c0z, d0z, c0y = synthetic_plant(seed)
    a_p = np.zeros((7, 7))
    a_p[:6, :6] = a0
    a_p[6, 6] = -3.0
    b_p = np.vstack([b0, np.zeros((1, 2))])
    return build_design_model(a_p, b_p, np.hstack([c0z, np.zeros((2, 1))]), d0z,
                              np.hstack([c0y, np.zeros((1, 1))]), Y_SCALE)


def test_model_with_zero_has_the_zero() -> None:
    model = model_with_zero(0.5)
    zeros = transmission_zeros(model.a, model.b2, model.c)
    assert np.min(np.abs(zeros - 0.5)) < 1e-8


def test_synthetic_model_is_generic() -> None:
    model = synthetic_model(0)
    assert transmission_zeros(model.a, model.b2, model.c).size == 0
