"""The flight controller the flight-software process runs at a fixed step: a pure step function
(measurement + commands in, surface commands + telemetry out; no I/O, no clocks).

What it adds around the laws of :mod:`fsw.control.laws` (and what a flight-control engineer
expects of it, written down where the spec is silent):
- integral states w = [int(eta - eta_cmd), int(A_z - A_z_cmd)] from the *measured* z, trapezoidal
  rule, conditional integration (anti-windup): both integrators hold for a period when either
  surface command was at its position or rate limit in the period before, whatever the direction.
  Both channels are coupled through both surfaces in this design (B2 is full), so one saturated
  surface stops both; the hold is not direction-aware (tests/test_control_flight_controller.py
  checks this rule);
- measured y = diag(y_scale) [q - q_trim, w_eta, w_Az] exactly as the design (control-design.md:
  w_Az scaled by 1/V0);
- z_cmd of the design model = [eta_cmd - eta_trim(eta), A_z_cmd];
- modes: baseline (= rd2 with adaptation off and nominal estimates, control-design.md), rd1,
  rd2; switching keeps the CRM state (rd1 takes [x_p, w] of the rd2 CRM) and resets the estimates
  of the mode entered to nominal;
- adaptation freeze/resume (frozen: estimates held, the loop keeps running), and frozen
  automatically while a surface command saturates (the CRM would otherwise learn the limit);
- surface position limits (absolute, about zero) and rate limits on the command;
- failsafe: trim surfaces, adaptation frozen, integrators held (the flight software decides when).
- gain scheduling on measured eta (bumpless, :mod:`fsw.control.schedule`); the trim point (trim state
  and trim inputs, i.e. the operating point the deviations are taken from) is scheduled on the
  *commanded* eta, passed through a rate limiter so an eta command step moves it bumplessly.
  Scheduling the trim on the measured eta, the regulated variable itself, closes an extra
  eta -> surface loop (the slope d u_trim / d eta) that the design never saw; on this model it
  sustains an eta oscillation after every A_z step (docs/controllers.md, "Scheduling and command
  shaping", has the comparison).
- command shaping: the tracked eta reference (z_cmd and the w_eta integrator) is the same
  rate-limited eta command, so an eta step is flown as a ramp (0.2 deg/s by default, ground channel
  ``eta_rate``). A raw eta step with slow actuators excites the loop (docs/controllers.md); the
  ramp keeps the trim point, the reference and the integrator consistent.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from fsw.control.adaptive_period import propagate, rd1_period_update, rd2_period_update, trapezoid_weights
from fsw.control.discrete import zoh
from fsw.control.laws import (
    AdaptationConfig,
    Rd1Gains,
    Rd1State,
    Rd2Stacked,
    Rd2State,
    chi_selection,
    rd1_linear_part,
    rd1_rates,
    rd2_gamma_rows,
    rd2_linear_part,
    rd2_rates,
)
from fsw.control.schedule import GainSchedule
from fsw.run_config import DEFAULT_CONTROLLER, DEFAULT_RATE_HZ
from proto.aircraft_state import INPUT_D_AO, INPUT_D_EC, STATE_ETA, STATE_Q
from proto.channels import CONTROLLER_MODES
from proto.controller_modes import LAW_RD1, ControllerMode, controller_mode
from proto.engines import DEFAULT_ENGINE, ENGINES

if TYPE_CHECKING:
    from fsw.gain_table import GainPoint

MODES = CONTROLLER_MODES
# ENGINES (proto.engines, the one list and default): how the step is computed, "python" (the reference) or
# "compiled" (the numba kernels of fsw.control.kernels: rd2_step for the rd2 and baseline modes, rd1_step for
# rd1; the failsafe step stays Python); the numbers are the same.

# Indices into the design state x = [x_p, u_p, w] (control-design.md "Design model": x_p = [V, alpha,
# theta, q, eta, eta_dot], u_p the two actuator states, w = [w_eta, w_Az]) and the relative-degree-one
# state [x_p, w]: a mode switch carries x_p and w across.
DESIGN_AIRFRAME_STATES = slice(0, 6)
DESIGN_INTEGRATOR_STATES = slice(8, 10)
RD1_AIRFRAME_STATES = slice(0, 6)
RD1_INTEGRATOR_STATES = slice(6, 8)


@dataclass(frozen=True)
class ControllerConfig:
    rate_hz: float = DEFAULT_RATE_HZ
    mode: str = DEFAULT_CONTROLLER
    # None: the gain table's designed adaptation parameters (GainPoint.adaptation, project issue 23);
    # FlightController resolves it, so its config always holds the values it flies.
    adaptation: AdaptationConfig | None = None
    surface_limit_rad: float | None = math.radians(30.0)    # |d_ao|, |d_ec| absolute
    surface_rate_limit_rad_s: float | None = None            # on the command
    trim_reference_rate_rad_s: float = math.radians(0.2)     # rate limit of the trim-schedule reference
    shape_eta_command: bool = True                           # track the rate-limited eta command too
    freeze_adaptation_when_saturated: bool = True
    # The adaptive laws' sub-steps per control period (control-design.md, "Discretizing the adaptive
    # law"): None = the smallest count with h_sub |lambda_max| <= substep_h_lambda over every table
    # point, lambda_max the fastest eigenvalue of the law's linear part (CRM, filters).
    law_substeps: int | None = None
    substep_h_lambda: float = 1.0
    engine: str = DEFAULT_ENGINE                             # ENGINES (proto.engines)

    def validate(self) -> ControllerConfig:
        if self.engine not in ENGINES:
            raise ValueError(f"controller.engine must be one of {ENGINES}, got {self.engine!r}")
        if not (math.isfinite(self.rate_hz) and 10.0 <= self.rate_hz <= 2000.0):
            raise ValueError(f"controller.rate_hz must be in [10, 2000], got {self.rate_hz!r}")
        if self.mode not in MODES:
            raise ValueError(f"controller.mode must be one of {MODES}, got {self.mode!r}")
        if not (math.isfinite(self.trim_reference_rate_rad_s) and self.trim_reference_rate_rad_s > 0.0):
            raise ValueError("controller.trim_reference_rate_rad_s must be > 0, "
                             f"got {self.trim_reference_rate_rad_s!r}")
        if self.law_substeps is not None and (isinstance(self.law_substeps, bool) or not isinstance(
                self.law_substeps, int) or not 1 <= self.law_substeps <= 1000):
            raise ValueError(f"controller.law_substeps must be an integer in [1, 1000] or absent, "
                             f"got {self.law_substeps!r}")
        if not (math.isfinite(self.substep_h_lambda) and 0.0 < self.substep_h_lambda <= 10.0):
            raise ValueError(f"controller.substep_h_lambda must be in (0, 10], got {self.substep_h_lambda!r}")
        for name in ("surface_limit_rad", "surface_rate_limit_rad_s"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"controller.{name} must be > 0 or absent, got {v!r}")
        if self.adaptation is not None:
            self.adaptation.validate()
        return self

    @property
    def step_s(self) -> float:
        return 1.0 / self.rate_hz


def resolve_adaptation(points: Sequence[GainPoint], configured: AdaptationConfig | None = None,
                       override: tuple = (), where: str = "adaptation") -> AdaptationConfig:
    """The adaptation parameters a run flies (project issue 23): ``configured`` if given, else the gain
    table's designed values (GainPoint.adaptation, params.adaptation), with a validated override
    (proto.adaptation.parse_overrides: a scenario's [adaptation] table, ``--adaptation``) applied. Never a
    code default: points without adaptation parameters and no ``configured`` raise."""
    base = configured
    if base is None:
        if not points or points[0].adaptation is None:
            raise ValueError("no adaptation parameters: the gain-table points carry none (params.adaptation) "
                             "and ControllerConfig.adaptation is not given")
        base = points[0].adaptation
    return base.with_overrides(override, where) if override else base


@dataclass(frozen=True)
class Measurement:
    q: float          # rad/s
    eta: float        # rad
    az: float         # ft/s^2, frozen-speed normal acceleration, positive down


@dataclass(frozen=True)
class Commands:
    az_cmd: float = 0.0        # ft/s^2
    eta_cmd: float = math.radians(10.0)
    adaptation_enabled: bool = True


@dataclass(frozen=True)
class AdaptationNorms:
    """Frobenius norms of the active law's estimates (rd1: Lambda and Psi; rd2 adds Psi_2, Psi_m)."""

    lambda_norm: float
    psi1_norm: float                 # rd2: Psi_1; rd1: Psi
    psi2_norm: float | None = None   # rd2 only
    psi_m_norm: float | None = None  # rd2 only


@dataclass(frozen=True)
class ControllerInternals:
    """What the flight software publishes at its telemetry rate (``with_internals``)."""

    e_y: np.ndarray
    u_bl: np.ndarray
    y: np.ndarray
    x_crm: np.ndarray
    norms: AdaptationNorms


@dataclass(frozen=True)
class ControllerTelemetry:
    """Every step's controller telemetry."""

    failsafe: bool
    mode: str
    eta_sched: float                 # eta the gains were interpolated at (rad)
    in_envelope: bool                # eta inside the table
    w_eta: float
    w_az: float
    adapting: bool
    saturated: bool
    internals: ControllerInternals | None = None


@dataclass(frozen=True)
class ControlOutput:
    surfaces: np.ndarray       # (5,) absolute [d_ac, d_ao, d_ec, d_eo, T]
    u: np.ndarray              # (2,) command deviation [d_ao, d_ec] from trim
    telemetry: ControllerTelemetry


@dataclass(frozen=True)
class LawStep:
    """One period of the active adaptive law: the input it holds and its internals."""

    u: np.ndarray
    adapting: bool
    internals: ControllerInternals | None


def _fro(matrix: np.ndarray) -> float:
    """Frobenius norm (cheaper than np.linalg.norm on small arrays)."""
    return math.sqrt(float(np.vdot(matrix, matrix)))


@dataclass(frozen=True)
class ScheduledTrim:
    """The operating point the deviations are taken from, scheduled on the shaped eta command."""

    trim_state: np.ndarray     # (7,) plant state
    trim_input: np.ndarray     # (5,) plant input


@dataclass(frozen=True)
class ScheduledGains:
    """What the laws use at one table point, scheduled on measured eta: the rd2 law's stacked maps
    (laws.Rd2Stacked), the rd1 gains, and both laws' exact discretizations at the full step (``phi``,
    ``gamma``: used while nothing adapts) and at the law's sub-step (``*_sub``)."""

    y_scale: np.ndarray
    rd2_out_map: np.ndarray
    rd2_error_map: np.ndarray
    rd2_xi_matrix: np.ndarray
    rd2_xi_input: np.ndarray
    rd2_phi: np.ndarray
    rd2_gamma: np.ndarray
    rd2_phi_sub: np.ndarray
    rd2_gamma_sub: np.ndarray
    rd1_A: np.ndarray
    rd1_B: np.ndarray
    rd1_Bz: np.ndarray
    rd1_C: np.ndarray
    rd1_K: np.ndarray
    rd1_L: np.ndarray
    rd1_S_m: np.ndarray
    rd1_phi: np.ndarray
    rd1_gamma: np.ndarray
    rd1_phi_sub: np.ndarray
    rd1_gamma_sub: np.ndarray


def _build_trim_schedule(points: Sequence[GainPoint]) -> GainSchedule[ScheduledTrim]:
    trims = [ScheduledTrim(p.trim_state, p.trim_input) for p in points]
    return GainSchedule(np.array([p.eta_rad for p in points]), trims)


def fastest_law_eigenvalues(points: Sequence[GainPoint]) -> tuple[float, float]:
    """max |eig| of the linear parts of the rd2 and rd1 laws over the table (rad/s)."""
    rd2 = max(float(np.max(np.abs(np.linalg.eigvals(rd2_linear_part(p.rd2)[0])))) for p in points)
    rd1 = max(float(np.max(np.abs(np.linalg.eigvals(rd1_linear_part(p.rd1)[0])))) for p in points)
    return rd2, rd1


def law_substep_counts(points: Sequence[GainPoint], config: ControllerConfig) -> tuple[int, int]:
    """Sub-steps per period of the rd2 and rd1 laws: config.law_substeps, or the smallest count with
    h_sub |lambda_max| <= config.substep_h_lambda (control-design.md, "Discretizing the adaptive law")."""
    if config.law_substeps is not None:
        return config.law_substeps, config.law_substeps
    lam2, lam1 = fastest_law_eigenvalues(points)
    h = config.step_s
    return (max(1, math.ceil(h * lam2 / config.substep_h_lambda - 1e-9)),
            max(1, math.ceil(h * lam1 / config.substep_h_lambda - 1e-9)))


def _build_schedule(points: Sequence[GainPoint], step_s: float,
                    substeps: tuple[int, int]) -> GainSchedule[ScheduledGains]:
    """Per point: the full-step ZOH (exact while nothing adapts) and the sub-step ZOH of the adaptive
    laws, whose parameters are integrated together with the CRM and filters."""
    entries = []
    for pt in points:
        g2, g1 = pt.rd2, pt.rd1
        f2, gi2 = rd2_linear_part(g2)
        phi2, gam2 = zoh(f2, gi2, step_s)
        phi2_sub, gam2_sub = zoh(f2, gi2, step_s / substeps[0])
        st2 = Rd2Stacked.from_gains(g2)
        f1, gi1 = rd1_linear_part(g1)
        phi1, gam1 = zoh(f1, gi1, step_s)
        phi1_sub, gam1_sub = zoh(f1, gi1, step_s / substeps[1])
        entries.append(ScheduledGains(
            y_scale=pt.y_scale, rd2_out_map=st2.out_map, rd2_error_map=st2.error_map, rd2_xi_matrix=st2.xi_matrix,
            rd2_xi_input=st2.xi_input, rd2_phi=phi2, rd2_gamma=gam2, rd2_phi_sub=phi2_sub, rd2_gamma_sub=gam2_sub,
            rd1_A=g1.A, rd1_B=g1.B, rd1_Bz=g1.Bz, rd1_C=g1.C, rd1_K=g1.K, rd1_L=g1.L, rd1_S_m=g1.S_m,
            rd1_phi=phi1, rd1_gamma=gam1, rd1_phi_sub=phi1_sub, rd1_gamma_sub=gam1_sub))
    return GainSchedule(np.array([p.eta_rad for p in points]), entries)


class FlightController:
    """Fixed-step controller; call :meth:`step` once per control period."""

    def __init__(self, points: Sequence[GainPoint], config: ControllerConfig | None = None):
        config = (config or ControllerConfig()).validate()
        if not points:
            raise ValueError("the gain table has no points")
        self.config = replace(config, adaptation=resolve_adaptation(points, config.adaptation))
        a11 = {p.rd2.a1_1 for p in points}
        a10 = {p.rd2.a1_0 for p in points}
        if len(a11) != 1 or len(a10) != 1:
            raise ValueError(f"filter coefficients must be the same at every point, got a1_1 {a11}, a1_0 {a10}")
        self.a1_1, self.a1_0 = a11.pop(), a10.pop()
        self.substeps = law_substep_counts(points, self.config)   # (rd2, rd1)
        self.schedule = _build_schedule(points, self.config.step_s, self.substeps)
        self.trim_schedule = _build_trim_schedule(points)
        first = points[0]
        self.n, self.m = first.rd2.B2.shape
        self.p = first.rd2.C.shape[0]
        self.n1 = first.rd1.A.shape[0]
        self._gamma_rows = rd2_gamma_rows(self.config.adaptation, self.n, self.m)
        acfg = self.config.adaptation
        self._rd1_gamma = np.full(self.m + self.n1, acfg.rd1_gamma_psi)
        self._rd1_gamma[:self.m] = acfg.rd1_gamma_lambda
        # Sub-step buffers and trapezoidal weights of the adaptive laws over one period.
        self._rd2_points = np.empty((self.substeps[0] + 1, 2 * self.n + self.m + self.p))
        self._rd1_points = np.empty((self.substeps[1] + 1, self.n1))
        self._rd2_weights = trapezoid_weights(self.substeps[0], self.config.step_s)
        self._rd1_weights = trapezoid_weights(self.substeps[1], self.config.step_s)
        # Gains objects over the schedule's in-place views: built once, current after every at().
        v = self.schedule.views
        self._rd2_gains = Rd2Stacked(v.rd2_out_map, v.rd2_error_map, v.rd2_xi_matrix, v.rd2_xi_input,
                                     chi_selection(self.n, self.m, self.p), self.a1_1, self.a1_0)
        self._rd1_gains = Rd1Gains(v.rd1_A, v.rd1_B, v.rd1_Bz, v.rd1_C, v.rd1_K, v.rd1_L, v.rd1_S_m)
        self._kernel: _KernelArrays | None = None
        if self.config.engine == "compiled":
            self._kernel = _KernelArrays(self)
        self.reset()

    # -- state ---------------------------------------------------------------------------------
    def reset(self) -> None:
        self.mode = self.config.mode
        self.rd2_state = Rd2State.nominal(self.n, self.m, self.p)
        self.rd1_state = Rd1State.nominal(self.n1, self.m)
        self.w_eta = 0.0                         # int(eta - eta_cmd) dt, rad s
        self.w_az = 0.0                          # int(A_z - A_z_cmd) dt, ft/s
        self._last_tracking_error: tuple[float, float] | None = None
        self._saturated = False
        self.trim_reference_eta: float | None = None   # set from the first eta command
        self._last_u = np.zeros(self.m)
        self.steps = 0

    @property
    def mode_entry(self) -> ControllerMode:
        """The registry's entry of the mode flown (proto.controller_modes): its law, adapts, compiled."""
        return controller_mode(self.mode)

    @property
    def law(self) -> str:
        """The law that flies the mode (proto.controller_modes.LAWS)."""
        return controller_mode(self.mode).law

    def adaptation_norms(self) -> AdaptationNorms:
        """Frobenius norms of the current adaptive estimates of the active law (telemetry)."""
        m, n = self.m, self.n
        if self.law == LAW_RD1:
            lp = self.rd1_state.lambda_psi
            return AdaptationNorms(_fro(lp[:m]), _fro(lp[m:]))
        pl = self.rd2_state.psi_lambda
        return AdaptationNorms(_fro(pl[:m]), _fro(pl[m:m + n]), _fro(pl[m + n:]), _fro(self.rd2_state.psi_m))

    def set_estimates(self, psi_lambda: np.ndarray, psi_m: np.ndarray) -> None:
        """Load adaptive-parameter estimates into the rd2 law (analysis: frozen-parameter runs)."""
        psi_lambda = np.asarray(psi_lambda, dtype=float)
        psi_m = np.asarray(psi_m, dtype=float)
        if psi_lambda.shape != self.rd2_state.psi_lambda.shape or psi_m.shape != self.rd2_state.psi_m.shape:
            raise ValueError(f"estimates must have shapes {self.rd2_state.psi_lambda.shape} and "
                             f"{self.rd2_state.psi_m.shape}, got {psi_lambda.shape} and {psi_m.shape}")
        if not (np.all(np.isfinite(psi_lambda)) and np.all(np.isfinite(psi_m))):
            raise ValueError("estimates must be finite")
        self.rd2_state.psi_lambda = psi_lambda.copy()
        self.rd2_state.psi_m = psi_m.copy()
        self.rd2_state.block_norms2 = None   # unknown until the next update

    def set_mode(self, mode: str) -> None:
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if mode == self.mode:
            return
        if controller_mode(mode).law == LAW_RD1:
            x_m = self.rd2_state.crm_state
            self.rd1_state = Rd1State.nominal(self.n1, self.m)
            self.rd1_state.crm_state[RD1_AIRFRAME_STATES] = x_m[DESIGN_AIRFRAME_STATES]
            self.rd1_state.crm_state[RD1_INTEGRATOR_STATES] = x_m[DESIGN_INTEGRATOR_STATES]
        else:
            crm = self.rd2_state.crm_state.copy()
            if self.law == LAW_RD1:
                crm[DESIGN_AIRFRAME_STATES] = self.rd1_state.crm_state[RD1_AIRFRAME_STATES]
                crm[DESIGN_INTEGRATOR_STATES] = self.rd1_state.crm_state[RD1_INTEGRATOR_STATES]
            self.rd2_state = Rd2State.nominal(self.n, self.m, self.p)
            self.rd2_state.xi[:self.n] = crm
        self.mode = mode

    # -- step ----------------------------------------------------------------------------------
    def step(self, meas: Measurement, cmd: Commands, failsafe: bool = False,
             with_internals: bool = True) -> ControlOutput:
        """One control period. ``with_internals`` adds the adaptive-parameter norms and e_y to the
        telemetry (the flight software asks for them at its telemetry rate only)."""
        if self._kernel is not None and not failsafe and self.mode_entry.compiled:
            return self._kernel.step(self, meas, cmd, with_internals)
        sched = self.schedule.at(meas.eta)              # gains on the measured eta
        trim_state, trim_input = self._trim_point(cmd.eta_cmd)
        if failsafe:
            # Failsafe: trim surfaces, adaptation frozen, integrators held (module docstring).
            self._last_u = np.zeros(self.m)
            self._last_tracking_error = None
            self._saturated = False
            self.steps += 1
            return ControlOutput(trim_input.copy(), np.zeros(self.m), ControllerTelemetry(
                failsafe=True, mode=self.mode, eta_sched=sched.eta_rad, in_envelope=sched.in_envelope,
                w_eta=self.w_eta, w_az=self.w_az, adapting=False, saturated=False))
        eta_ref = self.trim_reference_eta if self.config.shape_eta_command else cmd.eta_cmd
        self._integrate(meas, eta_ref, cmd.az_cmd)
        v = sched.values
        y = v.y_scale * np.array((meas.q - trim_state[STATE_Q], self.w_eta, self.w_az))
        z_cmd = np.array((eta_ref - trim_state[STATE_ETA], cmd.az_cmd))
        adapt = cmd.adaptation_enabled and self.mode_entry.adapts
        if self.config.freeze_adaptation_when_saturated and self._saturated:
            adapt = False
        law = self._rd1_period(v, y, z_cmd, adapt, with_internals) if self.law == LAW_RD1 else \
            self._rd2_period(v, y, z_cmd, adapt, with_internals)
        u_cmd, saturated = self._limit(law.u, trim_input)
        self._saturated = saturated
        self._last_u = u_cmd
        surfaces = trim_input.copy()
        surfaces[INPUT_D_AO] += u_cmd[0]
        surfaces[INPUT_D_EC] += u_cmd[1]
        self.steps += 1
        return ControlOutput(surfaces, u_cmd, ControllerTelemetry(
            failsafe=False, mode=self.mode, eta_sched=sched.eta_rad, in_envelope=sched.in_envelope,
            w_eta=self.w_eta, w_az=self.w_az, adapting=law.adapting, saturated=saturated,
            internals=law.internals))

    def _trim_point(self, eta_cmd: float) -> tuple[np.ndarray, np.ndarray]:
        """Trim state and input on the rate-limited eta command (module docstring: the trim is
        scheduled on the command, not the measurement)."""
        if self.trim_reference_eta is None:
            self.trim_reference_eta = eta_cmd
        else:
            max_move = self.config.trim_reference_rate_rad_s * self.config.step_s
            delta = min(max(eta_cmd - self.trim_reference_eta, -max_move), max_move)
            self.trim_reference_eta += delta
        trim = self.trim_schedule.at(self.trim_reference_eta).values
        return trim.trim_state, trim.trim_input

    def _integrate(self, meas: Measurement, eta_ref: float, az_cmd: float) -> None:
        """Integral states from measured z (trapezoidal), seed eqs. (9)-(10): w_dot = z - z_cmd. The
        tracked eta reference is the shaped command (module docstring); A_z is tracked as given.
        Conditional integration: held while the last period saturated (module docstring)."""
        h = self.config.step_s
        err_eta, err_az = meas.eta - eta_ref, meas.az - az_cmd
        last = self._last_tracking_error or (err_eta, err_az)
        self._last_tracking_error = (err_eta, err_az)
        if not self._saturated:
            self.w_eta += 0.5 * h * (err_eta + last[0])
            self.w_az += 0.5 * h * (err_az + last[1])

    def _rd1_period(self, v: ScheduledGains, y: np.ndarray, z_cmd: np.ndarray, adapt: bool,
                    with_internals: bool) -> LawStep:
        """The relative-degree-one law over one period (seed ref. [14]; fsw.control.adaptive_period)."""
        st1 = self.rd1_state
        yz = np.concatenate((y, z_cmd))
        r1 = rd1_rates(self._rd1_gains, st1, y, z_cmd, False, self.config.adaptation)   # u does not use the rate
        if adapt:   # the law over the period (fsw.control.adaptive_period)
            points = self._rd1_points
            propagate(v.rd1_phi_sub, v.rd1_gamma_sub @ yz, st1.crm_state, points)
            st1.lambda_psi = rd1_period_update(points, y, v.rd1_C, v.rd1_K, v.rd1_S_m, self._rd1_weights,
                                               self._rd1_gamma, self.m, st1.lambda_psi, self.config.adaptation)
            st1.crm_state = points[-1].copy()
        else:       # nothing adapts: one exact ZOH step over the period
            st1.crm_state = v.rd1_phi @ st1.crm_state + v.rd1_gamma @ yz
        internals = None
        if with_internals:
            internals = ControllerInternals(r1.e_y, r1.u_bl, y, st1.crm_state.copy(), self.adaptation_norms())
        return LawStep(r1.u, adapt, internals)

    def _rd2_period(self, v: ScheduledGains, y: np.ndarray, z_cmd: np.ndarray, adapt: bool,
                    with_internals: bool) -> LawStep:
        """The relative-degree-two law over one period: u from seed eq. (19) held, then xi and the
        estimates of (35) over the period (fsw.control.adaptive_period)."""
        st = self.rd2_state
        cfg = self.config.adaptation
        r2 = rd2_rates(self._rd2_gains, st, y, z_cmd, adapt, cfg, self._gamma_rows)
        inputs = np.concatenate((y, z_cmd, r2.psi_term))
        if adapt:
            # xi at the sub-steps with [y, z_cmd, psi_term] held, (35) integrated over them, then
            # kept on the projection set.
            points = self._rd2_points
            propagate(v.rd2_phi_sub, v.rd2_gamma_sub @ inputs, st.xi, points)
            out_map, error_map = v.rd2_out_map, v.rd2_error_map
            st.psi_lambda, st.psi_m, st.block_norms2 = rd2_period_update(
                points, y, out_map[:self.p], error_map[self.p:], self._rd2_weights, self._gamma_rows,
                self.n, self.m, st.psi_lambda, st.psi_m, cfg)
            st.xi = points[-1].copy()
        else:
            # Nothing adapts (baseline, frozen, saturated): with the inputs held, one exact ZOH
            # step over the period is what the sub-steps compose to.
            st.xi = v.rd2_phi @ st.xi + v.rd2_gamma @ inputs
        internals = None
        if with_internals:
            internals = ControllerInternals(r2.e_y, r2.u_bl, y, st.crm_state.copy(), self.adaptation_norms())
        return LawStep(r2.u, adapt, internals)

    def _limit(self, u: np.ndarray, trim_input: np.ndarray) -> tuple[np.ndarray, bool]:
        """Surface limits on the absolute command [d_ao, d_ec]: position, then rate; whether either
        limit was active."""
        u0, u1 = float(u[0]), float(u[1])
        saturated = False
        lim = self.config.surface_limit_rad
        if lim is not None:
            t1, t2 = trim_input[INPUT_D_AO], trim_input[INPUT_D_EC]
            c0, c1 = min(max(u0, -lim - t1), lim - t1), min(max(u1, -lim - t2), lim - t2)
            saturated = c0 != u0 or c1 != u1
            u0, u1 = c0, c1
        rate_lim = self.config.surface_rate_limit_rad_s
        if rate_lim is not None and self.steps > 0:
            step_lim = rate_lim * self.config.step_s
            p0, p1 = self._last_u
            c0 = min(max(u0, p0 - step_lim), p0 + step_lim)
            c1 = min(max(u1, p1 - step_lim), p1 + step_lim)
            saturated = saturated or c0 != u0 or c1 != u1
            u0, u1 = c0, c1
        return np.array((u0, u1)), saturated


class _KernelArrays:
    """The arrays of the compiled steps (``fsw.control.kernels.rd2_step``, ``rd1_step``) for one
    controller: the stacked gain and trim tables, the configuration vector and scratch. The
    controller's state stays in the controller (its arrays, rd2_state's or rd1_state's, are passed in
    place; its scalars are packed per call, or once per stretch by ``sitl.compiled_loop``), so a mode
    switch (:meth:`FlightController.set_mode`) carries the states as in the Python engine."""

    def __init__(self, fc: FlightController) -> None:
        from fsw.control import kernels

        self.kernels = kernels
        sched, trim = fc.schedule, fc.trim_schedule
        # The rd2 fields, then the rd1 fields, of the schedule's stacked table, in kernels.O_* order, each
        # matrix transposed (the kernel's column loops); interpolation is per element, so the values are
        # the schedule's.
        order = ("y_scale", "rd2_out_map", "rd2_error_map", "rd2_xi_matrix", "rd2_xi_input", "rd2_phi", "rd2_gamma",
                 "rd2_phi_sub", "rd2_gamma_sub", "rd1_C", "rd1_K", "rd1_S_m", "rd1_phi", "rd1_gamma", "rd1_phi_sub",
                 "rd1_gamma_sub")
        blocks, starts, offset = [], [], 0
        for name in order:
            values = sched._table[:, sched._slices[name]].reshape((-1, *sched._shapes[name]))
            if values.ndim == 3:
                values = values.transpose(0, 2, 1)
            blocks.append(values.reshape(values.shape[0], -1))
            starts.append(offset)
            offset += blocks[-1].shape[1]
        self.gain_table = np.ascontiguousarray(np.hstack(blocks))
        self.gain_slopes = np.diff(self.gain_table, axis=0) if self.gain_table.shape[0] > 1 else \
            np.zeros((0, offset))
        self.gain_etas = sched.etas_rad
        self.gain_buffer = np.empty(offset)
        self.offsets = np.array([*starts, offset], dtype=np.int64)
        self.trim_table, self.trim_slopes, self.trim_etas = trim._table, trim._slopes, trim.etas_rad
        self.trim_buffer = np.empty(trim._table.shape[1])
        self.gamma_rows = fc._gamma_rows
        self.weights = fc._rd2_weights
        self.rd1_gamma = fc._rd1_gamma
        self.rd1_weights = fc._rd1_weights
        self.norms2 = np.zeros(4)
        self.scalars = np.zeros(kernels.S_SIZE)
        self.surfaces = np.empty(5)
        self.u = np.empty(2)
        self.telemetry = np.zeros(kernels.T_SIZE)
        self._config_of: ControllerConfig | None = None
        self.config = np.empty(kernels.C_SIZE)
        self.leak_gains = np.empty(0)
        self.rd1_leak_gains = np.empty(0)
        self._warm_up(fc)

    def _warm_up(self, fc: FlightController) -> None:
        """Load (or compile) the kernels now, on copies of the controller's state, not at the first period."""
        self.configure(fc)
        eta = float(self.gain_etas[0])
        self.scalars[:] = 0.0
        self.scalars[self.kernels.S_TRIM_REF_ETA] = math.nan
        arguments = list(self.arguments(fc, Rd2State.nominal(fc.n, fc.m, fc.p)))
        arguments[-1] = fc._rd2_points.copy()
        self.kernels.rd2_step(*arguments, 0.0, eta, 0.0, 0.0, eta, True, True, True, self.surfaces, self.u,
                              self.telemetry)
        self.scalars[:] = 0.0
        self.scalars[self.kernels.S_TRIM_REF_ETA] = math.nan
        arguments = list(self.rd1_arguments(fc, Rd1State.nominal(fc.n1, fc.m)))
        arguments[-1] = fc._rd1_points.copy()
        self.kernels.rd1_step(*arguments, 0.0, eta, 0.0, 0.0, eta, True, True, self.surfaces, self.u, self.telemetry)

    def configure(self, fc: FlightController) -> None:
        """The configuration vector of ``fc.config`` (rebuilt when the config object changes)."""
        cfg = fc.config
        if cfg is self._config_of:
            return
        k, a = self.kernels, cfg.adaptation
        c = self.config
        c[k.C_STEP_S] = cfg.step_s
        c[k.C_TRIM_RATE] = cfg.trim_reference_rate_rad_s
        c[k.C_SHAPE_ETA] = 1.0 if cfg.shape_eta_command else 0.0
        c[k.C_FREEZE_SATURATED] = 1.0 if cfg.freeze_adaptation_when_saturated else 0.0
        c[k.C_SURFACE_LIMIT] = math.nan if cfg.surface_limit_rad is None else cfg.surface_limit_rad
        c[k.C_SURFACE_RATE_LIMIT] = math.nan if cfg.surface_rate_limit_rad_s is None else cfg.surface_rate_limit_rad_s
        c[k.C_GAMMA_M] = a.gamma_m
        c[k.C_LAMBDA_MAX] = a.lambda_max
        c[k.C_PSI_MAX] = a.psi_max
        c[k.C_MODIFICATION] = k.MODIFICATION_CODES[a.modification]
        c[k.C_SIGMA] = a.sigma
        c[k.C_DEAD_ZONE] = a.dead_zone
        c[k.C_A11], c[k.C_A10] = fc.a1_1, fc.a1_0
        # The projection edges of rd2_rates, evaluated as there.
        c[k.C_LAMBDA_EDGE2] = (a.lambda_max * (1 - 1e-6)) ** 2
        c[k.C_PSI_EDGE2] = (a.psi_max * (1 - 1e-6)) ** 2
        c[k.C_WEIGHT_SUM] = float(self.weights.sum())
        c[k.C_RD1_WEIGHT_SUM] = float(self.rd1_weights.sum())
        self.leak_gains = a.leakage_gains(self.gamma_rows, fc.m)
        self.rd1_leak_gains = a.leakage_gains(self.rd1_gamma, fc.m)
        self._config_of = cfg

    def pack(self, fc: FlightController) -> None:
        """The controller's scalars (and the rd2 block norms) into the kernel's vectors."""
        k, s = self.kernels, self.scalars
        s[k.S_W_ETA], s[k.S_W_AZ] = fc.w_eta, fc.w_az
        last = fc._last_tracking_error
        s[k.S_HAS_LAST_ERR] = 0.0 if last is None else 1.0
        s[k.S_LAST_ERR_ETA], s[k.S_LAST_ERR_AZ] = last if last is not None else (0.0, 0.0)
        s[k.S_SATURATED] = 1.0 if fc._saturated else 0.0
        s[k.S_TRIM_REF_ETA] = math.nan if fc.trim_reference_eta is None else fc.trim_reference_eta
        s[k.S_LAST_U0], s[k.S_LAST_U1] = fc._last_u[0], fc._last_u[1]
        s[k.S_STEPS] = fc.steps
        norms2 = fc.rd2_state.block_norms2
        s[k.S_HAS_NORMS2] = 0.0 if norms2 is None else 1.0
        if norms2 is not None:
            self.norms2[:] = norms2

    def unpack(self, fc: FlightController) -> None:
        """The kernel's vectors back into the controller's attributes."""
        k, s = self.kernels, self.scalars
        fc.w_eta, fc.w_az = float(s[k.S_W_ETA]), float(s[k.S_W_AZ])
        fc._last_tracking_error = ((float(s[k.S_LAST_ERR_ETA]), float(s[k.S_LAST_ERR_AZ]))
                                   if s[k.S_HAS_LAST_ERR] else None)
        fc._saturated = bool(s[k.S_SATURATED])
        fc.trim_reference_eta = None if math.isnan(s[k.S_TRIM_REF_ETA]) else float(s[k.S_TRIM_REF_ETA])
        fc._last_u = np.array((s[k.S_LAST_U0], s[k.S_LAST_U1]))
        fc.steps = int(s[k.S_STEPS])
        fc.rd2_state.block_norms2 = [float(v) for v in self.norms2] if s[k.S_HAS_NORMS2] else None
        fc.schedule._last_eta = None           # the Python schedule's buffer was not refreshed
        fc.trim_schedule._last_eta = None

    def arguments(self, fc: FlightController, state: Rd2State | None = None) -> tuple:
        """The kernel's leading arguments (tables, configuration, state, scratch) for ``fc`` (its rd2
        state, or ``state``)."""
        st = state or fc.rd2_state
        return (self.gain_table, self.gain_slopes, self.gain_etas, self.gain_buffer, self.offsets, self.trim_table,
                self.trim_slopes, self.trim_etas, self.trim_buffer, self.config, self.gamma_rows, self.leak_gains,
                self.weights, st.xi, st.psi_lambda, st.psi_m, self.norms2, self.scalars, fc._rd2_points)

    def rd1_arguments(self, fc: FlightController, state: Rd1State | None = None) -> tuple:
        """The rd1 kernel's leading arguments (``kernels.rd1_step``) for ``fc`` (its rd1 state, or ``state``)."""
        st = state or fc.rd1_state
        return (self.gain_table, self.gain_slopes, self.gain_etas, self.gain_buffer, self.offsets, self.trim_table,
                self.trim_slopes, self.trim_etas, self.trim_buffer, self.config, self.rd1_gamma, self.rd1_leak_gains,
                self.rd1_weights, st.crm_state, st.lambda_psi, self.scalars, fc._rd1_points)

    def step(self, fc: FlightController, meas: Measurement, cmd: Commands, with_internals: bool) -> ControlOutput:
        """FlightController.step through the kernel of the mode (rd2 / baseline, or rd1; not failsafe)."""
        k = self.kernels
        self.configure(fc)
        self.pack(fc)
        sample = (float(meas.q), float(meas.eta), float(meas.az), float(cmd.az_cmd), float(cmd.eta_cmd),
                  bool(cmd.adaptation_enabled))
        if fc.law == LAW_RD1:
            k.rd1_step(*self.rd1_arguments(fc), *sample, with_internals, self.surfaces, self.u, self.telemetry)
        else:
            k.rd2_step(*self.arguments(fc), *sample, fc.mode_entry.adapts, with_internals, self.surfaces, self.u,
                       self.telemetry)
        self.unpack(fc)
        return ControlOutput(self.surfaces.copy(), self.u.copy(), self.telemetry_of(fc, with_internals))

    def telemetry_of(self, fc: FlightController, with_internals: bool) -> ControllerTelemetry:
        k, t = self.kernels, self.telemetry
        internals = None
        if with_internals:
            p, m = fc.p, fc.m
            norms = t[k.T_NORMS:k.T_NORMS + 4]
            if fc.law == LAW_RD1:   # Lambda and Psi only (FlightController.adaptation_norms)
                crm_size = fc.n1
                adaptation = AdaptationNorms(float(norms[0]), float(norms[1]))
            else:
                crm_size = fc.n
                adaptation = AdaptationNorms(float(norms[0]), float(norms[1]), float(norms[2]), float(norms[3]))
            internals = ControllerInternals(
                t[k.T_E_Y:k.T_E_Y + p].copy(), t[k.T_U_BL:k.T_U_BL + m].copy(), t[k.T_Y:k.T_Y + p].copy(),
                t[k.T_X_CRM:k.T_X_CRM + crm_size].copy(), adaptation)
        return ControllerTelemetry(
            failsafe=False, mode=fc.mode, eta_sched=float(t[k.T_ETA_SCHED]), in_envelope=bool(t[k.T_IN_ENVELOPE]),
            w_eta=fc.w_eta, w_az=fc.w_az, adapting=bool(t[k.T_ADAPTING]), saturated=bool(t[k.T_SATURATED]),
            internals=internals)
