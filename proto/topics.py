"""Zenoh key expressions of the VFA SITL service, their payload types, and the ground-command limits.

This module is the one place where a key expression, the message type it carries and a command
limit are defined; every process imports them from here. Payloads are the protobuf messages of
``proto/vfa.proto`` (``proto.generated.vfa_pb2``); every published message carries
``sim_time_us`` (field 1) and ``seq`` (field 2).

Publish/subscribe:

============================  ===================  ==========  ==========================
key expression                message              publisher   rate
============================  ===================  ==========  ==========================
``vfa/sim/truth``             Truth                vfa-sim     every simulator output step
``vfa/sim/event``             Event                vfa-sim     when something happens
``vfa/sim/link``              LinkStats            vfa-sim     ~1 Hz
``vfa/fsw/control``           ControlTelemetry     vfa-fsw     every control step
``vfa/fsw/adaptation``        Adaptation           vfa-fsw     every control step or slower
``vfa/fsw/timing``            Timing               vfa-fsw     ~1 Hz
``vfa/fsw/event``             Event                vfa-fsw     when something happens
``vfa/fsw/link``              LinkStats            vfa-fsw     ~1 Hz
``vfa/fsw/status``            Status               vfa-fsw     ~1 Hz (also a queryable)
``vfa/fsw/command_ack``       CommandAck           vfa-fsw     one per command query
============================  ===================  ==========  ==========================

Queries (answered by the flight software, ``fsw/commands.py``):

- ``vfa/fsw/cmd``: payload ``Command``, one reply ``CommandAck``.
- ``vfa/fsw/status``: empty payload, one reply ``Status``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from google.protobuf.message import Message

from proto.generated import vfa_pb2

KEY_PREFIX = "vfa"
ALL_KEYS = "vfa/**"

TRUTH_KEY = "vfa/sim/truth"
SIM_EVENT_KEY = "vfa/sim/event"
SIM_LINK_KEY = "vfa/sim/link"
CONTROL_KEY = "vfa/fsw/control"
ADAPTATION_KEY = "vfa/fsw/adaptation"
TIMING_KEY = "vfa/fsw/timing"
FSW_EVENT_KEY = "vfa/fsw/event"
FSW_LINK_KEY = "vfa/fsw/link"
STATUS_KEY = "vfa/fsw/status"
COMMAND_ACK_KEY = "vfa/fsw/command_ack"
COMMAND_KEY = "vfa/fsw/cmd"

PROTOBUF_ENCODING = "application/protobuf"
"""Zenoh encoding of every payload; the schema part is the message's full name (``vfa.Truth``)."""


@dataclass(frozen=True)
class Topic:
    """A published key expression and what it carries."""

    key: str
    message_type: type[Message]
    publisher: str
    description: str

    @property
    def schema_name(self) -> str:
        """Full protobuf name of the payload type, e.g. ``vfa.Truth``."""
        return self.message_type.DESCRIPTOR.full_name


TOPICS: tuple[Topic, ...] = (
    Topic(TRUTH_KEY, vfa_pb2.Truth, "vfa-sim", "plant truth: state, A_z, surfaces, faults"),
    Topic(SIM_EVENT_KEY, vfa_pb2.Event, "vfa-sim", "simulator events (faults, run start and end)"),
    Topic(SIM_LINK_KEY, vfa_pb2.LinkStats, "vfa-sim", "simulator MAVLink link counters"),
    Topic(CONTROL_KEY, vfa_pb2.ControlTelemetry, "vfa-fsw", "control step: measurements, commands, internals"),
    Topic(ADAPTATION_KEY, vfa_pb2.Adaptation, "vfa-fsw", "adaptive parameter norms and matrices"),
    Topic(TIMING_KEY, vfa_pb2.Timing, "vfa-fsw", "scheduler overruns and jitter per rate group"),
    Topic(FSW_EVENT_KEY, vfa_pb2.Event, "vfa-fsw", "flight-software events (failsafe, mode changes)"),
    Topic(FSW_LINK_KEY, vfa_pb2.LinkStats, "vfa-fsw", "flight-software MAVLink link counters"),
    Topic(STATUS_KEY, vfa_pb2.Status, "vfa-fsw", "flight-software status (also answered as a query)"),
    Topic(COMMAND_ACK_KEY, vfa_pb2.CommandAck, "vfa-fsw", "every ground command and its acknowledgement"),
)

