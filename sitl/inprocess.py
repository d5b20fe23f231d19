"""In-process closed loop: the nonlinear plant and the flight controller with no sockets
(project issue #4, item 2). The same step functions run inside the SITL processes.

The loop per control period h (sample -> compute -> hold, like the lockstep SITL):
  1. scenario commands and faults due at t are applied;
  2. the plant's sensors are sampled (q, eta, A_z);
  3. the controller computes the five surface commands;
  4. the plant integrates over [t, t + h] with the command held.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, replace

import numpy as np

from fsw.control.flight_controller import Commands, ControllerConfig, FlightController, Measurement
from fsw.control.watchdog import SensorWatchdog
from fsw.process import DEFAULT_FAILSAFE_PERIODS
from proto.mavlink_link import wire_floats
from proto.scenario import Scenario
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
    fc = FlightController(points, cfg)
    if initial_estimates is not None:
        fc.set_estimates(*initial_estimates)
    h = 1.0 / scenario.control_rate_hz
    n_steps = int(round(scenario.duration_s / h))
    eta_trim = plant.trim.eta_rad
    rows = np.full((n_steps + 1, len(RECORDED)), np.nan)   # one row per step, columns RECORDED
    nan = float("nan")
    events = sorted(scenario.commands, key=lambda e: e.time_s)
    next_event = 0
    az_cmd, eta_cmd, adapt = 0.0, eta_trim, True
    injector = FaultInjector(scenario.faults)
    watchdog = SensorWatchdog(fc, DEFAULT_FAILSAFE_PERIODS)
    reason = None
    last_pct = -1
    k = 0
    for k in range(n_steps + 1):
        t = k * h
        while next_event < len(events) and events[next_event].time_s <= t + 1e-9:
            ev = events[next_event]
            if ev.channel == "az":
                az_cmd = float(ev.value)
            elif ev.channel == "eta":
                eta_cmd = float(ev.value)
            elif ev.channel == "mode":
                fc.set_mode(str(ev.value))
            elif ev.channel == "adaptation":
                adapt = ev.value == "resume"
            next_event += 1
        # Faults (simulator/faults.py, the simulator's own injector) and the flight software's
        # sensor watchdog (fsw/control/watchdog.py), the same rules the SITL processes run.
        faulted = injector.sample(plant, t)
        measurement = None
        if not faulted.sensors_lost:
            # The link's resolution (proto.mavlink_link.wire_float): what the lockstep SITL carries.
            measurement = Measurement(*wire_floats(faulted.measurement))
        out = watchdog.step(measurement, Commands(az_cmd, eta_cmd, adapt),
                            with_internals=k % INTERNALS_EVERY == 0).output
        state = plant.aircraft_state
        tel = out.telemetry
        if "lambda_norm" in tel:
            norms = (tel["lambda_norm"], tel.get("psi1_norm", tel.get("psi_norm", nan)), tel.get("psi2_norm", nan),
                     tel.get("psi_m_norm", nan))
        else:
            norms = (nan, nan, nan, nan)
        u_ao, u_ec = out.u
        rows[k] = (t, plant.true_outputs()[2], az_cmd, state[5], eta_cmd, state[4], state[1], state[0], u_ao, u_ec,
                   *norms, 1.0 if tel["failsafe"] else 0.0)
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
