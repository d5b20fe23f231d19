"""The registry of controller modes: one entry per mode, the one place a mode is defined (project issue
26, item 4; docs/design.md, "Adding a controller mode").

A mode has three encodings, all here: its name (the ground command ``vfa.Command.mode``, scenario files,
``--controller``), its protobuf value (the ``vfa.ControllerMode`` enum of ``proto/vfa.proto`` in
``vfa.Control`` and ``vfa.Status``), and its MAVLink custom mode (``HEARTBEAT.custom_mode`` and the
``VFA_MODE`` parameter of the ground-station endpoint, ``fsw.gcs``). Per mode it also says which law
flies it (``fsw.control.flight_controller``: the relative-degree-two law of seed eqs. (16)-(35), or
the relative-degree-one law of control-design.md, "Relative-degree-one adaptive controller"), whether
that law adapts (the baseline is the rd2 law with adaptation off: control-design.md, "Baseline") and
whether the compiled engine flies it (``fsw.control.kernels``).

Unknown names and values fail loudly (:class:`UnknownControllerMode`): nothing is published as
UNSPECIFIED by accident. This module imports nothing but the standard library, so the command-line flags
and the validators read it without loading protobuf or the controller. tests/test_proto_controller_modes.py
checks the registry against the protobuf enum and flies every mode on both engines.
"""

from __future__ import annotations

from dataclasses import dataclass

LAW_RD2 = "rd2"     # seed eqs. (16)-(35): CRM, filters, Psi_Lambda and Psi_m (control-design.md, "rd2")
LAW_RD1 = "rd1"     # control-design.md, "Relative-degree-one adaptive controller": [Lambda; Psi]
LAWS: tuple[str, ...] = (LAW_RD2, LAW_RD1)


class UnknownControllerMode(ValueError):
    """A controller-mode name or value that the registry does not have."""


@dataclass(frozen=True)
class ControllerMode:
    """One controller mode."""

    name: str                   # vfa.Command.mode, scenario `controller`, --controller
    protobuf_value: int         # vfa.ControllerMode (proto/vfa.proto); 0 is UNSPECIFIED, never a mode
    mavlink_custom_mode: int    # HEARTBEAT.custom_mode and the VFA_MODE parameter (fsw.gcs)
    law: str                    # LAWS: which law's state and equations fly it
    adapts: bool                # the law's estimates move (the baseline: False)
    compiled: bool              # fsw.control.kernels flies it (engine "compiled")
    description: str


CONTROLLER_MODE_REGISTRY: tuple[ControllerMode, ...] = (
    ControllerMode("baseline", 1, 0, LAW_RD2, adapts=False, compiled=True,
                   description="the LQR baseline with its CRM: the rd2 law with adaptation off"),
    ControllerMode("rd1", 2, 1, LAW_RD1, adapts=True, compiled=True,
                   description="the relative-degree-one adaptive controller (seed ref. [14])"),
    ControllerMode("rd2", 3, 2, LAW_RD2, adapts=True, compiled=True,
                   description="the relative-degree-two adaptive controller with a closed-loop reference "
                               "model (the seed's law)"),
)

CONTROLLER_MODES: tuple[str, ...] = tuple(mode.name for mode in CONTROLLER_MODE_REGISTRY)
_BY_NAME = {mode.name: mode for mode in CONTROLLER_MODE_REGISTRY}
_BY_PROTOBUF = {mode.protobuf_value: mode for mode in CONTROLLER_MODE_REGISTRY}
_BY_CUSTOM_MODE = {mode.mavlink_custom_mode: mode for mode in CONTROLLER_MODE_REGISTRY}


def _check_registry(registry: tuple[ControllerMode, ...]) -> None:
    """Each encoding names one mode, laws are known, 0 stays UNSPECIFIED (at import: a bad edit fails at once)."""
    for what in ("name", "protobuf_value", "mavlink_custom_mode"):
        if len({getattr(mode, what) for mode in registry}) != len(registry):
            raise AssertionError(f"proto.controller_modes: two modes share a {what}")
    for mode in registry:
        if mode.law not in LAWS:
            raise AssertionError(f"proto.controller_modes: mode {mode.name!r} has law {mode.law!r}, not one of {LAWS}")
        if mode.protobuf_value <= 0:
            raise AssertionError(f"proto.controller_modes: mode {mode.name!r}: protobuf value 0 is UNSPECIFIED")


_check_registry(CONTROLLER_MODE_REGISTRY)


def controller_mode(name: str) -> ControllerMode:
    """The mode called ``name``; :class:`UnknownControllerMode` naming it and the known ones otherwise."""
    try:
        return _BY_NAME[name]
    except (KeyError, TypeError):
        raise UnknownControllerMode(f"controller mode must be one of {CONTROLLER_MODES}, got {name!r}") from None


def mode_by_protobuf_value(value: int) -> ControllerMode:
    """The mode of a ``vfa.ControllerMode`` value (UNSPECIFIED, 0, is no mode)."""
    try:
        return _BY_PROTOBUF[value]
    except (KeyError, TypeError):
        raise UnknownControllerMode(f"vfa.ControllerMode {value!r} is no controller mode (known: "
                                    f"{sorted(_BY_PROTOBUF)})") from None


def mode_by_custom_mode(value: int) -> ControllerMode:
    """The mode of a MAVLink custom mode (``HEARTBEAT.custom_mode``, ``VFA_MODE``)."""
    try:
        return _BY_CUSTOM_MODE[value]
    except (KeyError, TypeError):
        raise UnknownControllerMode(f"MAVLink custom mode {value!r} is no controller mode (known: "
                                    f"{sorted(_BY_CUSTOM_MODE)})") from None
