"""The controller step compiled to machine code with numba (project issue 11, item 1; rd1: issue 26).

One call is one control period of :meth:`fsw.control.flight_controller.FlightController.step` in the
rd2 or baseline mode (:func:`rd2_step`; the baseline is rd2 with adaptation off: control-design.md,
"Baseline") or the rd1 mode (:func:`rd1_step`), with the same equations in the same floating-point
order as the pure-Python reference, which stays the reference (tests/test_sitl_kernels.py and
tests/test_control_rd1_kernel.py hold the two equal over whole runs):

- gain scheduling on measured eta and the trim point on the rate-limited eta command
  (``fsw.control.schedule.GainSchedule.at``: one linear interpolation of the stacked table);
- the integral states (trapezoidal, conditional integration) of ``FlightController._integrate``,
  seed eqs. (9)-(10);
- the rd2 law at the sample, seed eqs. (17)-(22) and (35) with projection and the robustness
  modification (``fsw.control.laws.rd2_rates``);
- the law over the period (``fsw.control.adaptive_period``): xi at the sub-steps of the exact ZOH,
  the trapezoidal quadrature of (35), the exact leakage decay, the projection set
  (control-design.md, "Discretizing the adaptive law"); or one full-step ZOH while nothing adapts;
- the surface position and rate limits of ``FlightController._limit``.

:func:`rd1_step` has the same structure (the helpers are shared) with the relative-degree-one law
(seed ref. [14]; control-design.md, "Relative-degree-one adaptive controller";
``fsw.control.laws.rd1_rates``, ``FlightController._rd1_period``): u = Lambda^T u_bl - Psi^T x_m at
the sample, then the 8-state CRM at the sub-steps and the trapezoidal quadrature of
[Lambda; Psi]_dot = -Gamma [u_bl; -x_m] (S_m e_y)^T with the leakage and the clip to the projection
set (``fsw.control.adaptive_period.rd1_period_update``), or one full-step ZOH while nothing adapts.

Matrix products are plain loops that add the terms of each sum in index order, with the scheduled
matrices stored transposed so that each product is a sequence of vector loops (:func:`_tmv_into`).
numpy's ``@`` goes to BLAS, which adds in blocks: the two engines differ in the last bits of a sum
(the tests hold the runs equal to 1e-9 relative; on the seed study the plant states come out
identical, the float32 link absorbing the difference). The signed selection chibar = [ubar_bl;
-x_m; -xbar_m] is taken directly; numpy's einsum order is kept where it is cheap (``_row_norms2``).

Layouts: the controller's scalars in one float64 vector (``S_*``), its configuration in another
(``C_*``), the telemetry out in a third (``T_*``); ``FlightController`` packs and unpacks them.
Compilation is cached on disk (numba ``cache=True``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from fsw.control.controller_state import (  # noqa: F401  (S_SIZE: the layout's size, for the callers)
    S_HAS_LAST_ERR,
    S_HAS_NORMS2,
    S_LAST_ERR_AZ,
    S_LAST_ERR_ETA,
    S_LAST_U0,
    S_LAST_U1,
    S_SATURATED,
    S_SIZE,
    S_STEPS,
    S_TRIM_REF_ETA,
    S_W_AZ,
    S_W_ETA,
)
from proto.aircraft_state import INPUT_D_AO, INPUT_D_EC, INPUT_SIZE, STATE_ETA, STATE_Q, STATE_SIZE
from proto.cache_dirs import configure_jit_cache

configure_jit_cache()   # before the @njit(cache=True) below: proto.cache_dirs

# -- the controller's scalar state: fsw.control.controller_state (FlightController's attributes are views)
# -- the configuration (ControllerConfig, AdaptationConfig, the filter) --------------------------
C_STEP_S, C_TRIM_RATE, C_SHAPE_ETA, C_FREEZE_SATURATED, C_SURFACE_LIMIT, C_SURFACE_RATE_LIMIT, C_GAMMA_M, \
    C_LAMBDA_MAX, C_PSI_MAX, C_MODIFICATION, C_SIGMA, C_DEAD_ZONE, C_A11, C_A10, C_LAMBDA_EDGE2, C_PSI_EDGE2, \
    C_WEIGHT_SUM, C_RD1_WEIGHT_SUM = range(18)
C_SIZE = 18
MODIFICATION_CODES = {"none": 0, "sigma": 1, "e-modification": 2, "dead-zone": 3}
# -- offsets of the scheduled fields in the gain table's stacked row (ScheduledGains order) -------
O_Y_SCALE, O_OUT_MAP, O_ERROR_MAP, O_XI_MATRIX, O_XI_INPUT, O_PHI, O_GAMMA, O_PHI_SUB, O_GAMMA_SUB, O_END = range(10)
# ... and the rd1 fields after them (O_END, the end of the rd2 fields, is where rd1's C starts)
O_RD1_C, O_RD1_K, O_RD1_S_M, O_RD1_PHI, O_RD1_GAMMA, O_RD1_PHI_SUB, O_RD1_GAMMA_SUB, O_RD1_END = range(9, 17)
# -- telemetry out -------------------------------------------------------------------------------
T_ETA_SCHED, T_IN_ENVELOPE, T_ADAPTING, T_SATURATED = range(4)
T_E_Y = 4            # p
T_U_BL = 7           # m
T_Y = 9              # p
T_X_CRM = 12         # n (rd2), n1 (rd1)
T_NORMS = 22         # 4: ||Lambda||, ||Psi_1||, ||Psi_2||, ||Psi_m|| (rd1: ||Lambda||, ||Psi||, NaN, NaN)
T_SIZE = 26


@njit(cache=True)
def _vv(a, b):
    """a . b (1-D), summed in index order."""
    total = 0.0
    for i in range(a.shape[0]):
        total += a[i] * b[i]
    return total


@njit(cache=True)
def _tmv_into(a_t, x, out):
    """out = a_t^T @ x for a matrix stored transposed (``a_t`` = A^T, C-contiguous rows): the columns
    of A are added in order, out = sum_j x_j A[:, j], a vector loop per column. Each out[i] is the sum
    of A[i, j] x_j in j order, as the plain row-by-row loop takes it (0 + v = v starts it exactly)."""
    out[:] = 0.0
    for j in range(a_t.shape[0]):
        column, xj = a_t[j], x[j]
        for i in range(out.shape[0]):
            out[i] += column[i] * xj


@njit(cache=True)
def _propagate_substeps(phi_sub_t, drive, start, points):
    """The reference-model state at the law's sub-steps over the period (control-design.md, "Discretizing
    the adaptive law"): points[0] = start, points[j + 1] = Phi_sub points[j] + drive (the exact ZOH of the
    sub-step with the inputs held; ``phi_sub_t`` = Phi_sub^T, ``drive`` = Gamma_sub [inputs]). Both laws'
    kernels use it (rd2_step, rd1_step)."""
    points[0] = start
    for j in range(points.shape[0] - 1):
        following = points[j + 1]
        _tmv_into(phi_sub_t, points[j], following)
        for i in range(following.shape[0]):
            following[i] += drive[i]


@njit(cache=True)
def _tmv(a_t, x):
    """a_t^T @ x into a new vector (:func:`_tmv_into`)."""
    out = np.empty(a_t.shape[1])
    _tmv_into(a_t, x, out)
    return out


@njit(cache=True)
def interpolate(table, slopes, etas, eta, start, stop, out):
    """GainSchedule.at for the columns [start, stop): out = table[i] + w (table[i+1] - table[i]) at the
    eta held inside the table; returns (the eta used, inside the table)."""
    lo, hi = etas[0], etas[-1]
    in_env = lo <= eta <= hi
    e = min(max(eta, lo), hi)
    count = etas.shape[0]
    if count == 1:
        out[start:stop] = table[0, start:stop]
        return e, in_env
    i = np.searchsorted(etas, e, side="right") - 1   # bisect.bisect_right - 1
    i = min(max(i, 0), count - 2)
    w = (e - etas[i]) / (etas[i + 1] - etas[i])
    # 1-D views and a loop from 0: numba then compiles a plain vector loop (2-D indexing with a loop
    # from ``start`` costs ten times as much here).
    slope_row, table_row, dest = slopes[i, start:stop], table[i, start:stop], out[start:stop]
    for j in range(dest.shape[0]):
        dest[j] = slope_row[j] * w + table_row[j]
    return e, in_env


@njit(cache=True)
def _fro2(block):
    """np.vdot(block, block) of a C-contiguous block."""
    flat = block.ravel()
    return _vv(flat, flat)


@njit(cache=True)
def _project_rate(param, rate, bound):
    """fsw.control.laws.project_rate, in place on ``rate``."""
    norm2 = _fro2(param)
    if norm2 >= bound * bound * (1.0 - 1e-9):
        outward = _vv(param.ravel(), np.ascontiguousarray(rate).ravel())
        if outward > 0.0:
            factor = outward / norm2
            for i in range(rate.shape[0]):
                for j in range(rate.shape[1]):
                    rate[i, j] = rate[i, j] - param[i, j] * factor


@njit(cache=True)
def _clip(block, bound):
    """fsw.control.laws.clip_in_place: keep a block in its ball; the squared norm after."""
    norm2 = _fro2(block)
    if norm2 > bound * bound:
        factor = bound / norm2 ** 0.5
        for i in range(block.shape[0]):
            for j in range(block.shape[1]):
                block[i, j] *= factor
        return bound * bound
    return norm2


@njit(cache=True)
def _row_norms2(e_y):
    """np.einsum("ij,ij->i", e_y, e_y) in numpy's order for rows of three: (e0^2 + e2^2) + e1^2."""
    out = np.empty(e_y.shape[0])
    for i in range(e_y.shape[0]):
        even = 0.0
        odd = 0.0
        for j in range(e_y.shape[1]):
            if j % 2 == 0:
                even += e_y[i, j] * e_y[i, j]
            else:
                odd += e_y[i, j] * e_y[i, j]
        out[i] = even + odd
    return out


