"""Truth-model plant: the nonlinear VFA with actuators, matched uncertainty and sensors
(spec vfa-model.md, "Actuators and uncertainty", "Outputs the controller uses").

Integrated state (9): X = [V, alpha, h, theta, q, eta, eta_dot] and the actuator states
u_p = [d_ao, d_ec] (deviations from trim). The command is held constant over a call of
:meth:`Plant.advance` (zero-order hold, as a real actuator command is) and integrated with a
fixed-step classical RK4 at ``internal_step_s``.

- first-order actuators in one of two forms (vfa-model.md, "Actuators and uncertainty"), with
  optional rate and position limits:
  "seed":     du_p/dt = -(1/tau) u_p + c u   (seed eq. 9, c (1 + theta_a) = 1/tau, c = 1/tau_nominal:
              the uncertainty moves the pole, the input coefficient stays nominal, DC gain tau c);
  "unity-dc": tau du_p/dt = -u_p + u         (the input gain becomes 1/tau, DC gain 1);
- matched uncertainty (seed eq. 8): delta_eff = delta_trim + Lambda* u_p + Theta_p*^T (x_p - x_p,trim),
  x_p = [V, alpha, theta, q, eta, eta_dot], rows in the order [d_ao, d_ec];
- d_ac, d_eo and T are passed through at their commanded values;
- sensors: q, eta and A_z with optional bias and white noise from a seeded RNG.

The hot path works on Python floats (no per-step allocation of arrays). ``engine="compiled"`` runs
:meth:`Plant.advance` and the A_z output through the numba kernels of ``simulator.kernels`` (the same
equations in the same order; this Python code stays the reference they are tested against).
"""

from __future__ import annotations

import math
import random
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from proto.aircraft_state import (
    CONTROLLED_INPUTS,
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
    STATE_Q,
    STATE_SIZE,
    STATE_THETA,
    STATE_V,
)

# The seed's uncertainty (Sec. V), rows reordered to [d_ao, d_ec]: defined once, in the scenario contract
# (import them from proto.scenario; this module only uses them for UncertaintyConfig.seed).
from proto.engines import DEFAULT_ENGINE, ENGINES
from proto.scenario import ACTUATOR_MODELS, SEED_LAMBDA, SEED_THETA_P_T
from simulator.model import NO_WIND, ModelConstants, derivatives, vertical_acceleration
from simulator.trim import TrimPoint


class PlantConfigError(ValueError):
    """Invalid plant configuration; the message names the field."""


PLANT_ENGINES = ENGINES   # proto.engines: the one list and default (project issue 26, item 6)


@dataclass(frozen=True)
class ActuatorConfig:
    time_constant_s: tuple[float, float] = (1.0, 1.0)     # [d_ao, d_ec]
    position_limit_rad: float | None = None               # |delta| limit on trim + u_p
    rate_limit_rad_s: float | None = None                 # |du_p/dt| limit
    effectiveness: tuple[float, float] = (1.0, 1.0)       # actuator degradation multiplier
    model: str = "seed"                                   # ACTUATOR_MODELS (module docstring)
    nominal_time_constant_s: float = 1.0                  # c = 1 / tau_nominal of the seed form


@dataclass(frozen=True)
class SensorConfig:
    noise_std: tuple[float, float, float] = (0.0, 0.0, 0.0)   # [q rad/s, eta rad, A_z ft/s^2]
    bias: tuple[float, float, float] = (0.0, 0.0, 0.0)
    seed: int = 0
    latency_samples: int = 0      # the sensors report the value of this many samples ago


@dataclass(frozen=True)
class UncertaintyConfig:
    theta_p_t: tuple[tuple[float, ...], ...] = ((0.0,) * 6, (0.0,) * 6)
    lambda_star: tuple[tuple[float, float], tuple[float, float]] = ((1.0, 0.0), (0.0, 1.0))
    scale: float = 1.0           # multiplies Theta_p*^T (the seed's values are scale 1)

    @classmethod
    def seed(cls, scale: float = 1.0) -> UncertaintyConfig:
        return cls(theta_p_t=SEED_THETA_P_T, lambda_star=SEED_LAMBDA, scale=scale)


