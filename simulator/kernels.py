"""The truth-model plant compiled to machine code with numba (project issue 11, item 1).

The aircraft is not written here: the kernels compile the one definition of the equations,
``simulator.model.model_equations`` with the ``math`` backend (vfa-model.md, "Local flow", "Forces",
"Moments", "Equations of motion", "Outputs the controller uses"; the atmosphere of
``simulator.atmosphere``), passed through numba's ``register_jitable`` (project issue 26, item 2), and the
gust of ``simulator.gust``. This module keeps what is specific to the compiled plant:

- the actuators and the matched uncertainty: ``simulator.plant.Plant.effective_input`` (seed eq. 8)
  and the actuator part of ``Plant._rates`` (seed eq. 9, or the unity-DC form; rate and position limits),
  on the parameter vector;
- the fixed-step classical RK4 of ``Plant.advance`` with the command held (zero-order hold);
- the packing of one plant's parameters.

The Python reference (``simulator.plant``) and these kernels agree to rounding
(tests/test_sitl_kernels.py holds them equal over whole runs).

Every parameter of one plant is packed in one float64 vector (:func:`plant_parameters`, indices
``P_*``; it starts with the model constants, so the equations take it as their constants ``k``),
rebuilt whenever the plant's configuration changes (a fault's actuator degradation).
The reference stays the Python plant; ``Plant(engine="compiled")`` routes :meth:`Plant.advance`
and the outputs here. Compilation is cached on disk (numba ``cache=True``, in ``__pycache__`` or
``NUMBA_CACHE_DIR``); :mod:`simulator.jit` compiles ahead of a run and times it.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numba.extending import register_jitable

from proto.aircraft_state import (
    INPUT_D_AC,
    INPUT_D_AO,
    INPUT_D_EC,
    INPUT_D_EO,
    INPUT_THRUST,
    PLANT_ACTUATOR_AO,
    PLANT_ACTUATOR_EC,
    STATE_ALPHA,
    STATE_ETA,
    STATE_ETA_DOT,
    STATE_H,
    STATE_Q,
    STATE_SIZE,
    STATE_THETA,
    STATE_V,
)
from proto.cache_dirs import configure_jit_cache
from simulator import model
from simulator.gust import OneMinusCosineGust, one_minus_cosine_speed
from simulator.model import REAL, model_equations

configure_jit_cache()   # before the @njit(cache=True) below: proto.cache_dirs

# -- the parameter vector -------------------------------------------------------------------------
# Model constants (simulator.model.ModelConstants), in its field order: the equations' k[K_*] = p[P_*].
(P_G, P_M_PANEL, P_M_TOTAL, P_SPAN, P_CHORD, P_WING_AREA, P_TAIL_AREA, P_BOOM, P_IXX, P_IYY, P_IZZ, P_CL_ALPHA,
 P_CL_DELTA, P_CM_0, P_CM_DELTA, P_CM_ALPHA, P_CD_0, P_KAPPA_D, P_KAPPA_K, P_KAPPA_C, P_C1, P_C2) = range(model.K_SIZE)
assert (P_SPAN, P_C2) == (model.K_SPAN, model.K_C2)
P_TRIM_STATE = 22            # 7: [V, alpha, h, theta, q, eta, eta_dot] at trim
P_TRIM_INPUT = 29            # 5: [d_ac, d_ao, d_ec, d_eo, T] at trim
P_THETA = 34                 # 12: Theta_p*^T rows [d_ao, d_ec] x [V, alpha, theta, q, eta, eta_dot], scaled
P_LAMBDA = 46                # 4: Lambda* row-major
P_EFFECTIVENESS = 50         # 2: actuator effectiveness [d_ao, d_ec]
P_INV_TAU = 52               # 2: 1 / tau of the true actuators
P_SEED_ACTUATOR = 54         # 1.0: seed eq. (9) form; 0.0: unity DC
P_SEED_INPUT_GAIN = 55       # c = 1 / tau_nominal
P_POSITION_LIMIT = 56        # |trim + u_p| limit (rad), NaN: none
P_RATE_LIMIT = 57            # |du_p/dt| limit (rad/s), NaN: none
P_HAS_WIND = 58              # 1.0: the plant has a gust (the wind branch of the model runs)
P_GUST_START = 59
P_GUST_DURATION = 60
P_GUST_AMPLITUDE = 61
P_TRIM_SPEED = 62
P_TRIM_THRUST = 63
P_TRIM_NORMAL_FORCE = 64
P_SIZE = 65

# The one definition of the aircraft (simulator.model), compiled: the equations take p as their constants.
_EQUATIONS = model_equations(REAL, jitable=register_jitable)
aircraft_derivatives = _EQUATIONS.derivatives                    # vfa-model.md, "Equations of motion"
aircraft_vertical_acceleration = _EQUATIONS.vertical_acceleration  # "Outputs the controller uses"
_gust_speed = register_jitable(one_minus_cosine_speed)


@njit(cache=True)
def gust_wind(p, t):
    """The 1 - cos vertical gust on all panels at time t: (w2X, w2Z, w3X, w3Z) (simulator.gust)."""
    w = _gust_speed(p[P_GUST_START], p[P_GUST_DURATION], p[P_GUST_AMPLITUDE], t)
    return 0.0, w, 0.0, w


@njit(cache=True)
def effective_input(p, state, command):
    """Plant.effective_input: seed eq. (8) deflections for [d_ao, d_ec]; commanded d_ac, d_eo, T."""
    x0 = P_TRIM_STATE
    u_ao = p[P_EFFECTIVENESS] * state[PLANT_ACTUATOR_AO]
    u_ec = p[P_EFFECTIVENESS + 1] * state[PLANT_ACTUATOR_EC]
    dV, da = state[STATE_V] - p[x0 + STATE_V], state[STATE_ALPHA] - p[x0 + STATE_ALPHA]
    dth, dq = state[STATE_THETA] - p[x0 + STATE_THETA], state[STATE_Q] - p[x0 + STATE_Q]
    de, ded = state[STATE_ETA] - p[x0 + STATE_ETA], state[STATE_ETA_DOT] - p[x0 + STATE_ETA_DOT]
    th0, th1, lam = P_THETA, P_THETA + 6, P_LAMBDA
    d_ao = (p[P_TRIM_INPUT + INPUT_D_AO] + p[lam] * u_ao + p[lam + 1] * u_ec + p[th0] * dV + p[th0 + 1] * da
            + p[th0 + 2] * dth + p[th0 + 3] * dq + p[th0 + 4] * de + p[th0 + 5] * ded)
    d_ec = (p[P_TRIM_INPUT + INPUT_D_EC] + p[lam + 2] * u_ao + p[lam + 3] * u_ec + p[th1] * dV + p[th1 + 1] * da
            + p[th1 + 2] * dth + p[th1 + 3] * dq + p[th1 + 4] * de + p[th1 + 5] * ded)
    return command[INPUT_D_AC], d_ao, d_ec, command[INPUT_D_EO], command[INPUT_THRUST]


@njit(cache=True)
def rates(p, state, command, target_ao, target_ec, t, out):
    """Plant._rates into ``out`` (9): X_dot of vfa-model.md "Equations of motion" and the actuator rates."""
    d_ac, d_ao, d_ec, d_eo, thrust = effective_input(p, state, command)
    has_wind = p[P_HAS_WIND] != 0.0
    w2X = w2Z = w3X = w3Z = 0.0
    if has_wind:
        w2X, w2Z, w3X, w3Z = gust_wind(p, t)
    x_dot = aircraft_derivatives(p, state[STATE_V], state[STATE_ALPHA], state[STATE_H], state[STATE_THETA],
                                 state[STATE_Q], state[STATE_ETA], state[STATE_ETA_DOT], d_ac, d_ao, d_ec, d_eo, thrust,
                                 has_wind, w2X, w2Z, w3X, w3Z)
    for i in range(STATE_SIZE):   # X_dot in the state's order
        out[i] = x_dot[i]
    inv_ao, inv_ec = p[P_INV_TAU], p[P_INV_TAU + 1]
    lim = p[P_POSITION_LIMIT]
    if p[P_SEED_ACTUATOR] != 0.0:
        c = p[P_SEED_INPUT_GAIN]
        rate_ao = c * target_ao - inv_ao * state[PLANT_ACTUATOR_AO]
        rate_ec = c * target_ec - inv_ec * state[PLANT_ACTUATOR_EC]
        if not math.isnan(lim):   # surface at its stop: no further travel outward
            t_ao, t_ec = p[P_TRIM_INPUT + INPUT_D_AO], p[P_TRIM_INPUT + INPUT_D_EC]
            u_ao, u_ec = state[PLANT_ACTUATOR_AO], state[PLANT_ACTUATOR_EC]
            if (t_ao + u_ao >= lim and rate_ao > 0.0) or (t_ao + u_ao <= -lim and rate_ao < 0.0):
                rate_ao = 0.0
            if (t_ec + u_ec >= lim and rate_ec > 0.0) or (t_ec + u_ec <= -lim and rate_ec < 0.0):
                rate_ec = 0.0
    else:
        rate_ao = inv_ao * (target_ao - state[PLANT_ACTUATOR_AO])
        rate_ec = inv_ec * (target_ec - state[PLANT_ACTUATOR_EC])
    rate_lim = p[P_RATE_LIMIT]
    if not math.isnan(rate_lim):
        rate_ao = min(max(rate_ao, -rate_lim), rate_lim)
        rate_ec = min(max(rate_ec, -rate_lim), rate_lim)
    out[PLANT_ACTUATOR_AO] = rate_ao
    out[PLANT_ACTUATOR_EC] = rate_ec


@njit(cache=True)
def actuator_targets(p, command):
    """Plant.set_command: the actuator targets [u_ao, u_ec] of a command (position limit on trim + u_p)."""
    lim = p[P_POSITION_LIMIT]
    u_ao = command[1] - p[P_TRIM_INPUT + 1]
    u_ec = command[2] - p[P_TRIM_INPUT + 2]
    if not math.isnan(lim):
        t_ao, t_ec = p[P_TRIM_INPUT + 1], p[P_TRIM_INPUT + 2]
        u_ao = min(max(u_ao, -lim - t_ao), lim - t_ao)
        u_ec = min(max(u_ec, -lim - t_ec), lim - t_ec)
    return u_ao, u_ec


@njit(cache=True)
def advance(p, state, command, duration_s, internal_step_s, t, work):
    """Plant.advance: hold ``command`` for ``duration_s`` with classical RK4; ``state`` (9) in place;
    ``work`` a (8, 9) scratch array. Returns the new time."""
    target_ao, target_ec = actuator_targets(p, command)
    n_steps = max(1, round(duration_s / internal_step_s))
    h = duration_s / n_steps
    k1, k2, k3, k4, y2, y3, y4 = work[0], work[1], work[2], work[3], work[4], work[5], work[6]
    for _ in range(n_steps):
        rates(p, state, command, target_ao, target_ec, t, k1)
        for i in range(9):
            y2[i] = state[i] + 0.5 * h * k1[i]
        rates(p, y2, command, target_ao, target_ec, t + 0.5 * h, k2)
        for i in range(9):
            y3[i] = state[i] + 0.5 * h * k2[i]
        rates(p, y3, command, target_ao, target_ec, t + 0.5 * h, k3)
        for i in range(9):
            y4[i] = state[i] + h * k3[i]
        rates(p, y4, command, target_ao, target_ec, t + h, k4)
        for i in range(9):
            state[i] = state[i] + (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        t += h
    return t


@njit(cache=True)
def vertical_acceleration(p, state, command, t):
    """Plant.vertical_acceleration: A_z = -(N - N_trim) / m at the frozen trim speed (vfa-model.md)."""
    d_ac, d_ao, d_ec, d_eo, _ = effective_input(p, state, command)
    has_wind = p[P_HAS_WIND] != 0.0
    w2X = w2Z = w3X = w3Z = 0.0
    if has_wind:
        w2X, w2Z, w3X, w3Z = gust_wind(p, t)
    return aircraft_vertical_acceleration(p, state[STATE_ALPHA], state[STATE_H], state[STATE_THETA], state[STATE_ETA],
                                          d_ac, d_ao, d_ec, d_eo, p[P_TRIM_SPEED], p[P_TRIM_THRUST],
                                          p[P_TRIM_NORMAL_FORCE], has_wind, w2X, w2Z, w3X, w3Z)


def plant_parameters(plant) -> np.ndarray:
    """The parameter vector of a :class:`simulator.plant.Plant` (its current configuration)."""
    p = np.full(P_SIZE, np.nan)
    p[:P_TRIM_STATE] = plant.constants
    p[P_TRIM_STATE:P_TRIM_STATE + 7] = plant._trim_state
    p[P_TRIM_INPUT:P_TRIM_INPUT + 5] = plant._trim_input
    p[P_THETA:P_THETA + 12] = np.ravel(plant._theta)
    p[P_LAMBDA:P_LAMBDA + 4] = np.ravel(plant._lambda)
    act = plant.config.actuator
    p[P_EFFECTIVENESS:P_EFFECTIVENESS + 2] = act.effectiveness
    p[P_INV_TAU:P_INV_TAU + 2] = plant._inv_tau
    p[P_SEED_ACTUATOR] = 1.0 if plant._seed_actuator else 0.0
    p[P_SEED_INPUT_GAIN] = plant._seed_input_gain
    if act.position_limit_rad is not None:
        p[P_POSITION_LIMIT] = act.position_limit_rad
    if act.rate_limit_rad_s is not None:
        p[P_RATE_LIMIT] = act.rate_limit_rad_s
    wind = plant.wind
    p[P_HAS_WIND] = 0.0 if wind is None else 1.0
    if wind is not None:
        if not isinstance(wind, OneMinusCosineGust):
            raise TypeError(f"the compiled plant models the scenario's 1 - cos gust only, got wind {wind!r}")
        p[P_GUST_START], p[P_GUST_DURATION], p[P_GUST_AMPLITUDE] = wind.start_s, wind.duration_s, wind.amplitude_ft_s
    p[P_TRIM_SPEED] = plant._trim_speed
    p[P_TRIM_THRUST] = plant._trim_thrust
    p[P_TRIM_NORMAL_FORCE] = plant._trim_normal_force
    return p