@njit(cache=True)
def _leak_and_mask(config, e_y, weights, weight_sum):
    """fsw.control.adaptive_period._leak_and_mask: (int sigma_eff dt, the weights with the dead zone
    applied) over the sub-step points (``e_y`` one row per point; ``weight_sum`` = sum of ``weights``)."""
    code = config[C_MODIFICATION]
    w = weights
    leak_integral = 0.0
    if code != 0.0:
        norms = np.sqrt(_row_norms2(e_y))
        if code == 3.0:                                                       # dead zone
            w = np.where(norms >= config[C_DEAD_ZONE], weights, 0.0)
        elif code == 1.0:                                                     # sigma
            leak_integral = config[C_SIGMA] * weight_sum
        else:                                                                 # e-modification
            leak_integral = config[C_SIGMA] * _vv(weights, norms)
    return leak_integral, w


@njit(cache=True)
def _decay_towards_nominal(new, old, leak_integral, leak_gains):
    """The exact leakage decay of a stacked estimate towards its nominal [I; 0] (first m rows
    Lambda): new -= (1 - exp(-leak_integral gain_i)) (old - nominal), row by row
    (fsw.control.adaptive_period, with fsw.control.laws.deviation_from_nominal)."""
    for i in range(new.shape[0]):
        decay = -math.expm1(-leak_integral * leak_gains[i])
        for j in range(new.shape[1]):
            deviation = old[i, j] - 1.0 if i == j else old[i, j] - 0.0
            new[i, j] -= decay * deviation