@dataclass(frozen=True)
class PlantConfig:
    internal_step_s: float = 0.01
    actuator: ActuatorConfig = field(default_factory=ActuatorConfig)
    uncertainty: UncertaintyConfig = field(default_factory=UncertaintyConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)

    def validate(self) -> PlantConfig:
        if not (math.isfinite(self.internal_step_s) and 0.0 < self.internal_step_s <= 0.05):
            raise PlantConfigError(f"internal_step_s must be in (0, 0.05] s, got {self.internal_step_s!r}")
        for i, tau in enumerate(self.actuator.time_constant_s):
            if not (math.isfinite(tau) and tau > 0.0):
                raise PlantConfigError(f"actuator.time_constant_s[{i}] must be > 0, got {tau!r}")
        if self.actuator.model not in ACTUATOR_MODELS:
            raise PlantConfigError(f"actuator.model must be one of {ACTUATOR_MODELS}, got {self.actuator.model!r}")
        tau_nom = self.actuator.nominal_time_constant_s
        if not (math.isfinite(tau_nom) and tau_nom > 0.0):
            raise PlantConfigError(f"actuator.nominal_time_constant_s must be > 0, got {tau_nom!r}")
        for name in ("position_limit_rad", "rate_limit_rad_s"):
            v = getattr(self.actuator, name)
            if v is not None and not (math.isfinite(v) and v > 0.0):
                raise PlantConfigError(f"actuator.{name} must be > 0 or absent, got {v!r}")
        for i, e in enumerate(self.actuator.effectiveness):
            if not (math.isfinite(e) and 0.0 <= e <= 2.0):
                raise PlantConfigError(f"actuator.effectiveness[{i}] must be in [0, 2], got {e!r}")
        th = np.asarray(self.uncertainty.theta_p_t, dtype=float)
        lam = np.asarray(self.uncertainty.lambda_star, dtype=float)
        if th.shape != (2, 6) or not np.all(np.isfinite(th)):
            raise PlantConfigError(f"uncertainty.theta_p_t must be a finite 2x6 matrix, got shape {th.shape}")
        if lam.shape != (2, 2) or not np.all(np.isfinite(lam)):
            raise PlantConfigError(f"uncertainty.lambda_star must be a finite 2x2 matrix, got shape {lam.shape}")
        if not math.isfinite(self.uncertainty.scale):
            raise PlantConfigError(f"uncertainty.scale must be finite, got {self.uncertainty.scale!r}")
        for name in ("noise_std", "bias"):
            vals = getattr(self.sensors, name)
            if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
                raise PlantConfigError(f"sensors.{name} must be 3 finite numbers [q, eta, az], got {vals!r}")
        if isinstance(self.sensors.latency_samples, bool) or not isinstance(self.sensors.latency_samples, int) \
                or not 0 <= self.sensors.latency_samples <= 1000:
            raise PlantConfigError(f"sensors.latency_samples must be an integer in [0, 1000], "
                                   f"got {self.sensors.latency_samples!r}")
        if any(v < 0 for v in self.sensors.noise_std):
            raise PlantConfigError(f"sensors.noise_std must be >= 0, got {self.sensors.noise_std!r}")
        return self


WindFunction = Callable[[float], tuple[float, float, float, float]]


