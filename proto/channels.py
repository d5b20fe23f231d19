"""The registry of ground-command channels: one entry per channel (its ``vfa.Command`` field, units,
limits, description), the one place a channel is defined (docs/sitl-contracts.md, "Ground commands").

Every user of a channel reads it from here: the validator (``fsw.command_queue.validate_command``), the
flight-software core that applies it (``fsw.core``), ``vfa-ground step`` / ``vfa-ground play`` and
the scenario loader (``[[commands]]``). Adding a channel is an entry here and its handler in
``fsw.core.FlightSoftwareCore`` (the core refuses to start if a channel has no handler).

Units: a number travels on the wire in ``wire_unit`` (SI-like, what the controller uses: rad,
rad/s, ft/s^2); people and scenario files give it in ``unit`` (deg, deg/s, ft/s^2); ``wire_per_unit``
converts. Limits are inclusive and in ``unit``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from proto.controller_modes import CONTROLLER_MODES  # noqa: F401  (the registry of modes: its names, for the mode channel)

FIELD_VALUE = "value"            # optional double vfa.Command.value
FIELD_MODE = "mode"              # string vfa.Command.mode
FIELD_ADAPTATION = "adaptation"  # string vfa.Command.adaptation
COMMAND_FIELDS: tuple[str, ...] = (FIELD_VALUE, FIELD_MODE, FIELD_ADAPTATION)

ADAPTATION_FREEZE = "freeze"
ADAPTATION_RESUME = "resume"
ADAPTATION_ACTIONS: tuple[str, ...] = (ADAPTATION_FREEZE, ADAPTATION_RESUME)


@dataclass(frozen=True)
class CommandChannel:
    """One ground-command channel."""

    name: str                   # vfa.Command.channel
    field: str                  # the vfa.Command field that carries it (COMMAND_FIELDS)
    quantity: str               # what it sets, for messages: "A_z command"
    description: str
    scenario_key: str           # its key in a scenario's [[commands]] table
    unit: str = ""              # numeric channels: the unit people use
    wire_unit: str = ""         # ... and the unit on the wire
    wire_per_unit: float = 1.0  # wire value = wire_per_unit * value in unit
    minimum: float | None = None   # default limits, in unit
    maximum: float | None = None
    choices: tuple[str, ...] = ()  # choice channels: the accepted names
    choice_noun: str = ""          # ... and what one is called in messages (default: quantity)

    @property
    def numeric(self) -> bool:
        return self.field == FIELD_VALUE

    @property
    def choice_label(self) -> str:
        return self.choice_noun or self.quantity

    def to_wire(self, value_in_unit: float) -> float:
        return float(value_in_unit) * self.wire_per_unit   # exact when wire_per_unit is 1

    def from_wire(self, wire_value: float) -> float:
        return float(wire_value) / self.wire_per_unit


DEG = math.pi / 180.0

CHANNEL_AZ = "az"
CHANNEL_ETA = "eta"
CHANNEL_MODE = "mode"
CHANNEL_ADAPTATION = "adaptation"
CHANNEL_ETA_RATE = "eta_rate"
CHANNEL_SURFACE_LIMIT = "surface_limit"

#: The channels, in the order they are listed to users. The A_z and eta limits are what is
#: verified flyable: every accepted command, stepped from trim (and A_z from one limit to the other),
#: is flown by all three controllers at tau 1.5 and 4 s on the default scenario without leaving the
#: envelope (tests/test_sitl_flyable_commands.py).
CHANNELS: tuple[CommandChannel, ...] = (
    CommandChannel(CHANNEL_AZ, FIELD_VALUE, "A_z command", "normal acceleration command, deviation from trim",
                   scenario_key="az", unit="ft/s^2", wire_unit="ft/s^2", minimum=-2.5, maximum=2.5),
    CommandChannel(CHANNEL_ETA, FIELD_VALUE, "eta command", "dihedral command (absolute)",
                   scenario_key="eta_deg", unit="deg", wire_unit="rad", wire_per_unit=DEG, minimum=8.0, maximum=14.0),
    CommandChannel(CHANNEL_MODE, FIELD_MODE, "controller mode", "switch the controller (estimates of the mode "
                   "entered start nominal)", scenario_key="mode", choices=CONTROLLER_MODES),
    CommandChannel(CHANNEL_ADAPTATION, FIELD_ADAPTATION, "adaptation", "freeze or resume the adaptive laws",
                   scenario_key="adaptation", choices=ADAPTATION_ACTIONS, choice_noun="action"),
    CommandChannel(CHANNEL_ETA_RATE, FIELD_VALUE, "eta command rate",
                   "rate limit of the shaped dihedral command (trim reference and tracked eta)",
                   scenario_key="eta_rate_deg_s", unit="deg/s", wire_unit="rad/s", wire_per_unit=DEG,
                   minimum=0.05, maximum=1.0),
    CommandChannel(CHANNEL_SURFACE_LIMIT, FIELD_VALUE, "surface limit",
                   "position limit of the d_ao and d_ec commands (absolute, about zero); reduced authority",
                   scenario_key="surface_limit_deg", unit="deg", wire_unit="rad", wire_per_unit=DEG,
                   minimum=5.0, maximum=30.0),
)
CHANNEL_BY_NAME: dict[str, CommandChannel] = {channel.name: channel for channel in CHANNELS}
CHANNEL_NAMES: tuple[str, ...] = tuple(CHANNEL_BY_NAME)
CHANNEL_BY_SCENARIO_KEY: dict[str, CommandChannel] = {channel.scenario_key: channel for channel in CHANNELS}


def channel(name: str) -> CommandChannel:
    """The channel called ``name``; KeyError naming the known ones otherwise."""
    try:
        return CHANNEL_BY_NAME[name]
    except KeyError:
        raise KeyError(f"unknown command channel {name!r} (known: {', '.join(CHANNEL_NAMES)})") from None


class CommandLimitsError(ValueError):
    """A command-limit configuration is invalid; the message names the field and the value."""


@dataclass(frozen=True)
class CommandLimits:
    """Inclusive limits of the numeric channels, ``channel -> (minimum, maximum)`` in the channel's
    ``unit`` (A_z in ft/s^2, eta in deg). Channels not given keep the registry's defaults."""

    bounds: Mapping[str, tuple[float, float]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        merged: dict[str, tuple[float, float]] = {
            c.name: (float(c.minimum), float(c.maximum)) for c in CHANNELS
            if c.numeric and c.minimum is not None and c.maximum is not None}
        for name, pair in dict(self.bounds).items():
            known = CHANNEL_BY_NAME.get(name)
            if known is None or not known.numeric:
                numeric = ", ".join(c.name for c in CHANNELS if c.numeric)
                raise CommandLimitsError(f"{name}: not a numeric command channel (expected one of {numeric})")
            if not isinstance(pair, list | tuple) or len(pair) != 2:
                raise CommandLimitsError(f"{name}: expected [minimum, maximum], got {pair!r}")
            for value in pair:
                if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                    raise CommandLimitsError(f"{name}: expected finite numbers, got {pair!r}")
            if pair[0] > pair[1]:
                raise CommandLimitsError(f"{name}: minimum {pair[0]} is above maximum {pair[1]}")
            merged[name] = (float(pair[0]), float(pair[1]))
        object.__setattr__(self, "bounds", merged)

    def of(self, name: str) -> tuple[float, float]:
        """(minimum, maximum) of channel ``name`` in its unit."""
        return self.bounds[name]

    def wire_bounds(self, name: str) -> tuple[float, float]:
        """(minimum, maximum) of channel ``name`` in its wire unit."""
        spec = CHANNEL_BY_NAME[name]
        low, high = self.bounds[name]
        return spec.to_wire(low), spec.to_wire(high)

    def narrowed(self, name: str, minimum: float, maximum: float) -> CommandLimits:
        """These limits with channel ``name`` intersected with [minimum, maximum] (unit of the channel)."""
        low, high = self.bounds[name]
        return CommandLimits({**self.bounds, name: (max(low, minimum), min(high, maximum))})

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> CommandLimits:
        """Limits from a configuration table, e.g. TOML ``[command_limits] az = [-1, 1]``; an unknown
        channel or a bad value raises ``CommandLimitsError`` naming it."""
        return cls(dict(values))


DEFAULT_COMMAND_LIMITS = CommandLimits()