@njit(cache=True)
def rd2_period_update(points, y, c_out_t, s2_t, weights, gamma_rows, leak_gains, n, m, psi_lambda, psi_m, config,
                      norms2):
    """fsw.control.adaptive_period.rd2_period_update: (35) over one period; psi_lambda, psi_m and the
    block norms ``norms2`` (4) in place. ``c_out_t`` = C^T, ``s2_t`` = S2^T."""
    p = y.shape[0]
    count, size = points.shape
    # (21) at each sub-step point: e_y = y - C x_m (c_out_t = C^T).
    e_y = np.empty((count, p))
    for j in range(count):
        _tmv_into(c_out_t, points[j, :n], e_y[j])
        for i in range(p):
            e_y[j, i] = y[i] - e_y[j, i]
    leak_integral, w = _leak_and_mask(config, e_y, weights, config[C_WEIGHT_SUM])
    # (S2 e_y)^T dt at each point (s2_t = S2^T), then int xi (S2 e_y)^T dt over the points in order.
    s2e_w = np.empty((count, m))
    for j in range(count):
        _tmv_into(s2_t, e_y[j], s2e_w[j])
        for i in range(m):
            s2e_w[j, i] = s2e_w[j, i] * w[j]
    xi_integral = np.zeros((size, m))
    for j in range(count):
        point, sw = points[j], s2e_w[j]
        for c in range(size):
            pc = point[c]
            row = xi_integral[c]
            for b in range(m):
                row[b] += pc * sw[b]
    # int chibar (S2 e_y)^T dt with chibar = [ubar_bl; -x_m; -xbar_m]
    integral = np.empty((m + 2 * n, m))
    integral[:m] = xi_integral[n:n + m]
    integral[m:m + n] = -xi_integral[:n]
    integral[m + n:] = -xi_integral[n + m:2 * n + m]
    ebar_integral = xi_integral[2 * n + m:]
    new_lambda = np.empty_like(psi_lambda)
    for i in range(m + 2 * n):
        for j in range(m):
            new_lambda[i, j] = psi_lambda[i, j] - gamma_rows[i] * integral[i, j]         # (35)
    new_m = np.empty_like(psi_m)
    gamma_m = config[C_GAMMA_M]
    for i in range(p):
        for j in range(m):
            new_m[i, j] = psi_m[i, j] + gamma_m * ebar_integral[i, j]                      # (35)
    if leak_integral > 0.0:   # the exact leakage decay towards Psi_0 = [I; 0; 0], 0
        _decay_towards_nominal(new_lambda, psi_lambda, leak_integral, leak_gains)
        decay_m = -math.expm1(-leak_integral * gamma_m)
        for i in range(p):
            for j in range(m):
                new_m[i, j] -= decay_m * psi_m[i, j]
    norms2[0] = _clip(new_lambda[:m], config[C_LAMBDA_MAX])
    norms2[1] = _clip(new_lambda[m:m + n], config[C_PSI_MAX])
    norms2[2] = _clip(new_lambda[m + n:], config[C_PSI_MAX])
    norms2[3] = _clip(new_m, config[C_PSI_MAX])
    psi_lambda[:, :] = new_lambda
    psi_m[:, :] = new_m


@njit(cache=True)
def _trim_point(config, scalars, eta_cmd, trim_table, trim_slopes, trim_etas, trim_buffer):
    """The trim point on the rate-limited eta command (FlightController._trim_point): the trim
    state and input (views of ``trim_buffer``) and the eta the integrators track."""
    if math.isnan(scalars[S_TRIM_REF_ETA]):
        scalars[S_TRIM_REF_ETA] = eta_cmd
    else:
        max_move = config[C_TRIM_RATE] * config[C_STEP_S]
        delta = min(max(eta_cmd - scalars[S_TRIM_REF_ETA], -max_move), max_move)
        scalars[S_TRIM_REF_ETA] += delta
    interpolate(trim_table, trim_slopes, trim_etas, scalars[S_TRIM_REF_ETA], 0, trim_table.shape[1], trim_buffer)
    trim_state = trim_buffer[:STATE_SIZE]
    trim_input = trim_buffer[STATE_SIZE:STATE_SIZE + INPUT_SIZE]
    eta_ref = scalars[S_TRIM_REF_ETA] if config[C_SHAPE_ETA] != 0.0 else eta_cmd
    return trim_state, trim_input, eta_ref


