"""The compiled rd1 law (``fsw.control.kernels.rd1_step``, project issue 26, item 5) against its Python
reference (``FlightController._rd1_period``: ``fsw.control.laws.rd1_rates``,
``fsw.control.adaptive_period.rd1_period_update``): the controller step, and whole in-process runs in
the hard regime (slow actuators, a large uncertainty, large A_z steps, mode switches rd2 -> rd1 -> rd2
mid-run). The step is held equal to 1e-9 relative, as the rd2 kernel (tests/test_sitl_kernels.py); whole
runs to ``RUN_RELATIVE`` (why: there)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from fsw.control.flight_controller import Commands, ControllerConfig, FlightController, Measurement
from proto.scenario import CommandEvent
from sitl.run.inprocess import run_inprocess

RELATIVE = 1e-9
STATE_TRACES = ("az", "eta", "q", "alpha", "V")


def assert_close(reference: np.ndarray, compiled: np.ndarray, what: str, relative: float = RELATIVE) -> None:
    """|compiled - reference| <= relative * max |reference| (the signal's own scale), elementwise."""
    reference, compiled = np.asarray(reference, dtype=float), np.asarray(compiled, dtype=float)
    assert reference.shape == compiled.shape, f"{what}: {reference.shape} != {compiled.shape}"
    finite = np.isfinite(reference)
    assert np.array_equal(finite, np.isfinite(compiled)), f"{what}: NaN pattern differs"
    scale = max(float(np.max(np.abs(reference[finite]), initial=0.0)), 1e-300)
    error = float(np.max(np.abs(compiled[finite] - reference[finite]), initial=0.0))
    assert error <= relative * scale, f"{what}: max error {error:.3e} > {relative:g} x {scale:.3e}"


@pytest.mark.parametrize(("modification", "tight_balls"), [("none", False), ("sigma", False),
                                                           ("e-modification", False), ("dead-zone", False),
                                                           ("none", True)])
@pytest.mark.slow   # the compiled kernels: about a minute to compile on a cold numba cache
def test_compiled_rd1_step_equals_the_reference(default_points, modification, tight_balls):
    """Random large measurements, adaptation toggled, a tight surface limit and a rate limit
    (saturation, conditional integration, frozen adaptation), the robustness modifications, small
    projection balls (the clip after the period's quadrature), and mode switches rd1 -> rd2 -> rd1 ->
    baseline -> rd1 (set_mode carries the CRM states across, on both engines)."""
    adaptation = replace(default_points[0].adaptation, modification=modification, dead_zone=0.05)
    if tight_balls:
        adaptation = replace(adaptation, lambda_max=1.5, psi_max=2e-4)
    config = ControllerConfig(mode="rd1", adaptation=adaptation, surface_limit_rad=math.radians(4.0),
                              surface_rate_limit_rad_s=math.radians(20.0))
    reference = FlightController(default_points, replace(config, engine="python"))   # the reference, by name
    compiled = FlightController(default_points, replace(config, engine="compiled"))
    switches = {80: "rd2", 140: "rd1", 220: "baseline", 250: "rd1"}
    rng = np.random.default_rng(5)
    m = reference.m
    largest_psi = 0.0
    for k in range(320):
        if k in switches:
            reference.set_mode(switches[k])
            compiled.set_mode(switches[k])
        measurement = Measurement(0.05 * rng.standard_normal(), math.radians(10.0 + 2.0 * rng.standard_normal()),
                                  3.0 * rng.standard_normal())
        commands = Commands(-2.0 if k % 50 < 25 else 0.0, math.radians(10.0 + (k // 80)), k % 40 < 30)
        a = reference.step(measurement, commands, with_internals=True)
        b = compiled.step(measurement, commands, with_internals=True)
        assert_close(a.surfaces, b.surfaces, f"surfaces at step {k}")
        assert_close(reference.rd1_state.crm_state, compiled.rd1_state.crm_state, f"rd1 x_m at step {k}")
        assert_close(reference.rd1_state.lambda_psi, compiled.rd1_state.lambda_psi, f"[Lambda; Psi] at step {k}")
        assert_close(reference.rd2_state.xi, compiled.rd2_state.xi, f"xi at step {k}")
        assert_close(reference.rd2_state.psi_lambda, compiled.rd2_state.psi_lambda, f"Psi_Lambda at step {k}")
        ta, tb = a.telemetry, b.telemetry
        assert (ta.mode, ta.adapting, ta.saturated, ta.in_envelope) == (tb.mode, tb.adapting, tb.saturated,
                                                                        tb.in_envelope), k
        assert math.isclose(ta.w_az, tb.w_az, rel_tol=RELATIVE, abs_tol=1e-12)
        assert math.isclose(ta.w_eta, tb.w_eta, rel_tol=RELATIVE, abs_tol=1e-12)
        for name in ("e_y", "u_bl", "y", "x_crm"):
            assert_close(getattr(ta.internals, name), getattr(tb.internals, name), f"{name} at step {k}")
        na, nb = ta.internals.norms, tb.internals.norms
        for name in ("lambda_norm", "psi1_norm", "psi2_norm", "psi_m_norm"):
            va, vb = getattr(na, name), getattr(nb, name)
            assert (va is None) == (vb is None), f"{name} at step {k}: {va} vs {vb}"
            if va is not None:
                assert math.isclose(va, vb, rel_tol=RELATIVE, abs_tol=1e-12), f"{name} at step {k}"
        if tight_balls and reference.mode == "rd1":
            lp = compiled.rd1_state.lambda_psi
            assert np.linalg.norm(lp[:m]) <= 1.5 * (1 + 1e-12) and np.linalg.norm(lp[m:]) <= 2e-4 * (1 + 1e-12)
            largest_psi = max(largest_psi, float(np.linalg.norm(reference.rd1_state.lambda_psi[m:])))
    assert compiled.steps == reference.steps
    if tight_balls:   # the clip was active: Psi reached its ball
        assert largest_psi > 0.999 * 2e-4, largest_psi


def _hard_rd1_scenario(seed_scenario, duration_s: float, switches: bool):
    """seed-fig1 in the hard regime: uncertainty scale 1.2 (the seed study's is 0.95; at 1.5 rd1 at tau
    1.5 s leaves the envelope under these steps, measured), A_z steps across the command range
    (+-2.5 ft/s^2, fsw channel limits), and
    (``switches``) rd2 -> rd1 at 30 s, rd1 -> rd2 at 75 s, back to rd1 at 100 s."""
    commands = [CommandEvent(0.0, "eta", math.radians(10.0)), CommandEvent(0.0, "az", 0.0),
                CommandEvent(10.0, "az", -2.5), CommandEvent(40.0, "az", 2.5), CommandEvent(60.0, "az", -2.5),
                CommandEvent(85.0, "az", 0.0), CommandEvent(110.0, "az", -2.5)]
    if switches:
        commands += [CommandEvent(30.0, "mode", "rd1"), CommandEvent(75.0, "mode", "rd2"),
                     CommandEvent(100.0, "mode", "rd1")]
    commands.sort(key=lambda c: c.time_s)
    return replace(seed_scenario, duration_s=duration_s, commands=tuple(commands), uncertainty_scale=1.2,
                   controller="rd2" if switches else "rd1")


#: The whole-run tolerance in the hard regime. The two engines add the terms of a product in different
#: orders (numpy's @ is BLAS), so u differs in its last bits (1e-26 absolute on 1e-10, measured); the
#: plant states stay identical while that is below the surfaces' ulp, and rd1 at scale 1.2 with
#: rd1_gamma_lambda = 26,000 amplifies the first difference that reaches the plant (at 84 s) to 2e-8 of
#: the A_z range by 120 s (measured). A wrong equation or a stale gain moves a trace by far more.
RUN_RELATIVE = 1e-6


def _assert_same_run(reference, compiled) -> None:
    assert compiled.summary["diverged"] == reference.summary["diverged"]
    assert compiled.summary["divergence_reason"] == reference.summary["divergence_reason"]
    assert len(compiled.trace["time_s"]) == len(reference.trace["time_s"]), "diverged at a different step"
    for key in (*STATE_TRACES, "u_ao", "u_ec", "lambda_norm", "psi1_norm", "psi2_norm", "psi_m_norm"):
        assert_close(reference.trace[key], compiled.trace[key], key, RUN_RELATIVE)
    for metric in ("az_rms_error", "az_peak_error"):
        a, b = reference.summary[metric], compiled.summary[metric]
        assert (math.isnan(a) and math.isnan(b)) or math.isclose(b, a, rel_tol=RUN_RELATIVE), metric


@pytest.mark.slow
@pytest.mark.parametrize("switches", [False, True])
def test_compiled_rd1_run_in_the_hard_regime_equals_the_reference(seed_scenario, default_points, switches):
    """Whole in-process runs, tau 1.5 s, uncertainty scale 1.2 (the seed study's: 0.95), A_z steps of
    2.5 and 5 ft/s^2; rd1 throughout, or rd2 -> rd1 -> rd2 -> rd1 by ground commands (the compiled
    stretches and the Python periods of the commands interleave). The rd1 law flies in machine code:
    the summary says so and nearly every period was compiled."""
    scenario = _hard_rd1_scenario(seed_scenario, 120.0, switches)
    reference = run_inprocess(scenario, default_points, actuator_tau_s=1.5, engine="python")
    compiled = run_inprocess(scenario, default_points, actuator_tau_s=1.5, engine="compiled")
    assert compiled.summary["engine"] == "compiled" and compiled.summary["engine_fallback"] is None
    assert compiled.summary["compiled_periods"] > 0.99 * len(reference.trace["time_s"])
    assert not reference.summary["diverged"]
    assert float(np.max(np.abs(np.diff(reference.trace["lambda_norm"][::10])))) > 0.0, "the law must adapt"
    _assert_same_run(reference, compiled)
    if switches:   # rd1 telemetry has no Psi_2, Psi_m: NaN in the rd1 stretches, numbers in the rd2 ones
        time_s, psi_m = reference.trace["time_s"], reference.trace["psi_m_norm"]
        recorded = np.isfinite(reference.trace["lambda_norm"])
        assert np.all(np.isnan(psi_m[recorded & (time_s > 31.0) & (time_s < 74.0)]))
        assert np.all(np.isfinite(psi_m[recorded & (time_s > 76.0) & (time_s < 99.0)]))
