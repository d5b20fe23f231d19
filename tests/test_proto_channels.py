"""The command-channel registry (proto/channels.py): limits, units, and that every user of a channel
reads it from the registry (validator, core, ground step/play, scenario loader)."""

from __future__ import annotations

import math

import pytest

from fsw.command_queue import validate_command
from fsw.core import FlightSoftwareCore
from ground.play import scenario_commands
from proto.channels import (
    CHANNEL_BY_NAME,
    CHANNEL_ETA_RATE,
    CHANNELS,
    COMMAND_FIELDS,
    CommandLimits,
    CommandLimitsError,
)
from proto.generated import vfa_pb2
from proto.scenario import ScenarioError, load_scenario


def test_command_limits_default_to_the_verified_envelope() -> None:
    limits = CommandLimits()
    assert limits.of("az") == (-2.5, 2.5)
    assert limits.of("eta") == (8.0, 14.0)
    assert limits.wire_bounds("eta") == (math.radians(8.0), math.radians(14.0))


@pytest.mark.parametrize(
    ("values", "named"),
    [({"az": ("high", 1.0)}, "az"), ({"eta": (float("nan"), 14.0)}, "eta"), ({"eta": (15.0, 14.0)}, "eta"),
     ({"pitch": (0.0, 1.0)}, "pitch"), ({"mode": (0.0, 1.0)}, "mode"), ({"az": 1.0}, "az")],
)
def test_bad_command_limits_name_the_field(values: dict[str, object], named: str) -> None:
    with pytest.raises(CommandLimitsError, match=named):
        CommandLimits.from_mapping(values)


def test_every_channel_is_well_formed_and_handled_by_the_core(small_points) -> None:
    assert len({c.name for c in CHANNELS}) == len(CHANNELS)
    assert len({c.scenario_key for c in CHANNELS}) == len(CHANNELS)
    for spec in CHANNELS:
        assert spec.field in COMMAND_FIELDS
        if spec.numeric:
            assert spec.minimum is not None and spec.maximum is not None and spec.minimum <= spec.maximum
            assert spec.unit and spec.wire_unit
        else:
            assert spec.choices
    from fsw.control.flight_controller import ControllerConfig

    FlightSoftwareCore(small_points, ControllerConfig(), 5)   # refuses a channel without a handler


def test_a_channel_added_to_the_registry_flows_through_loader_validator_and_core(tmp_path, small_points) -> None:
    """The eta_rate channel (added with issue 9 as a two-file change: registry + core handler) is
    loaded from a scenario, validated by its limits, sent by `play`, applied by the core."""
    spec = CHANNEL_BY_NAME[CHANNEL_ETA_RATE]
    text = (tmp_path / "s.toml")
    text.write_text('[scenario]\nname = "rate"\nduration_s = 2.0\n[trim]\neta_deg = 10.0\n[[commands]]\ntime_s = 1.0\n'
                    'eta_rate_deg_s = 0.5\n')
    scenario = load_scenario(text)
    assert scenario.commands[0].channel == CHANNEL_ETA_RATE
    assert scenario.commands[0].value == pytest.approx(math.radians(0.5))
    (command,) = scenario_commands(scenario, "test")
    assert command.HasField("value") and command.channel == CHANNEL_ETA_RATE
    accepted = validate_command(command)
    assert not isinstance(accepted, vfa_pb2.CommandAck), accepted
    assert accepted.describe() == "eta command rate 0.5 deg/s"
    from fsw.control.flight_controller import ControllerConfig

    core = FlightSoftwareCore(small_points, ControllerConfig(), 5)
    core.apply(accepted, 1_000_000)
    assert core.controller.config.trim_reference_rate_rad_s == pytest.approx(math.radians(0.5))
    too_fast = vfa_pb2.Command(channel=CHANNEL_ETA_RATE, value=spec.to_wire(2.0))
    rejected = validate_command(too_fast)
    assert isinstance(rejected, vfa_pb2.CommandAck)
    assert rejected.reason.startswith("value: eta command rate") and "outside [0.05, 1] deg/s" in rejected.reason
    text.write_text('[scenario]\nname = "rate"\nduration_s = 2.0\n[trim]\neta_deg = 10.0\n[[commands]]\ntime_s = 1.0\n'
                    'eta_rate_deg_s = 5.0\n')
    with pytest.raises(ScenarioError, match="eta_rate_deg_s"):
        load_scenario(text)


@pytest.mark.parametrize("spec", [c for c in CHANNELS if c.numeric], ids=lambda c: c.name)
def test_every_numeric_channel_loads_validates_and_applies(tmp_path, small_points, spec) -> None:
    """Generic over the registry, so a channel added there is tested here without a test change:
    its scenario key loads at both limits and is refused outside them, the validator accepts the
    limits and rejects beyond them naming the field, and the core applies it."""
    from fsw.control.flight_controller import ControllerConfig

    core = FlightSoftwareCore(small_points, ControllerConfig(), 5)
    low, high = core.limits.of(spec.name)
    for value in (low, high):
        path = tmp_path / "s.toml"
        path.write_text(f'[scenario]\nname = "x"\nduration_s = 2.0\n[trim]\neta_deg = 10.0\n'
                        f'[[commands]]\ntime_s = 1.0\n{spec.scenario_key} = {value!r}\n')
        (command,) = scenario_commands(load_scenario(path), "test")
        accepted = validate_command(command, core.limits)
        assert not isinstance(accepted, vfa_pb2.CommandAck), accepted.reason
        assert accepted.value == pytest.approx(spec.to_wire(value))
        core.apply(accepted, 0)
        core.cycle(0, None)
    span = high - low or 1.0
    for value in (low - 0.5 * span, high + 0.5 * span):
        outside = vfa_pb2.Command(channel=spec.name, value=spec.to_wire(value))
        rejected = validate_command(outside, core.limits)
        assert isinstance(rejected, vfa_pb2.CommandAck) and rejected.reason.startswith(f"value: {spec.quantity}")
    too_high = spec.maximum + (spec.maximum - spec.minimum) + 1.0
    path = tmp_path / "bad.toml"
    path.write_text(f'[scenario]\nname = "x"\nduration_s = 2.0\n[trim]\neta_deg = 10.0\n'
                    f'[[commands]]\ntime_s = 1.0\n{spec.scenario_key} = {too_high!r}\n')
    with pytest.raises(ScenarioError, match=spec.scenario_key):
        load_scenario(path)
