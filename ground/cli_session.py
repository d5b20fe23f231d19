"""What the ``vfa-ground`` subcommands that open a Zenoh session share (``ground.cli``,
``ground.command_cli``): opening the session of a role from the flags and the ``--env`` file
(``ground.env_file``), mapping no-answer and Zenoh failures to exit codes with one line that names
what was tried, closing the session within a bound, JSON output, and the one SIGINT/SIGTERM handler
of the long-running subcommands (``log``, ``live``): ``stop_on_signals``.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
from collections.abc import Callable
from typing import Any

from google.protobuf import json_format
from google.protobuf.message import Message

from ground.command_client import NoAnswerError, QueryReplyError
from ground.env_file import EnvFileError, session_environment
from proto.exit_codes import EXIT_FAILED, EXIT_NO_ANSWER, EXIT_OK, EXIT_USAGE
from proto.zenoh_session import (
    ENV_NAMESPACE,
    UNAUTHENTICATED_WARNING,
    Role,
    ZenohSessionError,
    ZenohSettings,
    ZenohSettingsError,
    open_session,
    settings_from_args,
    unreachable_reason,
)

EXIT_REJECTED = EXIT_FAILED   # the flight software refused the command


def message_to_dict(message: Message) -> dict[str, Any]:
    """A protobuf message as a JSON-ready dict (field names as in the .proto, ints as ints)."""
    return json_format.MessageToDict(message, always_print_fields_with_no_presence=True,
                                     preserving_proto_field_name=True, unquote_int64_if_possible=True)


def print_json(document: dict[str, Any]) -> None:
    print(json.dumps(document, sort_keys=True), flush=True)


def with_session(args: argparse.Namespace, role: Role, action: Callable[[Any, ZenohSettings], int],
                  fields: dict[str, Any] | None = None) -> int:
    """Open the session of ``role``, run ``action``; map Zenoh and no-answer failures to exit codes."""
    try:
        settings = settings_from_args(args, role, session_environment(getattr(args, "env", None)))
    except (ZenohSettingsError, EnvFileError) as error:
        print(f"vfa-ground: {error}", file=sys.stderr)
        return EXIT_USAGE
    if not settings.authenticated:   # only possible with --insecure
        print(f"vfa-ground: {UNAUTHENTICATED_WARNING}", file=sys.stderr)
    try:
        session = open_session(settings)
    except ZenohSessionError as error:
        return report_no_answer(args, str(error), fields)
    try:
        return action(session, settings)
    except NoAnswerError as error:
        text, tried = str(error), _what_was_tried(settings)
        text = f"{text} {tried[0].upper()}{tried[1:]}" if text.endswith("?") else f"{text}; {tried}"
        return report_no_answer(args, text, fields)
    except QueryReplyError as error:
        return report_no_answer(args, f"bad answer: {error}", fields)
    finally:
        close_bounded(session)


def _what_was_tried(settings: ZenohSettings) -> str:
    """For a query or subscription nobody answered (issue 25, item 8): the namespace tried (a session's
    processes are heard only in its namespace) and the connect endpoints where nothing listens."""
    if settings.namespace:
        tried = (f"namespace tried: {settings.namespace} (a session's processes answer only in its namespace, "
                 f"{ENV_NAMESPACE} in its ground.env)")
    else:
        tried = (f"no namespace tried ({ENV_NAMESPACE} unset; the processes of a vfa-sitl session use "
                 f"sitl/<id>, in its ground.env)")
    silent = [endpoint for endpoint in settings.connect if unreachable_reason(endpoint) is not None]
    if silent:
        tried += f"; nothing listens at {', '.join(silent)}"
    return tried


SESSION_CLOSE_TIMEOUT_S = 3.0


def close_bounded(session: Any, timeout_s: float = SESSION_CLOSE_TIMEOUT_S) -> None:
    """Close a Zenoh session, but never wait longer than ``timeout_s``: zenoh-python's close or
    undeclare can block on a peer that went away (issue 10: the logger hung on SIGINT). Everything
    this tool had to write is written before; a close that does not return ends the process."""
    closer = threading.Thread(target=session.close, daemon=True)
    closer.start()
    closer.join(timeout_s)
    if closer.is_alive():
        print(f"vfa-ground: the Zenoh session did not close within {timeout_s:g} s; exiting without waiting",
              file=sys.stderr, flush=True)
        sys.stdout.flush()
        os._exit(EXIT_OK)


def report_no_answer(args: argparse.Namespace, reason: str, fields: dict[str, Any] | None) -> int:
    if getattr(args, "json", False):
        document: dict[str, Any] = {"answered": False, "reason": reason}
        if fields is not None:
            document.update(accepted=False, **fields)
        print_json(document)
    print(f"vfa-ground: {reason}", file=sys.stderr, flush=True)
    return EXIT_NO_ANSWER


def stop_on_signals() -> threading.Event:
    """An event set by SIGINT or SIGTERM (the handlers of this process from now on): a long-running
    subcommand (``log``, ``live``) runs until it is set, then finishes what it writes and exits 0."""
    stop = threading.Event()

    def request_stop(signal_number: int, _frame: Any) -> None:
        stop.set()

    for signal_number in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signal_number, request_stop)
    return stop
