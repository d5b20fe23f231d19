"""Validation and the queue of ground commands (the flight software's side of the command contract,
docs/sitl-contracts.md section 3; the channels, their units and limits in ``proto/channels.py``).
No Zenoh here: the queryables that bring commands, pending lists and cancel requests in are
``fsw.command_server.CommandServer``, a ``CommandQueue`` with a Zenoh session; the in-process loop
and the benchmarks feed a queue directly (``handle_command_payload``).

- Validation: ``validate_command`` parses a ``vfa.Command`` payload and checks the channel, its
  own field (a finite value within the limits, or a known choice) and that the other channels'
  fields are empty; a rejection is a ``vfa.CommandAck`` whose reason names the field and the value.
  ``cancel_request_problem`` checks a ``vfa.CancelRequest`` the same way.
- The queue (``CommandQueue``): accepted commands wait for their control step, numbered, with the
  effective time their acknowledgement states. Bounds (project issue 10; docs/sitl-contracts.md
  section 3): at most ``max_pending`` accepted commands wait for their step, future ones included
  (default ``DEFAULT_MAX_PENDING``), and a command may ask for a time at most
  ``schedule_horizon_us`` after the next control step (default ``DEFAULT_SCHEDULE_HORIZON_US``). A
  command over either bound is rejected as a whole (reason ``queue: ...`` or
  ``apply_at_sim_time_us: ...``) and counted; nothing of it is queued. Pending commands sit in a
  heap ordered by (effective time, command id): ``take_due`` costs one look at the heap's head when
  nothing is due and O(log n) per due command, however many are pending. The query threads and the
  control loop share one lock, held only for a heap push or pop and the counters (microseconds):
  the query thread never waits for the loop's work, nor the loop for a query's validation.
  Cancelling one command (issue 25, item 4) finds it in the heap (at most ``max_pending`` entries)
  and restores the heap under the same lock; cancelling all swaps the heap for an empty one; the
  replies' messages are built after the lock is released. A cancelled command is never applied:
  removal and ``take_due`` take the same lock, so a command is either handed to the loop or
  cancelled, never both. The refusal of a full queue names the CLI that lists and removes pending
  commands, ``vfa-ground pending`` and ``vfa-ground cancel ID|--all``.

The ``next_step_sim_time_us`` callback is called on the query threads: it must be quick and
thread-safe (read a value the control loop publishes, do not take locks the control step holds
for long).
"""

from __future__ import annotations

import heapq
import math
import threading
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, replace
from dataclasses import field as dataclass_field
from typing import TypeVar

from google.protobuf import unknown_fields
from google.protobuf.message import DecodeError, Message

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

#: Default bound on the commands accepted and not yet handed to the control loop, future ones
#: included. A scenario's whole command list must fit: ``vfa-ground play`` and
#: ``sitl.bench.processes`` (``start_with_scenario_commands``) queue all of it before the run starts.
#: 256 is far more than any shipped scenario's command list (scenarios/*.toml), leaving room for much
#: longer scenarios plus interactive commands, and caps what a flood can hold (memory, and the
#: commands one control step may have to apply at once; docs/sitl-contracts.md section 3).
DEFAULT_MAX_PENDING = 256
#: Default horizon (us): the latest ``apply_at_sim_time_us`` accepted, counted from the next control
#: step. 86,400 s is the longest ``scenario.duration_s`` the scenario loader accepts
#: (``proto.scenario.parse_scenario``), so every loadable scenario, the shipped ones included, can
#: be queued whole at t = 0; a time beyond it (a unit slip, a garbage uint64) would only hold a slot
#: of the bounded queue for the rest of the run.
DEFAULT_SCHEDULE_HORIZON_US = 86_400 * 1_000_000
UINT64_MAX = 2**64 - 1
#: What the refusal of a full queue tells the client to do (issue 25, item 4: the ground CLI's
#: subcommands that list and remove pending commands).
CLEAR_QUEUE_HINT = ("`vfa-ground pending` lists them, `vfa-ground cancel ID` or `vfa-ground cancel --all` "
                    "removes them")
MessageT = TypeVar("MessageT", bound=Message)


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


