"""Issues 8 and 23: regression tests for the seed study's findings as they hold on this model, with the
default design (the gain table's adaptation rates) and controller (docs/controllers.md has the
evidence, `vfa-sitl study` the numbers). In-process runs of the shipped scenarios on the default gain
table, on the compiled engine (rd1, not compiled, runs in Python).

What holds (asserted), the paper's Fig. 1 (scenarios/seed-fig1.toml, scale 0.95 by vfa-fsw fig1-scale):
- the fixed-gain baseline leaves the envelope at both tau (1.5 and 4 s);
- rd2 meets its targets at both tau (az_rms_error <= 0.3 ft/s^2, eta_max_error <= 1 deg), rd1 tracks at
  tau 1.5 s, and at tau 4 s rd2's peak A_z error is below rd1's;
- with the reference's unscaled rates (2000 / 0.2 / 400) rd2 leaves the envelope there, and with the
  e-modification it misses the A_z target at tau 4 s: the tests below fail if either comes back;
- with lost effectiveness and slow actuators (scenarios/effectiveness-loss.toml) the baseline leaves
  the envelope and both adaptive controllers fly, rd2 best;
- rd2 tracks at every scale from 0.1 to the seed's literal Theta_p* (1.0) at tau 4 s, where the
  baseline diverges; frozen at the ideal matching parameters rd2 tracks there too.
What does not hold as in the paper (asserted, so a change that alters it must update the docs):
- at the margin-calibrated scale (seed-fig1-calibrated.toml, 0.3) the baseline tracks as well as rd2;
- rd1, with the same rate rule, tracks at tau 4 s too (the paper's rd1 fails there).
"""

from __future__ import annotations

import dataclasses
from functools import cache

import numpy as np
import pytest

from proto.adaptation import parse_overrides
from proto.scenario import load_scenario
from sitl.analysis.metrics import tracks
from sitl.run.inprocess import run_inprocess
from tests.conftest import REPO

pytestmark = pytest.mark.slow

@pytest.fixture(scope="module")
def runs(default_points):
    @cache
    def run(scenario: str, controller: str, tau: float | None = None, scale: float | None = None,
            override: tuple = ()) -> dict:
        sc = load_scenario(REPO / "scenarios" / f"{scenario}.toml")
        if scale is not None:
            sc = dataclasses.replace(sc, uncertainty_scale=scale)
        if override:
            sc = dataclasses.replace(sc, adaptation=parse_overrides(override))
        return run_inprocess(sc, default_points, controller=controller, actuator_tau_s=tau, engine="compiled").summary

    return run


@pytest.mark.parametrize("tau", [1.5, 4.0])
def test_the_baseline_fails_in_the_fig1_scenario(runs, tau):
    s = runs("seed-fig1", "baseline", tau)
    assert s["diverged"] and s["diverged_at_s"] < 150.0, s


@pytest.mark.parametrize("tau", [1.5, 4.0])
def test_rd2_meets_its_targets_in_the_fig1_scenario(runs, tau):
    s = runs("seed-fig1", "rd2", tau)
    assert not s["diverged"], s
    assert s["az_rms_error"] <= 0.3 and s["eta_max_error_deg"] <= 1.0, s
    assert s["assumptions"]["holds"], s["assumptions"]
    assert s["adaptation"]["modification"] == "none" and s["adaptation_override"] == {}


def test_rd1_tracks_with_fast_actuators(runs):
    s = runs("seed-fig1", "rd1", 1.5)
    assert not s["diverged"] and s["az_rms_error"] <= 0.3 and s["eta_max_error_deg"] <= 1.0, s


def test_with_slow_actuators_rd2_peak_error_is_below_rd1s(runs):
    rd2, rd1 = runs("seed-fig1", "rd2", 4.0), runs("seed-fig1", "rd1", 4.0)
    assert rd2["az_peak_error"] < rd1["az_peak_error"], (rd2, rd1)
    # The honest negative: with the same rate rule rd1 tracks at tau 4 s as well (docs/controllers.md).
    assert tracks(rd1), rd1


