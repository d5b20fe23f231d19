"""In-process speed benchmark (project issues 4 and 11): ``vfa-sitl bench [--json] [--scaling]``.

Measured in one run, so that the ratios mean something on a shared, noisy machine:

- the JIT: the time to load (or, on a cold cache, compile) the kernels, apart from the run, and
  whether the cache held them (``proto.cache_dirs``);
- the scenario's speed factor (simulated seconds per wall second) with the compiled engine, as the
  run summary gives it (set-up included) and for the closed loop alone;
- the same scenario with the pure-Python reference engine (``--reference-seconds`` of it, default
  the whole scenario; 0 skips), and the ratio;
- the controller step and the plant period, p50 / p99 in microseconds: each kernel called on its
  own from Python (the call overhead included), and the Python reference's;
- the law's sub-step cost (the same law with one sub-step per period, Python);
- the peak RSS of the process;
- this machine's speed at the time, before and after: a multiply-add chain in Python and compiled;
- with ``--scaling``: the compiled loop's cost per simulated second at control rates of 50, 100,
  200 and 500 Hz, and with gain tables of 3, 5, 7 and all points.
"""

from __future__ import annotations

import resource
import sys
import time
from dataclasses import replace
from typing import Any

import numpy as np

from fsw.control.flight_controller import Commands, ControllerConfig, FlightController, Measurement
from proto.scenario import Scenario
from simulator.scenario_plant import build_plant
from sitl.run.inprocess import run_inprocess
from sitl.run.jit import prepare_kernels

TARGET_SPEED_FACTOR = 1000.0
SCALING_RATES_HZ = (50.0, 100.0, 200.0, 500.0)
SCALING_POINTS = (3, 5, 7)


def peak_rss_mb() -> float:
    """Peak resident set size of this process (MB; Linux reports ru_maxrss in kB)."""
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / (1024.0 * 1024.0) if sys.platform == "darwin" else rss / 1024.0


def _percentiles_us(seconds: np.ndarray) -> dict[str, float]:
    return {"p50": float(np.median(seconds) * 1e6), "p99": float(np.percentile(seconds, 99) * 1e6)}


