"""Server side of the ground-command contract: validation, acknowledgement, hand-off to the control loop.

Contract (docs/sitl-contracts.md; key expressions in ``proto/topics.py``, the channels, their units
and limits in the registry ``proto/channels.py``):

- A ground command is a Zenoh query on ``vfa/fsw/cmd`` whose payload is a serialized
  ``vfa.Command``; the flight software answers exactly one ``vfa.CommandAck``: accepted, with
  the simulation time of the first control step that applies it, or rejected with a reason that
  names the field and the value. A rejected command is never applied.
- A query on ``vfa/fsw/status`` (empty payload) is answered with a ``vfa.Status``.
- Every acknowledgement is also published on ``vfa/fsw/command_ack`` so the log records it.

Use from the flight software::

    server = CommandServer(session, next_step_sim_time_us=lambda: scheduler.next_step_time_us,
                           status=build_status_snapshot, limits=limits)
    ...
    for command in server.take_due(step_sim_time_us):   # in the control step: never blocks
        apply(command)
    ...
    server.close()

The queryable callbacks run on Zenoh threads. The two callbacks the flight software gives
(``next_step_sim_time_us`` and ``status``) are called there: they must be quick and thread-safe
(read values the control loop publishes, e.g. an int or a prebuilt message, do not take locks
the control step holds for long). Accepted commands reach the control loop through a bounded
queue: when it is full the command is rejected, the query thread never waits for the loop and
the loop never waits for a query.
"""

from __future__ import annotations

import math
import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass, replace

import zenoh
from google.protobuf import unknown_fields
from google.protobuf.message import DecodeError

from proto.channels import (
    CHANNEL_BY_NAME,
    CHANNEL_NAMES,
    COMMAND_FIELDS,
    DEFAULT_COMMAND_LIMITS,
    FIELD_VALUE,
    CommandChannel,
    CommandLimits,
)
from proto.generated import vfa_pb2
from proto.topics import COMMAND_ACK_KEY, COMMAND_KEY, STATUS_KEY, TOPIC_BY_KEY
from proto.zenoh_session import TopicPublisher, encoding_for

DEFAULT_MAX_PENDING = 64
FSW_PROCESS_NAME = "vfa-fsw"


@dataclass(frozen=True)
class AcceptedCommand:
    """A validated ground command.

    ``value`` is what the channel carries (``proto.channels``): a number in the channel's wire unit
    (A_z in ft/s^2, eta in rad, ...) or a choice (``baseline``/``rd1``/``rd2`` for ``mode``,
    ``freeze``/``resume`` for ``adaptation``). ``command_id`` and ``effective_sim_time_us`` are
    assigned by the ``CommandServer`` that accepted it (0 and the requested time straight out of
    ``validate_command``).
    """

    channel: str
    value: float | str
    requested_sim_time_us: int
    origin: str
    command_id: int = 0
    effective_sim_time_us: int = 0

    @property
    def spec(self) -> CommandChannel:
        return CHANNEL_BY_NAME[self.channel]

    def describe(self) -> str:
        """Human-readable summary, e.g. ``A_z command -1 ft/s^2``."""
        spec = self.spec
        if spec.numeric:
            return f"{spec.quantity} {spec.from_wire(float(self.value)):g} {spec.unit}"
        return f"{spec.quantity} {self.value}"


def rejection(reason: str, command: vfa_pb2.Command | None = None) -> vfa_pb2.CommandAck:
    """A rejecting acknowledgement (``accepted`` false, ``reason`` set)."""
    ack = vfa_pb2.CommandAck(accepted=False, reason=reason)
    if command is not None:
        ack.command.CopyFrom(command)
    return ack


def _format_number(value: float) -> str:
    return f"{value:g}"