@njit(cache=True)
def _integrate(config, scalars, eta, az, eta_ref, az_cmd):
    """The integral states, seed eqs. (9)-(10) (FlightController._integrate): trapezoidal, held
    while the last period saturated; whether it did."""
    step_s = config[C_STEP_S]
    err_eta = eta - eta_ref
    err_az = az - az_cmd
    if scalars[S_HAS_LAST_ERR] != 0.0:
        last_eta, last_az = scalars[S_LAST_ERR_ETA], scalars[S_LAST_ERR_AZ]
    else:
        last_eta, last_az = err_eta, err_az
    scalars[S_LAST_ERR_ETA], scalars[S_LAST_ERR_AZ], scalars[S_HAS_LAST_ERR] = err_eta, err_az, 1.0
    saturated_before = scalars[S_SATURATED] != 0.0
    if not saturated_before:
        scalars[S_W_ETA] += 0.5 * step_s * (err_eta + last_eta)
        scalars[S_W_AZ] += 0.5 * step_s * (err_az + last_az)
    return saturated_before


@njit(cache=True)
def _rd2_rates(config, scalars, gamma_rows, leak_gains, norms2, psi_lambda, psi_m, chibar, ebar, e_y, s2_e_y):
    """The rates of the rd2 law at the sample, seed eq. (35) with the robustness modification and
    the projection (fsw.control.laws.rd2_rates): (Psi_Lambda rate, Psi_m rate)."""
    m = psi_m.shape[1]
    p = psi_m.shape[0]
    n = (psi_lambda.shape[0] - m) // 2
    code = config[C_MODIFICATION]
    psi_lambda_rate = np.zeros((m + 2 * n, m))
    psi_m_rate = np.empty((p, m))
    for i in range(m + 2 * n):
        g_chi = -gamma_rows[i] * chibar[i]
        for j in range(m):
            psi_lambda_rate[i, j] = g_chi * s2_e_y[j]                     # (35)
    gamma_m = config[C_GAMMA_M]
    for i in range(p):
        g_e = gamma_m * ebar[i]
        for j in range(m):
            psi_m_rate[i, j] = g_e * s2_e_y[j]                            # (35)
    sigma_eff = 0.0
    if code == 1.0:
        sigma_eff = config[C_SIGMA]
    elif code == 2.0:
        sigma_eff = config[C_SIGMA] * math.sqrt(_vv(e_y, e_y))
    if sigma_eff > 0.0:   # leakage towards Psi_0 (AdaptationConfig)
        for i in range(m + 2 * n):
            for j in range(m):
                deviation = psi_lambda[i, j] - 1.0 if i == j else psi_lambda[i, j] - 0.0
                psi_lambda_rate[i, j] -= sigma_eff * (leak_gains[i] * deviation)
        sg = sigma_eff * gamma_m
        for i in range(p):
            for j in range(m):
                psi_m_rate[i, j] -= sg * psi_m[i, j]
    always = scalars[S_HAS_NORMS2] == 0.0
    if always or norms2[0] >= config[C_LAMBDA_EDGE2]:
        _project_rate(psi_lambda[:m], psi_lambda_rate[:m], config[C_LAMBDA_MAX])
    if always or norms2[1] >= config[C_PSI_EDGE2]:
        _project_rate(psi_lambda[m:m + n], psi_lambda_rate[m:m + n], config[C_PSI_MAX])
    if always or norms2[2] >= config[C_PSI_EDGE2]:
        _project_rate(psi_lambda[m + n:], psi_lambda_rate[m + n:], config[C_PSI_MAX])
    if always or norms2[3] >= config[C_PSI_EDGE2]:
        _project_rate(psi_m, psi_m_rate, config[C_PSI_MAX])
    return psi_lambda_rate, psi_m_rate