@dataclass
class CommandCounters:
    """The ``CommandServer``'s counters (guarded by the server's lock): ``accepted``, ``rejected``
    (every rejection), and among the rejections ``rejected_queue_full`` (``max_pending`` reached),
    ``rejected_beyond_horizon`` (``schedule_horizon_us`` exceeded) and ``rejected_by_field`` (how
    many rejections named each field); ``peak_pending``, the most commands pending at once;
    ``cancelled``, the accepted commands removed by cancel requests before their step (issue 25,
    item 4), and ``cancel_refused``, the cancel requests refused."""

    accepted: int = 0
    rejected: int = 0
    rejected_queue_full: int = 0
    rejected_beyond_horizon: int = 0
    rejected_by_field: Counter[str] = dataclass_field(default_factory=Counter)
    peak_pending: int = 0
    cancelled: int = 0
    cancel_refused: int = 0


def rejection(reason: str, command: vfa_pb2.Command | None = None) -> vfa_pb2.CommandAck:
    """A rejecting acknowledgement (``accepted`` false, ``reason`` set)."""
    ack = vfa_pb2.CommandAck(accepted=False, reason=reason)
    if command is not None:
        ack.command.CopyFrom(command)
    return ack


def _format_number(value: float) -> str:
    return f"{value:g}"


def parse_payload(data: bytes, message_type: type[MessageT]) -> MessageT | tuple[str, MessageT | None]:
    """The ``message_type`` in ``data``, or (the reason it is not one, the message if it parsed)."""
    name = message_type.DESCRIPTOR.full_name
    if not data:
        return (f"payload: empty, expected a serialized {name}", None)
    try:
        message = message_type.FromString(data)
    except DecodeError as error:
        return (f"payload: not a {name} ({len(data)} bytes): {error}", None)
    unknown = sorted({field.field_number for field in unknown_fields.UnknownFieldSet(message)})
    if unknown:
        # a known field with the wrong wire type also lands here: a payload of another type
        return (f"payload: not a {name} ({len(data)} bytes): unknown or mistyped field numbers "
                f"{', '.join(map(str, unknown))}", message)
    return message


def parse_command(payload: bytes | bytearray | memoryview) -> vfa_pb2.Command | vfa_pb2.CommandAck:
    """The ``vfa.Command`` in ``payload``, or a rejection saying why it is not one."""
    parsed = parse_payload(bytes(payload), vfa_pb2.Command)
    if isinstance(parsed, tuple):
        return rejection(*parsed)
    return parsed


def cancel_request_problem(request: vfa_pb2.CancelRequest) -> str | None:
    """Why ``request`` does not name exactly one of a command id and ``all``; None when it does."""
    if request.all and request.command_id:
        return f"command_id: give a command id or all, not both (got command id {request.command_id} and all)"
    if not request.all and not request.command_id:
        return "command_id: expected a command id (1 or more) or all, got neither"
    return None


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


