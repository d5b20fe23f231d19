"""Issue 8: every command the flight software accepts is flyable on the default scenario.

The default command limits (proto.channels, the registry: eta in [8, 14] deg, A_z in [-2.5, 2.5] ft/s^2)
are what this verifies: each limit, stepped from trim, and the A_z swing from one limit to the other,
flown by each controller on scenarios/seed-fig1-calibrated.toml (margin-calibrated uncertainty, tau 4 s)
without leaving the envelope. Steps of +-3 ft/s^2 or more leave it with some controller (docs/controllers.md).
On the compiled engine (held equal to the Python reference by tests/test_sitl_kernels.py; rd1, not compiled
yet, falls back to Python and its summary says so).
"""

from __future__ import annotations

import dataclasses
import math

import pytest

from proto.channels import CHANNEL_AZ, CHANNEL_ETA, DEFAULT_COMMAND_LIMITS
from proto.scenario import CommandEvent
from sitl.run.inprocess import run_inprocess

AZ_MIN, AZ_MAX = DEFAULT_COMMAND_LIMITS.of(CHANNEL_AZ)
ETA_MIN_DEG, ETA_MAX_DEG = DEFAULT_COMMAND_LIMITS.of(CHANNEL_ETA)
CASES = {
    "eta_min": [(20.0, CHANNEL_ETA, math.radians(ETA_MIN_DEG))],
    "eta_max": [(20.0, CHANNEL_ETA, math.radians(ETA_MAX_DEG))],
    "az_min": [(20.0, CHANNEL_AZ, AZ_MIN)],
    "az_max": [(20.0, CHANNEL_AZ, AZ_MAX)],
    "az_swing": [(20.0, CHANNEL_AZ, AZ_MIN), (120.0, CHANNEL_AZ, AZ_MAX)],
}


def test_the_limits_are_the_verified_ones():
    assert (AZ_MIN, AZ_MAX, ETA_MIN_DEG, ETA_MAX_DEG) == (-2.5, 2.5, 8.0, 14.0)


#: The one accepted command a controller does not fly (issue 23, docs/controllers.md "Every accepted command
#: is flyable"): rd1, which does not model the actuator, at the designed adaptation rates leaves the envelope
#: on the +2.5 ft/s^2 step with the slow actuator (45.8 s; also at 0.5x the rates; at 0.3x it stays in with a
#: 15.7 ft/s^2 peak error). rd2 and the baseline fly every limit. Strict: if rd1 starts flying it, the docs change.
KNOWN_UNFLYABLE = {("az_max", "rd1")}
PARAMS = [pytest.param(case, controller, marks=[pytest.mark.xfail(strict=True, reason="rd1 leaves the envelope on "
                                                                  "the +2.5 ft/s^2 step at tau 4 s")]
                       if (case, controller) in KNOWN_UNFLYABLE else [])
          for case in sorted(CASES) for controller in ("rd2", "baseline", "rd1")]


@pytest.mark.slow
@pytest.mark.parametrize(("case", "controller"), PARAMS)
def test_every_accepted_command_is_flown_inside_the_envelope(seed_scenario, default_points, controller, case):
    commands = (CommandEvent(0.0, CHANNEL_ETA, math.radians(seed_scenario.eta0_deg)),
                CommandEvent(0.0, CHANNEL_AZ, 0.0), *(CommandEvent(t, ch, v) for t, ch, v in CASES[case]))
    sc = dataclasses.replace(seed_scenario, duration_s=220.0, evaluation_start_s=200.0, commands=commands)
    summary = run_inprocess(sc, default_points, controller=controller, engine="compiled").summary
    assert not summary["diverged"], summary["divergence_reason"]
    assert summary["sim_time_s"] == pytest.approx(220.0)