@njit(cache=True)
def _rd2_law(gain_buffer, offsets, config, scalars, gamma_rows, leak_gains, norms2, xi, psi_lambda, psi_m, y, z_cmd,
             adapt):
    """The rd2 law at the sample, seed eqs. (17)-(22) and (35) (fsw.control.laws.rd2_rates, the
    matrices stored transposed: ``*_t``, _KernelArrays): (u, e_y, u_bl, the xi inputs [y; z_cmd;
    psi_term])."""
    m = psi_m.shape[1]
    p = psi_m.shape[0]
    n = (psi_lambda.shape[0] - m) // 2
    size = xi.shape[0]
    k_in = (offsets[O_PHI] - offsets[O_XI_INPUT]) // size
    out_map_t = gain_buffer[offsets[O_OUT_MAP]:offsets[O_ERROR_MAP]].reshape((n, p + m))
    error_map_t = gain_buffer[offsets[O_ERROR_MAP]:offsets[O_XI_MATRIX]].reshape((p, p + m))
    xi_matrix_t = gain_buffer[offsets[O_XI_MATRIX]:offsets[O_XI_INPUT]].reshape((size, size))
    xi_input_t = gain_buffer[offsets[O_XI_INPUT]:offsets[O_PHI]].reshape((k_in, size))
    a11, a10 = config[C_A11], config[C_A10]
    ebar = xi[2 * n + m:]
    cx_kx = _tmv(out_map_t, xi[:n])
    e_y = y - cx_kx[:p]                                  # (21)
    u_bl = -cx_kx[p:]                                    # (18)
    es = _tmv(error_map_t, e_y)
    e_ys = es[:p]                                        # (21)
    s2_e_y = es[p:]
    chibar = np.empty(m + 2 * n)                         # [ubar_bl; -x_m; -xbar_m]
    for i in range(m):
        chibar[i] = xi[n + i]
    for i in range(n):
        chibar[m + i] = -xi[i]
        chibar[m + n + i] = -xi[n + m + i]
    # The rates at the sample adapt unless e_y is in the dead zone; the period's quadrature applies the
    # dead zone per sub-step point (as the reference: rd2_rates and rd2_period_update).
    rate_adapts = adapt
    if adapt and config[C_MODIFICATION] == 3.0 and _vv(e_y, e_y) < config[C_DEAD_ZONE] * config[C_DEAD_ZONE]:
        rate_adapts = False
    if rate_adapts:
        psi_lambda_rate, psi_m_rate = _rd2_rates(config, scalars, gamma_rows, leak_gains, norms2, psi_lambda, psi_m,
                                                 chibar, ebar, e_y, s2_e_y)
        psi_term_sum = _tmv(psi_m_rate, ebar) + _tmv(psi_m, e_ys)
    else:
        psi_lambda_rate = np.zeros((m + 2 * n, m))
        psi_term_sum = _tmv(psi_m, e_ys)
    inputs = np.empty(k_in)                              # [y; z_cmd; psi_term]
    inputs[:p] = y
    inputs[p:p + 2] = z_cmd
    for j in range(m):
        inputs[p + 2 + j] = a11 * psi_term_sum[j]        # (20)
    xi_rate = _tmv(xi_matrix_t, xi) + _tmv(xi_input_t, inputs)     # (18), (20)-(22)
    blend = a11 * xi_rate + a10 * xi
    chi_blend = np.empty(m + 2 * n)
    for i in range(m):
        chi_blend[i] = blend[n + i]
    for i in range(n):
        chi_blend[m + i] = -blend[i]
        chi_blend[m + n + i] = -blend[n + m + i]
    u = _tmv(psi_lambda, chi_blend)                  # (17) + (19)
    if rate_adapts:
        u = u + a11 * _tmv(psi_lambda_rate, chibar)
    return u, e_y, u_bl, inputs


@njit(cache=True)
def _advance_period(gain_table, gain_slopes, gain_etas, gain_buffer, offsets, config, weights, gamma_rows, leak_gains,
                    scalars, norms2, points, xi, psi_lambda, psi_m, eta, y, inputs, adapt):
    """The law over the period (fsw.control.adaptive_period): adapting, xi at the sub-steps of the
    exact ZOH and the quadrature of (35) (rd2_period_update); otherwise one full-step ZOH of xi."""
    m = psi_m.shape[1]
    p = psi_m.shape[0]
    n = (psi_lambda.shape[0] - m) // 2
    size = xi.shape[0]
    k_in = inputs.shape[0]
    if adapt:
        interpolate(gain_table, gain_slopes, gain_etas, eta, offsets[O_PHI_SUB], offsets[O_END], gain_buffer)
        phi_sub_t = gain_buffer[offsets[O_PHI_SUB]:offsets[O_GAMMA_SUB]].reshape((size, size))
        gamma_sub_t = gain_buffer[offsets[O_GAMMA_SUB]:offsets[O_END]].reshape((k_in, size))
        _propagate_substeps(phi_sub_t, _tmv(gamma_sub_t, inputs), xi, points)
        out_map_t = gain_buffer[offsets[O_OUT_MAP]:offsets[O_ERROR_MAP]].reshape((n, p + m))
        error_map_t = gain_buffer[offsets[O_ERROR_MAP]:offsets[O_XI_MATRIX]].reshape((p, p + m))
        c_out_t = np.ascontiguousarray(out_map_t[:, :p])
        s2_t = np.ascontiguousarray(error_map_t[:, p:])
        rd2_period_update(points, y, c_out_t, s2_t, weights, gamma_rows, leak_gains, n, m, psi_lambda, psi_m, config,
                          norms2)
        scalars[S_HAS_NORMS2] = 1.0
        xi[:] = points[-1]
    else:
        interpolate(gain_table, gain_slopes, gain_etas, eta, offsets[O_PHI], offsets[O_PHI_SUB], gain_buffer)
        phi_t = gain_buffer[offsets[O_PHI]:offsets[O_GAMMA]].reshape((size, size))
        gamma_t = gain_buffer[offsets[O_GAMMA]:offsets[O_PHI_SUB]].reshape((k_in, size))
        xi[:] = _tmv(phi_t, xi) + _tmv(gamma_t, inputs)