def parse_command(payload: bytes | bytearray | memoryview) -> vfa_pb2.Command | vfa_pb2.CommandAck:
    """The ``vfa.Command`` in ``payload``, or a rejection saying why it is not one."""
    data = bytes(payload)
    if not data:
        return rejection("payload: empty, expected a serialized vfa.Command")
    try:
        command = vfa_pb2.Command.FromString(data)
    except DecodeError as error:
        return rejection(f"payload: not a vfa.Command ({len(data)} bytes): {error}")
    unknown = sorted({field.field_number for field in unknown_fields.UnknownFieldSet(command)})
    if unknown:
        # a known field with the wrong wire type also lands here: a payload of another type
        return rejection(
            f"payload: not a vfa.Command ({len(data)} bytes): unknown or mistyped field numbers "
            f"{', '.join(map(str, unknown))}",
            command,
        )
    return command


def validate_command(
    command: vfa_pb2.Command | bytes | bytearray | memoryview,
    limits: CommandLimits = DEFAULT_COMMAND_LIMITS,
) -> AcceptedCommand | vfa_pb2.CommandAck:
    """Validate a ground command against ``limits``.

    Returns an ``AcceptedCommand`` (``command_id`` 0, effective time = the requested one), or a
    rejecting ``vfa.CommandAck`` whose reason starts with the offending field, e.g.
    ``value: A_z command 7 ft/s^2 outside [-2.5, 2.5] ft/s^2``. Checks: the payload parses, the
    channel is known, the channel's own field is present and valid (finite and within limits,
    or a known name), and the fields of the other channels are empty.
    """
    if not isinstance(command, vfa_pb2.Command):
        parsed = parse_command(command)
        if isinstance(parsed, vfa_pb2.CommandAck):
            return parsed
        command = parsed

    def reject(reason: str) -> vfa_pb2.CommandAck:
        return rejection(reason, command)

    name = command.channel
    spec = CHANNEL_BY_NAME.get(name)
    if spec is None:
        return reject(f"channel: unknown channel {name!r} (expected one of {', '.join(CHANNEL_NAMES)})")
    carried: float | str | None = None
    for field in COMMAND_FIELDS:   # the channel's own field valid, the others empty
        if field == spec.field:
            outcome = _check_own_field(command, spec, limits)
            if isinstance(outcome, str):
                return reject(outcome)
            carried = outcome[0]
        elif field == FIELD_VALUE and command.HasField("value"):
            return reject(f"value: not used by channel {name}, got {_format_number(command.value)}")
        elif field != FIELD_VALUE and getattr(command, field):
            return reject(f"{field}: not used by channel {name}, got {getattr(command, field)!r}")
    assert carried is not None
    return AcceptedCommand(channel=name, value=carried, requested_sim_time_us=command.apply_at_sim_time_us,
                           origin=command.origin, effective_sim_time_us=command.apply_at_sim_time_us)


def _check_own_field(command: vfa_pb2.Command, spec: CommandChannel,
                     limits: CommandLimits) -> tuple[float | str] | str:
    """(the value,) of the channel's own field, or the rejection reason (naming field and value)."""
    if not spec.numeric:
        choice = getattr(command, spec.field)
        if choice not in spec.choices:
            return (f"{spec.field}: unknown {spec.choice_label} {choice!r} "
                    f"(expected one of {', '.join(spec.choices)})")
        return (choice,)
    if not command.HasField("value"):
        return f"value: channel {spec.name} needs a value ({spec.quantity} in {spec.wire_unit}), got none"
    value = command.value
    if not math.isfinite(value):
        return f"value: {spec.quantity} {value} is not a finite number"
    low, high = limits.of(spec.name)
    wire_low, wire_high = limits.wire_bounds(spec.name)
    if not wire_low <= value <= wire_high:
        shown = (f"{_format_number(value)} {spec.unit}" if spec.wire_per_unit == 1.0 else
                 f"{value:.6g} {spec.wire_unit} ({spec.from_wire(value):.6g} {spec.unit})")
        return (f"value: {spec.quantity} {shown} outside [{_format_number(low)}, {_format_number(high)}] "
                f"{spec.unit}")
    return (float(value),)


