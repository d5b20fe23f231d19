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

import dataclasses
import hashlib
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from fsw.control.adaptive_period import propagate, rd1_period_update, rd2_period_update, trapezoid_weights
from fsw.control.controller_state import (
    S_HAS_LAST_ERR,
    S_HAS_NORMS2,
    S_LAST_ERR_AZ,
    S_LAST_ERR_ETA,
    S_LAST_U,
    S_SATURATED,
    S_STEPS,
    S_TRIM_REF_ETA,
    S_W_AZ,
    S_W_ETA,
    ControllerTables,
    KernelOutputs,
    Rd1Arrays,
    Rd2Arrays,
    nominal_scalars,
)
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


class AdaptationNorms(NamedTuple):
    """Frobenius norms of the active law's estimates (rd1: Lambda and Psi; rd2 adds Psi_2, Psi_m).
    The outputs of a step are NamedTuples (issue 26, item 3): built every period, cheaply."""

    lambda_norm: float
    psi1_norm: float                 # rd2: Psi_1; rd1: Psi
    psi2_norm: float | None = None   # rd2 only
    psi_m_norm: float | None = None  # rd2 only


class ControllerInternals(NamedTuple):
    """What the flight software publishes at its telemetry rate (``with_internals``)."""

    e_y: np.ndarray
    u_bl: np.ndarray
    y: np.ndarray
    x_crm: np.ndarray
    norms: AdaptationNorms


class ControllerTelemetry(NamedTuple):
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


class ControlOutput(NamedTuple):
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


#: The discretized schedule entries of recently built controllers, by the content of their points, step and
#: sub-steps (project issue 26, item 7): a campaign worker builds its controllers from the same table
#: again and again, and the exact ZOHs (4 matrix exponentials per point) were most of a run's set-up.
#: Entries are immutable (each GainSchedule copies them into its own table); at most SCHEDULE_CACHE_SIZE.
SCHEDULE_CACHE_SIZE = 8
_schedule_entries: dict[str, list[ScheduledGains]] = {}


def _points_key(points: Sequence[GainPoint], step_s: float, substeps: tuple[int, int]) -> str:
    """A digest of what the discretized schedule depends on: each point's dihedral, output scaling and
    every field of its rd2 and rd1 designs (the bytes of the arrays), the step and the sub-step counts."""
    digest = hashlib.sha256(repr((float(step_s), tuple(substeps), len(points))).encode())
    for pt in points:
        digest.update(repr(float(pt.eta_deg)).encode())
        digest.update(np.ascontiguousarray(pt.y_scale, dtype=float).tobytes())
        for design in (pt.rd2, pt.rd1):
            for f in dataclasses.fields(design):
                value = getattr(design, f.name)
                digest.update(f.name.encode())
                if isinstance(value, np.ndarray):
                    digest.update(repr((value.shape, value.dtype.str)).encode() + np.ascontiguousarray(value).tobytes())
                else:
                    digest.update(repr(value).encode())
    return digest.hexdigest()


def _build_schedule(points: Sequence[GainPoint], step_s: float,
                    substeps: tuple[int, int]) -> GainSchedule[ScheduledGains]:
    """Per point: the full-step ZOH (exact while nothing adapts) and the sub-step ZOH of the adaptive
    laws, whose parameters are integrated together with the CRM and filters. The entries come from
    :data:`_schedule_entries` when the same points, step and sub-steps were discretized before."""
    key = _points_key(points, step_s, substeps)
    entries = _schedule_entries.get(key)
    if entries is None:
        entries = _discretized_entries(points, step_s, substeps)
        while len(_schedule_entries) >= SCHEDULE_CACHE_SIZE:
            _schedule_entries.pop(next(iter(_schedule_entries)))
        _schedule_entries[key] = entries
    return GainSchedule(np.array([p.eta_rad for p in points]), entries)


