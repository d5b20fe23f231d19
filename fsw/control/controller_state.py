"""The controller's state in arrays, shared by the Python reference and the compiled kernels (project
issue 26, item 3).

``FlightController`` keeps its scalar state (the integrators of seed eqs. (9)-(10), the last tracking
error, whether the last period saturated, the shaped trim reference, the last command, the step count)
in one float64 vector laid out by the ``S_*`` indices below; its attributes (``w_eta``, ``w_az``, ...)
read and write that vector, so the Python reference and ``fsw.control.kernels`` work on the same
storage: nothing is packed or unpacked around a compiled step. The laws' estimates (``Rd2State``,
``Rd1State`` in ``fsw.control.laws``) are arrays the kernels update in place.

What a kernel call takes is grouped in NamedTuples (numba passes them as they are), built by
``fsw.control.flight_controller.CompiledController`` and read by ``fsw.control.kernels`` and
``sitl.run.compiled_loop`` by field name, not by position:

- :class:`ControllerTables`: the stacked gain and trim schedules (control-design.md, "Gain
  scheduling"), their interpolation buffers, and the configuration vector (``C_*`` of the kernels);
- :class:`Rd2Arrays`: the relative-degree-two law (seed eqs. (16)-(35)): adaptation rates, leakage
  gains, quadrature weights, the CRM/filter state xi, the estimates Psi_Lambda and Psi_m, the cached
  block norms of the projection, the sub-step points;
- :class:`Rd1Arrays`: the relative-degree-one law (control-design.md, "Relative-degree-one adaptive
  controller"): its rates, leakage gains, weights, the CRM state, [Lambda; Psi], the sub-step points;
- :class:`KernelOutputs`: the five surfaces, u and the telemetry vector (``T_*`` of the kernels).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

# -- the controller's scalar state (FlightController attributes over one float64 vector) ------------
S_W_ETA, S_W_AZ, S_LAST_ERR_ETA, S_LAST_ERR_AZ, S_HAS_LAST_ERR, S_SATURATED, S_TRIM_REF_ETA, S_LAST_U0, \
    S_LAST_U1, S_STEPS, S_HAS_NORMS2 = range(11)
S_SIZE = 11
S_LAST_U = slice(S_LAST_U0, S_LAST_U1 + 1)


def nominal_scalars() -> np.ndarray:
    """The scalar state at reset: integrators at zero, no last error, not saturated, no trim reference
    yet (NaN), a zero last command, no steps, no cached block norms."""
    scalars = np.zeros(S_SIZE)
    scalars[S_TRIM_REF_ETA] = np.nan
    return scalars


class ControllerTables(NamedTuple):
    """The schedules and the configuration a kernel step reads (scratch buffers included)."""

    gain_table: np.ndarray       # (points, row): the stacked scheduled gains, transposed maps
    gain_slopes: np.ndarray      # (points - 1, row): differences of consecutive rows
    gain_etas: np.ndarray        # (points,) rad
    gain_buffer: np.ndarray      # (row,): the interpolated row (scratch)
    offsets: np.ndarray          # int64: where each field starts in a row (kernels.O_*)
    trim_table: np.ndarray       # (points, 12): trim state and input
    trim_slopes: np.ndarray
    trim_etas: np.ndarray
    trim_buffer: np.ndarray      # (12,) scratch
    config: np.ndarray           # kernels.C_*: ControllerConfig, AdaptationConfig, the filter


class Rd2Arrays(NamedTuple):
    """The relative-degree-two law's arrays (state updated in place by the kernel)."""

    gamma_rows: np.ndarray       # (m + 2n,) the rows of Gamma (fsw.control.laws.rd2_gamma_rows)
    leak_gains: np.ndarray       # (m + 2n,) their leakage gains (AdaptationConfig.leakage_gains)
    weights: np.ndarray          # (substeps + 1,) trapezoidal weights over the period, s
    xi: np.ndarray               # (2n + m + p,) CRM state and filters
    psi_lambda: np.ndarray       # (m + 2n, m)
    psi_m: np.ndarray            # (p, m)
    norms2: np.ndarray           # (4,) squared block norms of the estimates (valid if S_HAS_NORMS2)
    points: np.ndarray           # (substeps + 1, 2n + m + p) scratch: xi at the sub-steps


class Rd1Arrays(NamedTuple):
    """The relative-degree-one law's arrays (state updated in place by the kernel)."""

    gamma: np.ndarray            # (m + n1,) the rows of Gamma
    leak_gains: np.ndarray       # (m + n1,)
    weights: np.ndarray          # (substeps + 1,) s
    crm_state: np.ndarray        # (n1,)
    lambda_psi: np.ndarray       # (m + n1, m)
    points: np.ndarray           # (substeps + 1, n1) scratch


class KernelOutputs(NamedTuple):
    """What a kernel step writes: the surfaces, u and the telemetry vector."""

    surfaces: np.ndarray         # (5,) absolute [d_ac, d_ao, d_ec, d_eo, T]
    u: np.ndarray                # (2,) [d_ao, d_ec] deviation from trim
    telemetry: np.ndarray        # kernels.T_SIZE
