"""The in-process closed loop compiled to machine code (project issue 11, item 1): stretches of
control periods with nothing discrete happening run in one numba call.

``sitl.run.inprocess.run_inprocess(engine="compiled")`` splits the run at its discrete events: a
scenario command due, a fault active, the first period (the core adopts the first measured eta), a
period the flight software holds or fails safe in. Those periods run through the Python core
(``fsw.core.FlightSoftwareCore``, with the compiled controller step); everything between them runs
here, one call per stretch, in the order of ``run_inprocess`` (module docstring there):

  1. the plant's sensors at t (truth, plus bias and the pre-drawn noise of the same seeded RNG),
     rounded to float32 as the link carries them;
  2. the controller step (``fsw.control.kernels.rd2_step``, or ``rd1_step`` in the rd1 mode) with the
     set-points of the stretch;
  3. the trace row and the divergence rule of ``simulator.envelope``;
  4. the surfaces rounded to float32, held over [t, t + h] by the plant's RK4
     (``simulator.kernels.advance``).

What the core counts (steps, samples used) and what the watchdog keeps (the last measurement, the
last output) are brought up to date after each stretch, so the Python periods that follow see the
state they would have seen.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from fsw.control import kernels as control_kernels
from proto.aircraft_state import (
    INPUT_SIZE,
    SENSOR_AZ,
    SENSOR_ETA,
    SENSOR_Q,
    STATE_ALPHA,
    STATE_ETA,
    STATE_Q,
    STATE_SIZE,
    STATE_V,
)
from proto.cache_dirs import configure_jit_cache
from simulator import kernels as plant_kernels
from simulator.envelope import ALPHA_LIMIT_RAD, ETA_EXCURSION_LIMIT_RAD, SPEED_RANGE_FT_S

configure_jit_cache()   # before the @njit(cache=True) below: proto.cache_dirs

# Why a stretch ended early (the Python side turns the state into the summary's reason).
END_COMPLETED, END_DIVERGED, END_NON_FINITE_COMMAND = 0, 1, 2
# Trace columns (sitl.run.inprocess.RECORDED).
(R_TIME, R_AZ, R_AZ_CMD, R_ETA, R_ETA_CMD, R_Q, R_ALPHA, R_V, R_U_AO, R_U_EC, R_LAMBDA_NORM, R_PSI1_NORM,
 R_PSI2_NORM, R_PSI_M_NORM, R_FAILSAFE) = range(15)
SPEED_MIN_FT_S, SPEED_MAX_FT_S = SPEED_RANGE_FT_S


@njit(cache=True)
def _diverged(state, eta_trim):
    """simulator.envelope.divergence_reason(state[:STATE_SIZE], eta_trim) is not None."""
    for i in range(STATE_SIZE):
        if not math.isfinite(state[i]):
            return True
    if abs(state[STATE_ETA] - eta_trim) > ETA_EXCURSION_LIMIT_RAD:
        return True
    if abs(state[STATE_ALPHA]) > ALPHA_LIMIT_RAD:
        return True
    return not SPEED_MIN_FT_S <= state[STATE_V] <= SPEED_MAX_FT_S


@njit(cache=True)
def closed_loop_stretch(plant_parameters, plant_state, plant_command, plant_time, internal_step_s, plant_work,
                        sensor_bias, sensor_noise, ideal_sensors, eta_trim,
                        tables, rd2_arrays, rd1_arrays, scalars, rd1_law, az_cmd, eta_cmd, adaptation_enabled,
                        law_adapts, first_step, last_step, n_steps, step_s, internals_every, rows,
                        outputs, last_measurement):
    """Periods first_step .. last_step - 1 (k = n_steps is the run's last sample: no advance after it).
    Returns (the period it ended at, why: END_*, the plant time). ``plant_state``, ``plant_command``
    and the controller's arrays are updated in place; ``last_measurement`` holds the last sample.
    ``tables``, ``rd2_arrays``, ``rd1_arrays``, ``scalars``, ``outputs``: the controller's
    (``fsw.control.controller_state``; ``FlightController.compiled``); ``rd1_law``: the rd1 law flies
    (its kernel), else the rd2 law (``law_adapts`` False: the baseline)."""
    u_out, telemetry = outputs.u, outputs.telemetry
    surfaces = outputs.surfaces
    command = np.empty(INPUT_SIZE)
    t_plant = plant_time
    for k in range(first_step, last_step):
        t = k * step_s
        # 1. Sensors (Plant.sensors through the float32 link).
        az_true = plant_kernels.vertical_acceleration(plant_parameters, plant_state, plant_command, t_plant)
        j = k - first_step
        if ideal_sensors:
            q, eta, az = plant_state[STATE_Q], plant_state[STATE_ETA], az_true
        else:
            q = plant_state[STATE_Q] + sensor_bias[SENSOR_Q] + sensor_noise[j, SENSOR_Q]
            eta = plant_state[STATE_ETA] + sensor_bias[SENSOR_ETA] + sensor_noise[j, SENSOR_ETA]
            az = az_true + sensor_bias[SENSOR_AZ] + sensor_noise[j, SENSOR_AZ]
        q, eta, az = float(np.float32(q)), float(np.float32(eta)), float(np.float32(az))
        last_measurement[SENSOR_Q], last_measurement[SENSOR_ETA], last_measurement[SENSOR_AZ] = q, eta, az
        # 2. The controller.
        with_internals = k % internals_every == 0
        if rd1_law:
            control_kernels.rd1_step(tables, rd1_arrays, scalars, q, eta, az, az_cmd, eta_cmd, adaptation_enabled,
                                     law_adapts, with_internals, outputs)
        else:
            control_kernels.rd2_step(tables, rd2_arrays, scalars, q, eta, az, az_cmd, eta_cmd, adaptation_enabled,
                                     law_adapts, with_internals, outputs)
        # 3. The trace row and the envelope.
        row = rows[k]
        row[R_TIME] = t
        row[R_AZ] = az_true
        row[R_AZ_CMD] = az_cmd
        row[R_ETA] = plant_state[STATE_ETA]
        row[R_ETA_CMD] = eta_cmd
        row[R_Q] = plant_state[STATE_Q]
        row[R_ALPHA] = plant_state[STATE_ALPHA]
        row[R_V] = plant_state[STATE_V]
        row[R_U_AO] = u_out[0]
        row[R_U_EC] = u_out[1]
        if with_internals:
            for i in range(4):
                row[R_LAMBDA_NORM + i] = telemetry[control_kernels.T_NORMS + i]
        else:
            for i in range(4):
                row[R_LAMBDA_NORM + i] = np.nan
        row[R_FAILSAFE] = 0.0
        if _diverged(plant_state, eta_trim):
            return k, END_DIVERGED, t_plant
        finite = True
        for i in range(INPUT_SIZE):
            command[i] = float(np.float32(surfaces[i]))
            finite = finite and math.isfinite(command[i])
        if not finite:
            return k, END_NON_FINITE_COMMAND, t_plant
        if k == n_steps:
            return k, END_COMPLETED, t_plant
        # 4. The plant over the period, the command held.
        plant_command[:] = command
        t_plant = plant_kernels.advance(plant_parameters, plant_state, plant_command, step_s, internal_step_s,
                                        t_plant, plant_work)
    return last_step - 1, END_COMPLETED, t_plant