@pytest.mark.parametrize("tau", [1.5, 4.0])
def test_the_reference_rates_lose_the_fig1_scenario(runs, tau):
    """The rates before issue 23 (the reference's unscaled Gammas): rd2 leaves the envelope."""
    from fsw.control.laws import REFERENCE_GAMMAS

    s = runs("seed-fig1", "rd2", tau, override=tuple(sorted(REFERENCE_GAMMAS.items())))
    assert s["adaptation"]["gamma_lambda"] == REFERENCE_GAMMAS["gamma_lambda"], s["adaptation"]
    assert s["diverged"], s


def test_the_e_modification_misses_the_target_with_slow_actuators(runs):
    """The leakage biases the estimates towards their start: A_z RMS about 0.7 against 0.19 without."""
    s = runs("seed-fig1", "rd2", 4.0, override=(("modification", "e-modification"),))
    assert not tracks(s), s


@pytest.mark.parametrize("tau", [1.5, 4.0])
def test_the_baseline_tracks_at_the_margin_calibrated_uncertainty(runs, tau):
    """The honest negative: 'the baseline fails' does not appear at the margin-calibrated scale."""
    base, rd2 = runs("seed-fig1-calibrated", "baseline", tau), runs("seed-fig1-calibrated", "rd2", tau)
    assert not base["diverged"] and tracks(base) and tracks(rd2), (base, rd2)


def test_effectiveness_loss_fails_the_baseline_and_not_the_adaptive_controllers(runs):
    base, rd1, rd2 = (runs("effectiveness-loss", c) for c in ("baseline", "rd1", "rd2"))
    assert base["diverged"], base
    assert not rd1["diverged"] and not rd2["diverged"], (rd1, rd2)
    assert rd2["az_rms_error"] < rd1["az_rms_error"] and tracks(rd2), (rd1, rd2)
    assert rd2["assumptions"]["holds"], rd2["assumptions"]


def test_the_baseline_diverges_at_the_literal_seed_uncertainty(runs):
    assert runs("seed-fig1-literal", "baseline", 4.0)["diverged"]


def test_rd2_tracks_over_the_uncertainty_scale_up_to_the_literal_seed_values(runs):
    outcomes = {scale: tracks(runs("seed-fig1", "rd2", 4.0, scale)) for scale in (0.1, 0.3, 0.5, 0.75, 1.0)}
    assert all(outcomes.values()), outcomes
    assert tracks(runs("seed-fig1-literal", "rd2", 4.0))


@pytest.mark.parametrize("tau", [1.5, 4.0])
def test_frozen_ideal_parameters_track_at_the_literal_seed_uncertainty(default_gain_table, default_points, tau):
    """Frozen at the matching parameters (sitl/analysis/ideal.py, seed actuator form) rd2 tracks at scale 1.0."""
    from proto.scenario import CommandEvent
    from sitl.analysis.ideal import ideal_static_estimates

    sc = load_scenario(REPO / "scenarios" / "seed-fig1-literal.toml")
    point = default_gain_table.point_at(10.0)
    estimates = ideal_static_estimates(point, np.asarray(sc.uncertainty_theta_p_t),
                                       np.asarray(sc.uncertainty_lambda), tau, sc.actuator_model)
    sc = dataclasses.replace(sc, duration_s=250.0, commands=(CommandEvent(0.0, "adaptation", "freeze"), *sc.commands))
    s = run_inprocess(sc, default_points, controller="rd2", actuator_tau_s=tau, initial_estimates=estimates,
                      engine="compiled").summary
    assert s["engine"] == "compiled", s.get("engine_fallback")
    assert not s["diverged"], s
    assert s["az_rms_error"] <= 0.3 and s["eta_max_error_deg"] <= 1.0, s
