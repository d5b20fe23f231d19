"""Issue 4: the in-process closed loop, its continuous-time reference, determinism, scenarios, CLI."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from proto.scenario import CommandEvent, ScenarioError, load_scenario, parse_scenario
from simulator.envelope import divergence_reason
from sitl.analysis.continuous import run_continuous
from sitl.analysis.metrics import tracking_summary
from sitl.run.inprocess import run_inprocess


def _short(scenario, duration_s=20.0, step_at_s=2.0, scale=0.25):
    return dataclasses.replace(
        scenario, duration_s=duration_s, evaluation_start_s=0.0, uncertainty_scale=scale,
        commands=(CommandEvent(0.0, "eta", math.radians(scenario.eta0_deg)), CommandEvent(0.0, "az", 0.0),
                  CommandEvent(step_at_s, "az", -1.0)))


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["rd2", "baseline"])
def test_fixed_step_controller_matches_continuous_reference(seed_scenario, small_points, controller):
    """control-design.md 'Discrete-time implementation': A_z RMS difference < 2 % of the step size."""
    sc = _short(seed_scenario)
    discrete = run_inprocess(sc, small_points, controller=controller, actuator_tau_s=1.5, engine="python")
    assert not discrete.summary["diverged"]
    ref = run_continuous(sc, discrete.controller, controller, 1.5, rtol=1e-6, atol=1e-8)
    n = min(ref["az"].size, discrete.trace["az"].size)
    assert n == 2001
    np.testing.assert_allclose(ref["time_s"][:n], discrete.trace["time_s"][:n], atol=1e-9)
    rms = float(np.sqrt(np.mean((ref["az"][:n] - discrete.trace["az"][:n]) ** 2)))
    assert rms < 0.02 * 1.0, rms
    # The response is not trivial: A_z moved by most of the 1 ft/s^2 step.
    assert np.min(discrete.trace["az"]) < -0.5


def test_lockstep_in_process_runs_are_bit_identical(seed_scenario, small_points):
    sc = dataclasses.replace(_short(seed_scenario, duration_s=15.0), noise_std=(1e-4, 1e-4, 1e-3), noise_seed=7)
    a = run_inprocess(sc, small_points, controller="rd2", actuator_tau_s=4.0, engine="python")
    b = run_inprocess(sc, small_points, controller="rd2", actuator_tau_s=4.0, engine="python")
    for key in ("az", "eta", "q", "u_ao", "u_ec"):
        np.testing.assert_array_equal(a.trace[key], b.trace[key])
    c = run_inprocess(dataclasses.replace(sc, noise_seed=8), small_points, controller="rd2", actuator_tau_s=4.0,
                      engine="python")
    assert not np.array_equal(a.trace["az"], c.trace["az"])


def test_divergence_rule():
    trim_eta = math.radians(10.0)
    ok = (68.0, 0.05, 40000.0, 0.05, 0.0, trim_eta, 0.0)
    assert divergence_reason(ok, trim_eta) is None
    assert "eta" in divergence_reason((68.0, 0.05, 4e4, 0.05, 0.0, trim_eta + math.radians(10.5), 0.0), trim_eta)
    assert "alpha" in divergence_reason((68.0, math.radians(21), 4e4, 0.05, 0.0, trim_eta, 0.0), trim_eta)
    assert "V =" in divergence_reason((19.0, 0.05, 4e4, 0.05, 0.0, trim_eta, 0.0), trim_eta)
    assert "non-finite" in divergence_reason((float("nan"), 0.05, 4e4, 0.05, 0.0, trim_eta, 0.0), trim_eta)


def test_tracking_summary_window():
    t = np.arange(0, 10.0, 1.0)
    az = np.where(t >= 5, 1.0, 0.0)
    s = tracking_summary(t, az, np.zeros_like(t), np.zeros_like(t), np.zeros_like(t), 5.0)
    assert s["az_rms_error"] == pytest.approx(1.0)
    assert s["az_peak_error"] == pytest.approx(1.0)


def test_seed_scenario_matches_the_issue(seed_scenario):
    sc = seed_scenario
    assert (sc.eta0_deg, sc.speed_ft_s, sc.altitude_ft, sc.duration_s, sc.evaluation_start_s) == (
        10.0, 68.0, 40000.0, 450.0, 150.0)
    assert sc.actuator_tau_s == (4.0, 4.0)
    steps = [(e.time_s, e.value) for e in sc.commands if e.channel == "az" and e.time_s > 0]
    assert steps == [(50.0 * i, v) for i, v in enumerate([-1, -2, -1, -2, -1, -2, -1, 0], start=1)]
    assert sc.uncertainty_theta_p_t[1][1] == -4.52 and sc.uncertainty_lambda == ((0.79, 0.52), (0.53, 0.91))


@pytest.mark.parametrize("patch, message", [
    ({"scenario": {"duration_s": -1}}, "scenario.duration_s must be > 0"),
    ({"trim": {"eta_deg": float("nan")}}, "trim.eta_deg must be a finite number"),
    ({"trim": {"eta_deg": 30.0}}, "trim.eta_deg must be <= 20.0"),
    ({"actuator": {"time_constant_s": 0.0}}, "actuator.time_constant_s must be > 0"),
    ({"actuator": {"tau": 1.0}}, "unknown field actuator.tau"),
    ({"uncertainty": {"lambda_star": [[1, 0]]}}, "uncertainty.lambda_star must be a 2x2"),
    ({"wind": {}}, "unknown section [wind]"),
    ({"scenario": {"controller": "pid"}}, "scenario.controller must be one of"),
    ({"commands": [{"time_s": 10.0, "az": 1.0, "eta_deg": 10.0}]}, "exactly one of"),
    ({"commands": [{"time_s": 10.0, "mode": "lqr"}]}, "commands[0].mode must be one of"),
    ({"faults": [{"time_s": 1.0, "kind": "engine_fire", "duration_s": 1.0}]}, "faults[0].kind must be one of"),
])
def test_bad_scenarios_are_refused_naming_the_field(patch, message):
    base = {"scenario": {"duration_s": 10.0}, "trim": {"eta_deg": 10.0}}
    for key, value in patch.items():
        base[key] = {**base.get(key, {}), **value} if isinstance(value, dict) else value
    with pytest.raises(ScenarioError) as err:
        parse_scenario(base, "test.toml")
    assert message in str(err.value)


def test_missing_scenario_file_is_refused(tmp_path):
    with pytest.raises(ScenarioError, match="does not exist"):
        load_scenario(tmp_path / "nope.toml")


@pytest.mark.sitl   # starts a process
def test_cli_inprocess_run_prints_the_summary(tmp_path, small_gain_table_path):
    scenario = tmp_path / "short.toml"
    scenario.write_text("""
