"""The controller-mode registry (proto.controller_modes, project issue 26, item 4): its encodings agree
with the protobuf enum and the MAVLink endpoint, unknown names and values fail loudly, and every mode in
it is picked up by the generic users (the command channel, telemetry, the ground-station parameter) and
flies on both engines."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from fsw.control.flight_controller import Commands, ControllerConfig, FlightController, Measurement
from proto import controller_modes
from proto.channels import CHANNEL_BY_NAME, CHANNEL_MODE, CONTROLLER_MODES
from proto.controller_modes import (
    CONTROLLER_MODE_REGISTRY,
    UnknownControllerMode,
    controller_mode,
    mode_by_custom_mode,
    mode_by_protobuf_value,
)
from proto.generated import vfa_pb2
from proto.topics import CONTROLLER_MODE_BY_NAME, CONTROLLER_MODE_NAME_BY_VALUE


def test_every_mode_has_the_protobuf_value_its_name_says():
    enum = vfa_pb2.ControllerMode
    for mode in CONTROLLER_MODE_REGISTRY:
        assert enum.Name(mode.protobuf_value) == f"CONTROLLER_MODE_{mode.name.upper()}", mode
        assert mode_by_protobuf_value(mode.protobuf_value) is mode
        assert mode_by_custom_mode(mode.mavlink_custom_mode) is mode
        assert controller_mode(mode.name) is mode
    # every enum value but UNSPECIFIED is a mode of the registry
    assert sorted(v for v in enum.values() if v != 0) == sorted(m.protobuf_value for m in CONTROLLER_MODE_REGISTRY)
    assert CONTROLLER_MODE_BY_NAME == {m.name: m.protobuf_value for m in CONTROLLER_MODE_REGISTRY}
    assert set(CONTROLLER_MODE_NAME_BY_VALUE) == {m.protobuf_value for m in CONTROLLER_MODE_REGISTRY}


def test_the_mode_channel_takes_exactly_the_registry_s_modes():
    assert CONTROLLER_MODES == tuple(m.name for m in CONTROLLER_MODE_REGISTRY)
    assert CHANNEL_BY_NAME[CHANNEL_MODE].choices == CONTROLLER_MODES


@pytest.mark.parametrize("lookup, value", [(controller_mode, "rd3"), (controller_mode, None),
                                           (mode_by_protobuf_value, 0), (mode_by_protobuf_value, 99),
                                           (mode_by_custom_mode, -1),
                                           (mode_by_custom_mode,   # one past the registry's (a new mode moves it)
                                            1 + max(m.mavlink_custom_mode for m in CONTROLLER_MODE_REGISTRY))])
def test_unknown_names_and_values_fail_loudly(lookup, value):
    with pytest.raises(UnknownControllerMode, match=repr(value).replace("(", r"\(")):
        lookup(value)


def test_a_broken_registry_fails_at_import():
    """The check the module runs on itself at import (a bad edit of the registry fails at once)."""
    controller_modes._check_registry(CONTROLLER_MODE_REGISTRY)
    twin = replace(CONTROLLER_MODE_REGISTRY[0], name="twin")          # the same protobuf value twice
    with pytest.raises(AssertionError, match="share a protobuf_value"):
        controller_modes._check_registry((*CONTROLLER_MODE_REGISTRY, twin))
    bad_law = replace(CONTROLLER_MODE_REGISTRY[0], law="rd9")
    with pytest.raises(AssertionError, match="law 'rd9'"):
        controller_modes._check_registry((bad_law, *CONTROLLER_MODE_REGISTRY[1:]))
    unspecified = replace(CONTROLLER_MODE_REGISTRY[0], protobuf_value=0)
    with pytest.raises(AssertionError, match="UNSPECIFIED"):
        controller_modes._check_registry((unspecified, *CONTROLLER_MODE_REGISTRY[1:]))


def test_telemetry_refuses_a_mode_the_registry_does_not_have(small_points):
    """Before issue 26 an unknown mode went out as UNSPECIFIED (``.get(mode, 0)``); now the controller
    cannot hold one, and telemetry encodes the registry's value."""
    from fsw.core import FlightSoftwareCore
    from fsw.telemetry import status

    core = FlightSoftwareCore(small_points, ControllerConfig(), failsafe_periods=3)
    assert status(core).mode == vfa_pb2.CONTROLLER_MODE_RD2
    with pytest.raises(UnknownControllerMode, match="rd3"):
        core.controller.mode = "rd3"    # the controller holds its mode as the registry's entry
    assert status(core).mode == vfa_pb2.CONTROLLER_MODE_RD2


@pytest.mark.slow   # the compiled kernels: a cold numba cache compiles them first
@pytest.mark.parametrize("mode", CONTROLLER_MODES)
def test_every_mode_flies_on_both_engines_and_adapts_as_the_registry_says(small_points, mode):
    entry = controller_mode(mode)
    runs = {}
    for engine in ("python", "compiled"):
        controller = FlightController(small_points, ControllerConfig(mode=mode, engine=engine))
        start = controller.adaptation_norms()
        outputs = []
        for k in range(60):
            measurement = Measurement(0.02 * math.sin(0.3 * k), float(small_points[2].trim_state[5]), 0.5)
            outputs.append(controller.step(measurement, Commands(-1.0, float(small_points[2].trim_state[5]),
                                                                 True)).surfaces)
        end = controller.adaptation_norms()
        assert controller.law == entry.law
        moved = not math.isclose(start.lambda_norm, end.lambda_norm, rel_tol=0, abs_tol=1e-15) or \
            not math.isclose(start.psi1_norm, end.psi1_norm, rel_tol=0, abs_tol=1e-15)
        assert moved == entry.adapts, (mode, engine, start, end)
        runs[engine] = np.array(outputs)
    scale = float(np.max(np.abs(runs["python"])))
    assert float(np.max(np.abs(runs["compiled"] - runs["python"]))) <= 1e-9 * scale, mode


@pytest.mark.slow   # the compiled kernels
@pytest.mark.parametrize("law", sorted({m.law for m in CONTROLLER_MODE_REGISTRY}))
def test_each_law_holds_its_estimates_on_both_engines_when_its_mode_does_not_adapt(small_points, law):
    """A mode that does not adapt holds its law's estimates on both engines, whatever the law (the
    walk-through of docs/design.md found the rd1 kernel adapting a non-adapting rd1 mode: its step did not
    take the mode's ``adapts``). The registry has no such rd1 mode, so the entry is one built for the test."""
    entry = replace(next(m for m in CONTROLLER_MODE_REGISTRY if m.law == law), adapts=False)
    for engine in ("python", "compiled"):
        controller = FlightController(small_points, ControllerConfig(mode=entry.name, engine=engine))
        controller._mode_entry = entry   # the registry's mode of this law, not adapting (built for the test)
        start = controller.adaptation_norms()
        for k in range(60):
            measurement = Measurement(0.02 * math.sin(0.3 * k), float(small_points[2].trim_state[5]), 0.5)
            controller.step(measurement, Commands(-1.0, float(small_points[2].trim_state[5]), True))
        assert controller.adaptation_norms() == start, (law, engine)
