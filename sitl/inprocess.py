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

from fsw.commands import AcceptedCommand, validate_command
from fsw.control.flight_controller import ControllerConfig, FlightController, Measurement
from fsw.core import FlightSoftwareCore
from fsw.run_config import DEFAULT_FAILSAFE_PERIODS
from ground.play import scenario_commands
from proto.generated import vfa_pb2
from proto.mavlink_link import wire_floats
from proto.scenario import Scenario, ScenarioError
from simulator.envelope import divergence_reason
from simulator.faults import FaultInjector
from simulator.scenario_plant import build_plant  # one plant for SITL and in-process
from sitl.assumptions import check_assumptions
from sitl.metrics import tracking_summary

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
                  linear_plant: bool = False) -> RunResult:
    """Run the scenario end to end; returns the JSON summary, the trace and the final controller.
    ``initial_estimates`` = (Psi_Lambda, Psi_m) replaces the nominal start of the rd2 law (analysis);
    ``linear_plant`` flies the linearized aircraft (analysis, :class:`simulator.plant.LinearPlant`)."""
    wall0 = time.perf_counter()
    mode = controller or scenario.controller
    plant = build_plant(scenario, actuator_tau_s, linear=linear_plant)
    cfg = controller_config or ControllerConfig()
    cfg = replace(cfg, rate_hz=scenario.control_rate_hz, mode=mode)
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
    reason = None
    last_pct = -1
    k = 0
    for k in range(n_steps + 1):
        t = k * h
        due = []
        while next_command < len(pending) and pending[next_command][0] <= t + 1e-9:
            due.append(pending[next_command][1])
            next_command += 1
        # Faults (simulator/faults.py, the simulator's own injector), then the core: commands, the
        # sensor watchdog and the controller, as in the flight-software process.
        faulted = injector.sample(plant, t)
        measurement = None
        if not faulted.sensors_lost:
            # The link's resolution (proto.mavlink_link.wire_float): what the lockstep SITL carries.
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
        rows[k] = (t, plant.true_outputs()[2], setpoints.az_cmd, state[5], setpoints.eta_cmd, state[4], state[1],
                   state[0], u_ao, u_ec, *norm_row, 1.0 if tel.failsafe else 0.0)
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
        "diverged": reason is not None,
        "divergence_reason": reason,
        **metrics,
        "final_lambda_norm": float(trace["lambda_norm"][-1]),
        "control_rate_hz": scenario.control_rate_hz,
        "actuator_model": scenario.actuator_model,
        "uncertainty_scale": scenario.uncertainty_scale,
        "law_substeps": list(fc.substeps),
        "adaptation_modification": cfg.adaptation.modification,
        "assumptions": check_assumptions(scenario, float(plant.config.actuator.time_constant_s[0]), cfg.adaptation),
    }
    if reason is not None:
        summary["diverged_at_s"] = sim_time
    return RunResult(summary, trace, fc)


def _scenario_commands(scenario: Scenario, core: FlightSoftwareCore) -> list[tuple[float, AcceptedCommand]]:
    """The scenario's [[commands]] as the flight software would accept them from the ground
    (``ground.play``, ``fsw.commands.validate_command`` with the core's limits), with their times;
    ``ScenarioError`` naming the first refused one (the SITL launcher refuses it too)."""
    out = []
    for index, (event, message) in enumerate(zip(scenario.commands, scenario_commands(scenario, "scenario"),
                                                 strict=True)):
        accepted = validate_command(message, core.limits)
        if isinstance(accepted, vfa_pb2.CommandAck):
            raise ScenarioError(f"commands[{index}] at {event.time_s:g} s: {accepted.reason}")
        out.append((event.time_s, accepted))
    return out