class CommandServer:
    """Answers ``vfa/fsw/cmd`` and ``vfa/fsw/status`` queries and queues accepted commands.

    :param session: an open Zenoh session (the server declares queryables and a publisher on it).
    :param next_step_sim_time_us: returns the simulation time (us) of the next control step; a
        command takes effect at ``max(requested time, next step)``. Called on a Zenoh thread.
    :param status: returns the current ``vfa.Status`` (a snapshot); the server fills in
        ``process`` when empty and its own command counters. None: status queries get an error
        reply. Called on a Zenoh thread.
    :param limits: command limits (``proto.topics.CommandLimits``).
    :param extra_check: optional state-dependent check: returns a rejection reason (naming the
        field and value) or None to accept; called on a Zenoh thread after the limits passed.
    :param max_pending: capacity of the queue to the control loop; a command arriving when it is
        full is rejected.
    :param publish_acks: also publish every acknowledgement on ``vfa/fsw/command_ack``.
    """

    def __init__(
        self,
        session: zenoh.Session,
        next_step_sim_time_us: Callable[[], int],
        status: Callable[[], vfa_pb2.Status] | None = None,
        limits: CommandLimits = DEFAULT_COMMAND_LIMITS,
        extra_check: Callable[[AcceptedCommand], str | None] | None = None,
        max_pending: int = DEFAULT_MAX_PENDING,
        publish_acks: bool = True,
    ) -> None:
        if max_pending < 1:
            raise ValueError(f"max_pending: expected at least 1, got {max_pending}")
        self.limits = limits
        self._next_step_sim_time_us = next_step_sim_time_us
        self._status = status
        self._extra_check = extra_check
        self._max_pending = max_pending
        self._queue: queue.Queue[AcceptedCommand] = queue.Queue(maxsize=max_pending)
        self._scheduled: list[AcceptedCommand] = []  # owned by the control-loop thread
        self._lock = threading.Lock()
        self._next_command_id = 1
        self._ack_seq = 0
        self._status_seq = 0
        self.accepted_count = 0
        self.rejected_count = 0
        self._ack_publisher = TopicPublisher(session, TOPIC_BY_KEY[COMMAND_ACK_KEY]) if publish_acks else None
        self._command_queryable = session.declare_queryable(COMMAND_KEY, self._on_command_query)
        self._status_queryable = session.declare_queryable(STATUS_KEY, self._on_status_query)
        self._closed = False

    # --- query side (Zenoh threads) ------------------------------------------------------------

    def handle_command_payload(self, payload: bytes | bytearray | memoryview) -> vfa_pb2.CommandAck:
        """Validate, accept or reject one command payload; the acknowledgement to answer with.

        The same path the queryable uses; callable directly (e.g. by an in-process launcher).
        """
        try:
            next_step_us = int(self._next_step_sim_time_us())
        except Exception as error:  # the fsw's callback failed: refuse rather than guess a time
            ack = rejection(f"server: simulation time unavailable ({type(error).__name__}: {error})")
            return self._finish_ack(ack, 0)
        outcome = validate_command(payload, self.limits)
        if isinstance(outcome, vfa_pb2.CommandAck):
            return self._finish_ack(outcome, next_step_us)
        if self._extra_check is not None:
            reason = self._extra_check(outcome)
            if reason:
                return self._finish_ack(rejection(reason, _command_message(outcome)), next_step_us)
        with self._lock:
            command_id = self._next_command_id
            accepted = replace(
                outcome,
                command_id=command_id,
                effective_sim_time_us=max(outcome.requested_sim_time_us, next_step_us),
            )
            try:
                self._queue.put_nowait(accepted)
            except queue.Full:
                ack = rejection(
                    f"queue: {self._max_pending} commands already pending for the control loop, try again",
                    _command_message(outcome),
                )
            else:
                self._next_command_id += 1
                ack = vfa_pb2.CommandAck(
                    accepted=True, effective_sim_time_us=accepted.effective_sim_time_us, command_id=command_id
                )
                ack.command.CopyFrom(_command_message(outcome))
        return self._finish_ack(ack, next_step_us)

    def _finish_ack(self, ack: vfa_pb2.CommandAck, next_step_us: int) -> vfa_pb2.CommandAck:
        with self._lock:
            ack.sim_time_us = next_step_us
            ack.seq = self._ack_seq
            self._ack_seq = (self._ack_seq + 1) % 2**32
            if ack.accepted:
                self.accepted_count += 1
            else:
                self.rejected_count += 1
        return ack

    def _on_command_query(self, query: zenoh.Query) -> None:
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            ack = self.handle_command_payload(payload)
        except Exception as error:  # never let a bad query kill the Zenoh callback thread
            ack = self._finish_ack(rejection(f"server: internal error ({type(error).__name__}: {error})"), 0)
        query.reply(COMMAND_KEY, ack.SerializeToString(), encoding=encoding_for(vfa_pb2.CommandAck))
        if self._ack_publisher is not None:
            published = vfa_pb2.CommandAck()
            published.CopyFrom(ack)
            self._ack_publisher.publish(published)  # renumbers seq per key; the reply keeps its own

    def status_snapshot(self) -> vfa_pb2.Status:
        """The status to answer with: the fsw's snapshot plus the server's command counters."""
        if self._status is None:
            raise LookupError("status: the flight software gave no status callback")
        snapshot = self._status()
        status = vfa_pb2.Status()
        status.CopyFrom(snapshot)
        if not status.process:
            status.process = FSW_PROCESS_NAME
        with self._lock:
            status.commands_accepted = self.accepted_count
            status.commands_rejected = self.rejected_count
            status.pending_commands = self._queue.qsize() + len(self._scheduled)
            status.seq = self._status_seq  # status replies are numbered by the server
            self._status_seq = (self._status_seq + 1) % 2**32
        return status

    def _on_status_query(self, query: zenoh.Query) -> None:
        try:
            status = self.status_snapshot()
        except Exception as error:
            query.reply_err(f"status unavailable: {type(error).__name__}: {error}")
            return
        query.reply(STATUS_KEY, status.SerializeToString(), encoding=encoding_for(vfa_pb2.Status))

    # --- control-loop side ---------------------------------------------------------------------

    def drain(self) -> list[AcceptedCommand]:
        """Every accepted command not handed out yet, in acceptance order, whatever its time.

        Never blocks. Call from one thread only (the control loop).
        """
        drained = self._scheduled
        self._scheduled = []
        while True:
            try:
                drained.append(self._queue.get_nowait())
            except queue.Empty:
                break
        drained.sort(key=lambda command: command.command_id)
        return drained

    def take_due(self, sim_time_us: int) -> list[AcceptedCommand]:
        """Accepted commands whose effective time is at or before ``sim_time_us``, oldest first.

        Commands scheduled later stay until their step. Never blocks. Call from one thread only
        (the control loop), once per control step with the step's simulation time.
        """
        pending = self.drain()
        due = [command for command in pending if command.effective_sim_time_us <= sim_time_us]
        self._scheduled = [command for command in pending if command.effective_sim_time_us > sim_time_us]
        due.sort(key=lambda command: (command.effective_sim_time_us, command.command_id))
        return due

    def close(self) -> None:
        """Undeclare the queryables and the acknowledgement publisher."""
        if self._closed:
            return
        self._closed = True
        self._command_queryable.undeclare()
        self._status_queryable.undeclare()
        if self._ack_publisher is not None:
            self._ack_publisher.close()

    def __enter__(self) -> CommandServer:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


def _command_message(command: AcceptedCommand) -> vfa_pb2.Command:
    message = vfa_pb2.Command(channel=command.channel, origin=command.origin,
                              apply_at_sim_time_us=command.requested_sim_time_us)
    setattr(message, command.spec.field, command.value)
    return message
