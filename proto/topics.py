"""Zenoh key expressions of the VFA SITL service and their payload types (the command channels and
their limits: ``proto/channels.py``).

This module is the one place where a key expression and the message type it carries are defined;
every process imports them from here. Payloads are the protobuf messages of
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
``vfa/fsw/command_cancel``    CancelReply          vfa-fsw     one per cancel query
``vfa/fsw/config``            FswConfig            vfa-fsw     once, before the first control step
============================  ===================  ==========  ==========================

Queries (answered by the flight software, ``fsw/command_server.py``):

- ``vfa/fsw/cmd``: payload ``Command``, one reply ``CommandAck``.
- ``vfa/fsw/status``: empty payload, one reply ``Status``.
- ``vfa/fsw/pending``: empty payload, one reply ``PendingCommands`` (issue 25, item 4).
- ``vfa/fsw/cancel``: payload ``CancelRequest``, one reply ``CancelReply`` (issue 25, item 4).
"""

from __future__ import annotations

from dataclasses import dataclass

from google.protobuf.message import Message

from proto.controller_modes import CONTROLLER_MODE_REGISTRY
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
PENDING_KEY = "vfa/fsw/pending"
CANCEL_KEY = "vfa/fsw/cancel"
COMMAND_CANCEL_KEY = "vfa/fsw/command_cancel"
FSW_CONFIG_KEY = "vfa/fsw/config"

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
    Topic(COMMAND_CANCEL_KEY, vfa_pb2.CancelReply, "vfa-fsw", "every cancel request and the commands it removed"),
    Topic(FSW_CONFIG_KEY, vfa_pb2.FswConfig, "vfa-fsw",
          "the flight software's run configuration, once before its first step (vfa-fsw replay)"),
)

TOPIC_BY_KEY: dict[str, Topic] = {topic.key: topic for topic in TOPICS}


def topic_for_key(key: str) -> Topic | None:
    """The topic published on ``key`` (exact key expression), or None if the key is not defined."""
    return TOPIC_BY_KEY.get(key)


# --- controller modes on the wire (the vfa.ControllerMode enum) -------------------------------
# The command channels and their limits are in proto/channels.py.

# The values are the registry's (proto.controller_modes); tests/test_proto_controller_modes.py holds them
# equal to the vfa.ControllerMode enum. A reader of a log shows 0 (UNSPECIFIED) as "unspecified".
CONTROLLER_MODE_BY_NAME: dict[str, int] = {mode.name: mode.protobuf_value for mode in CONTROLLER_MODE_REGISTRY}
CONTROLLER_MODE_NAME_BY_VALUE: dict[int, str] = {value: name for name, value in CONTROLLER_MODE_BY_NAME.items()}
