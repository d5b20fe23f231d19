"""Issue 8: every command the flight software accepts is flyable on the default scenario.

The default command limits (proto.topics.CommandLimits: eta in [8, 14] deg, A_z in [-2.5, 2.5] ft/s^2)
are what this verifies: each limit, stepped from trim, and the A_z swing from one limit to the other,
flown by each controller on scenarios/seed-fig1.toml (calibrated uncertainty, tau 4 s) without leaving
the envelope. Steps of +-3 ft/s^2 or more leave it with some controller (docs/controllers.md).
"""

from __future__ import annotations

import dataclasses
import math

import pytest

from proto.scenario import CommandEvent
from proto.topics import DEFAULT_COMMAND_LIMITS
from sitl.inprocess import run_inprocess

LIMITS = DEFAULT_COMMAND_LIMITS
CASES = {
    "eta_min": [(20.0, "eta", math.radians(LIMITS.eta_min_deg))],
    "eta_max": [(20.0, "eta", math.radians(LIMITS.eta_max_deg))],
    "az_min": [(20.0, "az", LIMITS.az_min_ft_s2)],
    "az_max": [(20.0, "az", LIMITS.az_max_ft_s2)],
    "az_swing": [(20.0, "az", LIMITS.az_min_ft_s2), (120.0, "az", LIMITS.az_max_ft_s2)],
}


def test_the_limits_are_the_verified_ones():
    assert (LIMITS.az_min_ft_s2, LIMITS.az_max_ft_s2, LIMITS.eta_min_deg, LIMITS.eta_max_deg) == (-2.5, 2.5, 8.0, 14.0)


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["rd2", "baseline", "rd1"])
@pytest.mark.parametrize("case", sorted(CASES))
def test_every_accepted_command_is_flown_inside_the_envelope(seed_scenario, default_points, controller, case):
    commands = (CommandEvent(0.0, "eta", math.radians(seed_scenario.eta0_deg)), CommandEvent(0.0, "az", 0.0),
                *(CommandEvent(t, ch, v) for t, ch, v in CASES[case]))
    sc = dataclasses.replace(seed_scenario, duration_s=220.0, evaluation_start_s=200.0, commands=commands)
    summary = run_inprocess(sc, default_points, controller=controller).summary
    assert not summary["diverged"], summary["divergence_reason"]
    assert summary["sim_time_s"] == pytest.approx(220.0)
