"""The ``vfa-ground`` subcommands that command or query the flight software (``ground.cli`` parses
and dispatches them): ``step``, ``mode``, ``adaptation`` (a ``vfa.Command`` each), ``status``,
``play`` (a scenario's command sequence), ``pending`` and ``cancel`` (issue 25, item 4: what the
flight software holds for later steps). The queries themselves are ``ground.command_client``; the
flight software validates every command (``fsw/command_queue.py``) and this CLI does not second-guess
it, except for what cannot be sent at all (``--at`` outside the uint64 of us, a VALUE that is not a
number, a cancel ID that is not a uint32 from 1). Output: one line, or one JSON object with
``--json``; exit 0 accepted / answered, 1 rejected, 2 bad usage, 3 no answer.
"""

from __future__ import annotations

import argparse
import math
import os
import socket
import sys
from typing import Any

from ground.cli_session import EXIT_REJECTED, message_to_dict, print_json, with_session
from ground.command_client import query_status, send_command
from ground.status_text import status_json_extras, status_lines
from proto.channels import CHANNEL_ADAPTATION, CHANNEL_BY_NAME, CHANNEL_MODE, FIELD_ADAPTATION, FIELD_MODE
from proto.exit_codes import EXIT_OK, EXIT_USAGE
from proto.generated import vfa_pb2
from proto.zenoh_session import Role, ZenohSettings


def _json_number(value: float) -> float | str:
    """A float for JSON: non-finite values as strings ("nan", "inf"), which JSON cannot hold."""
    return value if math.isfinite(value) else str(value)


def _origin() -> str:
    return f"vfa-ground@{socket.gethostname()}:{os.getpid()}"


def _unit_tag(unit: str) -> str:
    """``ft/s^2`` -> ``ft_s2``, ``deg/s`` -> ``deg_s``: the suffix of a JSON value key."""
    return unit.replace("/", "_").replace("^", "")


def _command_fields(channel: str, value: float | None, mode: str | None, adaptation: str | None) -> dict[str, Any]:
    """The JSON fields of a command: numeric values as ``value_<wire unit>`` and, where the unit people
    use differs, ``value_<unit>`` (``value_rad`` and ``value_deg`` for eta; proto/channels.py)."""
    fields: dict[str, Any] = {"channel": channel}
    if value is not None:
        spec = CHANNEL_BY_NAME.get(channel)
        if spec is None or not spec.numeric:
            fields["value"] = _json_number(value)
        else:
            fields[f"value_{_unit_tag(spec.wire_unit)}"] = _json_number(value)
            if spec.unit != spec.wire_unit:
                fields[f"value_{_unit_tag(spec.unit)}"] = _json_number(spec.from_wire(value))
    if mode is not None:
        fields[FIELD_MODE] = mode
    if adaptation is not None:
        fields[FIELD_ADAPTATION] = adaptation
    return fields


def _describe_command(fields: dict[str, Any]) -> str:
    spec = CHANNEL_BY_NAME.get(fields["channel"])
    if spec is not None and spec.numeric and f"value_{_unit_tag(spec.unit)}" in fields:
        return f"{spec.quantity} {fields[f'value_{_unit_tag(spec.unit)}']} {spec.unit}"
    if FIELD_MODE in fields:
        return f"{CHANNEL_BY_NAME[CHANNEL_MODE].quantity} {fields[FIELD_MODE]}"
    if FIELD_ADAPTATION in fields:
        return f"{CHANNEL_BY_NAME[CHANNEL_ADAPTATION].quantity} {fields[FIELD_ADAPTATION]}"
    return f"channel {fields['channel']} value {fields.get('value')}"


def _run_command(args: argparse.Namespace, channel: str, value: float | None = None, mode: str | None = None,
                 adaptation: str | None = None) -> int:
    command = vfa_pb2.Command(channel=channel, origin=_origin())
    if value is not None:
        command.value = value
    if mode is not None:
        command.mode = mode
    if adaptation is not None:
        command.adaptation = adaptation
    if args.at is not None:
        problem = _at_problem(args.at)
        if problem is not None:   # issue 25, item 3: --at 1e15 overflowed the uint64 field (a traceback)
            print(f"vfa-ground {args.subcommand}: error: {problem}", file=sys.stderr)
            return EXIT_USAGE
        command.apply_at_sim_time_us = round(args.at * 1e6)
    fields = _command_fields(channel, value, mode, adaptation)

    def query(session: Any, settings: ZenohSettings) -> int:
        ack = send_command(session, command, args.timeout, settings.describe())
        document: dict[str, Any] = {"accepted": ack.accepted, "answered": True, **fields}
        if ack.accepted:
            document.update(command_id=ack.command_id, effective_sim_time_us=ack.effective_sim_time_us,
                            effective_sim_time_s=ack.effective_sim_time_us / 1e6)
            text = (f"accepted: {_describe_command(fields)}, takes effect at sim t="
                    f"{ack.effective_sim_time_us / 1e6:.6f} s (command {ack.command_id})")
        else:
            document.update(reason=ack.reason, rejected_by="vfa-fsw")
            text = f"rejected by vfa-fsw: {ack.reason}"
        if args.json:
            print_json(document)
        else:
            print(text, flush=True)
        return EXIT_OK if ack.accepted else EXIT_REJECTED

    return with_session(args, Role.GROUND, query, fields)


