"""Issue 4, item 6: regression tests for the seed study's findings as they hold on this model
(docs/controllers.md has the evidence). In-process, 450 s runs (~6 s each).

What holds here:
- at the seed's uncertainty (scale 1.0) the baseline diverges for both true actuator time
  constants (the seed: "the baseline controller failed");
- at uncertainty scale 0.15 (the largest at which rd2 meets its targets for both tau on this
  airframe) rd2 does not diverge, az_rms_error <= 0.3 ft/s^2 and eta_max_error <= 1 deg for
  tau = 1.5 s and 4 s;
- with slow actuators (tau = 4 s) rd2's peak A_z error is below rd1's (the seed: only rd2 achieves
  stable tracking with slow actuators), and rd1's RMS error is at least twice rd2's.
What does not hold (recorded, not asserted as a pass): rd2 at scale 1.0 diverges.
"""

from __future__ import annotations

import dataclasses
from functools import cache

import pytest

from sitl.inprocess import run_inprocess

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def runs(seed_scenario, small_points):
    @cache
    def run(controller: str, tau: float, scale: float) -> dict:
        sc = dataclasses.replace(seed_scenario, uncertainty_scale=scale)
        return run_inprocess(sc, small_points, controller=controller, actuator_tau_s=tau).summary

    return run


@pytest.mark.parametrize("tau", [1.5, 4.0])
def test_baseline_fails_at_the_seed_uncertainty(runs, tau):
    s = runs("baseline", tau, 1.0)
    assert s["diverged"], s


@pytest.mark.parametrize("tau", [1.5, 4.0])
def test_rd2_meets_its_targets_at_scale_0_15(runs, tau):
    s = runs("rd2", tau, 0.15)
    assert not s["diverged"], s
    assert s["az_rms_error"] <= 0.3, s
    assert s["eta_max_error_deg"] <= 1.0, s


def test_with_slow_actuators_rd2_beats_rd1(runs):
    rd2, rd1 = runs("rd2", 4.0, 0.15), runs("rd1", 4.0, 0.15)
    assert rd2["az_peak_error"] < rd1["az_peak_error"], (rd2, rd1)
    assert rd1["az_rms_error"] >= 2.0 * rd2["az_rms_error"], (rd2, rd1)


def test_rd2_at_the_seed_uncertainty_is_recorded_as_diverging(runs):
    """Documents the honest negative result; if a change makes rd2 survive the seed's Theta_p*,
    this test fails and the docs must be updated."""
    assert runs("rd2", 4.0, 1.0)["diverged"]


@pytest.mark.parametrize("tau", [1.5, 4.0])
def test_frozen_ideal_parameters_track_at_the_seed_uncertainty(seed_scenario, small_points,
                                                               small_gain_table_path, tau):
    """The controller structure can handle the seed's Theta_p*: frozen at the matching parameters
    (sitl/ideal.py) rd2 tracks at scale 1.0. So the negative result above is the adaptive law not
    reaching them in time from the nominal start, not a structural limit."""
    import numpy as np

    from fsw.design.gain_table import load_gain_table
    from proto.scenario import CommandEvent
    from sitl.ideal import ideal_static_estimates

    point = load_gain_table(small_gain_table_path).point_at(10.0)
    estimates = ideal_static_estimates(point, np.asarray(seed_scenario.uncertainty_theta_p_t),
                                       np.asarray(seed_scenario.uncertainty_lambda), tau)
    sc = dataclasses.replace(seed_scenario, duration_s=250.0,
                             commands=(CommandEvent(0.0, "adaptation", "freeze"), *seed_scenario.commands))
    s = run_inprocess(sc, small_points, controller="rd2", actuator_tau_s=tau, initial_estimates=estimates).summary
    assert not s["diverged"], s
    assert s["az_rms_error"] <= 0.3 and s["eta_max_error_deg"] <= 1.0, s