@njit(cache=True)
def _limit(config, scalars, u, trim_input):
    """The surface limits (FlightController._limit): position about zero, then rate; (u_ao, u_ec,
    saturated). The last u and the saturation flag go to ``scalars``."""
    u0, u1 = u[0], u[1]
    saturated = False
    lim = config[C_SURFACE_LIMIT]
    if not math.isnan(lim):
        t1, t2 = trim_input[INPUT_D_AO], trim_input[INPUT_D_EC]
        c0, c1 = min(max(u0, -lim - t1), lim - t1), min(max(u1, -lim - t2), lim - t2)
        saturated = c0 != u0 or c1 != u1
        u0, u1 = c0, c1
    rate_lim = config[C_SURFACE_RATE_LIMIT]
    if not math.isnan(rate_lim) and scalars[S_STEPS] > 0.0:
        step_lim = rate_lim * config[C_STEP_S]
        p0, p1 = scalars[S_LAST_U0], scalars[S_LAST_U1]
        c0 = min(max(u0, p0 - step_lim), p0 + step_lim)
        c1 = min(max(u1, p1 - step_lim), p1 + step_lim)
        saturated = saturated or c0 != u0 or c1 != u1
        u0, u1 = c0, c1
    scalars[S_SATURATED] = 1.0 if saturated else 0.0
    scalars[S_LAST_U0], scalars[S_LAST_U1] = u0, u1
    return u0, u1, saturated


@njit(cache=True)
def _sample(config, scalars, gain_buffer, offsets, trim_table, trim_slopes, trim_etas, trim_buffer, p, q, eta, az,
            az_cmd, eta_cmd, adaptation_enabled):
    """What FlightController.step does before the law (the gains on the measured eta already in
    ``gain_buffer``): the trim point, the integrators (seed eqs. (9)-(10)), the measured y (control-
    design.md: y = diag(y_scale) [q - q_trim, w_eta, w_Az]), z_cmd = [eta_ref - eta_trim, A_z_cmd] and
    whether the law may adapt (held while the last period saturated). (trim_input, y, z_cmd, adapt)."""
    trim_state, trim_input, eta_ref = _trim_point(config, scalars, eta_cmd, trim_table, trim_slopes, trim_etas,
                                                  trim_buffer)
    saturated_before = _integrate(config, scalars, eta, az, eta_ref, az_cmd)
    y_scale = gain_buffer[offsets[O_Y_SCALE]:offsets[O_Y_SCALE] + p]
    y = np.empty(p)
    y[0] = y_scale[0] * (q - trim_state[STATE_Q])
    y[1] = y_scale[1] * scalars[S_W_ETA]
    y[2] = y_scale[2] * scalars[S_W_AZ]
    z_cmd = np.empty(2)
    z_cmd[0] = eta_ref - trim_state[STATE_ETA]
    z_cmd[1] = az_cmd
    adapt = adaptation_enabled
    if config[C_FREEZE_SATURATED] != 0.0 and saturated_before:
        adapt = False
    return trim_input, y, z_cmd, adapt


@njit(cache=True)
def _output(config, scalars, u, trim_input, eta_sched, in_env, adapt, surfaces, u_out, telemetry):
    """What FlightController.step does after the law: the limits, the surfaces, the step count and
    the telemetry flags."""
    u0, u1, saturated = _limit(config, scalars, u, trim_input)
    surfaces[:] = trim_input
    surfaces[INPUT_D_AO] += u0
    surfaces[INPUT_D_EC] += u1
    u_out[0], u_out[1] = u0, u1
    scalars[S_STEPS] += 1.0
    telemetry[T_ETA_SCHED] = eta_sched
    telemetry[T_IN_ENVELOPE] = 1.0 if in_env else 0.0
    telemetry[T_ADAPTING] = 1.0 if adapt else 0.0
    telemetry[T_SATURATED] = 1.0 if saturated else 0.0