class CommandQueue:
    """Validates ground commands and holds the accepted ones for the control loop; lists and cancels
    the pending ones (the transport-free part of ``fsw.command_server.CommandServer``).

    :param next_step_sim_time_us: returns the simulation time (us) of the next control step; a
        command takes effect at ``max(requested time, next step)``. Called on the query threads.
    :param limits: command limits (``proto.channels.CommandLimits``).
    :param extra_check: optional state-dependent check: returns a rejection reason (naming the
        field and value) or None to accept; called on a query thread after the limits passed.
    :param max_pending: the most accepted commands not yet handed to the control loop, those
        scheduled for a later step included (``DEFAULT_MAX_PENDING``: why that number); a command
        arriving when that many are pending is rejected (``queue: ...``, naming how to list and
        cancel them).
    :param schedule_horizon_us: the furthest ``apply_at_sim_time_us`` may lie after the next
        control step (``DEFAULT_SCHEDULE_HORIZON_US``: why that number); later is rejected
        (``apply_at_sim_time_us: ...``).

    Counters (read them from any thread; ``counters()`` gives a consistent snapshot):
    ``accepted_count``, ``rejected_count`` (every rejection), and among the rejections
    ``rejected_queue_full_count`` (``max_pending`` reached), ``rejected_beyond_horizon_count``
    (``schedule_horizon_us`` exceeded) and ``rejected_by_field`` (how many rejections named each
    field: ``value``, ``channel``, ``payload``, ``queue``, ``apply_at_sim_time_us``, ...);
    ``peak_pending`` is the most commands that were pending at once; ``cancelled_count`` the
    accepted commands removed by cancel requests (``cancel``, ``handle_cancel_payload``).
    """

    def __init__(
        self,
        next_step_sim_time_us: Callable[[], int],
        limits: CommandLimits = DEFAULT_COMMAND_LIMITS,
        extra_check: Callable[[AcceptedCommand], str | None] | None = None,
        max_pending: int = DEFAULT_MAX_PENDING,
        schedule_horizon_us: int = DEFAULT_SCHEDULE_HORIZON_US,
    ) -> None:
        if isinstance(max_pending, bool) or not isinstance(max_pending, int) or max_pending < 1:
            raise ValueError(f"max_pending: expected an integer of at least 1, got {max_pending!r}")
        if isinstance(schedule_horizon_us, bool) or not isinstance(schedule_horizon_us, int) \
                or schedule_horizon_us < 0:
            raise ValueError(f"schedule_horizon_us: expected an integer of at least 0, got {schedule_horizon_us!r}")
        self.limits = limits
        self.max_pending = max_pending
        self.schedule_horizon_us = schedule_horizon_us
        self._next_step_sim_time_us = next_step_sim_time_us
        self._extra_check = extra_check
        # heap of (effective_sim_time_us, command_id, command): ids are unique, so commands are never compared
        self._pending: list[tuple[int, int, AcceptedCommand]] = []
        self._earliest_effective_us = 0   # set by take_due: no command may be due at a step already taken
        self._lock = threading.Lock()   # guards _pending, the ids, the sequence numbers and the counters
        self._next_command_id = 1
        self._ack_seq = 0
        self._status_seq = 0
        self._counts = CommandCounters()
        self._pending_seq = 0
        self._cancel_seq = 0

    # --- commands (query threads) ----------------------------------------------------------------

    def handle_command_payload(self, payload: bytes | bytearray | memoryview) -> vfa_pb2.CommandAck:
        """Validate, accept or reject one command payload; the acknowledgement to answer with.

        The same path the queryable uses; callable directly (e.g. by an in-process launcher).
        Never raises: an unexpected error is a rejection (``server: internal error ...``). The
        checks, in order: the payload (``validate_command``), the horizon, ``extra_check``, the
        pending bound. Only a command that passed all of them is queued, in the same locked step
        that numbers and counts its acknowledgement.
        """
        try:
            return self._handle_command_payload(payload)
        except Exception as error:  # a bug or a failing extra_check: refuse, never half-apply
            return self._finish_ack(rejection(f"server: internal error ({type(error).__name__}: {error})"), 0)

    def _handle_command_payload(self, payload: bytes | bytearray | memoryview) -> vfa_pb2.CommandAck:
        try:
            next_step_us = int(self._next_step_sim_time_us())
        except Exception as error:  # the fsw's callback failed: refuse rather than guess a time
            ack = rejection(f"server: simulation time unavailable ({type(error).__name__}: {error})")
            return self._finish_ack(ack, 0)
        outcome = validate_command(payload, self.limits)
        if isinstance(outcome, vfa_pb2.CommandAck):
            return self._finish_ack(outcome, next_step_us)
        echo = command_message(outcome)
        beyond = self._beyond_horizon_reason(outcome.requested_sim_time_us, next_step_us)
        if beyond is not None:
            return self._finish_ack(rejection(beyond, echo), next_step_us, beyond_horizon=True)
        if self._extra_check is not None:
            reason = self._extra_check(outcome)
            if reason:
                return self._finish_ack(rejection(reason, echo), next_step_us)
        with self._lock:
            # under the lock that take_due holds: a command accepted after the loop took step t's
            # commands takes effect at t + period at the earliest, even if the loop has not yet moved
            # its next-step time on (the acknowledged time is the time it is applied at)
            next_step_us = max(next_step_us, self._earliest_effective_us)   # the ack's sim_time_us too
            effective_us = max(outcome.requested_sim_time_us, next_step_us)
            if len(self._pending) >= self.max_pending:
                # issue 25, item 4: say how to clear the queue (far-future commands may hold it for hours)
                ack = rejection(
                    f"queue: {self.max_pending} commands already pending (the limit, future ones included; "
                    f"the next is due at sim t={seconds_text(self._pending[0][0])} s): {CLEAR_QUEUE_HINT}",
                    echo,
                )
                self._number_and_count(ack, next_step_us, queue_full=True)
                return ack
            command_id = self._next_command_id
            accepted = replace(outcome, command_id=command_id, effective_sim_time_us=effective_us)
            ack = vfa_pb2.CommandAck(accepted=True, effective_sim_time_us=effective_us, command_id=command_id)
            ack.command.CopyFrom(echo)
            # everything that can fail is done: queue, number and count in one step
            heapq.heappush(self._pending, (effective_us, command_id, accepted))
            self._next_command_id += 1
            self._counts.peak_pending = max(self._counts.peak_pending, len(self._pending))
            self._number_and_count(ack, next_step_us)
        return ack

    def _beyond_horizon_reason(self, requested_us: int, next_step_us: int) -> str | None:
        """The rejection reason when ``requested_us`` is more than the horizon after the next step."""
        if requested_us - next_step_us <= self.schedule_horizon_us:
            return None
        return (f"apply_at_sim_time_us: {requested_us} us ({requested_us / 1e6:.6g} s) is more than the horizon of "
                f"{self.schedule_horizon_us / 1e6:g} s after the next control step at {next_step_us} us "
                f"({next_step_us / 1e6:.6g} s)")

    def _finish_ack(self, ack: vfa_pb2.CommandAck, next_step_us: int, *,
                    beyond_horizon: bool = False) -> vfa_pb2.CommandAck:
        with self._lock:
            self._number_and_count(ack, next_step_us, beyond_horizon=beyond_horizon)
        return ack

    def _number_and_count(self, ack: vfa_pb2.CommandAck, next_step_us: int, *, queue_full: bool = False,
                          beyond_horizon: bool = False) -> None:
        """Stamp and number ``ack`` and count it (cannot fail); the caller holds ``_lock``."""
        ack.sim_time_us = min(max(0, next_step_us), UINT64_MAX)
        ack.seq = self._ack_seq
        self._ack_seq = (self._ack_seq + 1) % 2**32
        counts = self._counts
        if ack.accepted:
            counts.accepted += 1
            return
        counts.rejected += 1
        counts.rejected_queue_full += queue_full
        counts.rejected_beyond_horizon += beyond_horizon
        counts.rejected_by_field[ack.reason.partition(":")[0]] += 1

    def counters(self) -> dict[str, int | dict[str, int]]:
        """A consistent snapshot of the command counters and the pending count (for summaries, benches)."""
        with self._lock:
            counts = self._counts
            return {
                "accepted": counts.accepted,
                "rejected": counts.rejected,
                "rejected_queue_full": counts.rejected_queue_full,
                "rejected_beyond_horizon": counts.rejected_beyond_horizon,
                "rejected_by_field": dict(counts.rejected_by_field),
                "pending": len(self._pending),
                "peak_pending": counts.peak_pending,
                "cancelled": counts.cancelled,
                "cancel_refused": counts.cancel_refused,
            }

    @property
    def accepted_count(self) -> int:
        return self._counts.accepted

    @property
    def rejected_count(self) -> int:
        return self._counts.rejected

    @property
    def rejected_queue_full_count(self) -> int:
        return self._counts.rejected_queue_full

    @property
    def rejected_beyond_horizon_count(self) -> int:
        return self._counts.rejected_beyond_horizon

    @property
    def rejected_by_field(self) -> Counter[str]:
        return self._counts.rejected_by_field

    @property
    def cancelled_count(self) -> int:
        return self._counts.cancelled

    @property
    def pending_count(self) -> int:
        """Accepted commands not handed to the control loop yet (at most ``max_pending``)."""
        return len(self._pending)

    def count_into_status(self, status: vfa_pb2.Status) -> None:
        """Fill ``status``'s command counters and number it (status replies are numbered by the queue)."""
        with self._lock:
            status.commands_accepted = self._counts.accepted
            status.commands_rejected = self._counts.rejected
            status.pending_commands = len(self._pending)
            status.commands_cancelled = self._counts.cancelled
            status.seq = self._status_seq
            self._status_seq = (self._status_seq + 1) % 2**32

    # --- pending commands and cancelling (issue 25, item 4; query threads) -----------------------

    def _reply_time_us(self) -> int:
        """The next control step's time, to stamp a pending list or a cancel reply; 0 when the fsw's
        callback fails (listing and cancelling need no time, so they never fail for want of one).
        Called without ``_lock``; ``_stamp_us`` applies the loop's floor under it."""
        try:
            return int(self._next_step_sim_time_us())
        except Exception:   # the time only stamps the reply
            return 0

    def _stamp_us(self, next_step_us: int) -> int:
        """``next_step_us`` no earlier than a step the loop has taken, within uint64; the caller holds ``_lock``."""
        return min(max(0, next_step_us, self._earliest_effective_us), UINT64_MAX)

    def pending_commands(self) -> list[AcceptedCommand]:
        """The accepted commands not yet handed to the control loop, in the order they will be applied
        (effective time, command id): a snapshot (the lock is held only to copy the heap)."""
        with self._lock:
            entries = list(self._pending)
        return [command for _, _, command in sorted(entries, key=lambda entry: entry[:2])]

    def pending_snapshot(self) -> vfa_pb2.PendingCommands:
        """The reply to a ``vfa/fsw/pending`` query: every pending command, numbered by the server."""
        next_step_us = self._reply_time_us()
        with self._lock:
            entries = list(self._pending)
            reply = vfa_pb2.PendingCommands(sim_time_us=self._stamp_us(next_step_us), seq=self._pending_seq,
                                            max_pending=self.max_pending)
            self._pending_seq = (self._pending_seq + 1) % 2**32
        reply.commands.extend(pending_message(command) for _, _, command in
                              sorted(entries, key=lambda entry: entry[:2]))
        return reply

    def handle_cancel_payload(self, payload: bytes | bytearray | memoryview) -> vfa_pb2.CancelReply:
        """Parse a ``vfa.CancelRequest`` and cancel what it names (``cancel``); the reply to answer with.
        A payload that is not a ``CancelRequest`` is refused (``payload: ...``, as for a command).

        Never raises: an unexpected error is a refusal (``server: internal error ...``) that removed
        nothing. The queryable's path; callable directly (tests, in-process drivers)."""
        try:
            parsed = parse_payload(bytes(payload), vfa_pb2.CancelRequest)
            if isinstance(parsed, tuple):
                return self._refuse_cancel(*parsed)
            return self.cancel(parsed)
        except Exception as error:  # a bug: refuse, never half-apply (the removal itself cannot fail)
            return self._refuse_cancel(f"server: internal error ({type(error).__name__}: {error})", None)

    def cancel(self, request: vfa_pb2.CancelRequest) -> vfa_pb2.CancelReply:
        """Remove the pending command ``request.command_id``, or all of them with ``request.all``.

        Atomic: in one locked step the commands are removed, counted and the reply numbered; a command
        ``take_due`` has already handed out is not pending any more (refused, naming it), and one
        removed here is never handed out. ``all`` with nothing pending is accepted and removes none.
        Refused (``command_id: ...``): both or neither of ``command_id`` and ``all``, an id that is not
        pending (the reason says whether it was never accepted or applied or cancelled already).
        """
        problem = cancel_request_problem(request)
        if problem is not None:
            return self._refuse_cancel(problem, request)
        next_step_us = self._reply_time_us()
        with self._lock:
            next_step_us = self._stamp_us(next_step_us)
            pending = self._pending
            if request.all:
                removed, self._pending = pending, []
            else:
                index = next((i for i, entry in enumerate(pending) if entry[1] == request.command_id), None)
                if index is None:
                    reply = vfa_pb2.CancelReply(accepted=False, reason=self._not_pending_reason(request.command_id))
                    return self._number_cancel_reply(reply, request, next_step_us)
                removed = [pending[index]]
                last = pending.pop()
                if index < len(pending):   # fill the hole with the last entry and restore the heap
                    pending[index] = last
                    heapq.heapify(pending)
            self._counts.cancelled += len(removed)
            reply = vfa_pb2.CancelReply(accepted=True, pending_commands=len(self._pending))
            self._number_cancel_reply(reply, request, next_step_us)
        reply.cancelled.extend(pending_message(command) for _, _, command in
                               sorted(removed, key=lambda entry: entry[:2]))
        return reply

    def _not_pending_reason(self, command_id: int) -> str:
        """Why ``command_id`` cannot be cancelled; the caller holds ``_lock``."""
        last_id = self._next_command_id - 1
        if command_id <= last_id:
            return (f"command_id: command {command_id} is not pending (already applied or cancelled); "
                    f"`vfa-ground pending` lists the pending ones")
        accepted = f"the last accepted is {last_id}" if last_id else "none accepted yet"
        return (f"command_id: no command {command_id} was accepted ({accepted}); "
                f"`vfa-ground pending` lists the pending ones")

    def _refuse_cancel(self, reason: str, request: vfa_pb2.CancelRequest | None) -> vfa_pb2.CancelReply:
        next_step_us = self._reply_time_us()
        with self._lock:
            return self._number_cancel_reply(vfa_pb2.CancelReply(accepted=False, reason=reason), request,
                                             self._stamp_us(next_step_us))

    def _number_cancel_reply(self, reply: vfa_pb2.CancelReply, request: vfa_pb2.CancelRequest | None,
                             next_step_us: int) -> vfa_pb2.CancelReply:
        """Stamp, number and count ``reply`` (cannot fail); the caller holds ``_lock``."""
        reply.sim_time_us = next_step_us
        reply.seq = self._cancel_seq
        self._cancel_seq = (self._cancel_seq + 1) % 2**32
        if request is not None:
            reply.request.CopyFrom(request)
        if not reply.accepted:
            reply.pending_commands = len(self._pending)
            self._counts.cancel_refused += 1
        return reply

    # --- control-loop side ---------------------------------------------------------------------

    def drain(self) -> list[AcceptedCommand]:
        """Every accepted command not handed out yet, in acceptance order, whatever its time.

        Never blocks on a query's work. Call from one thread only (the control loop).
        """
        with self._lock:
            drained, self._pending = self._pending, []
        return [command for _, _, command in sorted(drained, key=lambda entry: entry[1])]

    def take_due(self, sim_time_us: int, next_step_us: int | None = None) -> list[AcceptedCommand]:
        """Accepted commands whose effective time is at or before ``sim_time_us``, in the order
        (effective time, command id): earlier steps first, same step in acceptance order.

        Commands scheduled later stay until their step. Cheap whatever is pending: one look at the
        heap's head when nothing is due, O(log n) per due command. Never blocks on a query's work.
        Call from one thread only (the control loop), once per control step with the step's time.

        :param next_step_us: the time of the control step after this one. From this call on, a
            command is acknowledged with an effective time no earlier than that, in the same lock:
            the ``next_step_sim_time_us`` callback may still return ``sim_time_us`` until the loop
            updates it, and a command acknowledged for a step already taken would be applied one
            step later than its acknowledgement says. None: no earlier than ``sim_time_us + 1``.
        """
        due: list[AcceptedCommand] = []
        with self._lock:
            pending = self._pending
            while pending and pending[0][0] <= sim_time_us:
                due.append(heapq.heappop(pending)[2])
            self._earliest_effective_us = sim_time_us + 1 if next_step_us is None else int(next_step_us)
        return due


def command_message(command: AcceptedCommand) -> vfa_pb2.Command:
    message = vfa_pb2.Command(channel=command.channel, origin=command.origin,
                              apply_at_sim_time_us=command.requested_sim_time_us)
    setattr(message, command.spec.field, command.value)
    return message


def pending_message(command: AcceptedCommand) -> vfa_pb2.PendingCommand:
    return vfa_pb2.PendingCommand(command_id=command.command_id, effective_sim_time_us=command.effective_sim_time_us,
                                  command=command_message(command))


def seconds_text(time_us: int) -> str:
    """A simulation time in us as exact seconds for a message: ``80000``, ``4.56``, ``0.000001``."""
    seconds, micros = divmod(int(time_us), 1_000_000)
    return f"{seconds}.{micros:06d}".rstrip("0") if micros else str(seconds)