class Plant:
    """Fixed-step RK4 integration of the truth model about a trim."""

    def __init__(self, trim: TrimPoint, config: PlantConfig | None = None, wind: WindFunction | None = None,
                 engine: str = DEFAULT_ENGINE):
        if engine not in PLANT_ENGINES:
            raise PlantConfigError(f"engine must be one of {PLANT_ENGINES}, got {engine!r}")
        self.engine = engine
        self.config = (config or PlantConfig()).validate()
        self.trim = trim
        self.constants = ModelConstants.from_params(trim.params)
        self.wind = wind
        self._trim_state = tuple(float(v) for v in trim.state)
        self._trim_input = tuple(float(v) for v in trim.input)
        self._trim_speed = trim.speed_ft_s
        self._trim_thrust = trim.thrust_lbf
        self._trim_normal_force = trim.normal_force_trim()
        unc = self.config.uncertainty
        self._theta = tuple(tuple(unc.scale * v for v in row) for row in unc.theta_p_t)
        self._lambda = tuple(tuple(float(v) for v in row) for row in unc.lambda_star)
        act = self.config.actuator
        self._inv_tau = (1.0 / act.time_constant_s[0], 1.0 / act.time_constant_s[1])
        # Seed form: the input coefficient stays c = 1/tau_nominal (the unity-DC form uses 1/tau).
        self._seed_actuator = act.model == "seed"
        self._seed_input_gain = 1.0 / act.nominal_time_constant_s
        self._rng = random.Random(self.config.sensors.seed)
        self._kernels = None
        if engine == "compiled":
            from simulator import kernels

            self._kernels = kernels
            self._kernel_parameters = kernels.plant_parameters(self)
            self._kernel_work = np.empty((8, 9))
            # Load (or compile) the kernels now, on scratch copies, not at the first period of a run.
            scratch = np.array(list(self._trim_state) + [0.0, 0.0])
            trim_input = np.array(self._trim_input)
            kernels.advance(self._kernel_parameters, scratch, trim_input, 0.01, 0.01, 0.0, self._kernel_work)
            kernels.vertical_acceleration(self._kernel_parameters, scratch, trim_input, 0.0)
        self.reset()

    # -- state -------------------------------------------------------------------------------
    def reset(self) -> None:
        self.time_s = 0.0
        self.state = list(self._trim_state) + [0.0, 0.0]
        self.set_command(self._trim_input)
        self._outputs_cache = None
        self._sensor_delay: deque = deque()
        self._rng.seed(self.config.sensors.seed)

    @property
    def kernel_parameters(self) -> np.ndarray:
        """The compiled plant's parameter vector (``simulator.kernels.plant_parameters``; engine "compiled"
        only): what ``sitl.run.compiled_loop`` integrates with."""
        if self._kernels is None:
            raise PlantConfigError("the plant has no compiled engine (engine 'python')")
        return self._kernel_parameters

    def adopt(self, state, time_s: float, command) -> None:
        """Take the state, time and held command a compiled stretch (``sitl.run.compiled_loop``) ended with."""
        self.state = [float(v) for v in state]
        self.time_s = float(time_s)
        self.set_command(command)
        self._outputs_cache = None

    def set_actuator_effectiveness(self, effectiveness: tuple[float, float]) -> None:
        """Actuator degradation (a scenario fault): multipliers on [d_ao, d_ec] from now on."""
        from dataclasses import replace

        eff = (float(effectiveness[0]), float(effectiveness[1]))
        self.config = replace(self.config, actuator=replace(self.config.actuator, effectiveness=eff)).validate()
        self._outputs_cache = None
        if self._kernels is not None:
            self._kernel_parameters = self._kernels.plant_parameters(self)

    @property
    def aircraft_state(self) -> tuple[float, ...]:
        return tuple(self.state[:STATE_SIZE])

    @property
    def actuator_state(self) -> tuple[float, float]:
        return self.state[PLANT_ACTUATOR_AO], self.state[PLANT_ACTUATOR_EC]

    # -- equations ---------------------------------------------------------------------------
    def effective_input(self, state) -> tuple[float, float, float, float, float]:
        """U_eff: seed eq. (8) deflections for [d_ao, d_ec]; commanded d_ac, d_eo, T."""
        cmd, x0, trim_u = self.last_command, self._trim_state, self._trim_input
        eff = self.config.actuator.effectiveness
        u_ao = eff[0] * state[PLANT_ACTUATOR_AO]
        u_ec = eff[1] * state[PLANT_ACTUATOR_EC]
        # x_p - x_p,trim with x_p = [V, alpha, theta, q, eta, eta_dot] (the state without h).
        dV, da = state[STATE_V] - x0[STATE_V], state[STATE_ALPHA] - x0[STATE_ALPHA]
        dth, dq = state[STATE_THETA] - x0[STATE_THETA], state[STATE_Q] - x0[STATE_Q]
        de, ded = state[STATE_ETA] - x0[STATE_ETA], state[STATE_ETA_DOT] - x0[STATE_ETA_DOT]
        th0, th1 = self._theta
        lam = self._lambda
        d_ao = (trim_u[INPUT_D_AO] + lam[0][0] * u_ao + lam[0][1] * u_ec + th0[0] * dV + th0[1] * da + th0[2] * dth
                + th0[3] * dq + th0[4] * de + th0[5] * ded)
        d_ec = (trim_u[INPUT_D_EC] + lam[1][0] * u_ao + lam[1][1] * u_ec + th1[0] * dV + th1[1] * da + th1[2] * dth
                + th1[3] * dq + th1[4] * de + th1[5] * ded)
        return cmd[INPUT_D_AC], d_ao, d_ec, cmd[INPUT_D_EO], cmd[INPUT_THRUST]

    def set_command(self, command) -> None:
        """Hold ``command`` (5 absolute inputs); precompute the actuator targets it implies."""
        self.last_command = tuple(float(c) for c in command)
        lim = self.config.actuator.position_limit_rad
        targets = []
        for i_u in CONTROLLED_INPUTS:
            u_cmd = self.last_command[i_u] - self._trim_input[i_u]
            if lim is not None:   # position limit on trim + u_p
                u_cmd = min(max(u_cmd, -lim - self._trim_input[i_u]), lim - self._trim_input[i_u])
            targets.append(u_cmd)
        self._actuator_targets = (targets[0], targets[1])

    def _rates(self, state, t: float):
        """X_dot (vfa-model.md) and the actuator rates du_p/dt = -(1/tau) u_p + b u, b = c (seed eq. 9)
        or 1/tau (unity DC), rate-limited; in the seed form (DC gain tau c) the position limit also
        holds the state (the command target alone does not bound it)."""
        U = self.effective_input(state)
        xd = self._aircraft_derivatives(state, U, t)
        target_ao, target_ec = self._actuator_targets
        inv_ao, inv_ec = self._inv_tau
        if self._seed_actuator:
            c = self._seed_input_gain
            rate_ao = c * target_ao - inv_ao * state[PLANT_ACTUATOR_AO]
            rate_ec = c * target_ec - inv_ec * state[PLANT_ACTUATOR_EC]
            lim = self.config.actuator.position_limit_rad
            if lim is not None:   # surface at its stop: no further travel outward
                t_ao, t_ec = self._trim_input[INPUT_D_AO], self._trim_input[INPUT_D_EC]
                u_ao, u_ec = state[PLANT_ACTUATOR_AO], state[PLANT_ACTUATOR_EC]
                if (t_ao + u_ao >= lim and rate_ao > 0.0) or (t_ao + u_ao <= -lim and rate_ao < 0.0):
                    rate_ao = 0.0
                if (t_ec + u_ec >= lim and rate_ec > 0.0) or (t_ec + u_ec <= -lim and rate_ec < 0.0):
                    rate_ec = 0.0
        else:
            rate_ao = inv_ao * (target_ao - state[PLANT_ACTUATOR_AO])
            rate_ec = inv_ec * (target_ec - state[PLANT_ACTUATOR_EC])
        rate_lim = self.config.actuator.rate_limit_rad_s
        if rate_lim is not None:
            rate_ao = min(max(rate_ao, -rate_lim), rate_lim)
            rate_ec = min(max(rate_ec, -rate_lim), rate_lim)
        return (*xd, rate_ao, rate_ec)

    def _aircraft_derivatives(self, state, U, t: float):
        """X_dot of the nonlinear model (vfa-model.md, "Equations of motion")."""
        wind = self.wind(t) if self.wind is not None else NO_WIND
        return derivatives(self.constants, state[:STATE_SIZE], U, wind)

    def advance(self, command, duration_s: float) -> None:
        """Hold ``command`` (5 absolute inputs) for ``duration_s`` and integrate (RK4)."""
        if len(command) != 5:
            raise ValueError(f"command must have 5 entries [d_ac, d_ao, d_ec, d_eo, T], got {len(command)}")
        self.set_command(command)
        if self._kernels is not None:
            state = np.array(self.state)
            self.time_s = self._kernels.advance(self._kernel_parameters, state, np.array(self.last_command),
                                                float(duration_s), self.config.internal_step_s, self.time_s,
                                                self._kernel_work)
            self.state = state.tolist()
            return
        n_steps = max(1, round(duration_s / self.config.internal_step_s))
        h = duration_s / n_steps
        y = self.state
        t = self.time_s
        for _ in range(n_steps):
            k1 = self._rates(y, t)
            y2 = [a + 0.5 * h * b for a, b in zip(y, k1, strict=True)]
            k2 = self._rates(y2, t + 0.5 * h)
            y3 = [a + 0.5 * h * b for a, b in zip(y, k2, strict=True)]
            k3 = self._rates(y3, t + 0.5 * h)
            y4 = [a + h * b for a, b in zip(y, k3, strict=True)]
            k4 = self._rates(y4, t + h)
            y = [a + (h / 6.0) * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                 for a, b1, b2, b3, b4 in zip(y, k1, k2, k3, k4, strict=True)]
            t += h
        self.state = y
        self.time_s = t

    # -- outputs -----------------------------------------------------------------------------
    def vertical_acceleration(self) -> float:
        """True A_z (frozen-speed normal acceleration, vfa-model.md)."""
        if self._kernels is not None:
            return self._kernels.vertical_acceleration(self._kernel_parameters, np.array(self.state),
                                                       np.array(self.last_command), self.time_s)
        U = self.effective_input(self.state)
        wind = self.wind(self.time_s) if self.wind is not None else NO_WIND
        return vertical_acceleration(self.constants, self.state[:STATE_SIZE], U, self._trim_speed, self._trim_thrust,
                                     self._trim_normal_force, wind)

    def true_outputs(self) -> tuple[float, float, float]:
        """(q, eta, A_z) without sensor errors (computed once per state)."""
        if self._outputs_cache is None or self._outputs_cache[0] is not self.state:
            state = self.state
            self._outputs_cache = (state, (state[STATE_Q], state[STATE_ETA], self.vertical_acceleration()))
        return self._outputs_cache[1]

    @property
    def ideal_sensors(self) -> bool:
        """No bias, no noise, no latency: :meth:`sensors` returns the truth."""
        cfg = self.config.sensors
        return cfg.latency_samples == 0 and cfg.noise_std == (0.0, 0.0, 0.0) and cfg.bias == (0.0, 0.0, 0.0)

    def draw_sensor_noise(self, count: int) -> np.ndarray:
        """The noise :meth:`sensors` would add over its next ``count`` calls, drawn now from the same
        seeded RNG in the same order ((count, 3), [q, eta, A_z]; 0 where a channel has no noise). For a
        caller that samples the sensors itself (the compiled loop, ``sitl.run.compiled_loop``)."""
        noise = np.zeros((count, 3))
        stds = self.config.sensors.noise_std
        if any(s > 0.0 for s in stds):
            gauss = self._rng.gauss
            for row in noise:
                for i, s in enumerate(stds):
                    if s > 0.0:
                        row[i] = gauss(0.0, s)
        return noise

    def sensors(self) -> tuple[float, float, float]:
        """Measured (q, eta, A_z): truth + bias + seeded white noise, delayed by ``latency_samples``
        calls (call once per sample period; until the delay line fills, the first sample repeats)."""
        cfg = self.config.sensors
        truth = self.true_outputs()
        if cfg.latency_samples == 0 and cfg.noise_std == (0.0, 0.0, 0.0) and cfg.bias == (0.0, 0.0, 0.0):
            return truth                                  # ideal sensors
        sample = tuple(
            v + b + (self._rng.gauss(0.0, s) if s > 0.0 else 0.0)
            for v, b, s in zip(truth, cfg.bias, cfg.noise_std, strict=True)
        )
        if cfg.latency_samples == 0:
            return sample
        delay = self._sensor_delay
        if not delay:
            delay.extend([sample] * cfg.latency_samples)
        delay.append(sample)
        return delay.popleft()


