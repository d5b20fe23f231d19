"""In-process speed benchmark (project issue #4, item 7): the scenario's speed factor (simulated
seconds per wall second) and the controller step time (median, p99), measured in one run. The
plant-only and controller-only costs are measured in the same process so their ratio means
something on a shared, noisy machine."""

from __future__ import annotations

import time

import numpy as np

from fsw.control.flight_controller import Commands, ControllerConfig, FlightController, Measurement
from proto.scenario import Scenario
from simulator.scenario_plant import build_plant
from sitl.inprocess import run_inprocess


def run_benchmark(scenario: Scenario, points, controller: str = "rd2", step_samples: int = 20_000) -> dict:
    result = run_inprocess(scenario, points, controller=controller)
    s = result.summary
    plant = build_plant(scenario)
    fc = FlightController(points, ControllerConfig(rate_hz=scenario.control_rate_hz, mode=controller))
    # The cost of the adaptive law's sub-steps (control-design.md, "Discretizing the adaptive law"):
    # the same law with one sub-step per period, stepped on the same measurements, in the same loop.
    fc_single = FlightController(points, ControllerConfig(rate_hz=scenario.control_rate_hz, mode=controller,
                                                          law_substeps=1))
    h = 1.0 / scenario.control_rate_hz
    step_times = np.empty(step_samples)
    single_times = np.empty(step_samples)
    plant_times = np.empty(step_samples)
    cmd = Commands(-1.0, plant.trim.eta_rad, True)
    for k in range(step_samples):
        q, eta, az = plant.sensors()
        t0 = time.perf_counter()
        out = fc.step(Measurement(q, eta, az), cmd, with_internals=(k % 10 == 0))
        t1 = time.perf_counter()
        plant.advance(out.surfaces, h)
        t2 = time.perf_counter()
        fc_single.step(Measurement(q, eta, az), cmd, with_internals=(k % 10 == 0))
        t3 = time.perf_counter()
        step_times[k] = t1 - t0
        plant_times[k] = t2 - t1
        single_times[k] = t3 - t2
    return {
        "scenario": scenario.name, "controller": controller,
        "sim_time_s": s["sim_time_s"], "wall_time_s": s["wall_time_s"],
        "speed_factor": s["sim_time_s"] / s["wall_time_s"],
        "diverged": s["diverged"],
        "controller_step_us": {"median": float(np.median(step_times) * 1e6),
                               "p99": float(np.percentile(step_times, 99) * 1e6)},
        "law_substeps": list(fc.substeps),
        "controller_step_one_substep_us": {"median": float(np.median(single_times) * 1e6),
                                           "p99": float(np.percentile(single_times, 99) * 1e6)},
        "substep_cost_ratio": float(np.median(step_times) / np.median(single_times)),
        "plant_period_us": {"median": float(np.median(plant_times) * 1e6),
                            "p99": float(np.percentile(plant_times, 99) * 1e6)},
        "step_samples": step_samples,
    }
