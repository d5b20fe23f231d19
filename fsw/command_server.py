"""The flight software's Zenoh command server: the queryables of the ground-command contract
(docs/sitl-contracts.md section 3, "Server side for ``vfa-fsw run``"; key expressions in
``proto/topics.py``) over a ``fsw.command_queue.CommandQueue``, which validates and holds the
commands.

- A ground command is a Zenoh query on ``vfa/fsw/cmd`` whose payload is a serialized
  ``vfa.Command``; the flight software answers exactly one ``vfa.CommandAck``: accepted, with
  the simulation time of the first control step that applies it, or rejected with a reason that
  names the field and the value. A rejected command is never applied.
- A query on ``vfa/fsw/status`` (empty payload) is answered with a ``vfa.Status``.
- Every acknowledgement is also published on ``vfa/fsw/command_ack`` so the log records it.
- Pending commands (issue 25, item 4: one client's far-future commands could fill the queue and
  block commanding for the rest of the session): a query on ``vfa/fsw/pending`` (empty payload) is
  answered with a ``vfa.PendingCommands``, every accepted command not yet handed to the control
  loop in the order it will be applied (effective time, command id), each with its id, effective
  time and the command as accepted (channel, value, origin, ...). A query on ``vfa/fsw/cancel``
  whose payload is a ``vfa.CancelRequest`` (one ``command_id``, or ``all``) is answered with a
  ``vfa.CancelReply``: accepted, listing exactly the commands removed (``all`` with nothing
  pending: accepted, none), or refused with a reason naming the field and the value (an id that
  is not pending: never accepted, or applied or cancelled already); a refused request removes
  nothing. Every reply is also published on ``vfa/fsw/command_cancel`` so the log records each
  cancelled command. Only the ACL's ground role may send these queries (``proto/zenoh_access.py``).

Use from the flight software::

    server = CommandServer(session, next_step_sim_time_us=lambda: scheduler.next_step_time_us,
                           status=build_status_snapshot, limits=limits)
    ...
    # in the control step, with the next step's time (acknowledgements never name a step already taken)
    for command in server.take_due(step_sim_time_us, step_sim_time_us + period_us):   # never blocks
        apply(command)
    ...
    server.close()

The queryable callbacks run on Zenoh threads. The two callbacks the flight software gives
(``next_step_sim_time_us`` and ``status``) are called there: they must be quick and thread-safe
(read values the control loop publishes, e.g. an int or a prebuilt message, do not take locks
the control step holds for long).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import zenoh

from fsw.command_queue import (
    DEFAULT_MAX_PENDING,
    DEFAULT_SCHEDULE_HORIZON_US,
    AcceptedCommand,
    CommandQueue,
    rejection,
)
from proto.channels import DEFAULT_COMMAND_LIMITS, CommandLimits
from proto.generated import vfa_pb2
from proto.topics import (
    CANCEL_KEY,
    COMMAND_ACK_KEY,
    COMMAND_CANCEL_KEY,
    COMMAND_KEY,
    PENDING_KEY,
    STATUS_KEY,
    TOPIC_BY_KEY,
)
from proto.zenoh_session import TopicPublisher, encoding_for

FSW_PROCESS_NAME = "vfa-fsw"


class CommandServer(CommandQueue):
    """Answers ``vfa/fsw/cmd``, ``vfa/fsw/status``, ``vfa/fsw/pending`` and ``vfa/fsw/cancel`` queries
    and holds accepted commands for the loop (the queue, its bounds and counters: ``CommandQueue``).

    Contract: docs/sitl-contracts.md section 3, "Server side for ``vfa-fsw run``".

    :param session: an open Zenoh session (the server declares queryables and a publisher on it);
        None: no Zenoh at all, commands come in through ``handle_command_payload`` only (in-process
        drivers, benchmarks, tests).
    :param next_step_sim_time_us: returns the simulation time (us) of the next control step; a
        command takes effect at ``max(requested time, next step)``. Called on a Zenoh thread.
    :param status: returns the current ``vfa.Status`` (a snapshot); the server fills in
        ``process`` when empty and its own command counters. None: status queries get an error
        reply. Called on a Zenoh thread.
    :param limits, extra_check, max_pending, schedule_horizon_us: the queue's (``CommandQueue``).
    :param publish_acks: also publish every acknowledgement on ``vfa/fsw/command_ack`` and every
        cancel reply on ``vfa/fsw/command_cancel``.
    """

    def __init__(
        self,
        session: zenoh.Session | None,
        next_step_sim_time_us: Callable[[], int],
        status: Callable[[], vfa_pb2.Status] | None = None,
        limits: CommandLimits = DEFAULT_COMMAND_LIMITS,
        extra_check: Callable[[AcceptedCommand], str | None] | None = None,
        max_pending: int = DEFAULT_MAX_PENDING,
        publish_acks: bool = True,
        schedule_horizon_us: int = DEFAULT_SCHEDULE_HORIZON_US,
        lossless_acks: bool = False,
    ) -> None:
        super().__init__(next_step_sim_time_us, limits=limits, extra_check=extra_check, max_pending=max_pending,
                         schedule_horizon_us=schedule_horizon_us)
        self._status = status
        self._closed = False
        self._ack_publisher: TopicPublisher | None = None
        self._cancel_publisher: TopicPublisher | None = None
        self._queryables: list[Any] = []
        if session is not None:
            if publish_acks:
                # lossless_acks (lockstep): congestion control BLOCK, as the telemetry's, so that the log holds
                # every ack and cancel reply (vfa-fsw replay rebuilds the applied commands from them, issue 27);
                # the queries' callback thread waits for a slow logger, not the control loop
                self._ack_publisher = TopicPublisher(session, TOPIC_BY_KEY[COMMAND_ACK_KEY], lossless_acks)
                self._cancel_publisher = TopicPublisher(session, TOPIC_BY_KEY[COMMAND_CANCEL_KEY], lossless_acks)
            self._queryables = [session.declare_queryable(key, callback) for key, callback in (
                (COMMAND_KEY, self._on_command_query), (STATUS_KEY, self._on_status_query),
                (PENDING_KEY, self._on_pending_query), (CANCEL_KEY, self._on_cancel_query))]

    # --- commands and status (Zenoh threads) ---------------------------------------------------

    def _on_command_query(self, query: zenoh.Query) -> None:
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
        except Exception as error:  # never let a bad query kill the Zenoh callback thread
            ack = self._finish_ack(rejection(f"payload: unreadable ({type(error).__name__}: {error})"), 0)
        else:
            ack = self.handle_command_payload(payload)
        query.reply(COMMAND_KEY, ack.SerializeToString(), encoding=encoding_for(vfa_pb2.CommandAck))
        self.publish_ack(ack)

    def publish_ack(self, ack: vfa_pb2.CommandAck) -> None:
        """Publish ``ack`` on ``vfa/fsw/command_ack`` (so the log records it), when the server has a
        session and ``publish_acks``: the Zenoh queries' acknowledgements, and those of the other
        command paths that use ``handle_command_payload`` (the MAVLink ground station, ``fsw.gcs``).
        The publisher renumbers ``seq`` per key; ``ack`` keeps its own."""
        if self._ack_publisher is not None:
            published = vfa_pb2.CommandAck()
            published.CopyFrom(ack)
            self._ack_publisher.publish(published)

    def status_snapshot(self) -> vfa_pb2.Status:
        """The status to answer with: the fsw's snapshot plus the server's command counters."""
        if self._status is None:
            raise LookupError("status: the flight software gave no status callback")
        snapshot = self._status()
        status = vfa_pb2.Status()
        status.CopyFrom(snapshot)
        if not status.process:
            status.process = FSW_PROCESS_NAME
        self.count_into_status(status)
        return status

    def _on_status_query(self, query: zenoh.Query) -> None:
        try:
            status = self.status_snapshot()
        except Exception as error:
            query.reply_err(f"status unavailable: {type(error).__name__}: {error}")
            return
        query.reply(STATUS_KEY, status.SerializeToString(), encoding=encoding_for(vfa_pb2.Status))

    # --- pending commands and cancelling (issue 25, item 4; Zenoh threads) -----------------------

    def publish_cancel(self, reply: vfa_pb2.CancelReply) -> None:
        """Publish ``reply`` on ``vfa/fsw/command_cancel`` (so the log records every cancelled command),
        when the server has a session and ``publish_acks``. The publisher renumbers ``seq`` per key."""
        if self._cancel_publisher is not None:
            published = vfa_pb2.CancelReply()
            published.CopyFrom(reply)
            self._cancel_publisher.publish(published)

    def _on_pending_query(self, query: zenoh.Query) -> None:
        try:
            reply = self.pending_snapshot()
        except Exception as error:  # never let a bad query kill the Zenoh callback thread
            query.reply_err(f"pending commands unavailable: {type(error).__name__}: {error}")
            return
        query.reply(PENDING_KEY, reply.SerializeToString(), encoding=encoding_for(vfa_pb2.PendingCommands))

    def _on_cancel_query(self, query: zenoh.Query) -> None:
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
        except Exception as error:  # never let a bad query kill the Zenoh callback thread
            reply = self._refuse_cancel(f"payload: unreadable ({type(error).__name__}: {error})", None)
        else:
            reply = self.handle_cancel_payload(payload)
        query.reply(CANCEL_KEY, reply.SerializeToString(), encoding=encoding_for(vfa_pb2.CancelReply))
        self.publish_cancel(reply)

    # --- lifetime -------------------------------------------------------------------------------

    def close(self) -> None:
        """Undeclare the queryables and the acknowledgement and cancel publishers."""
        if self._closed:
            return
        self._closed = True
        for queryable in self._queryables:
            queryable.undeclare()
        for publisher in (self._ack_publisher, self._cancel_publisher):
            if publisher is not None:
                publisher.close()

    def __enter__(self) -> CommandServer:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
