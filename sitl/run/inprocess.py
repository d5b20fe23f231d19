"""In-process closed loop: the nonlinear plant and the flight software with no sockets (project
issue #4, item 2). The flight software is ``fsw.core.FlightSoftwareCore``, the same core the SITL
flight-software process drives, so the two fly the same thing by construction.

The loop per control period h (sample -> compute -> hold, like the lockstep SITL):
  1. faults due at t are applied and the plant's sensors sampled (q, eta, A_z), at the link's
     resolution (float32, as the lockstep SITL carries them);
  2. the core applies the scenario commands due at t (validated by the same rules and limits as
     ground commands) and computes the five surface commands;
  3. the plant integrates over [t, t + h] with the command held.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, replace

import numpy as np

from fsw.command_queue import AcceptedCommand, validate_command
from fsw.control.flight_controller import (
    ControllerConfig,
    ControlOutput,
    FlightController,
    Measurement,
    resolve_adaptation,
)
from fsw.core import FlightSoftwareCore
from fsw.run_config import DEFAULT_FAILSAFE_PERIODS
from ground.play import scenario_commands
from proto.aircraft_state import SENSOR_AZ, STATE_ALPHA, STATE_ETA, STATE_Q, STATE_V
from proto.controller_modes import LAW_RD1, controller_mode
from proto.engines import DEFAULT_ENGINE, ENGINES
from proto.fault_kinds import COMPILED_STRETCH_KINDS
from proto.generated import vfa_pb2
from proto.mavlink_link import wire_floats
from proto.scenario import Scenario, ScenarioError
from simulator.envelope import divergence_reason
from simulator.faults import FaultInjector
from simulator.scenario_plant import build_plant  # one plant for SITL and in-process
from sitl.analysis.assumptions import check_assumptions
from sitl.analysis.metrics import tracking_summary

RECORDED = ("time_s", "az", "az_cmd", "eta", "eta_cmd", "q", "alpha", "V", "u_ao", "u_ec",
            "lambda_norm", "psi1_norm", "psi2_norm", "psi_m_norm", "failsafe")


# The adaptive-parameter norms are recorded at 10 Hz (every 10th step at 100 Hz).
INTERNALS_EVERY = 10


@dataclass
class RunResult:
    summary: dict
    trace: dict[str, np.ndarray]
    controller: FlightController


def run_inprocess(scenario: Scenario, points, controller: str | None = None, actuator_tau_s: float | None = None,
                  progress: bool = False, controller_config: ControllerConfig | None = None,
                  initial_estimates: tuple[np.ndarray, np.ndarray] | None = None,
                  linear_plant: bool = False, engine: str = DEFAULT_ENGINE) -> RunResult:
    """Run the scenario end to end; returns the JSON summary, the trace and the final controller.
    ``initial_estimates`` = (Psi_Lambda, Psi_m) replaces the nominal start of the rd2 law (analysis);
    ``linear_plant`` flies the linearized aircraft (analysis, :class:`simulator.plant.LinearPlant`).
    ``engine``: "python" (the reference) or "compiled" (``sitl.run.compiled_loop``: the same numbers, the
    stretches between discrete events in machine code); what the compiled engine cannot fly runs in
    Python, and the summary says why (``engine``, ``engine_fallback``)."""
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {ENGINES}, got {engine!r}")
    wall0 = time.perf_counter()
    mode = controller or scenario.controller
    fallback = compiled_fallback_reason(scenario, mode, linear_plant) if engine == "compiled" else None
    compiled = engine == "compiled" and fallback is None
    plant = build_plant(scenario, actuator_tau_s, linear=linear_plant, engine="compiled" if compiled else "python")
    cfg = controller_config or ControllerConfig()
    cfg = replace(cfg, rate_hz=scenario.control_rate_hz, mode=mode, engine="compiled" if compiled else "python",
                  adaptation=resolve_adaptation(points, cfg.adaptation, scenario.adaptation, "scenario.adaptation"))
    eta_trim = plant.trim.eta_rad
    core = FlightSoftwareCore(points, cfg, DEFAULT_FAILSAFE_PERIODS, az_cmd=0.0, eta_cmd=eta_trim)
    fc = core.controller
    if initial_estimates is not None:
        fc.set_estimates(*initial_estimates)
    h = 1.0 / scenario.control_rate_hz
    n_steps = int(round(scenario.duration_s / h))
    rows = np.full((n_steps + 1, len(RECORDED)), np.nan)   # one row per step, columns RECORDED
    nan = float("nan")
    pending = _scenario_commands(scenario, core)
    next_command = 0
    injector = FaultInjector(scenario.faults)
    stretches = _Stretches(plant, core, scenario, h, n_steps, rows) if compiled else None
    fault_changes = _fault_change_steps(scenario, h, n_steps) if compiled else ()
    reason = None
    last_pct = -1
    k = 0
    setup_time = time.perf_counter() - wall0        # trim, schedule, checks: reported apart from the loop
    while k <= n_steps:
        t = k * h
        # The compiled engine: from here to the next discrete event in one call (at least this step).
        next_due = n_steps + 1
        if stretches is not None and next_command < len(pending):
            next_due = _command_step(pending[next_command][0], h, k)
        if stretches is not None and next_due > k and stretches.can_start(k, injector, t):
            stop = min([next_due, n_steps + 1, *(c for c in fault_changes if c > k)])
            k, reason = stretches.run(k, stop, eta_trim)
            if reason is not None or k == n_steps:
                break
            k += 1
            continue
        due = []
        while next_command < len(pending) and pending[next_command][0] <= t + 1e-9:
            due.append(pending[next_command][1])
            next_command += 1
        # Faults (simulator/faults.py, the simulator's own injector), then the core: commands, the
        # sensor watchdog and the controller, as in the flight-software process.
        faulted = injector.sample(plant, t)
        measurement = None
        if not faulted.sensors_lost:
            # The link's resolution (proto.mavlink_link.wire_floats): what the lockstep SITL carries.
            measurement = Measurement(*wire_floats(faulted.measurement))
        out = core.cycle(int(round(t * 1e6)), measurement, due, with_internals=k % INTERNALS_EVERY == 0).output
        state = plant.aircraft_state
        tel = out.telemetry
        internals = tel.internals
        if internals is not None:
            norms = internals.norms
            norm_row = (norms.lambda_norm, norms.psi1_norm, nan if norms.psi2_norm is None else norms.psi2_norm,
                        nan if norms.psi_m_norm is None else norms.psi_m_norm)
        else:
            norm_row = (nan, nan, nan, nan)
        u_ao, u_ec = out.u
        setpoints = core.setpoints
        rows[k] = (t, plant.true_outputs()[SENSOR_AZ], setpoints.az_cmd, state[STATE_ETA], setpoints.eta_cmd,
                   state[STATE_Q], state[STATE_ALPHA], state[STATE_V], u_ao, u_ec, *norm_row,
                   1.0 if tel.failsafe else 0.0)
        reason = divergence_reason(state, eta_trim)
        command = wire_floats(out.surfaces)
        if reason is not None or not all(math.isfinite(v) for v in command):
            reason = reason or "non-finite surface command"
            break
        if k == n_steps:
            break
        plant.advance(command, h)
        if progress:
            pct = int(100 * k / n_steps)
            if pct != last_pct and pct % 2 == 0:
                last_pct = pct
                bar = "#" * (pct // 4)
                print(f"\r[{bar:<25}] {pct:3d}%  t = {t:7.2f} s", end="", file=sys.stderr, flush=True)
        k += 1
    if progress:
        print(file=sys.stderr)
    trace = {key: rows[:k + 1, j].copy() for j, key in enumerate(RECORDED)}
    wall = time.perf_counter() - wall0
    metrics = tracking_summary(trace["time_s"], trace["az"], trace["az_cmd"], trace["eta"], trace["eta_cmd"],
                               scenario.evaluation_start_s)
    sim_time = float(trace["time_s"][-1])
    summary = {
        "scenario": scenario.name,
        "controller": mode,
        "actuator_tau_s": float(actuator_tau_s if actuator_tau_s is not None else scenario.actuator_tau_s[0]),
        "sim_time_s": sim_time,
        "wall_time_s": wall,
        "setup_time_s": setup_time,
        "diverged": reason is not None,
        "divergence_reason": reason,
        **metrics,
        "final_lambda_norm": float(trace["lambda_norm"][-1]),
        "control_rate_hz": scenario.control_rate_hz,
        "actuator_model": scenario.actuator_model,
        "uncertainty_scale": scenario.uncertainty_scale,
        "law_substeps": list(fc.substeps),
        "adaptation_modification": cfg.adaptation.modification,
        "adaptation": cfg.adaptation.to_dict(),   # what this run flew (gain table + scenario [adaptation])
        "adaptation_override": dict(scenario.adaptation),
        "engine": "compiled" if compiled else "python",
        "assumptions": check_assumptions(scenario, float(plant.config.actuator.time_constant_s[0]), cfg.adaptation),
    }
    if engine == "compiled":
        summary["engine_fallback"] = fallback
        summary["compiled_periods"] = stretches.periods if stretches is not None else 0
    if reason is not None:
        summary["diverged_at_s"] = sim_time
    return RunResult(summary, trace, fc)


def compiled_fallback_reason(scenario: Scenario, mode: str, linear_plant: bool) -> str | None:
    """Why the compiled engine cannot fly this run (it then runs in Python), or None."""
    if linear_plant:
        return "the linear analysis plant has no compiled engine"
    if not controller_mode(mode).compiled:
        return f"the {mode} law is not compiled (proto.controller_modes)"
    if scenario.sensor_latency_s > 0.0:
        return "sensor latency is not compiled"
    return None   # numba is a dependency (pyproject.toml): no fallback for its absence (issue 26, item 6)


def _command_step(time_s: float, h: float, from_step: int) -> int:
    """The first step k >= from_step at which a command at ``time_s`` is due (k h >= time_s - 1e-9)."""
    k = max(from_step, int(math.floor((time_s - 1e-9) / h)) - 1)
    while not time_s <= k * h + 1e-9:
        k += 1
    return k


def _fault_change_steps(scenario: Scenario, h: float, n_steps: int) -> list[int]:
    """The steps at which a fault starts or ends (FaultInjector.active_at changes there)."""
    steps = set()
    for fault in scenario.faults:
        steps.add(_command_step(fault.time_s, h, 0))
        end = fault.time_s + fault.duration_s
        k = max(0, int(math.floor((end - 1e-9) / h)) - 1)
        while k * h + 1e-9 < end:
            k += 1
        steps.add(k)
    return sorted(s for s in steps if s <= n_steps)


class _Stretches:
    """Runs the stretches of the compiled engine (``sitl.run.compiled_loop``) and keeps the Python
    objects (plant, core, watchdog, controller) current around them."""

    def __init__(self, plant, core: FlightSoftwareCore, scenario: Scenario, h: float, n_steps: int,
                 rows: np.ndarray) -> None:
        from sitl.run import compiled_loop

        self.loop = compiled_loop
        self.plant, self.core, self.h, self.n_steps, self.rows = plant, core, h, n_steps, rows
        compiled = core.controller.compiled
        if compiled is None:
            raise ValueError("compiled stretches need the controller's compiled engine (ControllerConfig.engine)")
        self.compiled = compiled
        self.periods = 0
        self.bias = np.array(plant.config.sensors.bias, dtype=float)
        self.plant_work = np.empty((8, 9))
        self.last_measurement = np.empty(3)

    def can_start(self, k: int, injector: FaultInjector, t: float) -> bool:
        """A stretch may start at step k: the core allows it (past its first sample, nothing held or
        failed safe: ``FlightSoftwareCore.can_compile_next_period``), no fault whose registry entry forbids a
        stretch is active (``proto.fault_kinds``, ``compiled_stretch``: today only an actuator degradation allows
        one, and the stretch flies its effectiveness) and the plant already has it (applied by the Python step
        before)."""
        if k == 0 or not self.core.can_compile_next_period():
            return False
        active = injector.active_at(t)
        if any(f.kind not in COMPILED_STRETCH_KINDS for f in active):   # proto.fault_kinds: compiled_stretch
            return False
        wanted = active[-1].effectiveness if active else (1.0, 1.0)
        return tuple(wanted) == tuple(self.plant.config.actuator.effectiveness)

    def run(self, first: int, stop: int, eta_trim: float) -> tuple[int, str | None]:
        """Steps first .. stop - 1 in one compiled call; returns (the last step run, divergence reason)."""
        plant, core, compiled = self.plant, self.core, self.compiled
        fc = core.controller
        compiled.configure()
        count = stop - first
        noise = plant.draw_sensor_noise(count) if not plant.ideal_sensors else np.zeros((1, 3))
        state = np.array(plant.state)
        command = np.array(plant.last_command)
        sp = core.setpoints
        last, why, plant_time = self.loop.closed_loop_stretch(
            plant.kernel_parameters, state, command, plant.time_s, plant.config.internal_step_s, self.plant_work,
            self.bias, noise, plant.ideal_sensors, eta_trim, compiled.tables, compiled.rd2_arrays(),
            compiled.rd1_arrays(), fc.scalars, fc.law == LAW_RD1, float(sp.az_cmd), float(sp.eta_cmd),
            bool(sp.adaptation_enabled), fc.mode_entry.adapts, first, stop, self.n_steps, self.h, INTERNALS_EVERY,
            self.rows, compiled.outputs, self.last_measurement)
        ran = last - first + 1
        self.periods += ran
        plant.adopt(state.tolist(), plant_time, command.tolist())
        outputs = compiled.outputs
        core.record_compiled_periods(ran, Measurement(*(float(v) for v in self.last_measurement)),
                                     ControlOutput(outputs.surfaces.copy(), outputs.u.copy(),
                                                   compiled.telemetry(last % INTERNALS_EVERY == 0)))
        if why == self.loop.END_DIVERGED:
            return last, divergence_reason(plant.aircraft_state, eta_trim)
        if why == self.loop.END_NON_FINITE_COMMAND:
            return last, "non-finite surface command"
        return last, None


def _scenario_commands(scenario: Scenario, core: FlightSoftwareCore) -> list[tuple[float, AcceptedCommand]]:
    """The scenario's [[commands]] as the flight software would accept them from the ground
    (``ground.play``, ``fsw.command_queue.validate_command`` with the core's limits), with their times;
    ``ScenarioError`` naming the first refused one (the SITL launcher refuses it too)."""
    out = []
    for index, (event, message) in enumerate(zip(scenario.commands, scenario_commands(scenario, "scenario"),
                                                 strict=True)):
        accepted = validate_command(message, core.limits)
        if isinstance(accepted, vfa_pb2.CommandAck):
            raise ScenarioError(f"commands[{index}] at {event.time_s:g} s: {accepted.reason}")
        out.append((event.time_s, accepted))
    return out
