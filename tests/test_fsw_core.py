"""fsw/core.py: the flight-software core (no I/O): command application, set-points, watchdog and
failsafe with their events and counters, the table's command limits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fsw.command_queue import AcceptedCommand, validate_command
from fsw.control.flight_controller import ControllerConfig, Measurement
from fsw.core import CoreConfigError, FlightSoftwareCore
from proto.channels import CHANNEL_ETA, CommandLimits
from proto.generated import vfa_pb2


def _accepted(channel: str, **fields: object) -> AcceptedCommand:
    outcome = validate_command(vfa_pb2.Command(channel=channel, **fields))
    assert isinstance(outcome, AcceptedCommand), outcome
    return outcome


def _core(points, **kwargs) -> FlightSoftwareCore:
    return FlightSoftwareCore(points, ControllerConfig(engine="python"), failsafe_periods=3, **kwargs)


def _sample(points) -> Measurement:
    return Measurement(0.0, points[len(points) // 2].eta_rad, 0.0)


def test_commands_apply_in_order_with_their_events(small_points) -> None:
    core = _core(small_points)
    commands = [_accepted("az", value=-1.0), _accepted("mode", mode="rd1"), _accepted("mode", mode="rd1"),
                _accepted("adaptation", adaptation="freeze"), _accepted("eta", value=math.radians(10.0))]
    result = core.cycle(0, _sample(small_points), commands)
    assert core.setpoints.az_cmd == -1.0 and core.setpoints.eta_cmd == math.radians(10.0)
    assert core.controller.mode == "rd1" and not core.setpoints.adaptation_enabled and core.adaptation_frozen
    codes = [event.code for event in result.events]
    assert codes.count("mode.change") == 1                     # the second rd1 changes nothing
    assert codes.count("command.applied") == 5 and "adaptation.freeze" in codes
    assert core.counters.commands_applied == 5 and core.counters.steps == 1 and core.counters.samples_used == 1
    assert result.output.telemetry.adapting is False           # frozen by the command
    assert core.cycle(10_000, _sample(small_points)).events == ()


def test_first_measured_eta_becomes_the_command_unless_given(small_points) -> None:
    core = _core(small_points)
    assert core.setpoints.eta_cmd is None
    core.cycle(0, Measurement(0.0, 0.171, 0.0))
    assert core.setpoints.eta_cmd == 0.171
    given = _core(small_points, eta_cmd=0.17)
    given.cycle(0, Measurement(0.0, 0.171, 0.0))
    assert given.setpoints.eta_cmd == 0.17


def test_watchdog_holds_then_fails_safe_then_recovers(small_points) -> None:
    core = _core(small_points)
    first = core.cycle(0, _sample(small_points))
    held = core.cycle(10_000, None)
    np.testing.assert_array_equal(held.surfaces, first.surfaces)     # period 1 without a sample: hold
    assert core.cycle(20_000, None).events == ()                       # period 2: hold
    entered = core.cycle(30_000, None)                                # period 3 = failsafe_periods
    assert core.failsafe and [e.code for e in entered.events] == ["failsafe.enter"]
    assert "no sensor sample for 3 control periods (30 ms)" in core.failsafe_reason
    assert entered.output.telemetry.failsafe
    core.cycle(40_000, None)
    back = core.cycle(50_000, _sample(small_points))
    assert not core.failsafe and [e.code for e in back.events] == ["failsafe.exit"] and core.failsafe_reason == ""
    c = core.counters
    assert (c.steps, c.samples_used, c.steps_without_sample) == (6, 2, 4)
    assert (c.failsafe_entries, c.failsafe_exits, c.failsafe_steps) == (1, 1, 2)


def test_eta_limits_are_narrowed_to_the_table(small_points) -> None:
    core = _core(small_points)
    etas = [math.degrees(p.eta_rad) for p in small_points]
    assert core.limits.of(CHANNEL_ETA) == (max(8.0, min(etas)), min(14.0, max(etas)))
    outside = CommandLimits({CHANNEL_ETA: (max(etas) + 1.0, max(etas) + 2.0)})
    with pytest.raises(CoreConfigError, match="dihedral range"):
        _core(small_points, base_limits=outside)


def test_the_process_stays_a_shell_around_the_core() -> None:
    """Issue 9, "Done when": ``FlightSoftwareProcess`` is the link, the clock, the rate groups and
    publishing, under 250 lines; what the flight software decides (commands, set-points, failsafe)
    is the core's, so the process neither validates nor applies a command nor sets a set-point."""
    import ast
    from pathlib import Path

    import fsw.flight_software

    source = Path(fsw.flight_software.__file__).read_text(encoding="utf-8")
    tree = ast.parse(source)
    [process] = [node for node in tree.body if isinstance(node, ast.ClassDef) and node.name == "FlightSoftwareProcess"]
    lines = process.end_lineno - process.lineno + 1
    assert lines < 250, f"FlightSoftwareProcess is {lines} lines: move what is not link, clock or publishing out"
    names = {node.attr for node in ast.walk(process) if isinstance(node, ast.Attribute)} | {
        node.id for node in ast.walk(process) if isinstance(node, ast.Name)}
    assert not names & {"validate_command", "setpoints", "apply", "set_mode", "_handlers"}, names & {
        "validate_command", "setpoints", "apply", "set_mode", "_handlers"}


def test_compiled_periods_are_counted_as_cycles_would_count_them(small_points) -> None:
    """The compiled in-process engine hands its periods back to the core (sitl.run.compiled_loop)."""
    core, reference = _core(small_points), _core(small_points)
    assert not core.can_compile_next_period()                 # before the first sample
    core.cycle(0, _sample(small_points))
    reference.cycle(0, _sample(small_points))
    assert core.can_compile_next_period()
    later = [reference.cycle(10_000 * k, _sample(small_points)) for k in range(1, 4)]
    core.record_compiled_periods(3, _sample(small_points), later[-1].output)
    assert core.counters == reference.counters
    assert core.watchdog.last_output is later[-1].output and core.missed_samples == 0
    core.cycle(40_000, None)                                    # a missed sample ends compiled flight
    assert not core.can_compile_next_period()
    rd1 = FlightSoftwareCore(small_points, ControllerConfig(mode="rd1", engine="python"), failsafe_periods=3)
    rd1.cycle(0, _sample(small_points))
    assert rd1.can_compile_next_period()                       # rd1 is compiled too (issue 26, item 5)


def test_adaptation_frozen_is_decided_once(small_points) -> None:
    core = _core(small_points)
    adapting = core.cycle(0, _sample(small_points)).output.telemetry
    assert adapting.adapting and not core.adaptation_frozen_for(adapting)
    core.apply(_accepted("adaptation", adaptation="freeze"), 10_000)
    assert core.adaptation_frozen and core.adaptation_frozen_for(adapting)
    core.apply(_accepted("adaptation", adaptation="resume"), 20_000)
    core.apply(_accepted("mode", mode="baseline"), 20_000)
    assert not core.adaptation_frozen and core.adaptation_frozen_for(adapting)   # the baseline does not adapt