class LinearPlant(Plant):
    """The same plant (actuators, matched uncertainty, sensors) about the same trim, with the aircraft
    replaced by its complex-step linearization (simulator.trim.linearize): X_dot = A (X - X0) +
    B (U_eff - U0), A_z = C_az (X - X0) + D_az (U_eff - U0). An analysis plant: it separates what
    the controller's discretization does from what the nonlinearity does (gusts are not modelled)."""

    def __init__(self, trim: TrimPoint, config: PlantConfig | None = None, wind: WindFunction | None = None,
                 engine: str = "python"):
        from simulator.trim import linearize

        if engine != "python":
            raise PlantConfigError("the linear plant has no compiled engine; use engine 'python'")
        if wind is not None:
            raise PlantConfigError("the linear plant does not model gusts; remove [gust] or use the nonlinear plant")
        lin = linearize(trim)
        self._lin_a = [list(map(float, row)) for row in lin.A]
        self._lin_b = [list(map(float, row)) for row in lin.B]
        self._lin_c = [float(v) for v in lin.C_az[0]]
        self._lin_d = [float(v) for v in lin.D_az[0]]
        super().__init__(trim, config, None, engine="python")

    def _aircraft_derivatives(self, state, U, t: float):
        dx = [state[i] - self._trim_state[i] for i in range(7)]
        du = [U[j] - self._trim_input[j] for j in range(5)]
        return tuple(sum(a * x for a, x in zip(row_a, dx, strict=True))
                     + sum(b * v for b, v in zip(row_b, du, strict=True))
                     for row_a, row_b in zip(self._lin_a, self._lin_b, strict=True))

    def vertical_acceleration(self) -> float:
        U = self.effective_input(self.state)
        return (sum(c * (self.state[i] - self._trim_state[i]) for i, c in enumerate(self._lin_c))
                + sum(d * (U[j] - self._trim_input[j]) for j, d in enumerate(self._lin_d)))
