"""Client side of the ground-command contract: Zenoh queries to the flight software.

``send_command`` queries ``vfa/fsw/cmd`` with a ``vfa.Command`` and returns the
``vfa.CommandAck``; ``query_status`` queries ``vfa/fsw/status`` and returns the ``vfa.Status``.
``query_pending`` queries ``vfa/fsw/pending`` (the ``vfa.PendingCommands``) and ``cancel_pending``
queries ``vfa/fsw/cancel`` with a ``vfa.CancelRequest`` (the ``vfa.CancelReply``; issue 25, item 4).
All raise ``NoAnswerError`` when nothing answers before the timeout, naming the key and the
Zenoh settings. Commands are absolute set-points, so retrying one that may not have arrived is
safe: the query is repeated while no queryable matches yet (a session that has just opened may
not have discovered the flight software). A cancel request is repeated only in that case too: no
queryable received it.
"""

from __future__ import annotations

import time

import zenoh
from google.protobuf.message import DecodeError, Message

from proto.generated import vfa_pb2
from proto.topics import CANCEL_KEY, COMMAND_KEY, PENDING_KEY, STATUS_KEY
from proto.zenoh_session import encoding_for

DEFAULT_TIMEOUT_S = 2.0
#: The error reply a Zenoh router sends when a query's timeout passes with nobody answering (seen when the
#: ACL keeps the query from every queryable): no answer, as when no reply comes at all.
ZENOH_TIMEOUT_REPLY = "Timeout"
_RETRY_PAUSE_S = 0.05


class NoAnswerError(RuntimeError):
    """Nothing answered a query within the timeout."""


class QueryReplyError(RuntimeError):
    """The answer was an error reply or not the expected message type."""


def query_one(
    session: zenoh.Session,
    key: str,
    payload: bytes,
    reply_type: type[Message],
    timeout_s: float = DEFAULT_TIMEOUT_S,
    payload_type: type[Message] | None = None,
    settings_description: str = "",
) -> Message:
    """Send one query on ``key`` and decode the first reply as ``reply_type``.

    Repeats the query (every 50 ms) while it returns no reply before ``timeout_s`` (no matching
    queryable yet); raises ``NoAnswerError`` when the deadline passes, ``QueryReplyError`` for
    an error reply or an undecodable payload.
    """
    deadline = time.monotonic() + timeout_s
    encoding = encoding_for(payload_type) if payload_type is not None else None
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            break
        replies = session.get(key, payload=payload, encoding=encoding, timeout=remaining)
        for reply in replies:
            if reply.ok is not None:
                data = reply.ok.payload.to_bytes()
                try:
                    return reply_type.FromString(data)
                except DecodeError as error:
                    raise QueryReplyError(
                        f"{key}: reply of {len(data)} bytes is not a {reply_type.DESCRIPTOR.full_name}: {error}"
                    ) from None
            error_text = reply.err.payload.to_bytes().decode("utf-8", errors="replace") if reply.err else "?"
            if error_text == ZENOH_TIMEOUT_REPLY:   # the query's timeout, sent back by a router: nobody answered
                break
            raise QueryReplyError(f"{key}: error reply: {error_text}")
        time.sleep(min(_RETRY_PAUSE_S, max(0.0, deadline - time.monotonic())))
    where = f" ({settings_description})" if settings_description else ""
    raise NoAnswerError(f"no answer on {key} within {timeout_s:g} s{where}: is vfa-fsw running and reachable?")


def send_command(
    session: zenoh.Session,
    command: vfa_pb2.Command,
    timeout_s: float = DEFAULT_TIMEOUT_S,
    settings_description: str = "",
) -> vfa_pb2.CommandAck:
    """Query ``vfa/fsw/cmd`` with ``command``; the flight software's acknowledgement."""
    ack = query_one(session, COMMAND_KEY, command.SerializeToString(), vfa_pb2.CommandAck, timeout_s,
                    payload_type=vfa_pb2.Command, settings_description=settings_description)
    assert isinstance(ack, vfa_pb2.CommandAck)
    return ack


def query_status(
    session: zenoh.Session, timeout_s: float = DEFAULT_TIMEOUT_S, settings_description: str = ""
) -> vfa_pb2.Status:
    """Query ``vfa/fsw/status``; the flight software's status."""
    status = query_one(session, STATUS_KEY, b"", vfa_pb2.Status, timeout_s, settings_description=settings_description)
    assert isinstance(status, vfa_pb2.Status)
    return status


def query_pending(
    session: zenoh.Session, timeout_s: float = DEFAULT_TIMEOUT_S, settings_description: str = ""
) -> vfa_pb2.PendingCommands:
    """Query ``vfa/fsw/pending``; the commands the flight software has accepted and not yet applied."""
    pending = query_one(session, PENDING_KEY, b"", vfa_pb2.PendingCommands, timeout_s,
                        settings_description=settings_description)
    assert isinstance(pending, vfa_pb2.PendingCommands)
    return pending


def cancel_pending(
    session: zenoh.Session,
    request: vfa_pb2.CancelRequest,
    timeout_s: float = DEFAULT_TIMEOUT_S,
    settings_description: str = "",
) -> vfa_pb2.CancelReply:
    """Query ``vfa/fsw/cancel`` with ``request``; the flight software's reply (what it removed, or why not)."""
    reply = query_one(session, CANCEL_KEY, request.SerializeToString(), vfa_pb2.CancelReply, timeout_s,
                      payload_type=vfa_pb2.CancelRequest, settings_description=settings_description)
    assert isinstance(reply, vfa_pb2.CancelReply)
    return reply