@njit(cache=True)
def rd2_step(tables, law, scalars, q, eta, az, az_cmd, eta_cmd, adaptation_enabled, law_adapts, with_internals,
             outputs):
    """One control period of FlightController.step (rd2 / baseline, not failsafe), in its order: trim
    reference, integration, the law at the sample, the law over the period, limits. ``tables``: a
    ``ControllerTables``; ``law``: the ``Rd2Arrays`` (its state in place); ``scalars``: the controller's
    scalar state (``fsw.control.controller_state.S_*``, in place); ``outputs``: the ``KernelOutputs``
    written. ``law_adapts``: the mode adapts (rd2), not the baseline (proto.controller_modes)."""
    gain_table, gain_slopes, gain_etas, gain_buffer, offsets = (tables.gain_table, tables.gain_slopes, tables.gain_etas,
                                                                tables.gain_buffer, tables.offsets)
    trim_table, trim_slopes, trim_etas, trim_buffer, config = (tables.trim_table, tables.trim_slopes, tables.trim_etas,
                                                               tables.trim_buffer, tables.config)
    gamma_rows, leak_gains, weights, xi, psi_lambda, psi_m, norms2, points = (
        law.gamma_rows, law.leak_gains, law.weights, law.xi, law.psi_lambda, law.psi_m, law.norms2, law.points)
    surfaces, u_out, telemetry = outputs.surfaces, outputs.u, outputs.telemetry
    m = psi_m.shape[1]
    p = psi_m.shape[0]
    n = (psi_lambda.shape[0] - m) // 2
    # Gains on the measured eta: the fields the law reads (the rates, then the period's ZOH).
    eta_sched, in_env = interpolate(gain_table, gain_slopes, gain_etas, eta, offsets[O_Y_SCALE],
                                    offsets[O_PHI], gain_buffer)
    trim_input, y, z_cmd, adapt = _sample(config, scalars, gain_buffer, offsets, trim_table, trim_slopes, trim_etas,
                                          trim_buffer, p, q, eta, az, az_cmd, eta_cmd,
                                          adaptation_enabled and law_adapts)
    u, e_y, u_bl, inputs = _rd2_law(gain_buffer, offsets, config, scalars, gamma_rows, leak_gains, norms2, xi,
                                    psi_lambda, psi_m, y, z_cmd, adapt)
    _advance_period(gain_table, gain_slopes, gain_etas, gain_buffer, offsets, config, weights, gamma_rows, leak_gains,
                    scalars, norms2, points, xi, psi_lambda, psi_m, eta, y, inputs, adapt)
    _output(config, scalars, u, trim_input, eta_sched, in_env, adapt, surfaces, u_out, telemetry)
    if with_internals:
        telemetry[T_E_Y:T_E_Y + p] = e_y
        telemetry[T_U_BL:T_U_BL + m] = u_bl
        telemetry[T_Y:T_Y + p] = y
        telemetry[T_X_CRM:T_X_CRM + n] = xi[:n]
        telemetry[T_NORMS] = math.sqrt(_fro2(psi_lambda[:m]))
        telemetry[T_NORMS + 1] = math.sqrt(_fro2(psi_lambda[m:m + n]))
        telemetry[T_NORMS + 2] = math.sqrt(_fro2(psi_lambda[m + n:]))
        telemetry[T_NORMS + 3] = math.sqrt(_fro2(psi_m))


@njit(cache=True)
def rd1_period_update(points, y, c_t, k_t, s_m_t, weights, gamma, leak_gains, lambda_psi, config):
    """fsw.control.adaptive_period.rd1_period_update: [Lambda; Psi] after one period, in place,
    [Lambda; Psi]_dot = -Gamma [u_bl; -x_m] (S_m e_y)^T, u_bl = -K x_m (control-design.md,
    "Relative-degree-one adaptive controller"), integrated over the sub-step points of the CRM with the
    trapezoidal weights, the exact leakage decay, then the clip to the projection set. ``c_t`` = C^T,
    ``k_t`` = K^T, ``s_m_t`` = S_m^T."""
    p = y.shape[0]
    count, n1 = points.shape
    m = lambda_psi.shape[1]
    e_y = np.empty((count, p))
    for j in range(count):
        _tmv_into(c_t, points[j], e_y[j])
        for i in range(p):
            e_y[j, i] = y[i] - e_y[j, i]                                      # e_y = y - C x_m
    leak_integral, w = _leak_and_mask(config, e_y, weights, config[C_RD1_WEIGHT_SUM])
    s_e_w = np.empty((count, m))                                              # (S_m e_y)^T dt, weighted
    for j in range(count):
        _tmv_into(s_m_t, e_y[j], s_e_w[j])
        for i in range(m):
            s_e_w[j, i] = s_e_w[j, i] * w[j]
    # int [u_bl; -x_m] (S_m e_y)^T dt over the points in order, u_bl = -K x_m
    integral = np.zeros((m + n1, m))
    k_x = np.empty(m)
    for j in range(count):
        point, sw = points[j], s_e_w[j]
        _tmv_into(k_t, point, k_x)
        for a in range(m):
            u_bl = -k_x[a]
            row = integral[a]
            for b in range(m):
                row[b] += u_bl * sw[b]
        for c in range(n1):
            minus_x = -point[c]
            row = integral[m + c]
            for b in range(m):
                row[b] += minus_x * sw[b]
    new = np.empty_like(lambda_psi)
    for i in range(m + n1):
        for j in range(m):
            new[i, j] = lambda_psi[i, j] - gamma[i] * integral[i, j]
    if leak_integral > 0.0:   # the exact leakage decay towards [I; 0], as in rd2_period_update
        _decay_towards_nominal(new, lambda_psi, leak_integral, leak_gains)
    _clip(new[:m], config[C_LAMBDA_MAX])
    _clip(new[m:], config[C_PSI_MAX])
    lambda_psi[:, :] = new