APPLY_AT_MAX_US = 2**64 - 1   # Command.apply_at_sim_time_us is a uint64 (proto/vfa.proto)


def _at_problem(at_s: float) -> str | None:
    """Why ``--at`` cannot be sent (not finite, negative, beyond the uint64 of us), or None."""
    if not math.isfinite(at_s) or at_s < 0 or round(at_s * 1e6) > APPLY_AT_MAX_US:
        return (f"--at: expected a simulation time from 0 to {APPLY_AT_MAX_US / 1e6:.3g} s (apply_at_sim_time_us "
                f"is a uint64 of us), got {at_s:g}")
    return None


def _report_local_rejection(args: argparse.Namespace, channel: str, value: float | None, mode: str | None,
                            adaptation: str | None, reason: str) -> int:
    if args.json:
        print_json({"accepted": False, "answered": False, "rejected_by": "vfa-ground", "reason": reason,
                     **_command_fields(channel, value, mode, adaptation)})
    else:
        print(f"rejected by vfa-ground: {reason}", file=sys.stderr, flush=True)
    return EXIT_REJECTED


def run_step(args: argparse.Namespace) -> int:
    """``step CHANNEL VALUE``: a numeric channel's step, VALUE in the channel's unit (proto/channels.py:
    A_z in ft/s^2, eta in deg, ...); other channels are sent as given (the flight software refuses them)."""
    channel = args.channel
    try:
        number = float(args.value)
    except ValueError:
        return _report_local_rejection(args, channel, None, None, None,
                                       f"value: {args.value!r} is not a number")
    spec = CHANNEL_BY_NAME.get(channel)
    value = spec.to_wire(number) if spec is not None and spec.numeric else number
    return _run_command(args, channel, value=value)


def run_mode(args: argparse.Namespace) -> int:
    """``mode NAME``: switch the controller."""
    return _run_command(args, CHANNEL_MODE, mode=args.mode)


def run_adaptation(args: argparse.Namespace) -> int:
    """``adaptation freeze|resume``."""
    return _run_command(args, CHANNEL_ADAPTATION, adaptation=args.action)


def run_status(args: argparse.Namespace) -> int:
    """``status``: exit 0 when the flight software answers."""

    def query(session: Any, settings: ZenohSettings) -> int:
        status = query_status(session, args.timeout, settings.describe())
        if args.json:   # the wire values, plus mode_name, eta_cmd_deg and sim_time_s
            print_json({"answered": True, **status_json_extras(status), **message_to_dict(status)})
        else:   # every field with its unit (issue 25, item 11)
            print("\n".join(status_lines(status)), flush=True)
        return EXIT_OK

    return with_session(args, Role.GROUND, query)


def run_play(args: argparse.Namespace) -> int:
    """``play SCENARIO``: queue the scenario's command sequence on the flight software (ground/play.py)."""
    from ground.play import play_scenario_commands
    from proto.scenario import ScenarioError, load_scenario

    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as error:
        print(f"vfa-ground play: {error}", file=sys.stderr)
        return EXIT_USAGE

    def play(session: Any, _settings: ZenohSettings) -> int:
        try:
            acks = play_scenario_commands(session, scenario, args.timeout)
        except RuntimeError as error:
            if args.json:
                print_json({"accepted": False, "answered": True, "reason": str(error)})
            print(f"vfa-ground play: {error}", file=sys.stderr)
            return EXIT_REJECTED
        if args.json:
            print_json({"accepted": True, "answered": True, "commands": len(acks),
                         "effective_sim_time_us": [ack.effective_sim_time_us for ack in acks]})
        else:
            print(f"queued {len(acks)} commands of {scenario.name}", flush=True)
        return EXIT_OK

    return with_session(args, Role.GROUND, play)


# --- pending commands (issue 25, item 4: a queue filled with far-future commands blocked commanding) ----

COMMAND_ID_MAX = 2**32 - 1   # CancelRequest.command_id is a uint32