def _discretized_entries(points: Sequence[GainPoint], step_s: float, substeps: tuple[int, int]) -> list[ScheduledGains]:
    """The schedule's entries, computed: the exact ZOHs of both laws at the step and the sub-step."""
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
    return entries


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
        # The scalar state (fsw.control.controller_state.S_*): the attributes below are views of it, and
        # the compiled kernels update it in place (issue 26, item 3).
        self.scalars = nominal_scalars()
        self.mode = self.config.mode
        self.rd2_state = Rd2State.nominal(self.n, self.m, self.p)
        self.rd1_state = Rd1State.nominal(self.n1, self.m)
        #: the compiled engine (``config.engine == "compiled"``): what its kernels take; None for the reference
        self.compiled: CompiledController | None = None
        if self.config.engine == "compiled":
            self.compiled = CompiledController(self)
        self.reset()

    # -- state ---------------------------------------------------------------------------------
    def reset(self) -> None:
        self.mode = self.config.mode
        self.rd2_state = Rd2State.nominal(self.n, self.m, self.p)
        self.rd1_state = Rd1State.nominal(self.n1, self.m)
        # w_eta = int(eta - eta_cmd) dt (rad s), w_az = int(A_z - A_z_cmd) dt (ft/s), no last tracking
        # error, not saturated, no trim reference (set from the first eta command), u = 0, no steps
        self.scalars[:] = nominal_scalars()

    # -- the scalar state, views of self.scalars (fsw.control.controller_state) -----------------
    @property
    def mode(self) -> str:
        return self._mode_entry.name

    @mode.setter
    def mode(self, name: str) -> None:
        self._mode_entry = controller_mode(name)

    @property
    def w_eta(self) -> float:
        return float(self.scalars[S_W_ETA])

    @w_eta.setter
    def w_eta(self, value: float) -> None:
        self.scalars[S_W_ETA] = value

    @property
    def w_az(self) -> float:
        return float(self.scalars[S_W_AZ])

    @w_az.setter
    def w_az(self, value: float) -> None:
        self.scalars[S_W_AZ] = value

    @property
    def _last_tracking_error(self) -> tuple[float, float] | None:
        s = self.scalars
        return (float(s[S_LAST_ERR_ETA]), float(s[S_LAST_ERR_AZ])) if s[S_HAS_LAST_ERR] else None

    @_last_tracking_error.setter
    def _last_tracking_error(self, value: tuple[float, float] | None) -> None:
        s = self.scalars
        s[S_HAS_LAST_ERR] = 0.0 if value is None else 1.0
        s[S_LAST_ERR_ETA], s[S_LAST_ERR_AZ] = (0.0, 0.0) if value is None else value

    @property
    def _saturated(self) -> bool:
        return bool(self.scalars[S_SATURATED])

    @_saturated.setter
    def _saturated(self, value: bool) -> None:
        self.scalars[S_SATURATED] = 1.0 if value else 0.0

    @property
    def trim_reference_eta(self) -> float | None:
        value = float(self.scalars[S_TRIM_REF_ETA])
        return None if math.isnan(value) else value

    @trim_reference_eta.setter
    def trim_reference_eta(self, value: float | None) -> None:
        self.scalars[S_TRIM_REF_ETA] = math.nan if value is None else value

    @property
    def _last_u(self) -> np.ndarray:
        return self.scalars[S_LAST_U].copy()

    @_last_u.setter
    def _last_u(self, value: np.ndarray) -> None:
        self.scalars[S_LAST_U] = value

    @property
    def steps(self) -> int:
        return int(self.scalars[S_STEPS])

    @steps.setter
    def steps(self, value: int) -> None:
        self.scalars[S_STEPS] = value

    @property
    def mode_entry(self) -> ControllerMode:
        """The registry's entry of the mode flown (proto.controller_modes): its law, adapts, compiled."""
        return self._mode_entry

    @property
    def law(self) -> str:
        """The law that flies the mode (proto.controller_modes.LAWS)."""
        return self._mode_entry.law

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
        self.scalars[S_HAS_NORMS2] = 0.0     # (the compiled engine's copy of them too)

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
            self.scalars[S_HAS_NORMS2] = 0.0     # a new estimate: the compiled engine's block norms unknown
            self.rd2_state.xi[:self.n] = crm
        self.mode = mode

    # -- step ----------------------------------------------------------------------------------
    def step(self, meas: Measurement, cmd: Commands, failsafe: bool = False,
             with_internals: bool = True) -> ControlOutput:
        """One control period. ``with_internals`` adds the adaptive-parameter norms and e_y to the
        telemetry (the flight software asks for them at its telemetry rate only)."""
        if self.compiled is not None and not failsafe and self._mode_entry.compiled:
            return self.compiled.step(meas, cmd, with_internals)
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