TOPIC_BY_KEY: dict[str, Topic] = {topic.key: topic for topic in TOPICS}


def topic_for_key(key: str) -> Topic | None:
    """The topic published on ``key`` (exact key expression), or None if the key is not defined."""
    return TOPIC_BY_KEY.get(key)


# --- ground commands -------------------------------------------------------------------------

CHANNEL_AZ = "az"
CHANNEL_ETA = "eta"
CHANNEL_MODE = "mode"
CHANNEL_ADAPTATION = "adaptation"
COMMAND_CHANNELS: tuple[str, ...] = (CHANNEL_AZ, CHANNEL_ETA, CHANNEL_MODE, CHANNEL_ADAPTATION)

CONTROLLER_MODE_BY_NAME: dict[str, int] = {
    "baseline": vfa_pb2.CONTROLLER_MODE_BASELINE,
    "rd1": vfa_pb2.CONTROLLER_MODE_RD1,
    "rd2": vfa_pb2.CONTROLLER_MODE_RD2,
}
CONTROLLER_MODE_NAMES: tuple[str, ...] = tuple(CONTROLLER_MODE_BY_NAME)
CONTROLLER_MODE_NAME_BY_VALUE: dict[int, str] = {value: name for name, value in CONTROLLER_MODE_BY_NAME.items()}

ADAPTATION_FREEZE = "freeze"
ADAPTATION_RESUME = "resume"
ADAPTATION_ACTIONS: tuple[str, ...] = (ADAPTATION_FREEZE, ADAPTATION_RESUME)


class CommandLimitsError(ValueError):
    """A command-limit configuration is invalid; the message names the field and the value."""


@dataclass(frozen=True)
class CommandLimits:
    """Limits that a ground command is validated against (inclusive bounds).

    The A_z command is a deviation from trim in ft/s^2; the dihedral command is absolute and
    given here in degrees (commands carry radians). The defaults are what is verified flyable: every
    accepted command, stepped from trim (and A_z from one limit to the other), is flown by all three
    controllers at tau 1.5 and 4 s on the default scenario without leaving the envelope
    (tests/test_flyable_commands.py). A_z steps of +-3 or more leave it with some controller.
    """

    az_min_ft_s2: float = -2.5
    az_max_ft_s2: float = 2.5
    eta_min_deg: float = 8.0
    eta_max_deg: float = 14.0

    def __post_init__(self) -> None:
        for field in fields(self):
            value = getattr(self, field.name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise CommandLimitsError(f"{field.name}: expected a finite number, got {value!r}")
        if self.az_min_ft_s2 > self.az_max_ft_s2:
            raise CommandLimitsError(
                f"az_min_ft_s2: {self.az_min_ft_s2} is above az_max_ft_s2 {self.az_max_ft_s2}"
            )
        if self.eta_min_deg > self.eta_max_deg:
            raise CommandLimitsError(f"eta_min_deg: {self.eta_min_deg} is above eta_max_deg {self.eta_max_deg}")

    @property
    def eta_min_rad(self) -> float:
        """Lower dihedral command bound in rad."""
        return math.radians(self.eta_min_deg)

    @property
    def eta_max_rad(self) -> float:
        """Upper dihedral command bound in rad."""
        return math.radians(self.eta_max_deg)

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> CommandLimits:
        """Limits from a configuration table (e.g. a TOML ``[command_limits]`` section).

        Missing keys keep their defaults; an unknown key or a bad value raises
        ``CommandLimitsError`` naming it.
        """
        known = {field.name for field in fields(cls)}
        for name in values:
            if name not in known:
                raise CommandLimitsError(f"{name}: unknown command limit (expected one of {', '.join(sorted(known))})")
        return cls(**dict(values))


DEFAULT_COMMAND_LIMITS = CommandLimits()