def _plural(count: int, noun: str) -> str:
    return f"{count} {noun}" if count == 1 else f"{count} {noun}s"


def _pending_fields(entry: vfa_pb2.PendingCommand) -> dict[str, Any]:
    """The JSON fields of a pending command: its id, the command's fields (values with their units,
    as ``step`` prints them), when it takes effect, what time was asked for and who sent it."""
    command = entry.command
    return {"command_id": entry.command_id,
            **_command_fields(command.channel, command.value if command.HasField("value") else None,
                              command.mode or None, command.adaptation or None),
            "effective_sim_time_us": entry.effective_sim_time_us,
            "effective_sim_time_s": entry.effective_sim_time_us / 1e6,
            "apply_at_sim_time_us": command.apply_at_sim_time_us, "origin": command.origin}


def _pending_line(entry: vfa_pb2.PendingCommand, when: str) -> str:
    """``  command 7: A_z command -1.0 ft/s^2, takes effect at sim t=80000.000000 s, from vfa-ground@host:1``."""
    origin = entry.command.origin or "(no origin)"
    return (f"  command {entry.command_id}: {_describe_command(_pending_fields(entry))}, {when} at sim "
            f"t={entry.effective_sim_time_us / 1e6:.6f} s, from {origin}")


def run_pending(args: argparse.Namespace) -> int:
    """``pending``: the commands the flight software has accepted and not yet applied, one line each."""
    from ground.command_client import query_pending

    def query(session: Any, settings: ZenohSettings) -> int:
        reply = query_pending(session, args.timeout, settings.describe())
        if args.json:
            print_json({"answered": True, "pending_commands": len(reply.commands), "max_pending": reply.max_pending,
                         "sim_time_us": reply.sim_time_us, "sim_time_s": reply.sim_time_us / 1e6,
                         "commands": [_pending_fields(entry) for entry in reply.commands]})
            return EXIT_OK
        count = _plural(len(reply.commands), "command") + " pending" if reply.commands else "no commands pending"
        print(f"vfa-fsw answered: {count} (the limit is {reply.max_pending}), next control step at sim "
              f"t={reply.sim_time_us / 1e6:.6f} s", flush=True)
        for entry in reply.commands:
            print(_pending_line(entry, "takes effect"))
        return EXIT_OK

    return with_session(args, Role.GROUND, query)


def run_cancel(args: argparse.Namespace) -> int:
    """``cancel ID|--all``: remove one pending command (its id from ``pending`` or the command's
    acknowledgement) or all of them; exit 1 when the flight software refuses (an id not pending)."""
    from ground.command_client import cancel_pending

    if (args.id is None) == (not args.all):
        given = f"got ID {args.id} and --all" if args.all else "got neither"
        print(f"vfa-ground cancel: give exactly one of a command ID (`vfa-ground pending` lists them) and --all, "
              f"{given}", file=sys.stderr)
        return EXIT_USAGE
    request = vfa_pb2.CancelRequest(all=args.all, origin=_origin())
    if args.id is not None:
        try:
            command_id = int(args.id)
        except ValueError:
            command_id = 0
        if not 1 <= command_id <= COMMAND_ID_MAX:
            print(f"vfa-ground cancel: ID: expected a command id, an integer from 1 to {COMMAND_ID_MAX} "
                  f"(`vfa-ground pending` lists them), got {args.id!r}", file=sys.stderr)
            return EXIT_USAGE
        request.command_id = command_id
    fields: dict[str, Any] = {"all": request.all, "command_id": request.command_id or None}

    def query(session: Any, settings: ZenohSettings) -> int:
        reply = cancel_pending(session, request, args.timeout, settings.describe())
        document: dict[str, Any] = {"accepted": reply.accepted, "answered": True, **fields,
                                    "cancelled_count": len(reply.cancelled),
                                    "cancelled_ids": [entry.command_id for entry in reply.cancelled],
                                    "cancelled": [_pending_fields(entry) for entry in reply.cancelled],
                                    "pending_commands": reply.pending_commands}
        if not reply.accepted:
            document.update(reason=reply.reason, rejected_by="vfa-fsw")
        if args.json:
            print_json(document)
        elif not reply.accepted:
            print(f"rejected by vfa-fsw: {reply.reason}", flush=True)
        else:
            print(f"cancelled {_plural(len(reply.cancelled), 'command')}, {reply.pending_commands} still pending",
                  flush=True)
            for entry in reply.cancelled:
                print(_pending_line(entry, "was to take effect"))
        return EXIT_OK if reply.accepted else EXIT_REJECTED

    return with_session(args, Role.GROUND, query, fields)
