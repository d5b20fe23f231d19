"""The compiled kernels against the pure-Python reference (project issue 11, item 1): the plant step,
the controller step and whole closed-loop runs, in the hard regime too (the seed's full uncertainty,
where every controller diverges; gusts, noise, saturation, a degraded actuator). State to 1e-9
relative, the same divergence verdict at the same step; fallbacks reported, never silent."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from fsw.control.flight_controller import Commands, ControllerConfig, FlightController, Measurement
from fsw.control.laws import AdaptationConfig
from proto import cache_dirs
from proto.scenario import FaultEvent, GustSpec, load_scenario
from simulator.plant import Plant, PlantConfigError
from simulator.scenario_plant import build_plant
from sitl.run.inprocess import run_inprocess

REPO = Path(__file__).resolve().parents[1]
STATE_TRACES = ("az", "eta", "q", "alpha", "V")
RELATIVE = 1e-9


def assert_close(reference: np.ndarray, compiled: np.ndarray, what: str, relative: float = RELATIVE) -> None:
    """|compiled - reference| <= relative * max |reference| (the signal's own scale), elementwise."""
    assert reference.shape == compiled.shape, f"{what}: {reference.shape} != {compiled.shape}"
    finite = np.isfinite(reference)
    assert np.array_equal(finite, np.isfinite(compiled)), f"{what}: NaN pattern differs"
    scale = max(float(np.max(np.abs(reference[finite]), initial=0.0)), 1e-300)
    error = float(np.max(np.abs(compiled[finite] - reference[finite]), initial=0.0))
    assert error <= relative * scale, f"{what}: max error {error:.3e} > {relative:g} x {scale:.3e}"


def _plant_pair(seed_scenario, **actuator) -> tuple[Plant, Plant]:
    scenario = replace(seed_scenario, gust=GustSpec(0.5, 1.5, 8.0))
    reference = build_plant(scenario)
    config = replace(reference.config, actuator=replace(reference.config.actuator, **actuator))
    return (Plant(reference.trim, config, reference.wind, engine="python"),
            Plant(reference.trim, config, reference.wind, engine="compiled"))


@pytest.mark.parametrize("actuator", [
    {},
    {"model": "unity-dc", "time_constant_s": (1.5, 4.0)},
    {"position_limit_rad": math.radians(6.0), "rate_limit_rad_s": math.radians(5.0)},
])
@pytest.mark.slow   # the compiled kernels: about a minute to compile on a cold numba cache
def test_compiled_plant_step_equals_the_reference(seed_scenario, actuator):
    """RK4 with the aircraft, uncertainty, actuators (both forms, limits) and a gust, large surface
    commands; then an actuator degradation mid-run (the parameter vector is rebuilt)."""
    reference, compiled = _plant_pair(seed_scenario, **actuator)
    trim_input = list(reference.trim.input)
    for k in range(400):
        if k == 200:
            reference.set_actuator_effectiveness((0.4, 0.7))
            compiled.set_actuator_effectiveness((0.4, 0.7))
        command = list(trim_input)
        command[1] += math.radians(8.0) * math.sin(k / 17.0)
        command[2] += math.radians(8.0) * math.cos(k / 11.0)
        reference.advance(command, 0.01)
        compiled.advance(command, 0.01)
        assert_close(np.array(reference.state), np.array(compiled.state), f"plant state at step {k}", 1e-12)
        assert compiled.time_s == reference.time_s
        assert math.isclose(compiled.vertical_acceleration(), reference.vertical_acceleration(), rel_tol=1e-12,
                            abs_tol=1e-12)


@pytest.mark.slow   # the compiled kernels: about a minute to compile on a cold numba cache
def test_compiled_plant_refuses_what_it_does_not_model(seed_scenario):
    reference = build_plant(seed_scenario)
    with pytest.raises(PlantConfigError, match="engine must be one of"):
        Plant(reference.trim, reference.config, None, engine="gpu")
    with pytest.raises(TypeError, match="1 - cos gust only"):
        Plant(reference.trim, reference.config, lambda t: (0.0, 0.0, 0.0, 0.0), engine="compiled")
    with pytest.raises(PlantConfigError, match="no compiled engine"):
        build_plant(seed_scenario, linear=True, engine="compiled")


@pytest.mark.parametrize("modification", ["none", "sigma", "e-modification", "dead-zone"])
@pytest.mark.slow   # the compiled kernels: about a minute to compile on a cold numba cache
def test_compiled_controller_step_equals_the_reference(default_points, modification):
    """Random large measurements, adaptation toggled, mode switches to the baseline and back, a tight
    surface limit and a rate limit (saturation, conditional integration, frozen adaptation)."""
    adaptation = replace(AdaptationConfig(), modification=modification, dead_zone=0.05)
    config = ControllerConfig(adaptation=adaptation, surface_limit_rad=math.radians(4.0),
                              surface_rate_limit_rad_s=math.radians(20.0))
    reference = FlightController(default_points, replace(config, engine="python"))   # the reference, by name
    compiled = FlightController(default_points, replace(config, engine="compiled"))
    rng = np.random.default_rng(7)
    for k in range(300):
        if k in (100, 200):
            mode = "baseline" if k == 100 else "rd2"
            reference.set_mode(mode)
            compiled.set_mode(mode)
        measurement = Measurement(0.05 * rng.standard_normal(), math.radians(10.0 + 2.0 * rng.standard_normal()),
                                  3.0 * rng.standard_normal())
        commands = Commands(-2.0 if k % 50 < 25 else 0.0, math.radians(10.0 + (k // 75)), k % 40 < 30)
        a = reference.step(measurement, commands, with_internals=True)
        b = compiled.step(measurement, commands, with_internals=True)
        assert_close(a.surfaces, b.surfaces, f"surfaces at step {k}")
        assert_close(reference.rd2_state.xi, compiled.rd2_state.xi, f"xi at step {k}")
        assert_close(reference.rd2_state.psi_lambda, compiled.rd2_state.psi_lambda, f"Psi_Lambda at step {k}")
        assert_close(reference.rd2_state.psi_m, compiled.rd2_state.psi_m, f"Psi_m at step {k}")
        assert (a.telemetry.adapting, a.telemetry.saturated) == (b.telemetry.adapting, b.telemetry.saturated)
        assert math.isclose(a.telemetry.w_az, b.telemetry.w_az, rel_tol=RELATIVE, abs_tol=1e-12)
        assert_close(a.telemetry.internals.e_y, b.telemetry.internals.e_y, f"e_y at step {k}")
    assert compiled.steps == reference.steps


@pytest.mark.slow   # the compiled kernels: about a minute to compile on a cold numba cache
def test_projection_holds_every_estimate_in_its_ball_on_both_engines(default_points):
    """Assumptions 5-6's projection (control-design.md; the rates at the sample, the clip after the
    period's quadrature): with small balls and large random errors, every block of Psi_Lambda and Psi_m
    reaches its bound and never leaves it, on both engines, which agree. Without the projection the
    estimates grow far beyond (the mutation check's projection-removed mutants, issue 24)."""
    lambda_max, psi_max = 1.5, 5e-4          # Lambda starts at I (norm sqrt 2); the Psi blocks at 0
    adaptation = replace(AdaptationConfig(), lambda_max=lambda_max, psi_max=psi_max)
    config = ControllerConfig(adaptation=adaptation)
    reference = FlightController(default_points, replace(config, engine="python"))   # the reference, by name
    compiled = FlightController(default_points, replace(config, engine="compiled"))
    m, n = reference.m, reference.n
    rng = np.random.default_rng(11)
    reached = np.zeros(4)
    for k in range(300):
        measurement = Measurement(0.05 * rng.standard_normal(), math.radians(10.0 + 2.0 * rng.standard_normal()),
                                  3.0 * rng.standard_normal())
        commands = Commands(-2.0 if k % 50 < 25 else 0.0, math.radians(10.0), True)
        reference.step(measurement, commands)
        compiled.step(measurement, commands)
        for fc in (reference, compiled):
            psi_lambda, psi_m = fc.rd2_state.psi_lambda, fc.rd2_state.psi_m
            norms = np.array([np.linalg.norm(psi_lambda[:m]), np.linalg.norm(psi_lambda[m:m + n]),
                              np.linalg.norm(psi_lambda[m + n:]), np.linalg.norm(psi_m)])
            bounds = np.array([lambda_max, psi_max, psi_max, psi_max])
            assert np.all(norms <= bounds * (1.0 + 1e-12)), f"step {k} ({fc.config.engine}): norms {norms}"
            reached = np.maximum(reached, norms / bounds)
        assert_close(reference.rd2_state.psi_lambda, compiled.rd2_state.psi_lambda, f"Psi_Lambda at step {k}")
        assert_close(reference.rd2_state.psi_m, compiled.rd2_state.psi_m, f"Psi_m at step {k}")
    assert np.all(reached > 0.999), reached   # every block was held on its bound, not left alone


def _both_engines(scenario, points, **options):
    reference = run_inprocess(scenario, points, engine="python", **options)
    compiled = run_inprocess(scenario, points, engine="compiled", **options)
    assert compiled.summary["engine"] == "compiled" and compiled.summary["engine_fallback"] is None
    return reference, compiled


def _assert_same_run(reference, compiled) -> None:
    assert compiled.summary["diverged"] == reference.summary["diverged"]
    assert compiled.summary["divergence_reason"] == reference.summary["divergence_reason"]
    assert len(compiled.trace["time_s"]) == len(reference.trace["time_s"]), "diverged at a different step"
    for key in (*STATE_TRACES, "u_ao", "u_ec", "lambda_norm", "psi_m_norm"):
        assert_close(reference.trace[key], compiled.trace[key], key)
    for metric in ("az_rms_error", "az_peak_error"):   # NaN when the run ends before the evaluation window
        a, b = reference.summary[metric], compiled.summary[metric]
        assert (math.isnan(a) and math.isnan(b)) or math.isclose(b, a, rel_tol=RELATIVE), metric


@pytest.mark.slow
def test_compiled_run_equals_the_reference_on_the_seed_study(seed_scenario, default_points):
    """The seed scenario (rd2, tau 4 s, the calibrated uncertainty) over its first 160 s: three A_z
    steps with the adaptation's transients."""
    reference, compiled = _both_engines(replace(seed_scenario, duration_s=160.0), default_points)
    assert not reference.summary["diverged"]
    assert compiled.summary["compiled_periods"] > 0.99 * len(reference.trace["time_s"])
    _assert_same_run(reference, compiled)


@pytest.mark.slow
@pytest.mark.parametrize(("controller", "duration_s", "diverges"), [("baseline", 100.0, True), ("rd2", 150.0, False)])
def test_compiled_run_in_the_hard_regime_equals_the_reference(default_points, controller, duration_s, diverges):
    """The hard regime: the seed's literal uncertainty (scale 1.0, scenarios/seed-fig1-literal.toml). The
    baseline leaves the envelope (about 81 s): the same verdict, at the same step, for the same reason,
    the trajectories equal up to it; rd2 rides out large adaptive transients."""
    scenario = replace(load_scenario(REPO / "scenarios" / "seed-fig1-literal.toml"), duration_s=duration_s)
    reference, compiled = _both_engines(scenario, default_points, controller=controller)
    assert reference.summary["diverged"] is diverges
    _assert_same_run(reference, compiled)


@pytest.mark.slow
def test_compiled_run_with_gust_noise_and_faults_equals_the_reference(seed_scenario, default_points):
    """Sensor noise and bias (the same seeded draws), a gust, a degraded actuator, a frozen sensor and a
    dropped link (the failsafe): the Python periods and the compiled stretches interleave."""
    scenario = replace(
        seed_scenario, duration_s=90.0, noise_std=(0.0005, 0.0005, 0.01), bias=(0.0, 0.0002, 0.005), noise_seed=3,
        gust=GustSpec(20.0, 3.0, 4.0),
        faults=(FaultEvent(30.0, "actuator_degradation", 40.0, (0.5, 0.8)), FaultEvent(55.0, "sensor_freeze", 0.3),
                FaultEvent(65.0, "link_drop", 0.5)))
    reference, compiled = _both_engines(scenario, default_points)
    assert 0 < compiled.summary["compiled_periods"] < len(reference.trace["time_s"])
    assert float(np.max(reference.trace["failsafe"])) == 1.0, "the link drop must reach the failsafe"
    _assert_same_run(reference, compiled)


@pytest.mark.slow   # the compiled kernels: about a minute to compile on a cold numba cache
def test_compiled_engine_reports_its_fallbacks(seed_scenario, default_points):
    """What the compiled engine does not fly runs in Python, and the summary says why."""
    short = replace(seed_scenario, duration_s=0.5)
    rd1 = run_inprocess(short, default_points, controller="rd1", engine="compiled")   # compiled (issue 26)
    assert rd1.summary["engine"] == "compiled" and rd1.summary["engine_fallback"] is None
    latency = run_inprocess(replace(short, sensor_latency_s=0.02), default_points, engine="compiled")
    assert latency.summary["engine"] == "python" and "latency" in latency.summary["engine_fallback"]
    with pytest.raises(ValueError, match="engine must be one of"):
        run_inprocess(short, default_points, engine="fast")


def test_jit_cache_is_keyed_by_the_kernel_sources(tmp_path, monkeypatch):
    """An edited kernel module gets a new cache directory (numba alone would reuse a stale entry of a
    function that inlined it); VFA_JIT_CACHE_DIR moves the cache."""
    monkeypatch.setenv(cache_dirs.JIT_CACHE_DIR_ENV, str(tmp_path / "jit"))
    for name in cache_dirs.KERNEL_MODULES:
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text("# kernel\n")
    monkeypatch.setattr(cache_dirs, "_ROOT", tmp_path)
    before = cache_dirs.jit_cache_dir()
    assert before.parent == tmp_path / "jit"
    (tmp_path / cache_dirs.KERNEL_MODULES[1]).write_text("# kernel, edited\n")
    assert cache_dirs.jit_cache_dir() != before



@pytest.mark.slow   # the compiled kernels: about a minute to compile on a cold numba cache
def test_bench_reports_the_figures_a_user_compares(seed_scenario, small_points):
    """``vfa-sitl bench --json`` keys (issue 11, item 4) on a short run; the table prints them."""
    from sitl.bench.inprocess import format_table, run_benchmark

    scenario = replace(seed_scenario, duration_s=2.0, commands=seed_scenario.commands[:2])
    result = run_benchmark(scenario, small_points, step_samples=50, reference_seconds=1.0)
    for key in ("speed_factor", "loop_speed_factor", "jit_s", "jit_cache", "controller_step_us", "plant_step_us",
                "reference_controller_step_us", "compiled_over_reference", "peak_rss_mb", "setup_time_s", "machine"):
        assert key in result, key
    assert result["engine"] == "compiled" and result["jit_cache"] in ("hit", "miss")
    assert set(result["controller_step_us"]) == {"p50", "p99"} and result["peak_rss_mb"]["inprocess"] > 0
    table = format_table(result)
    assert "speed factor" in table and "controller step" in table