def machine_reference(count: int = 2_000_000) -> dict[str, float]:
    """How fast this machine is right now, measured beside the run: a dependent multiply-add chain in
    plain Python and compiled (ns per iteration). On a shared machine the speed factors move with the
    machine; these move with them, so the ratios to them compare across runs and machines."""
    from numba import njit

    from proto.cache_dirs import configure_jit_cache

    configure_jit_cache()

    def chain(n: int) -> float:
        total = 0.0
        for i in range(n):
            total = total * 0.999999 + i
        return total

    compiled = njit(cache=False)(chain)
    compiled(10)
    started = time.perf_counter()
    compiled(count)
    compiled_ns = (time.perf_counter() - started) / count * 1e9
    started = time.perf_counter()
    chain(count // 20)
    python_ns = (time.perf_counter() - started) / (count // 20) * 1e9
    return {"python_loop_ns": python_ns, "compiled_loop_ns": compiled_ns}


def _step_times(scenario: Scenario, points, controller: str, samples: int) -> dict[str, Any]:
    """Per-call times of the controller step and the plant period, compiled and Python, interleaved."""
    h = 1.0 / scenario.control_rate_hz
    plant_py, plant_c = build_plant(scenario, engine="python"), build_plant(scenario, engine="compiled")
    config = ControllerConfig(rate_hz=scenario.control_rate_hz, mode=controller)
    fc_py = FlightController(points, config)
    fc_c = FlightController(points, replace(config, engine="compiled"))
    # The law's sub-steps (control-design.md, "Discretizing the adaptive law"): one sub-step per period.
    fc_single = FlightController(points, replace(config, law_substeps=1))
    command = Commands(-1.0, plant_py.trim.eta_rad, True)
    times = np.empty((5, samples))
    clock = time.perf_counter
    for k in range(samples):
        q, eta, az = plant_py.sensors()
        measurement = Measurement(q, eta, az)
        internals = k % 10 == 0
        t0 = clock()
        out = fc_py.step(measurement, command, with_internals=internals)
        t1 = clock()
        fc_c.step(measurement, command, with_internals=internals)
        t2 = clock()
        plant_py.advance(out.surfaces, h)
        t3 = clock()
        plant_c.advance(out.surfaces, h)
        t4 = clock()
        fc_single.step(measurement, command, with_internals=internals)
        t5 = clock()
        times[:, k] = (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4)
    return {
        "controller_step_us": _percentiles_us(times[1]),
        "plant_step_us": _percentiles_us(times[3]),
        "reference_controller_step_us": _percentiles_us(times[0]),
        "reference_plant_step_us": _percentiles_us(times[2]),
        "controller_step_one_substep_us": _percentiles_us(times[4]),
        "substep_cost_ratio": float(np.median(times[0]) / np.median(times[4])),
        "law_substeps": list(fc_py.substeps),
        "step_samples": samples,
    }


def _loop_seconds(summary: dict[str, Any]) -> float:
    return summary["wall_time_s"] - summary.get("setup_time_s", 0.0)


def scaling(scenario: Scenario, points, controller: str, duration_s: float) -> dict[str, Any]:
    """Wall time of the compiled loop per simulated second by control rate and by table size."""
    short = replace(scenario, duration_s=duration_s)
    by_rate = []
    for rate in SCALING_RATES_HZ:
        s = run_inprocess(replace(short, control_rate_hz=rate), points, controller=controller,
                          engine="compiled").summary
        by_rate.append({"control_rate_hz": rate, "law_substeps": s["law_substeps"],
                        "loop_us_per_sim_s": _loop_seconds(s) / s["sim_time_s"] * 1e6,
                        "setup_s": s.get("setup_time_s"), "diverged": s["diverged"]})
    by_points = []
    for count in (*SCALING_POINTS, len(points)):
        if count > len(points):
            continue
        chosen = [points[int(round(i))] for i in np.linspace(0, len(points) - 1, count)]
        s = run_inprocess(short, chosen, controller=controller, engine="compiled").summary
        by_points.append({"points": count, "loop_us_per_sim_s": _loop_seconds(s) / s["sim_time_s"] * 1e6,
                          "setup_s": s.get("setup_time_s"), "diverged": s["diverged"]})
    return {"duration_s": duration_s, "by_control_rate": by_rate, "by_gain_table_points": by_points}


def run_benchmark(scenario: Scenario, points, controller: str = "rd2", step_samples: int = 5_000,
                  reference_seconds: float | None = None, with_scaling: bool = False) -> dict[str, Any]:
    jit = prepare_kernels(scenario, points, controller)
    machine_before = machine_reference()
    compiled = run_inprocess(scenario, points, controller=controller, engine="compiled").summary
    result: dict[str, Any] = {
        "scenario": scenario.name, "controller": controller, "engine": compiled["engine"],
        "engine_fallback": compiled["engine_fallback"],
        "sim_time_s": compiled["sim_time_s"], "wall_time_s": compiled["wall_time_s"],
        "speed_factor": compiled["sim_time_s"] / compiled["wall_time_s"],
        "loop_speed_factor": compiled["sim_time_s"] / _loop_seconds(compiled),
        "setup_time_s": compiled.get("setup_time_s"),
        "target_speed_factor": TARGET_SPEED_FACTOR, "diverged": compiled["diverged"],
        **jit,
    }
    seconds = scenario.duration_s if reference_seconds is None else reference_seconds
    if seconds > 0:
        reference = run_inprocess(replace(scenario, duration_s=min(seconds, scenario.duration_s)), points,
                                  controller=controller, engine="python").summary
        result["reference"] = {"sim_time_s": reference["sim_time_s"], "wall_time_s": reference["wall_time_s"],
                               "speed_factor": reference["sim_time_s"] / reference["wall_time_s"],
                               "loop_speed_factor": reference["sim_time_s"] / _loop_seconds(reference),
                               "diverged": reference["diverged"]}
        result["compiled_over_reference"] = result["loop_speed_factor"] / result["reference"]["loop_speed_factor"]
    result.update(_step_times(scenario, points, controller, step_samples))
    if with_scaling:
        result["scaling"] = scaling(scenario, points, controller, min(60.0, scenario.duration_s))
    machine_after = machine_reference()
    result["machine"] = {key: 0.5 * (machine_before[key] + machine_after[key]) for key in machine_before}
    result["peak_rss_mb"] = {"inprocess": peak_rss_mb()}
    return result


def format_table(result: dict[str, Any]) -> str:
    """The human table of :func:`run_benchmark`."""
    lines = [f"in-process benchmark: {result['scenario']}, {result['controller']}, {result['sim_time_s']:g} s "
             f"simulated, engine {result['engine']}" + (f" ({result['engine_fallback']})"
                                                        if result["engine_fallback"] else "")]
    lines.append(f"  JIT: {result['jit_s']:.2f} s (cache {result['jit_cache']}: {result['jit_cache_dir']})")
    row = "  {:<34} {:>12} {:>12}"
    lines.append(row.format("", "compiled", "reference"))
    ref = result.get("reference", {})
    lines.append(row.format("speed factor (run, set-up incl.)", f"{result['speed_factor']:.0f}x",
                            f"{ref['speed_factor']:.0f}x" if ref else "-"))
    lines.append(row.format("speed factor (closed loop)", f"{result['loop_speed_factor']:.0f}x",
                            f"{ref['loop_speed_factor']:.0f}x" if ref else "-"))
    for label, key in (("controller step p50 / p99 (us)", "controller_step_us"),
                       ("plant period p50 / p99 (us)", "plant_step_us")):
        c, r = result[key], result[f"reference_{key}"]
        lines.append(row.format(label, f"{c['p50']:.1f} / {c['p99']:.1f}", f"{r['p50']:.0f} / {r['p99']:.0f}"))
    if "compiled_over_reference" in result:
        lines.append(f"  compiled / reference (closed loop): {result['compiled_over_reference']:.0f}x; "
                     f"target {result['target_speed_factor']:g}x real time")
    machine = result["machine"]
    lines.append(f"  this machine now: Python loop {machine['python_loop_ns']:.0f} ns/iteration, compiled "
                 f"{machine['compiled_loop_ns']:.1f} ns/iteration (a dependent multiply-add chain)")
    lines.append(f"  set-up (trim, schedule, checks): {result['setup_time_s']:.3f} s; peak RSS "
                 f"{result['peak_rss_mb']['inprocess']:.0f} MB")
    if "scaling" in result:
        sc = result["scaling"]
        lines.append(f"  scaling ({sc['duration_s']:g} s runs), closed loop per simulated second:")
        for entry in sc["by_control_rate"]:
            lines.append(f"    {entry['control_rate_hz']:>5g} Hz (sub-steps {entry['law_substeps']}): "
                         f"{entry['loop_us_per_sim_s'] / 1e3:8.2f} ms")
        for entry in sc["by_gain_table_points"]:
            lines.append(f"    {entry['points']:>3d} table points: {entry['loop_us_per_sim_s'] / 1e3:8.2f} ms, "
                         f"set-up {entry['setup_s']:.3f} s")
    return "\n".join(lines)