[scenario]
name = "short"
duration_s = 8.0
evaluation_start_s = 4.0
[trim]
eta_deg = 10.0
[actuator]
time_constant_s = 1.5
[[commands]]
time_s = 2.0
az = -1.0
""")
    proc = subprocess.run([sys.executable, "-m", "sitl.cli", "run", str(scenario), "--controller", "rd2",
                           "--inprocess", "--json", "--gains", str(small_gain_table_path), "--out",
                           str(tmp_path / "out"), "--plot"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    for key in ("controller", "actuator_tau_s", "sim_time_s", "wall_time_s", "diverged", "az_rms_error",
                "eta_max_error_deg", "az_peak_error"):
        assert key in summary
    assert summary["controller"] == "rd2" and summary["actuator_tau_s"] == 1.5 and summary["sim_time_s"] == 8.0
    assert summary["diverged"] is False
    assert (tmp_path / "out" / "tracking.png").stat().st_size > 1000
    bad = subprocess.run([sys.executable, "-m", "sitl.cli", "run", str(scenario), "--inprocess", "--json",
                          "--gains", str(small_gain_table_path), "--actuator-tau", "-2"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "--actuator-tau must be > 0" in bad.stderr


def test_sensor_latency_delays_the_measurement(seed_scenario):
    from simulator.scenario_plant import build_plant

    sc = dataclasses.replace(seed_scenario, sensor_latency_s=0.03)
    plant = build_plant(sc, engine="python")
    command = list(plant.trim.input)
    command[2] += 0.02
    truths, measured = [], []
    for _ in range(20):
        measured.append(plant.sensors())
        truths.append(plant.true_outputs())
        plant.advance(command, 0.01)
    for k in range(3, 20):
        assert measured[k] == truths[k - 3]
    with pytest.raises(ScenarioError, match="sensors.latency_s"):
        parse_scenario({"scenario": {"duration_s": 1.0}, "trim": {"eta_deg": 10.0},
                        "sensors": {"latency_s": 0.015}}, "x.toml")


def _difference_to_reference(sc, points, controller: str, tau: float) -> float:
    """A_z RMS difference (ft/s^2) of the fixed-step loop, on the compiled engine the service flies (held
    equal to the Python reference by tests/test_sitl_kernels.py), against its continuous-time (Radau)
    reference."""
    discrete = run_inprocess(sc, points, controller=controller, actuator_tau_s=tau, engine="compiled")
    assert not discrete.summary["diverged"]
    assert discrete.summary["engine"] == "compiled", discrete.summary.get("engine_fallback")
    ref = run_continuous(sc, discrete.controller, controller, tau, rtol=1e-6, atol=1e-8,
                         sample_step_s=1.0 / sc.control_rate_hz)
    n = min(ref["az"].size, discrete.trace["az"].size)
    assert n == round(sc.duration_s * sc.control_rate_hz) + 1
    return float(np.sqrt(np.mean((ref["az"][:n] - discrete.trace["az"][:n]) ** 2)))


@pytest.mark.slow
def test_whole_flyable_seed_scenario_matches_continuous_reference(small_points):
    """The whole 450 s margin-calibrated seed study (scale 0.3, 8 A_z steps of 1 ft/s^2), baseline at
    tau 4 s: A_z RMS difference < 2 % of a step."""
    from tests.conftest import REPO

    sc = load_scenario(REPO / "scenarios" / "seed-fig1-calibrated.toml")
    rms = _difference_to_reference(sc, small_points, "baseline", 4.0)
    assert rms < 0.02, rms


@pytest.mark.slow
def test_rd2_converges_to_its_continuous_reference_with_the_control_period(small_points):
    """rd2 at the designed adaptation rates (issue 23), tau 1.5 s, the first 200 s of the margin-calibrated
    study: the difference to the continuous loop is the 100 Hz sample-and-hold of y and u, first order in
    the period (docs/controllers.md: 10.5 %, 4.6 %, 1.9 % of a step at 100, 200, 400 Hz on the default
    table; it was 2 % at 100 Hz with the reference's slower rates), not the law's integration."""
    from tests.conftest import REPO

    sc = dataclasses.replace(load_scenario(REPO / "scenarios" / "seed-fig1-calibrated.toml"), duration_s=200.0)
    at_100 = _difference_to_reference(sc, small_points, "rd2", 1.5)
    at_200 = _difference_to_reference(dataclasses.replace(sc, control_rate_hz=200.0), small_points, "rd2", 1.5)
    assert at_100 < 0.15, at_100
    assert at_200 < 0.6 * at_100, (at_100, at_200)