class CompiledController:
    """The compiled engine of one controller (``fsw.control.kernels.rd2_step``, ``rd1_step``; project
    issues 11 and 26): the stacked gain and trim tables, the configuration vector and the scratch, as the
    NamedTuples of ``fsw.control.controller_state``. The state is the controller's own: its scalar vector
    (``FlightController.scalars``) and its laws' arrays (``rd2_state``, ``rd1_state``) are passed in place,
    nothing is packed or unpacked, so a mode switch (:meth:`FlightController.set_mode`) carries the states
    as in the Python engine. ``sitl.run.compiled_loop`` takes the same objects (:meth:`rd2_arrays`,
    :meth:`rd1_arrays`, :attr:`tables`, :attr:`outputs`)."""

    def __init__(self, fc: FlightController) -> None:
        from fsw.control import kernels

        self.kernels = kernels
        self.controller = fc
        sched, trim = fc.schedule, fc.trim_schedule
        # The rd2 fields, then the rd1 fields, of the schedule's stacked table, in kernels.O_* order, each
        # matrix transposed (the kernel's column loops); interpolation is per element, so the values are
        # the schedule's.
        order = ("y_scale", "rd2_out_map", "rd2_error_map", "rd2_xi_matrix", "rd2_xi_input", "rd2_phi", "rd2_gamma",
                 "rd2_phi_sub", "rd2_gamma_sub", "rd1_C", "rd1_K", "rd1_S_m", "rd1_phi", "rd1_gamma", "rd1_phi_sub",
                 "rd1_gamma_sub")
        blocks, starts, offset = [], [], 0
        for name in order:
            values = sched.field_values(name)
            if values.ndim == 3:
                values = values.transpose(0, 2, 1)
            blocks.append(values.reshape(values.shape[0], -1))
            starts.append(offset)
            offset += blocks[-1].shape[1]
        gain_table = np.ascontiguousarray(np.hstack(blocks))
        self._gain_arrays = (gain_table, np.diff(gain_table, axis=0) if gain_table.shape[0] > 1 else
                             np.zeros((0, offset)), sched.etas_rad, np.empty(offset),
                             np.array([*starts, offset], dtype=np.int64), trim.table, trim.slopes, trim.etas_rad,
                             np.empty(trim.table.shape[1]))
        self.outputs = KernelOutputs(np.empty(5), np.empty(2), np.zeros(kernels.T_SIZE))
        self.norms2 = np.zeros(4)     # the rd2 law's cached squared block norms (valid if S_HAS_NORMS2)
        self._config_of: ControllerConfig | None = None
        self.tables: ControllerTables
        self._leak_gains = self._rd1_leak_gains = np.empty(0)
        self.configure()
        self._warm_up()

    def _warm_up(self) -> None:
        """Load (or compile) the kernels now, on nominal copies of the state, not at the first period."""
        fc, k = self.controller, self.kernels
        eta = float(self.tables.gain_etas[0])
        rd2 = self.rd2_arrays(Rd2State.nominal(fc.n, fc.m, fc.p))._replace(points=fc._rd2_points.copy())
        k.rd2_step(self.tables, rd2, nominal_scalars(), 0.0, eta, 0.0, 0.0, eta, True, True, True, self.outputs)
        rd1 = self.rd1_arrays(Rd1State.nominal(fc.n1, fc.m))._replace(points=fc._rd1_points.copy())
        k.rd1_step(self.tables, rd1, nominal_scalars(), 0.0, eta, 0.0, 0.0, eta, True, True, True, self.outputs)

    def configure(self) -> None:
        """The configuration vector of the controller's config (rebuilt when the config object changes)."""
        fc = self.controller
        cfg = fc.config
        if cfg is self._config_of:
            return
        k, a = self.kernels, cfg.adaptation
        c = np.empty(k.C_SIZE)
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
        c[k.C_WEIGHT_SUM] = float(fc._rd2_weights.sum())
        c[k.C_RD1_WEIGHT_SUM] = float(fc._rd1_weights.sum())
        self._leak_gains = a.leakage_gains(fc._gamma_rows, fc.m)
        self._rd1_leak_gains = a.leakage_gains(fc._rd1_gamma, fc.m)
        self.tables = ControllerTables(*self._gain_arrays, c)
        self._config_of = cfg

    def rd2_arrays(self, state: Rd2State | None = None) -> Rd2Arrays:
        """The rd2 law's arrays for the kernels: the controller's rd2 state (or ``state``), in place."""
        fc = self.controller
        st = state or fc.rd2_state
        return Rd2Arrays(fc._gamma_rows, self._leak_gains, fc._rd2_weights, st.xi, st.psi_lambda, st.psi_m,
                         self.norms2, fc._rd2_points)

    def rd1_arrays(self, state: Rd1State | None = None) -> Rd1Arrays:
        """The rd1 law's arrays for the kernels: the controller's rd1 state (or ``state``), in place."""
        fc = self.controller
        st = state or fc.rd1_state
        return Rd1Arrays(fc._rd1_gamma, self._rd1_leak_gains, fc._rd1_weights, st.crm_state, st.lambda_psi,
                         fc._rd1_points)

    def step(self, meas: Measurement, cmd: Commands, with_internals: bool) -> ControlOutput:
        """FlightController.step through the kernel of the mode's law (not failsafe)."""
        fc, k = self.controller, self.kernels
        if fc.config is not self._config_of:
            self.configure()
        entry = fc.mode_entry
        if entry.law == LAW_RD1:
            k.rd1_step(self.tables, self.rd1_arrays(), fc.scalars, float(meas.q), float(meas.eta), float(meas.az),
                       float(cmd.az_cmd), float(cmd.eta_cmd), bool(cmd.adaptation_enabled), entry.adapts,
                       with_internals, self.outputs)
        else:
            k.rd2_step(self.tables, self.rd2_arrays(), fc.scalars, float(meas.q), float(meas.eta), float(meas.az),
                       float(cmd.az_cmd), float(cmd.eta_cmd), bool(cmd.adaptation_enabled), entry.adapts,
                       with_internals, self.outputs)
        out = self.outputs
        return ControlOutput(out.surfaces.copy(), out.u.copy(), self.telemetry(with_internals))

    def telemetry(self, with_internals: bool) -> ControllerTelemetry:
        """The step's telemetry from the kernel's telemetry vector (``kernels.T_*``)."""
        fc, k, t = self.controller, self.kernels, self.outputs.telemetry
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
        scalars = fc.scalars
        return ControllerTelemetry(
            False, fc.mode, float(t[k.T_ETA_SCHED]), bool(t[k.T_IN_ENVELOPE]), float(scalars[S_W_ETA]),
            float(scalars[S_W_AZ]), bool(t[k.T_ADAPTING]), bool(t[k.T_SATURATED]), internals)