@njit(cache=True)
def rd1_step(tables, law, scalars, q, eta, az, az_cmd, eta_cmd, adaptation_enabled, law_adapts, with_internals,
             outputs):
    """One control period of FlightController.step in the rd1 mode (not failsafe), in its order (as
    :func:`rd2_step`): trim reference, integration, the rd1 law at the sample (fsw.control.laws.rd1_rates:
    u = Lambda^T u_bl - Psi^T x_m, u_bl = -K x_m, e_y = y - C x_m), the law over the period
    (FlightController._rd1_period: the CRM at the sub-steps of the exact ZOH and
    :func:`rd1_period_update`, or one full-step ZOH of the CRM while nothing adapts), limits. The
    controller's rd1 state (``law``, an ``Rd1Arrays``: ``crm_state``, ``lambda_psi``) and ``scalars`` in
    place; ``law.gamma``: the rows of Gamma, ``law.leak_gains`` their leakage gains; ``tables`` and
    ``outputs`` as in :func:`rd2_step`; ``law_adapts``: the mode adapts (proto.controller_modes), as there."""
    gain_table, gain_slopes, gain_etas, gain_buffer, offsets = (tables.gain_table, tables.gain_slopes, tables.gain_etas,
                                                                tables.gain_buffer, tables.offsets)
    trim_table, trim_slopes, trim_etas, trim_buffer, config = (tables.trim_table, tables.trim_slopes, tables.trim_etas,
                                                               tables.trim_buffer, tables.config)
    gamma, leak_gains, weights, crm_state, lambda_psi, points = (law.gamma, law.leak_gains, law.weights,
                                                                 law.crm_state, law.lambda_psi, law.points)
    surfaces, u_out, telemetry = outputs.surfaces, outputs.u, outputs.telemetry
    m = lambda_psi.shape[1]
    n1 = crm_state.shape[0]
    p = offsets[O_OUT_MAP] - offsets[O_Y_SCALE]
    k_in = (offsets[O_RD1_PHI_SUB] - offsets[O_RD1_GAMMA]) // n1       # [y; z_cmd]
    # Gains on the measured eta: y_scale and the rd1 fields the law reads at the sample.
    eta_sched, in_env = interpolate(gain_table, gain_slopes, gain_etas, eta, offsets[O_Y_SCALE],
                                    offsets[O_OUT_MAP], gain_buffer)
    interpolate(gain_table, gain_slopes, gain_etas, eta, offsets[O_RD1_C], offsets[O_RD1_PHI], gain_buffer)
    trim_input, y, z_cmd, adapt = _sample(config, scalars, gain_buffer, offsets, trim_table, trim_slopes, trim_etas,
                                          trim_buffer, p, q, eta, az, az_cmd, eta_cmd,
                                          adaptation_enabled and law_adapts)
    c_t = gain_buffer[offsets[O_RD1_C]:offsets[O_RD1_K]].reshape((n1, p))
    k_t = gain_buffer[offsets[O_RD1_K]:offsets[O_RD1_S_M]].reshape((n1, m))
    s_m_t = gain_buffer[offsets[O_RD1_S_M]:offsets[O_RD1_PHI]].reshape((p, m))
    # The law at the sample (rd1_rates; u does not use the rate).
    k_x = _tmv(k_t, crm_state)
    regressor = np.empty(m + n1)                         # [u_bl; -x_m]
    for i in range(m):
        regressor[i] = -k_x[i]                           # u_bl = -K x_m, seed eq. (18) on the rd1 model
    for i in range(n1):
        regressor[m + i] = -crm_state[i]
    e_y = y - _tmv(c_t, crm_state)                       # e_y = y - C x_m
    u = _tmv(lambda_psi, regressor)                      # u = Lambda^T u_bl - Psi^T x_m
    yz = np.empty(k_in)                                  # [y; z_cmd]
    yz[:p] = y
    yz[p:] = z_cmd
    if adapt:   # the law over the period (fsw.control.adaptive_period)
        interpolate(gain_table, gain_slopes, gain_etas, eta, offsets[O_RD1_PHI_SUB], offsets[O_RD1_END], gain_buffer)
        phi_sub_t = gain_buffer[offsets[O_RD1_PHI_SUB]:offsets[O_RD1_GAMMA_SUB]].reshape((n1, n1))
        gamma_sub_t = gain_buffer[offsets[O_RD1_GAMMA_SUB]:offsets[O_RD1_END]].reshape((k_in, n1))
        _propagate_substeps(phi_sub_t, _tmv(gamma_sub_t, yz), crm_state, points)
        rd1_period_update(points, y, c_t, k_t, s_m_t, weights, gamma, leak_gains, lambda_psi, config)
        crm_state[:] = points[-1]
    else:       # nothing adapts: one exact ZOH step over the period
        interpolate(gain_table, gain_slopes, gain_etas, eta, offsets[O_RD1_PHI], offsets[O_RD1_PHI_SUB], gain_buffer)
        phi_t = gain_buffer[offsets[O_RD1_PHI]:offsets[O_RD1_GAMMA]].reshape((n1, n1))
        gamma_t = gain_buffer[offsets[O_RD1_GAMMA]:offsets[O_RD1_PHI_SUB]].reshape((k_in, n1))
        crm_state[:] = _tmv(phi_t, crm_state) + _tmv(gamma_t, yz)
    _output(config, scalars, u, trim_input, eta_sched, in_env, adapt, surfaces, u_out, telemetry)
    if with_internals:
        telemetry[T_E_Y:T_E_Y + p] = e_y
        telemetry[T_U_BL:T_U_BL + m] = regressor[:m]
        telemetry[T_Y:T_Y + p] = y
        telemetry[T_X_CRM:T_X_CRM + n1] = crm_state
        telemetry[T_NORMS] = math.sqrt(_fro2(lambda_psi[:m]))
        telemetry[T_NORMS + 1] = math.sqrt(_fro2(lambda_psi[m:]))
        telemetry[T_NORMS + 2] = math.nan
        telemetry[T_NORMS + 3] = math.nan
